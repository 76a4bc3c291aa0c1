//! `clipgrasp panda hand-eye|scan` end to end: files written, summaries, bad input as one
//! `error:` line and exit code 2.

use std::path::Path;
use std::process::Command;

use clipgrasp_grasp::nalgebra::{Isometry3, Translation3, UnitQuaternion};
use clipgrasp_grasp::panda::{self, EndFrame, Joints};
use clipgrasp_grasp::{HandEye, ScanPlanFile};

fn clipgrasp(args: &[&str]) -> (i32, serde_json::Value, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
        .args(args)
        .output()
        .expect("run clipgrasp");
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let v = serde_json::from_str(&stdout).unwrap_or(serde_json::Value::Null);
    (
        out.status.code().unwrap_or(-1),
        v,
        String::from_utf8_lossy(&out.stderr).to_string(),
    )
}

fn one_error_line(err: &str) -> String {
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    lines[0].to_string()
}

fn camera() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.05, 0.0, 0.03),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.2),
    )
}

/// A pairs file from eight joint configurations around the ready pose (exact board poses).
fn write_pairs(path: &Path) {
    let board = Isometry3::translation(0.5, 0.1, 0.0);
    let pairs: Vec<serde_json::Value> = (0..8)
        .map(|k| {
            let q: Joints = std::array::from_fn(|i| {
                let d = 0.35 * (((k * 7 + i * 3) % 5) as f64 - 2.0) / 2.0;
                (panda::Q_READY[i] + d).clamp(panda::Q_MIN[i], panda::Q_MAX[i])
            });
            let b = board.inverse() * panda::fk(&q, EndFrame::Flange) * camera();
            let m = b.to_homogeneous();
            let rows: Vec<Vec<f64>> = (0..4)
                .map(|r| (0..4).map(|c| m[(r, c)]).collect())
                .collect();
            serde_json::json!({"joints": q, "target_from_camera": {"matrix": rows}})
        })
        .collect();
    std::fs::write(path, serde_json::to_string_pretty(&pairs).expect("json")).expect("write");
}

#[test]
fn hand_eye_then_scan() {
    let dir = tempfile::tempdir().expect("tempdir");
    let pairs = dir.path().join("pairs.json");
    write_pairs(&pairs);
    let he_path = dir.path().join("hand_eye.json");
    let (rc, v, err) = clipgrasp(&[
        "panda",
        "hand-eye",
        "--pairs",
        pairs.to_str().expect("utf-8"),
        "--out",
        he_path.to_str().expect("utf-8"),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(err.contains("rotation residual"), "{err}");
    assert!(
        v["residuals"]["rotation_max_deg"].as_f64().expect("number") < 1e-6,
        "{v}"
    );
    let he = HandEye::load(&he_path).expect("hand-eye file");
    assert!(he.flange_from_camera.rotation.angle_to(&camera().rotation) < 1e-8);
    assert!((he.flange_from_camera.translation.vector - camera().translation.vector).norm() < 1e-9);

    let scan = dir.path().join("scan.json");
    let (rc, v, err) = clipgrasp(&[
        "panda",
        "scan",
        "--target",
        "0.5",
        "0",
        "0.1",
        "--radius",
        "0.3",
        "--views",
        "8",
        "--hand-eye",
        he_path.to_str().expect("utf-8"),
        "--out",
        scan.to_str().expect("utf-8"),
    ]);
    assert_eq!(rc, 0, "{err}");
    assert!(err.contains("views planned"), "{err}");
    let plan: ScanPlanFile =
        serde_json::from_str(&std::fs::read_to_string(&scan).expect("scan.json")).expect("plan");
    assert_eq!(v["views_planned"].as_u64(), Some(plan.views_planned as u64));
    assert!(plan.views_planned >= 4, "{:?}", plan.counts);
    assert_eq!(plan.trajectory.joint_names.len(), 7);

    // Out of reach: one line, exit 2, no file.
    let far = dir.path().join("far.json");
    let (rc, _, err) = clipgrasp(&[
        "panda",
        "scan",
        "--target",
        "2",
        "0",
        "0",
        "--radius",
        "0.3",
        "--hand-eye",
        he_path.to_str().expect("utf-8"),
        "--out",
        far.to_str().expect("utf-8"),
    ]);
    assert_eq!(rc, 2);
    assert!(one_error_line(&err).contains("out of reach"), "{err}");
    assert!(!far.exists());
}

#[test]
fn bad_hand_eye_input_is_one_line() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("hand_eye.json");
    let run = |pairs: &Path| {
        clipgrasp(&[
            "panda",
            "hand-eye",
            "--pairs",
            pairs.to_str().expect("utf-8"),
            "--out",
            out.to_str().expect("utf-8"),
        ])
    };
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, "[{\"joints\": [0, 0").expect("write");
    let (rc, _, err) = run(&bad);
    assert_eq!(rc, 2);
    let line = one_error_line(&err);
    assert!(
        line.contains("not valid JSON") && line.contains("bad.json"),
        "{line}"
    );
    // Two poses only.
    let two = dir.path().join("two.json");
    let q = panda::Q_READY;
    let pose = r#"{"rotation_xyzw": [0, 0, 0, 1], "translation": [0, 0, 0.5]}"#;
    std::fs::write(
        &two,
        format!(r#"[{{"joints": {q:?}, "target_from_camera": {pose}}}, {{"joints": {q:?}, "target_from_camera": {pose}}}]"#),
    )
    .expect("write");
    let (rc, _, err) = run(&two);
    assert_eq!(rc, 2);
    let line = one_error_line(&err);
    assert!(
        line.contains("at least 3 poses") && line.contains("two.json"),
        "{line}"
    );
    // A hand-eye file that is not rigid, given to scan.
    let scaled = dir.path().join("scaled.json");
    std::fs::write(
        &scaled,
        r#"{"flange_from_camera": {"scale": 1.5, "rotation_xyzw": [1, 0, 0, 0], "translation": [0, 0, 0]}}"#,
    )
    .expect("write");
    let (rc, _, err) = clipgrasp(&[
        "panda",
        "scan",
        "--target",
        "0.5",
        "0",
        "0.1",
        "--radius",
        "0.3",
        "--hand-eye",
        scaled.to_str().expect("utf-8"),
    ]);
    assert_eq!(rc, 2);
    let line = one_error_line(&err);
    assert!(
        line.contains("rigid") && line.contains("flange_from_camera"),
        "{line}"
    );
    assert!(!out.exists());
}
