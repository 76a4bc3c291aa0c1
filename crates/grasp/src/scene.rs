//! What the grasp planner needs to know about the scene, as a trait, plus an analytic
//! implementation (boxes and upright cylinders on a table) for ground-truth scenes and tests.
//!
//! The radiance field implements [`SceneGeometry`] with σ1 occupancy and the gradient of σ1
//! for normals; a generated scene implements it from its ground-truth object boxes.
//! All coordinates are in the metric `world` frame, +z up.

use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::GraspError;

/// A point of the grounded region (world frame) with its relevancy.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TargetPoint {
    /// Position (world).
    pub position: Point3<f64>,
    /// Relevancy (any scale; normalised by the planner).
    pub relevancy: f64,
}

/// A plane `{p : normal . (p - point) = 0}`; the side against `normal` is solid.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Plane {
    /// A point on the plane.
    pub point: Point3<f64>,
    /// Unit normal pointing out of the solid (up, for a table).
    pub normal: Vector3<f64>,
}

impl Plane {
    /// Horizontal table top at height `z`.
    pub fn table(z: f64) -> Self {
        Self {
            point: Point3::new(0.0, 0.0, z),
            normal: Vector3::z(),
        }
    }
    /// Signed height of `p` above the plane.
    pub fn height(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&(p - self.point))
    }
}

/// Occupancy and surface normals of a scene in the world frame.
pub trait SceneGeometry: Sync {
    /// Whether `p` lies inside an object (the table is reported by [`Self::table`]).
    fn occupied(&self, p: &Point3<f64>) -> bool;
    /// Outward unit normal of the surface nearest to `p`, when it can be told.
    fn surface_normal(&self, p: &Point3<f64>) -> Option<Vector3<f64>>;
    /// The supporting table, when known.
    fn table(&self) -> Option<Plane> {
        None
    }
}

/// An analytic solid. JSON: `{"box": {"center": [..], "half": [..], "yaw": 0.0}}` or
/// `{"cylinder": {"base": [..], "radius": r, "height": h}}`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    /// A box with centre, half extents and a rotation about the world z axis (yaw, rad).
    Box {
        /// Centre (world).
        center: Point3<f64>,
        /// Half extents along the box's own axes.
        half: Vector3<f64>,
        /// Rotation about +z.
        #[serde(default)]
        yaw: f64,
    },
    /// An upright cylinder: base centre, radius, height.
    Cylinder {
        /// Centre of the bottom disc (world).
        base: Point3<f64>,
        /// Radius (m).
        radius: f64,
        /// Height (m).
        height: f64,
    },
}

impl Shape {
    fn local(&self, p: &Point3<f64>) -> Vector3<f64> {
        match *self {
            Shape::Box { center, yaw, .. } => {
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -yaw) * (p - center)
            }
            Shape::Cylinder { base, .. } => p - base,
        }
    }

    /// Whether `p` is inside.
    pub fn contains(&self, p: &Point3<f64>) -> bool {
        let l = self.local(p);
        match *self {
            Shape::Box { half, .. } => {
                l.x.abs() <= half.x && l.y.abs() <= half.y && l.z.abs() <= half.z
            }
            Shape::Cylinder { radius, height, .. } => {
                l.x * l.x + l.y * l.y <= radius * radius && l.z >= 0.0 && l.z <= height
            }
        }
    }

    /// Outward normal of the nearest face.
    pub fn normal(&self, p: &Point3<f64>) -> Vector3<f64> {
        let l = self.local(p);
        match *self {
            Shape::Box { half, yaw, .. } => {
                let d = [half.x - l.x.abs(), half.y - l.y.abs(), half.z - l.z.abs()];
                let axis = (0..3).min_by(|&a, &b| d[a].total_cmp(&d[b])).unwrap_or(2);
                let mut n = Vector3::zeros();
                n[axis] = if l[axis] >= 0.0 { 1.0 } else { -1.0 };
                UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw) * n
            }
            Shape::Cylinder { radius, height, .. } => {
                let r = (l.x * l.x + l.y * l.y).sqrt();
                let d_side = (radius - r).abs();
                let d_top = (height - l.z).abs();
                let d_bottom = l.z.abs();
                if d_top <= d_side && d_top <= d_bottom {
                    Vector3::z()
                } else if d_bottom <= d_side {
                    -Vector3::z()
                } else if r > 1e-12 {
                    Vector3::new(l.x / r, l.y / r, 0.0)
                } else {
                    Vector3::x()
                }
            }
        }
    }

    /// Distance from `p` to the surface, only meaningful near it (used to pick the shape
    /// whose surface a point lies on).
    fn surface_distance(&self, p: &Point3<f64>) -> f64 {
        let l = self.local(p);
        match *self {
            Shape::Box { half, .. } => {
                let q = Vector3::new(l.x.abs() - half.x, l.y.abs() - half.y, l.z.abs() - half.z);
                let outside = Vector3::new(q.x.max(0.0), q.y.max(0.0), q.z.max(0.0)).norm();
                (outside + q.x.max(q.y).max(q.z).min(0.0)).abs()
            }
            Shape::Cylinder { radius, height, .. } => {
                let r = (l.x * l.x + l.y * l.y).sqrt();
                let dx = r - radius;
                let dz = (l.z - height * 0.5).abs() - height * 0.5;
                let outside = (dx.max(0.0).powi(2) + dz.max(0.0).powi(2)).sqrt();
                (outside + dx.max(dz).min(0.0)).abs()
            }
        }
    }

    /// Axis-aligned bounds (world).
    pub fn aabb(&self) -> (Point3<f64>, Point3<f64>) {
        match *self {
            Shape::Box { center, half, yaw } => {
                let (s, c) = yaw.sin_cos();
                let ex = Vector3::new(
                    c.abs() * half.x + s.abs() * half.y,
                    s.abs() * half.x + c.abs() * half.y,
                    half.z,
                );
                (center - ex, center + ex)
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => (
                base - Vector3::new(radius, radius, 0.0),
                base + Vector3::new(radius, radius, height),
            ),
        }
    }

    /// Points on the surface visible from above and the sides (not the bottom), on a grid of
    /// roughly `spacing` metres.
    pub fn surface_points(&self, spacing: f64) -> Vec<Point3<f64>> {
        let mut out = Vec::new();
        let steps = |len: f64| ((len / spacing).ceil() as usize).max(1);
        match *self {
            Shape::Box { center, half, yaw } => {
                let rot = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw);
                // Faces +x -x +y -y +z: each as (fixed axis, sign).
                for (axis, sign) in [(0, 1.0), (0, -1.0), (1, 1.0), (1, -1.0), (2, 1.0)] {
                    let (u, v) = match axis {
                        0 => (1, 2),
                        1 => (0, 2),
                        _ => (0, 1),
                    };
                    let (nu, nv) = (steps(2.0 * half[u]), steps(2.0 * half[v]));
                    for i in 0..nu {
                        for j in 0..nv {
                            let mut l = Vector3::zeros();
                            l[axis] = sign * half[axis];
                            l[u] = -half[u] + (i as f64 + 0.5) * 2.0 * half[u] / nu as f64;
                            l[v] = -half[v] + (j as f64 + 0.5) * 2.0 * half[v] / nv as f64;
                            out.push(center + rot * l);
                        }
                    }
                }
            }
            Shape::Cylinder {
                base,
                radius,
                height,
            } => {
                let na = steps(std::f64::consts::TAU * radius);
                let nz = steps(height);
                for i in 0..na {
                    let a = (i as f64 + 0.5) / na as f64 * std::f64::consts::TAU;
                    for k in 0..nz {
                        let z = (k as f64 + 0.5) / nz as f64 * height;
                        out.push(base + Vector3::new(radius * a.cos(), radius * a.sin(), z));
                    }
                }
                let nr = steps(radius);
                for i in 0..nr {
                    let r = (i as f64 + 0.5) / nr as f64 * radius;
                    let na = steps(std::f64::consts::TAU * r);
                    for k in 0..na {
                        let a = (k as f64 + 0.5) / na as f64 * std::f64::consts::TAU;
                        out.push(base + Vector3::new(r * a.cos(), r * a.sin(), height));
                    }
                }
            }
        }
        out
    }
}

/// Analytic scene: solids on an optional table plane (JSON: `{"shapes": [..], "table_z": 0.0}`).
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct AnalyticScene {
    /// The objects.
    pub shapes: Vec<Shape>,
    /// Table top height (world z), if any.
    #[serde(default)]
    pub table_z: Option<f64>,
    /// Optional names of the shapes (same order), e.g. "red mug", for the ground-truth
    /// grounding stand-in [`AnalyticScene::ground_truth_target`].
    #[serde(default)]
    pub names: Vec<String>,
}

impl AnalyticScene {
    /// Check that every size is positive and finite; the message names the shape at fault.
    pub fn validate(&self) -> Result<(), GraspError> {
        for (i, s) in self.shapes.iter().enumerate() {
            let ok = match *s {
                Shape::Box { center, half, yaw } => {
                    center.iter().all(|v| v.is_finite())
                        && half.iter().all(|v| v.is_finite() && *v > 0.0)
                        && yaw.is_finite()
                }
                Shape::Cylinder {
                    base,
                    radius,
                    height,
                } => {
                    base.iter().all(|v| v.is_finite())
                        && radius.is_finite()
                        && radius > 0.0
                        && height.is_finite()
                        && height > 0.0
                }
            };
            if !ok {
                return Err(GraspError::BadShape {
                    index: i,
                    shape: format!("{s:?}"),
                });
            }
        }
        if let Some(table_z) = self.table_z.filter(|z| !z.is_finite()) {
            return Err(GraspError::TableNotFinite { table_z });
        }
        if !self.names.is_empty() && self.names.len() != self.shapes.len() {
            return Err(GraspError::NameCount {
                names: self.names.len(),
                shapes: self.shapes.len(),
            });
        }
        Ok(())
    }

    /// Ground-truth stand-in for the feature-field grounding: the shape whose name shares the
    /// most words with `query` (case-insensitive), and its visible surface sampled every
    /// `spacing` m at relevancy 1. Errors name the query when no shape or several tie.
    pub fn ground_truth_target(
        &self,
        query: &str,
        spacing: f64,
    ) -> Result<(usize, Vec<TargetPoint>), GraspError> {
        let words = |t: &str| -> Vec<String> {
            t.to_lowercase()
                .split(|c: char| !c.is_alphanumeric())
                .filter(|w| w.len() >= 2 && !matches!(*w, "the" | "a" | "an" | "of" | "on" | "to"))
                .map(String::from)
                .collect()
        };
        let q = words(query);
        if q.is_empty() {
            return Err(GraspError::QueryNoWords {
                query: query.into(),
            });
        }
        let scores: Vec<usize> = self
            .names
            .iter()
            .map(|n| words(n).iter().filter(|w| q.contains(w)).count())
            .collect();
        let best = scores.iter().copied().max().unwrap_or(0);
        if best == 0 {
            return Err(GraspError::NoMatch {
                query: query.into(),
                known: self.names.clone(),
            });
        }
        let hits: Vec<usize> = (0..scores.len()).filter(|&i| scores[i] == best).collect();
        if hits.len() > 1 {
            return Err(GraspError::Ambiguous {
                query: query.into(),
                names: hits.iter().map(|&i| self.names[i].clone()).collect(),
            });
        }
        let i = hits[0];
        let pts = self.shapes[i]
            .surface_points(spacing)
            .into_iter()
            .map(|p| TargetPoint {
                position: p,
                relevancy: 1.0,
            })
            .collect();
        Ok((i, pts))
    }
}

impl SceneGeometry for AnalyticScene {
    fn occupied(&self, p: &Point3<f64>) -> bool {
        self.shapes.iter().any(|s| s.contains(p))
    }

    fn surface_normal(&self, p: &Point3<f64>) -> Option<Vector3<f64>> {
        self.shapes
            .iter()
            .min_by(|a, b| a.surface_distance(p).total_cmp(&b.surface_distance(p)))
            .map(|s| s.normal(p))
    }

    fn table(&self) -> Option<Plane> {
        self.table_z.map(Plane::table)
    }
}

/// Occupied and above the table plane: the solid of the objects. A radiance field's occupancy
/// holds the table slab too, and an object lying on it must not seem to continue into it
/// (a march from a banana's top would close the jaw on banana plus table). "Above" is more
/// than `above` (the fingertips' table clearance): the reconstructed slab's top lies a few
/// millimetres off the calibrated plane, and nothing that low can be pinched anyway.
pub(crate) fn object_solid(
    scene: &dyn SceneGeometry,
    table: Option<&Plane>,
    above: f64,
    p: &Point3<f64>,
) -> bool {
    table.is_none_or(|t| t.height(p) > above) && scene.occupied(p)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn box_and_cylinder_by_hand() {
        let b = Shape::Box {
            center: Point3::new(0.0, 0.0, 0.05),
            half: Vector3::new(0.02, 0.04, 0.05),
            yaw: 0.0,
        };
        assert!(b.contains(&Point3::new(0.019, -0.039, 0.01)));
        assert!(!b.contains(&Point3::new(0.021, 0.0, 0.05)));
        assert!((b.normal(&Point3::new(0.019, 0.0, 0.05)) - Vector3::x()).norm() < 1e-12);
        assert!((b.normal(&Point3::new(0.0, 0.0, 0.099)) - Vector3::z()).norm() < 1e-12);
        // Rotated by 90 degrees: the long side now runs along x.
        let r = Shape::Box {
            center: Point3::new(0.0, 0.0, 0.05),
            half: Vector3::new(0.02, 0.04, 0.05),
            yaw: std::f64::consts::FRAC_PI_2,
        };
        assert!(r.contains(&Point3::new(0.039, 0.0, 0.05)));
        assert!(!r.contains(&Point3::new(0.0, 0.03, 0.05)));
        let c = Shape::Cylinder {
            base: Point3::new(1.0, 0.0, 0.0),
            radius: 0.03,
            height: 0.1,
        };
        assert!(c.contains(&Point3::new(1.02, 0.02, 0.09)));
        assert!(!c.contains(&Point3::new(1.025, 0.025, 0.05)));
        let n = c.normal(&Point3::new(1.0, 0.0299, 0.05));
        assert!((n - Vector3::y()).norm() < 1e-12);
        for p in c.surface_points(0.01) {
            assert!(c.surface_distance(&p) < 1e-9);
        }
        for p in b.surface_points(0.01) {
            assert!(b.surface_distance(&p) < 1e-9);
        }
        let scene = AnalyticScene {
            shapes: vec![b, c],
            table_z: Some(0.0),
            names: vec!["red mug".into(), "blue can".into()],
        };
        let (i, pts) = scene
            .ground_truth_target("pick up the Blue can!", 0.01)
            .expect("match");
        assert_eq!(i, 1);
        assert!(pts.iter().all(|t| c.surface_distance(&t.position) < 1e-9));
        assert!(scene
            .ground_truth_target("the red can", 0.01)
            .err()
            .is_some_and(|e| e.to_string().contains("ambiguous")));
        assert!(scene
            .ground_truth_target("a banana", 0.01)
            .err()
            .is_some_and(|e| e.to_string().contains("no object")));
        assert!(scene.ground_truth_target("  ", 0.01).is_err());
    }
}
