//! `clipgrasp panda fk|ik` end to end: JSON shape, round trip, exit codes.

use std::process::Command;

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

fn num(v: &serde_json::Value) -> f64 {
    v.as_f64().expect("number")
}

#[test]
fn fk_zero_and_ik_round_trip() {
    let (rc, v, _) = clipgrasp(&["panda", "fk", "0", "0", "0", "0", "0", "0", "0"]);
    assert_eq!(rc, 0);
    let p = &v["flange"]["position"];
    assert!(
        (num(&p[0]) - 0.088).abs() < 1e-9
            && num(&p[1]).abs() < 1e-9
            && (num(&p[2]) - 0.926).abs() < 1e-9
    );
    assert_eq!(
        v["within_limits"],
        serde_json::Value::Bool(false),
        "q4 = 0 is above its -0.0698 limit"
    );
    // FK of a configuration, then IK of its TCP pose with negative numbers on the command line.
    let q = ["0.3", "-0.4", "0.2", "-2.1", "0.1", "1.9", "-0.5"];
    let mut args = vec!["panda", "fk"];
    args.extend(q);
    let (rc, v, _) = clipgrasp(&args);
    assert_eq!(rc, 0);
    let tcp = &v["tcp"];
    let pose: Vec<String> = (0..3)
        .map(|i| num(&tcp["position"][i]).to_string())
        .chain((0..4).map(|i| num(&tcp["quaternion_xyzw"][i]).to_string()))
        .collect();
    let mut args = vec!["panda", "ik"];
    args.extend(pose.iter().map(String::as_str));
    let (rc, s, _) = clipgrasp(&args);
    assert_eq!(rc, 0);
    assert_eq!(s["reachable"], serde_json::Value::Bool(true));
    assert!(num(&s["position_error_m"]) <= 1e-3 && num(&s["orientation_error_deg"]) <= 0.5);
    for i in 0..3 {
        assert!((num(&s["reached"]["position"][i]) - num(&tcp["position"][i])).abs() < 1e-3);
    }
    assert_eq!(s["q"].as_array().map(Vec::len), Some(7));
}

#[test]
fn ik_unreachable_and_bad_input() {
    let (rc, v, _) = clipgrasp(&["panda", "ik", "1.5", "0", "0.3", "1", "0", "0", "0"]);
    assert_eq!(rc, 0, "unreachable is an answer, not an error");
    assert_eq!(v["reachable"], serde_json::Value::Bool(false));
    let (rc, _, err) = clipgrasp(&["panda", "ik", "0.4", "0", "0.3"]);
    assert_eq!(rc, 2);
    assert!(err.contains("expected 7"), "{err}");
    let (rc, _, _) = clipgrasp(&["panda", "fk", "0", "0", "zero", "0", "0", "0", "0"]);
    assert_eq!(rc, 2);
    let (rc, _, err) = clipgrasp(&["panda", "fk", "0", "0", "0"]);
    assert_eq!(rc, 2);
    assert!(err.contains("expected 7"), "{err}");
    let (rc, _, err) = clipgrasp(&["panda", "ik", "0.4", "0", "0.3", "0", "0", "0", "0"]);
    assert_eq!(rc, 2);
    assert!(err.contains("zero length"), "{err}");
    let (rc, _, _) = clipgrasp(&["panda", "fk", "0", "0", "0", "-1", "0", "1", "NaN"]);
    assert_eq!(rc, 2);
}
