//! `clipgrasp grasp` end to end on a hand-made scene: a cylinder (target) beside a box, a
//! grounding in a scaled NeRF frame, the robot 0.45 m behind the table centre.

use std::path::Path;
use std::process::Command;

fn run(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
        .args(args)
        .output()
        .expect("run clipgrasp");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn write(dir: &Path, name: &str, text: &str) -> String {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write fixture");
    p.to_string_lossy().to_string()
}

/// The cylinder's side and top sampled by hand, in NeRF coordinates: world = 0.5 * nerf + (0, 0, 0.1).
fn grounding_json() -> String {
    let (cx, cy, r, h) = (0.05_f64, -0.05_f64, 0.03_f64, 0.12_f64);
    let mut pts = Vec::new();
    for i in 0..48 {
        let a = i as f64 / 48.0 * std::f64::consts::TAU;
        for k in 0..12 {
            let z = (k as f64 + 0.5) / 12.0 * h;
            pts.push([cx + r * a.cos(), cy + r * a.sin(), z, 0.9]);
        }
        pts.push([cx + 0.5 * r * a.cos(), cy + 0.5 * r * a.sin(), h, 0.8]);
    }
    // A few low-relevancy points on the neighbour box's face, outside the best cluster's box.
    for k in 0..10 {
        pts.push([0.02, 0.05, 0.01 * k as f64, 0.2]);
    }
    let nerf: Vec<[f64; 4]> = pts
        .iter()
        .map(|p| [2.0 * p[0], 2.0 * p[1], 2.0 * (p[2] - 0.1), p[3]])
        .collect();
    serde_json::json!({
        "query": "the red can", "minus": null, "score": "lerf", "opacity": "product", "frame": "world",
        "clusters": [{"centroid": [0.1, -0.1, -0.08], "score": 0.9, "points": 600,
                      "obb": {"center": [0.1, -0.1, -0.08], "axes": [[1,0,0],[0,1,0],[0,0,1]], "half_extents": [0.07, 0.07, 0.13]}}],
        "points": nerf,
        "timing_ms": {"text": 0.0, "ground": 0.0}
    })
    .to_string()
}

const GEOMETRY: &str = r#"{"table_z": 0.0, "shapes": [
  {"cylinder": {"base": [0.05, -0.05, 0.0], "radius": 0.03, "height": 0.12}},
  {"box": {"center": [0.05, 0.08, 0.05], "half": [0.03, 0.03, 0.05]}}]}"#;

const CALIB: &str = r#"{"world_from_nerf": {"scale": 0.5, "rotation_xyzw": [0, 0, 0, 1], "translation": [0, 0, 0.1]},
  "world_from_base": {"rotation_xyzw": [0, 0, 0, 1], "translation": [-0.45, 0, 0]}}"#;

#[test]
fn grasp_writes_pose_joints_and_trajectory() {
    let dir = tempfile::tempdir().expect("tempdir");
    let g = write(dir.path(), "grounding.json", &grounding_json());
    let s = write(dir.path(), "geom.json", GEOMETRY);
    let c = write(dir.path(), "calib.json", CALIB);
    let out = dir.path().join("grasp.json");
    let o = out.to_string_lossy().to_string();
    let (rc, err) = run(&[
        "grasp",
        "--grounding",
        &g,
        "--scene-geometry",
        &s,
        "--calib",
        &c,
        "--out",
        &o,
        "--top-k",
        "3",
    ]);
    assert_eq!(rc, 0, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("output")).expect("json");
    assert_eq!(v["frame"], "panda_link0");
    assert_eq!(v["query"], "the red can");
    let grasps = v["grasps"].as_array().expect("grasps");
    assert!(!grasps.is_empty() && grasps.len() <= 3);
    let best = &grasps[v["chosen"].as_u64().expect("chosen") as usize];
    let w: Vec<f64> = (0..3)
        .map(|i| best["world"]["position"][i].as_f64().expect("num"))
        .collect();
    let b: Vec<f64> = (0..3)
        .map(|i| best["base"]["position"][i].as_f64().expect("num"))
        .collect();
    // Inside the can, and the base frame is the world shifted by the base offset.
    assert!(
        ((w[0] - 0.05).powi(2) + (w[1] + 0.05).powi(2)).sqrt() <= 0.03
            && w[2] >= 0.0
            && w[2] <= 0.12,
        "{w:?}"
    );
    assert!(
        (b[0] - (w[0] + 0.45)).abs() < 1e-9
            && (b[1] - w[1]).abs() < 1e-9
            && (b[2] - w[2]).abs() < 1e-9
    );
    assert!(best["width_m"].as_f64().expect("width") <= 0.08);
    assert_eq!(v["trajectory"]["joint_names"][0], "panda_joint1");
    let pts = v["trajectory"]["points"].as_array().expect("points");
    assert!(pts.len() > 10);
    assert_eq!(v["joint_solution"].as_array().map(Vec::len), Some(7));
    let names: Vec<&str> = v["waypoints"]
        .as_array()
        .expect("wp")
        .iter()
        .map(|w| w["name"].as_str().unwrap_or(""))
        .collect();
    assert_eq!(names, ["start", "pregrasp", "grasp", "close", "lift"]);
}

#[test]
fn bad_inputs_exit_2_and_keep_old_output() {
    let dir = tempfile::tempdir().expect("tempdir");
    let g = write(dir.path(), "grounding.json", &grounding_json());
    let s = write(dir.path(), "geom.json", GEOMETRY);
    let c = write(dir.path(), "calib.json", CALIB);
    let o = write(dir.path(), "grasp.json", "previous");
    let missing = dir.path().join("nope.json").to_string_lossy().to_string();
    let bad_geom = write(
        dir.path(),
        "bad_geom.json",
        r#"{"shapes": [{"cylinder": {"base": [0,0,0], "radius": -1, "height": 0.1}}]}"#,
    );
    let no_base = write(
        dir.path(),
        "no_base.json",
        r#"{"world_from_nerf": {"rotation_xyzw": [0,0,0,1], "translation": [0,0,0]}}"#,
    );
    let empty = write(
        dir.path(),
        "empty.json",
        r#"{"query": "x", "clusters": [], "points": []}"#,
    );
    for (args, needle) in [
        (
            vec![
                "--grounding",
                &missing,
                "--scene-geometry",
                &s,
                "--calib",
                &c,
            ],
            "nope.json",
        ),
        (
            vec![
                "--grounding",
                &g,
                "--scene-geometry",
                &bad_geom,
                "--calib",
                &c,
            ],
            "non-positive",
        ),
        (
            vec![
                "--grounding",
                &g,
                "--scene-geometry",
                &s,
                "--calib",
                &no_base,
            ],
            "world_from_base",
        ),
        (
            vec!["--grounding", &empty, "--scene-geometry", &s, "--calib", &c],
            "no points",
        ),
        (
            vec!["--grounding", &s, "--scene-geometry", &s, "--calib", &c],
            "no points",
        ),
    ] {
        let mut all = vec!["grasp"];
        all.extend(args.iter().copied());
        all.extend(["--out", &o]);
        let (rc, err) = run(&all);
        assert_eq!(rc, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert_eq!(err.trim().lines().count(), 1, "one-line error: {err}");
        assert_eq!(std::fs::read_to_string(&o).expect("old output"), "previous");
    }
}

#[cfg(not(feature = "ros"))]
#[test]
fn ros_without_the_feature_says_how_to_build_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let geom = GEOMETRY.replacen(
        "{\"table_z\"",
        "{\"names\": [\"red can\", \"green box\"], \"table_z\"",
        1,
    );
    let s = write(dir.path(), "geom.json", &geom);
    let c = write(dir.path(), "calib.json", CALIB);
    let (rc, err) = run(&["ros", "--scene-geometry", &s, "--calib", &c]);
    assert_eq!(rc, 2);
    assert!(err.contains("--features ros"), "{err}");
    // Without names the node could not match any query: refused before connecting.
    let s = write(dir.path(), "plain.json", GEOMETRY);
    let (rc, err) = run(&["ros", "--scene-geometry", &s, "--calib", &c]);
    assert_eq!(rc, 2);
    assert!(err.contains("names"), "{err}");
}

#[test]
fn text_queries_and_geometry_sources_are_checked() {
    let dir = tempfile::tempdir().expect("tempdir");
    let g = write(dir.path(), "grounding.json", &grounding_json());
    let s = write(dir.path(), "geom.json", GEOMETRY);
    let c = write(dir.path(), "calib.json", CALIB);
    let o = write(dir.path(), "grasp.json", "previous");
    let not_a_run = dir.path().to_string_lossy().to_string();
    for (args, needle) in [
        // A text query without --grounding needs a run with a feature field.
        (
            vec!["the red can", "--run", &not_a_run, "--calib", &c],
            "no feature field yet",
        ),
        (
            vec![
                "the red can",
                "--minus",
                "a can",
                "--scene-geometry",
                &s,
                "--calib",
                &c,
            ],
            "a text query needs --run <RUN> with a feature field",
        ),
        // Text and --grounding, --run and --scene-geometry exclude each other (clap).
        (
            vec![
                "the red can",
                "--grounding",
                &g,
                "--scene-geometry",
                &s,
                "--calib",
                &c,
            ],
            "cannot be used with",
        ),
        (
            vec![
                "--grounding",
                &g,
                "--run",
                &not_a_run,
                "--scene-geometry",
                &s,
            ],
            "cannot be used with",
        ),
        (vec!["--grounding", &g, "--calib", &c], "--run"),
        (
            vec!["--grounding", &g, "--run", &not_a_run, "--calib", &c],
            "not a clipgrasp run folder",
        ),
        (
            vec!["--grounding", &g, "--run", &not_a_run],
            "not a clipgrasp run folder",
        ),
        (vec!["--grounding", &g, "--scene-geometry", &s], "--calib"),
    ] {
        let mut all = vec!["grasp"];
        all.extend(args.iter().copied());
        all.extend(["--out", &o]);
        let (rc, err) = run(&all);
        assert_eq!(rc, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert_eq!(std::fs::read_to_string(&o).expect("old output"), "previous");
    }
}

/// A small generated scene (two cans), a short radiance-field training, a can's
/// ground-truth grounding, then `grasp --run`: the best grasp's centre lies in the can's
/// ground-truth oriented box, within the hand's opening. Seconds in release mode.
#[test]
fn grasp_on_a_trained_radiance_field() {
    let dir = tempfile::tempdir().expect("tempdir");
    let p = |n: &str| dir.path().join(n).to_string_lossy().to_string();
    let (scene, run_dir) = (p("scene"), p("run"));
    let (rc, err) = run(&[
        "synth",
        "--seed",
        "3",
        "--objects",
        "2",
        "--classes",
        "can",
        "--views",
        "24",
        "--size",
        "80",
        "--spp",
        "1",
        "--out",
        &scene,
    ]);
    assert_eq!(rc, 0, "{err}");
    let cfg = write(
        dir.path(),
        "rgb.json",
        r#"{"max_steps": 300, "batch_rays": 2048, "coarse_points": 32768, "coarse_steps": 100,
            "fine_points": [400000], "fine_at": [0.0], "log_every": 100}"#,
    );
    let (rc, err) = run(&[
        "train",
        "rgb",
        "--data",
        &format!("{scene}/transforms_train.json"),
        "--out",
        &run_dir,
        "--config",
        &cfg,
    ]);
    assert_eq!(rc, 0, "{err}");
    let gt: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(format!("{scene}/scene.json")).expect("gt"))
            .expect("scene.json");
    let objects = gt["objects"].as_array().expect("objects");
    let target = objects
        .iter()
        .find(|o| o["class"] == "can")
        .expect("a can in the scene");
    let id = target["id"].as_u64().expect("id").to_string();
    let g = p("grounding.json");
    let (rc, err) = run(&[
        "grasp-gt",
        "grounding",
        "--scene",
        &scene,
        "--object",
        &id,
        "--out",
        &g,
    ]);
    assert_eq!(rc, 0, "{err}");
    let out = p("grasp.json");
    // No --calib: the scene.json beside the run's training data.
    let (rc, err) = run(&["grasp", "--run", &run_dir, "--grounding", &g, "--out", &out]);
    assert_eq!(rc, 0, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("output")).expect("json");
    assert_eq!(v["geometry"]["source"], "run");
    let best = &v["grasps"][v["chosen"].as_u64().expect("chosen") as usize];
    let c: Vec<f64> = (0..3)
        .map(|i| best["world"]["position"][i].as_f64().expect("num"))
        .collect();
    let obb = &target["obb"];
    let f = |v: &serde_json::Value| v.as_f64().expect("num");
    for k in 0..3 {
        let d: f64 = (0..3)
            .map(|i| (c[i] - f(&obb["center"][i])) * f(&obb["axes"][k][i]))
            .sum();
        assert!(
            d.abs() <= f(&obb["half_extents"][k]),
            "grasp centre {c:?} outside the box {obb} along axis {k}"
        );
    }
    // Within the hand. (On this coarse field, 6.5 mm voxels, the best grasp may pinch the
    // rounded rim of the can rather than close across it: docs/history/benchmarks-log.md, "Grasps against the radiance field".)
    assert!(
        f(&best["width_m"]) <= 0.08 && f(&best["width_m"]) >= 0.004,
        "{best}"
    );
    // The ground-truth scorer agrees.
    let o = Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
        .args([
            "grasp-gt", "score", "--scene", &scene, "--object", &id, "--grasp", &out,
        ])
        .output()
        .expect("score");
    let s: serde_json::Value = serde_json::from_slice(&o.stdout).expect("score json");
    assert_eq!(s["inside"], true, "{s}");
    assert_eq!(s["reachable"], true, "{s}");
}

#[test]
fn ros_needs_a_grounding_source() {
    let dir = tempfile::tempdir().expect("tempdir");
    let run_dir = dir.path().to_string_lossy().to_string();
    let (rc, err) = run(&["ros", "--run", &run_dir]);
    assert_eq!(rc, 2, "{err}");
    assert!(err.contains("no feature field yet"), "{err}");
    assert_eq!(err.trim().lines().count(), 1, "one-line error: {err}");
}
