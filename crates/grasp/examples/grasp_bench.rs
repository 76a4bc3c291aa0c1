//! Time of `plan_grasps` and `plan_pick` on a table-top scene (a box next to a cylinder).
//! `cargo run --release -p clipgrasp-grasp --example grasp_bench -- [REPEATS]`
use std::time::Instant;

use clipgrasp_grasp::nalgebra::{Isometry3, Point3, Vector3};
use clipgrasp_grasp::Calibration;
use clipgrasp_grasp::{plan_grasps, TargetPoint};
use clipgrasp_grasp::{plan_pick, PickConfig};
use clipgrasp_grasp::{AnalyticScene, Shape};

fn main() {
    let n: usize = std::env::args()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .unwrap_or(10);
    let target = Shape::Box {
        center: Point3::new(0.0, 0.0, 0.06),
        half: Vector3::new(0.025, 0.03, 0.06),
        yaw: 0.3,
    };
    let other = Shape::Cylinder {
        base: Point3::new(0.0, 0.1, 0.0),
        radius: 0.04,
        height: 0.15,
    };
    let scene = AnalyticScene {
        shapes: vec![target, other],
        table_z: Some(0.0),
        names: Vec::new(),
    };
    let points: Vec<TargetPoint> = target
        .surface_points(0.008)
        .into_iter()
        .map(|p| TargetPoint {
            position: p,
            relevancy: 1.0,
        })
        .collect();
    let calib = Calibration {
        world_from_nerf: Default::default(),
        world_from_base: Isometry3::translation(-0.45, 0.0, 0.0),
    };
    let cfg = PickConfig::default();
    let mut t_grasp = Vec::new();
    let mut t_pick = Vec::new();
    for _ in 0..n {
        let t0 = Instant::now();
        let g = plan_grasps(
            &scene,
            &points,
            &calib.world_from_base,
            &cfg.hand,
            &cfg.grasp,
        )
        .expect("grasps");
        t_grasp.push(t0.elapsed().as_secs_f64() * 1e3);
        assert!(!g.is_empty());
        let t0 = Instant::now();
        plan_pick(&scene, &points, &calib, &cfg).expect("pick");
        t_pick.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    t_grasp.sort_by(f64::total_cmp);
    t_pick.sort_by(f64::total_cmp);
    println!(
        "{} target points, {n} repeats, {} rayon threads: plan_grasps median {:.1} ms, plan_pick median {:.1} ms",
        points.len(),
        rayon::current_num_threads(),
        t_grasp[n / 2],
        t_pick[n / 2]
    );
}
