//! Named colour palette of the generated objects (sRGB in [0, 1]).

use serde::{Deserialize, Serialize};

/// A named object colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Colour {
    White,
    Black,
    Grey,
    Red,
    Orange,
    Yellow,
    Green,
    Blue,
    Purple,
    Brown,
    Pink,
}

impl Colour {
    /// Every colour of the palette, in a fixed order.
    pub const ALL: [Colour; 11] = [
        Colour::White,
        Colour::Black,
        Colour::Grey,
        Colour::Red,
        Colour::Orange,
        Colour::Yellow,
        Colour::Green,
        Colour::Blue,
        Colour::Purple,
        Colour::Brown,
        Colour::Pink,
    ];

    /// The English name used in descriptions and in `scene.json`.
    pub fn name(self) -> &'static str {
        match self {
            Colour::White => "white",
            Colour::Black => "black",
            Colour::Grey => "grey",
            Colour::Red => "red",
            Colour::Orange => "orange",
            Colour::Yellow => "yellow",
            Colour::Green => "green",
            Colour::Blue => "blue",
            Colour::Purple => "purple",
            Colour::Brown => "brown",
            Colour::Pink => "pink",
        }
    }

    /// Albedo, sRGB in `[0, 1]`.
    pub fn srgb(self) -> [f32; 3] {
        match self {
            Colour::White => [0.93, 0.93, 0.91],
            Colour::Black => [0.07, 0.07, 0.08],
            Colour::Grey => [0.50, 0.50, 0.52],
            Colour::Red => [0.82, 0.10, 0.10],
            Colour::Orange => [0.96, 0.50, 0.08],
            Colour::Yellow => [0.96, 0.86, 0.16],
            Colour::Green => [0.16, 0.60, 0.20],
            Colour::Blue => [0.12, 0.30, 0.82],
            Colour::Purple => [0.50, 0.20, 0.66],
            Colour::Brown => [0.45, 0.27, 0.13],
            Colour::Pink => [0.96, 0.56, 0.72],
        }
    }

    pub fn from_name(name: &str) -> Option<Colour> {
        Colour::ALL.into_iter().find(|c| c.name() == name)
    }
}

/// sRGB to linear (the exact piecewise sRGB curve).
pub fn srgb_to_linear(c: f32) -> f32 {
    if c <= 0.04045 {
        c / 12.92
    } else {
        ((c + 0.055) / 1.055).powf(2.4)
    }
}

/// Linear to sRGB, clamped to `[0, 1]`.
pub fn linear_to_srgb(c: f32) -> f32 {
    let c = c.clamp(0.0, 1.0);
    if c <= 0.003_130_8 {
        c * 12.92
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_curve_inverts() {
        for c in Colour::ALL {
            assert_eq!(Colour::from_name(c.name()), Some(c));
        }
        assert_eq!(Colour::ALL.len(), 11);
        for &x in &[0.0, 0.02, 0.3, 0.7, 1.0] {
            assert!((linear_to_srgb(srgb_to_linear(x)) - x).abs() < 1e-5);
        }
        assert!((srgb_to_linear(0.5) - 0.214_041).abs() < 1e-5);
    }
}
