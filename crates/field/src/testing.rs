//! Helpers shared by the unit tests of this crate.

/// Central difference `(L(x + h) - L(x - h)) / 2h` of `loss` in the parameter of `state` that
/// `param` selects; the parameter is restored afterwards.
pub(crate) fn central_difference<T>(
    state: &mut T,
    param: impl Fn(&mut T) -> &mut f32,
    h: f32,
    loss: impl Fn(&T) -> f64,
) -> f64 {
    let orig = *param(state);
    *param(state) = orig + h;
    let lp = loss(state);
    *param(state) = orig - h;
    let lm = loss(state);
    *param(state) = orig;
    (lp - lm) / (2.0 * h as f64)
}
