//! CPU ray tracer (Whitted 1980): primary rays through stratified jittered sub-pixel
//! positions (anti-aliasing, Cook 1986), Lambert diffuse plus Blinn-Phong specular (Blinn
//! 1977) under one directional light with hard shadow rays, plus ambient; white background
//! where rays escape. Ground-truth maps (metric z-depth, instance, class, part) come from the
//! ray through the pixel centre. Rows are rendered in parallel with rayon; every pixel's
//! jitter is a hash of (seed, view, pixel), so output does not depend on scheduling.

use glam::Vec3A;
use rayon::prelude::*;

use clipgrasp_core::Camera;

use crate::palette::{linear_to_srgb, srgb_to_linear};
use crate::rng::{hash_words, mix64, Rng};
use crate::scene::Scene;

/// Offset of shadow-ray origins along the surface normal (metres).
const SHADOW_BIAS: f32 = 2e-4;

/// A rendered view with its ground truth (row-major, `v * width + u`).
#[derive(Clone, Debug, PartialEq)]
pub struct ViewRender {
    pub width: u32,
    pub height: u32,
    /// sRGB 8-bit, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// z-depth along the optical axis in metres; 0 where the centre ray hits nothing.
    pub depth: Vec<f32>,
    /// Instance id (0 nothing, 1 table, 2.. objects).
    pub instance: Vec<u16>,
    /// Class id (0 nothing, 1 table, 2.. classes).
    pub class: Vec<u16>,
    /// Global part id (0 nothing, 1 table top, 2.. parts).
    pub part: Vec<u16>,
}

#[derive(Clone, Copy, Debug, Default)]
struct Px {
    rgb: [u8; 3],
    depth: f32,
    instance: u16,
    class: u16,
    part: u16,
}

struct Hit {
    t: f32,
    n: Vec3A,
    prim: usize,
}

fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Value noise in [0, 1] on the integer lattice (bilinear with smoothstep weights).
fn value_noise(seed: u64, x: f32, y: f32) -> f32 {
    let (ix, iy) = (x.floor(), y.floor());
    let (fx, fy) = (smooth(x - ix), smooth(y - iy));
    let (ix, iy) = (ix as i64, iy as i64);
    let h = |a: i64, b: i64| {
        let k = mix64(seed ^ mix64((a as u64).wrapping_mul(0x9E37) ^ (b as u64) << 32));
        (k >> 40) as f32 / (1u64 << 24) as f32
    };
    let top = h(ix, iy) + (h(ix + 1, iy) - h(ix, iy)) * fx;
    let bottom = h(ix, iy + 1) + (h(ix + 1, iy + 1) - h(ix, iy + 1)) * fx;
    top + (bottom - top) * fy
}

impl Scene {
    /// Nearest hit along `o + t d`, `0 < t < t_max`.
    fn trace(&self, o: Vec3A, d: Vec3A, t_max: f32) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut t_best = t_max;
        for g in &self.groups {
            let oc = g.centre - o;
            let tca = oc.dot(d);
            let d2 = oc.length_squared() - tca * tca;
            if d2 > g.radius * g.radius || tca + g.radius < 0.0 || tca - g.radius > t_best {
                continue;
            }
            for (k, p) in self.prims[g.start..g.end].iter().enumerate() {
                if let Some((t, n)) = p.prim.hit(o, d, 0.0, t_best) {
                    t_best = t;
                    best = Some(Hit {
                        t,
                        n,
                        prim: g.start + k,
                    });
                }
            }
        }
        best
    }

    fn occluded(&self, o: Vec3A, d: Vec3A) -> bool {
        for g in &self.groups {
            let oc = g.centre - o;
            let tca = oc.dot(d);
            let d2 = oc.length_squared() - tca * tca;
            if d2 > g.radius * g.radius || tca + g.radius < 0.0 {
                continue;
            }
            if self.prims[g.start..g.end]
                .iter()
                .any(|p| p.prim.hit(o, d, 0.0, f32::INFINITY).is_some())
            {
                return true;
            }
        }
        false
    }

    /// Linear albedo of the wood table at world point `p`.
    fn table_albedo(&self, p: Vec3A) -> Vec3A {
        let seed = self.texture_seed;
        let grain = 1.2 * value_noise(seed, p.x * 3.0, p.y * 14.0)
            + 0.3 * value_noise(seed ^ 1, p.x * 18.0, p.y * 70.0);
        let g = p.x * 8.0 + grain;
        let stripe = 0.5 + 0.5 * (g * std::f32::consts::TAU).sin();
        let plank_pos = p.y / 0.15 + 100.0;
        let plank = plank_pos.floor() as u64;
        let f = plank_pos - plank_pos.floor();
        let seam = if !(0.02..=0.98).contains(&f) {
            0.62
        } else {
            1.0
        };
        let shade = 0.92 + 0.16 * ((mix64(seed ^ plank) >> 40) as f32 / (1u64 << 24) as f32);
        let light = Vec3A::new(0.80, 0.62, 0.43);
        let dark = Vec3A::new(0.68, 0.49, 0.32);
        let srgb = (light + (dark - light) * (stripe * stripe)) * (seam * shade);
        Vec3A::new(
            srgb_to_linear(srgb.x),
            srgb_to_linear(srgb.y),
            srgb_to_linear(srgb.z),
        )
    }

    /// Linear radiance along a primary ray.
    fn shade(&self, o: Vec3A, d: Vec3A) -> Vec3A {
        let light = &self.light;
        let Some(hit) = self.trace(o, d, f32::INFINITY) else {
            return Vec3A::from(light.background).map(srgb_to_linear);
        };
        let tp = &self.prims[hit.prim];
        let p = o + d * hit.t;
        let n = if hit.n.dot(d) > 0.0 { -hit.n } else { hit.n };
        let albedo = if tp.textured {
            self.table_albedo(p)
        } else {
            tp.albedo
        };
        let l = Vec3A::from(light.direction_to_light);
        let ndl = n.dot(l);
        let lit = ndl > 0.0 && !self.occluded(p + n * SHADOW_BIAS, l);
        let direct = if lit { ndl * light.intensity } else { 0.0 };
        let mut c = albedo * (light.ambient + (1.0 - light.ambient) * direct);
        if lit && tp.specular > 0.0 {
            let h = (l - d).normalize();
            c += Vec3A::splat(tp.specular * n.dot(h).max(0.0).powf(light.shininess));
        }
        c
    }
}

/// Renders one view: RGB with `spp` stratified jittered rays per pixel, ground truth from
/// the centre ray. `view_index` only seeds the jitter.
pub fn render_view(scene: &Scene, cam: &Camera, spp: u32, view_index: u32) -> ViewRender {
    let (w, h) = (cam.width as usize, cam.height as usize);
    let forward = Vec3A::from(-cam.world_from_camera.z_axis.truncate().normalize());
    let origin = Vec3A::from(cam.origin());
    let spp = spp.max(1);
    let grid = (spp as f32).sqrt().ceil() as u32;
    let mut px = vec![Px::default(); w * h];
    px.par_chunks_mut(w).enumerate().for_each(|(v, row)| {
        for (u, out) in row.iter_mut().enumerate() {
            // Ground truth from the pixel centre.
            let centre = cam.pixel_ray(u as u32, v as u32);
            let d = Vec3A::from(centre.dir);
            if let Some(hit) = scene.trace(origin, d, f32::INFINITY) {
                let tp = &scene.prims[hit.prim];
                out.depth = hit.t * d.dot(forward);
                out.instance = tp.instance;
                out.class = tp.class;
                out.part = tp.part;
            }
            let mut rng = Rng::new(hash_words(&[
                scene.seed,
                view_index as u64,
                (v * w + u) as u64,
            ]));
            let mut acc = Vec3A::ZERO;
            for s in 0..spp {
                let (cx, cy) = ((s % grid) as f32, (s / grid) as f32);
                let du = (cx + rng.f32()) / grid as f32;
                let dv = (cy + rng.f32()) / grid as f32;
                let ray = cam.ray_at(u as f32 + du, v as f32 + dv);
                acc += scene.shade(origin, Vec3A::from(ray.dir));
            }
            let c = acc / spp as f32;
            out.rgb = [
                (linear_to_srgb(c.x) * 255.0).round() as u8,
                (linear_to_srgb(c.y) * 255.0).round() as u8,
                (linear_to_srgb(c.z) * 255.0).round() as u8,
            ];
        }
    });
    let mut r = ViewRender {
        width: cam.width,
        height: cam.height,
        rgb: Vec::with_capacity(3 * w * h),
        depth: Vec::with_capacity(w * h),
        instance: Vec::with_capacity(w * h),
        class: Vec::with_capacity(w * h),
        part: Vec::with_capacity(w * h),
    };
    for p in &px {
        r.rgb.extend_from_slice(&p.rgb);
        r.depth.push(p.depth);
        r.instance.push(p.instance);
        r.class.push(p.class);
        r.part.push(p.part);
    }
    r
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_noise_is_continuous_and_bounded() {
        let mut prev = value_noise(5, 0.0, 0.3);
        for k in 1..1000 {
            let x = k as f32 * 0.003;
            let v = value_noise(5, x, 0.3);
            assert!((0.0..=1.0).contains(&v));
            assert!((v - prev).abs() < 0.05, "jump at {x}");
            prev = v;
        }
    }
}
