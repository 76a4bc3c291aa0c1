//! Rays and axis-aligned boxes.

use glam::Vec3;
use serde::{Deserialize, Serialize};

/// A ray `origin + t * dir`. `dir` is unit length unless stated otherwise.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    pub origin: Vec3,
    pub dir: Vec3,
}

impl Ray {
    pub fn at(&self, t: f32) -> Vec3 {
        self.origin + self.dir * t
    }
}

/// Axis-aligned box `[min, max]`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Aabb {
    pub min: Vec3,
    pub max: Vec3,
}

impl Aabb {
    pub fn new(min: Vec3, max: Vec3) -> Self {
        Self { min, max }
    }

    /// The cube `[-half, half]^3`.
    pub fn cube(half: f32) -> Self {
        Self::new(Vec3::splat(-half), Vec3::splat(half))
    }

    pub fn size(&self) -> Vec3 {
        self.max - self.min
    }

    pub fn center(&self) -> Vec3 {
        (self.min + self.max) * 0.5
    }

    pub fn contains(&self, p: Vec3) -> bool {
        p.cmpge(self.min).all() && p.cmple(self.max).all()
    }

    /// Box grown by `margin` on every side.
    pub fn expanded(&self, margin: f32) -> Self {
        Self::new(
            self.min - Vec3::splat(margin),
            self.max + Vec3::splat(margin),
        )
    }

    /// Intersection of two boxes (may be empty: check [`Aabb::is_empty`]).
    pub fn intersection(&self, other: &Aabb) -> Self {
        Self::new(self.min.max(other.min), self.max.min(other.max))
    }

    pub fn is_empty(&self) -> bool {
        self.min.cmpgt(self.max).any()
    }

    /// Slab test: the parametric interval `[t_near, t_far]` of `ray` inside the box, clipped to
    /// `t >= 0`; `None` when the ray misses. Works for rays with zero direction components.
    pub fn intersect(&self, ray: &Ray) -> Option<(f32, f32)> {
        let inv = ray.dir.recip();
        let t0 = (self.min - ray.origin) * inv;
        let t1 = (self.max - ray.origin) * inv;
        // NaN arises for 0 * inf when the origin lies on a slab plane with a zero direction
        // component; `min`/`max` of glam ignore NaN the way we want (treat as unbounded).
        let near = t0.min(t1).max_element().max(0.0);
        let far = t0.max(t1).min_element();
        (far > near).then_some((near, far))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ray_box_intersection_hand_computed() {
        let b = Aabb::cube(1.0);
        let r = Ray {
            origin: Vec3::new(-3.0, 0.0, 0.0),
            dir: Vec3::X,
        };
        assert_eq!(b.intersect(&r), Some((2.0, 4.0)));
        // Starting inside: near clipped to 0.
        let r = Ray {
            origin: Vec3::ZERO,
            dir: Vec3::Y,
        };
        assert_eq!(b.intersect(&r), Some((0.0, 1.0)));
        // Miss.
        let r = Ray {
            origin: Vec3::new(-3.0, 2.0, 0.0),
            dir: Vec3::X,
        };
        assert_eq!(b.intersect(&r), None);
        // Pointing away.
        let r = Ray {
            origin: Vec3::new(3.0, 0.0, 0.0),
            dir: Vec3::X,
        };
        assert_eq!(b.intersect(&r), None);
    }

    #[test]
    fn box_ops() {
        let a = Aabb::new(Vec3::ZERO, Vec3::ONE);
        let b = Aabb::new(Vec3::splat(0.5), Vec3::splat(2.0));
        let i = a.intersection(&b);
        assert_eq!(i, Aabb::new(Vec3::splat(0.5), Vec3::ONE));
        assert!(!i.is_empty());
        assert!(a
            .intersection(&Aabb::new(Vec3::splat(3.0), Vec3::splat(4.0)))
            .is_empty());
        assert!(a.contains(Vec3::splat(0.5)) && !a.contains(Vec3::splat(1.5)));
    }
}
