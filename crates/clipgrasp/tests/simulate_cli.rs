//! `clipgrasp simulate` and `bench grasp --physics` from the command line: a plan replayed on a
//! small generated scene, and bad input (MuJoCo missing, a file that is not a plan, a plan for
//! another scene): one `error:` line, exit 2, no earlier output overwritten.
//!
//! The runs with MuJoCo need `$MUJOCO_LIB` (`.ci/mujoco-setup.sh`); without it they say so and
//! pass, unless `CLIPGRASP_REQUIRE_MUJOCO` is set (CI).

use std::path::Path;
use std::process::{Command, Output};

fn clipgrasp(args: &[&str], mujoco: Option<&str>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_clipgrasp"));
    c.args(args);
    if let Some(lib) = mujoco {
        c.env("MUJOCO_LIB", lib);
    }
    c.output().expect("run clipgrasp")
}

fn one_error_line(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(2), "{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "{err}");
    lines[0].to_string()
}

fn have_mujoco() -> bool {
    let ok = std::env::var_os("MUJOCO_LIB").is_some_and(|p| Path::new(&p).is_file());
    if !ok {
        assert!(
            std::env::var_os("CLIPGRASP_REQUIRE_MUJOCO").is_none(),
            "CLIPGRASP_REQUIRE_MUJOCO is set but MUJOCO_LIB is not a file"
        );
        eprintln!("SKIPPED (MuJoCo missing; source .ci/mujoco-setup.sh)");
    }
    ok
}

#[test]
fn without_mujoco_physics_says_what_to_install() {
    let dir = tempfile::tempdir().expect("tmp");
    let gone = dir.path().join("no/libmujoco.so.4.2.0");
    let gone = gone.to_str().expect("utf-8");
    let o = clipgrasp(
        &["simulate", "--scene", "nope", "--plan", "nope.json"],
        Some(gone),
    );
    let line = one_error_line(&o);
    assert!(line.contains("pip install mujoco-core==4.2.0"), "{line}");
    let out = dir.path().join("bench");
    let o = clipgrasp(
        &[
            "bench",
            "grasp",
            "--seeds",
            "1",
            "--physics",
            "--out",
            out.to_str().expect("utf-8"),
        ],
        Some(gone),
    );
    let line = one_error_line(&o);
    assert!(line.contains("MuJoCo 4.2"), "{line}");
    assert!(!out.exists(), "nothing is written before the check");
}

/// A plan file holding one top-down grasp at `(x, y, z)`, closing along world y.
fn plan_at(x: f64, y: f64, z: f64, opening: f64) -> serde_json::Value {
    // TCP z down, y along -world y: a half turn about x (quaternion x, y, z, w).
    let pose = serde_json::json!({"position": [x, y, z], "quaternion_xyzw": [1.0, 0.0, 0.0, 0.0]});
    let q = [0.0; 7];
    serde_json::json!({
        "frame": "panda_link0",
        "query": "hand-made",
        "grasps": [{
            "base": pose, "world": pose, "width_m": opening - 0.01, "opening_m": opening,
            "contacts_world": [], "score": 1.0, "relevancy": 1.0, "antipodal": 1.0,
            "clearance": 1.0, "top_down": 1.0, "q": q
        }],
        "chosen": 0,
        "joint_solution": q,
        "waypoints": [],
        "trajectory": {"joint_names": [], "peak_velocity_fraction": 0.5, "points": []}
    })
}

#[test]
fn a_plan_is_replayed_on_its_scene_and_bad_plans_are_refused() {
    if !have_mujoco() {
        return;
    }
    let dir = tempfile::tempdir().expect("tmp");
    let scene = dir.path().join("scene");
    let s = scene.to_str().expect("utf-8");
    let o = clipgrasp(
        &[
            "synth",
            "--seed",
            "7",
            "--objects",
            "2",
            "--classes",
            "box",
            "--views",
            "2",
            "--size",
            "32",
            "--out",
            s,
        ],
        None,
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(scene.join("scene.xml").is_file(), "synth writes scene.xml");
    let gt: serde_json::Value =
        serde_json::from_slice(&std::fs::read(scene.join("scene.json")).expect("scene.json"))
            .expect("json");
    // The first box, gripped from above across its y extent when that fits the hand.
    let obj = &gt["objects"][0];
    let c = &obj["obb"]["center"];
    let (x, y, z) = (
        c[0].as_f64().expect("x"),
        c[1].as_f64().expect("y"),
        c[2].as_f64().expect("z"),
    );
    let plan = dir.path().join("grasp.json");
    std::fs::write(&plan, plan_at(x, y, z, 0.08).to_string()).expect("plan");
    let p = plan.to_str().expect("utf-8");
    let o = clipgrasp(&["simulate", "--scene", s, "--plan", p], None);
    let stdout = String::from_utf8_lossy(&o.stdout).to_string();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("object 2:"), "{stdout}");
    let out = dir.path().join("grasp_physics.json");
    let first = std::fs::read(&out).expect("grasp_physics.json");
    let v: serde_json::Value = serde_json::from_slice(&first).expect("json");
    assert_eq!(v["trial"]["target"], 2);
    assert!(v["trial"]["summary"]
        .as_str()
        .is_some_and(|t| !t.is_empty()));
    // The same plan again: the same outcome (the trial is deterministic).
    let o = clipgrasp(&["simulate", "--scene", s, "--plan", p], None);
    assert!(o.status.success());
    let again: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&out).expect("again")).expect("json");
    let strip = |mut v: serde_json::Value| {
        v["trial"]["wall_ms"] = serde_json::Value::Null;
        v
    };
    assert_eq!(strip(again), strip(v));
    let before = std::fs::read(&out).expect("output");

    // A plan for another scene: its grasp is at no object of this one.
    std::fs::write(&plan, plan_at(x + 1.0, y, z, 0.08).to_string()).expect("plan");
    let line = one_error_line(&clipgrasp(&["simulate", "--scene", s, "--plan", p], None));
    assert!(line.contains("another scene"), "{line}");
    // A file that is not a plan.
    std::fs::write(&plan, "{\"frame\": 3}").expect("plan");
    let line = one_error_line(&clipgrasp(&["simulate", "--scene", s, "--plan", p], None));
    assert!(line.contains("grasp.json"), "{line}");
    // An opening the hand does not have.
    std::fs::write(&plan, plan_at(x, y, z, 0.09).to_string()).expect("plan");
    let line = one_error_line(&clipgrasp(&["simulate", "--scene", s, "--plan", p], None));
    assert!(line.contains("outside the hand"), "{line}");
    assert_eq!(
        std::fs::read(&out).expect("output"),
        before,
        "nothing overwritten"
    );
}
