//! `clipgrasp ros` against a real ROS1 master (Debian `ros-core`), driven with the standard
//! `rostopic` tool. Built only with `--features ros` (see `.ci/ros-setup.sh`), and then it needs
//! `roscore` and `rostopic` on PATH: it fails, it does not skip, when they are missing.
//!
//! The node is started before the master (it must retry and say so), then a private `roscore`
//! on a free port; a bad query must give an error status and leave the node serving; a good
//! query must give a pose in `panda_link0` inside the target's box; the viewer's robot link
//! (`clipgrasp_ros::QueryClient`) must get the node's status lines back. The second test
//! records a simulated wrist camera with `clipgrasp capture` (issue 17).
#![cfg(feature = "ros")]

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// A child process stopped with SIGINT (so roscore takes its rosmaster and rosout down), then
/// killed if it lingers.
struct Guard(Child);

impl Drop for Guard {
    fn drop(&mut self) {
        let pid = self.0.id().to_string();
        let _ = Command::new("kill").args(["-INT", &pid]).status();
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.0.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

struct Env {
    master: String,
    home: PathBuf,
}

impl Env {
    fn cmd(&self, program: &str) -> Command {
        let mut c = Command::new(program);
        c.env("ROS_MASTER_URI", &self.master)
            .env("ROS_IP", "127.0.0.1")
            .env_remove("ROS_HOSTNAME")
            .env("ROS_HOME", &self.home)
            .env("ROS_LOG_DIR", self.home.join("log"));
        c
    }

    fn rostopic(&self, args: &[&str], timeout_s: u64) -> String {
        let mut c = self.cmd("timeout");
        c.arg(timeout_s.to_string()).arg("rostopic").args(args);
        let out = c
            .output()
            .expect("rostopic (install ros-core: .ci/ros-setup.sh)");
        String::from_utf8_lossy(&out.stdout).to_string()
    }

    fn publish_query(&self, text: &str) {
        let msg = format!("data: '{text}'");
        let out = self
            .cmd("rostopic")
            .args(["pub", "-1", "/clipgrasp/query", "std_msgs/String", &msg])
            .output()
            .expect("rostopic pub");
        assert!(
            out.status.success(),
            "rostopic pub failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }

    /// The latched status, polled until `pred` holds.
    fn wait_status(&self, pred: impl Fn(&str) -> bool, what: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(40);
        let mut last = String::new();
        while Instant::now() < deadline {
            last = self.rostopic(&["echo", "-n", "1", "/clipgrasp/status"], 5);
            if pred(&last) {
                return last;
            }
            std::thread::sleep(Duration::from_millis(300));
        }
        panic!("status never showed {what}; last: {last}");
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("free port")
}

fn read_log(path: &Path) -> String {
    let mut s = String::new();
    if let Ok(mut f) = std::fs::File::open(path) {
        let _ = f.read_to_string(&mut s);
    }
    s
}

fn wait_log(path: &Path, needle: &str, secs: u64) -> String {
    let deadline = Instant::now() + Duration::from_secs(secs);
    loop {
        let log = read_log(path);
        if log.contains(needle) {
            return log;
        }
        assert!(
            Instant::now() < deadline,
            "node log never said {needle:?}:\n{log}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The first number after `key:` following the line that contains `section`.
fn yaml_number(yaml: &str, section: &str, key: &str) -> f64 {
    let start = yaml
        .find(section)
        .unwrap_or_else(|| panic!("no {section} in {yaml}"));
    let rest = &yaml[start..];
    let line = rest
        .lines()
        .find(|l| l.trim_start().starts_with(&format!("{key}:")))
        .unwrap_or_else(|| panic!("no {key} after {section} in {yaml}"));
    line.split(':')
        .nth(1)
        .map(str::trim)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("bad number in {line}"))
}

#[test]
fn node_answers_queries_over_a_real_master() {
    let dir = tempfile::tempdir().expect("tempdir");
    let geom = dir.path().join("geom.json");
    std::fs::write(
        &geom,
        r#"{"table_z": 0.0, "names": ["red can", "green box"], "shapes": [
            {"cylinder": {"base": [0.05, -0.05, 0.0], "radius": 0.03, "height": 0.12}},
            {"box": {"center": [0.05, 0.09, 0.05], "half": [0.025, 0.03, 0.05], "yaw": 0.2}}]}"#,
    )
    .expect("geometry");
    let calib = dir.path().join("calib.json");
    std::fs::write(
        &calib,
        r#"{"world_from_base": {"rotation_xyzw": [0, 0, 0, 1], "translation": [-0.45, 0, 0]}}"#,
    )
    .expect("calib");
    let port = free_port();
    let env = Env {
        master: format!("http://127.0.0.1:{port}"),
        home: dir.path().join("ros_home"),
    };
    std::fs::create_dir_all(&env.home).expect("ros home");

    // 1. The node first: no master yet.
    let log = dir.path().join("node.log");
    let node = Guard(
        env.cmd(env!("CARGO_BIN_EXE_clipgrasp"))
            .args(["ros", "--scene-geometry"])
            .arg(&geom)
            .arg("--calib")
            .arg(&calib)
            .args(["--retry-s", "0.5", "--max-wait-s", "120"])
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(&log).expect("log file"))
            .spawn()
            .expect("start node"),
    );
    let early = wait_log(&log, "retrying", 15);
    assert!(
        early.contains(&env.master) && early.contains("not reachable"),
        "{early}"
    );

    // 2. Then the master.
    let _core = Guard(
        env.cmd("roscore")
            .args(["-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start roscore (install ros-core: .ci/ros-setup.sh)"),
    );
    wait_log(&log, "serving /clipgrasp/query", 60);
    env.wait_status(|s| s.contains("ok: ready"), "ready");

    // 3. A bad query: an error status, the node keeps serving.
    env.publish_query("a banana");
    let bad = env.wait_status(|s| s.contains("error:"), "an error");
    assert!(bad.contains("banana"), "{bad}");

    // 4. A good query: the pose, in panda_link0, inside the can's box.
    env.publish_query("the red can");
    env.wait_status(|s| s.contains("ok:") && s.contains("red can"), "the answer");
    let pose = env.rostopic(&["echo", "-n", "1", "/clipgrasp/grasp_pose"], 10);
    assert!(pose.contains("frame_id: \"panda_link0\""), "{pose}");
    let (x, y, z) = (
        yaml_number(&pose, "position", "x"),
        yaml_number(&pose, "position", "y"),
        yaml_number(&pose, "position", "z"),
    );
    // Can in the world: centre (0.05, -0.05), radius 0.03, height 0.12; base at x = -0.45.
    let (wx, wy) = (x - 0.45, y);
    assert!(
        ((wx - 0.05).powi(2) + (wy + 0.05).powi(2)).sqrt() <= 0.03 + 1e-6
            && (0.0..=0.12).contains(&z),
        "pose {x} {y} {z}"
    );
    let traj = env.rostopic(&["echo", "-n", "1", "/clipgrasp/trajectory"], 10);
    for j in 1..=7 {
        assert!(traj.contains(&format!("panda_joint{j}")), "{traj}");
    }
    let markers = env.rostopic(&["echo", "-n", "1", "/clipgrasp/markers"], 10);
    assert!(markers.contains("ns: \"grasps\""), "{markers}");

    // 5. Still serving after all that.
    env.publish_query("the green box");
    env.wait_status(
        |s| s.contains("ok:") && s.contains("green box"),
        "the second answer",
    );

    // 6. The viewer's "send to robot" link (`clipgrasp serve --ros`): the query JSON it
    // publishes, and the node's status line back, through the same master.
    // This file's only test sets them: no other thread reads the environment meanwhile.
    std::env::set_var("ROS_MASTER_URI", &env.master);
    std::env::set_var("ROS_IP", "127.0.0.1");
    let client = clipgrasp_ros::QueryClient::connect(&clipgrasp_ros::RosOptions {
        name: "viewer_link_test".into(),
        max_wait_s: 30.0,
        ..clipgrasp_ros::RosOptions::default()
    })
    .expect("query client");
    let message = r#"{"query": "the red can", "minus": null, "within": null, "level": null}"#;
    let status = client
        .ask(message, Duration::from_secs(30))
        .expect("the node answers");
    assert!(
        status.starts_with("ok:") && status.contains("red can"),
        "{status}"
    );
    let status = client
        .ask(r#"{"query": "a banana"}"#, Duration::from_secs(30))
        .expect("the node answers");
    assert!(status.starts_with("error:"), "{status}");
    drop(node);
}

fn rotation_deg(a: &[[f64; 4]; 4], b: &[[f64; 4]; 4]) -> f64 {
    // angle of a^T b from its trace
    let mut tr = 0.0;
    for i in 0..3 {
        for k in 0..3 {
            tr += a[k][i] * b[k][i];
        }
    }
    ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees()
}

fn rows_of(v: &serde_json::Value) -> [[f64; 4]; 4] {
    let mut m = [[0.0; 4]; 4];
    for (r, row) in m.iter_mut().enumerate() {
        for (c, x) in row.iter_mut().enumerate() {
            *x = v[r][c].as_f64().expect("number");
        }
    }
    m
}

/// The wrist-camera capture over a real master: `panda scan` plans views of a table spot,
/// `sim-camera` renders a generated scene along it and publishes Image + CameraInfo +
/// JointState (joint noise, images stamped 30 ms late), `capture` records them with the offset
/// corrected; the kept frames' poses match the true ones, the dwell at each view gives
/// near-duplicates that are skipped with the reason. A capture whose joint states never come
/// fails with one line, and keeps nothing posed wrongly.
#[test]
fn capture_records_a_simulated_wrist_camera_over_a_real_master() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let bin = env!("CARGO_BIN_EXE_clipgrasp");
    // Camera 5 cm off the flange axis, looking along the flange's +z.
    std::fs::write(
        d.join("he.json"),
        r#"{"flange_from_camera": {"rotation_xyzw": [1, 0, 0, 0], "translation": [0.05, 0.0, 0.04]}}"#,
    )
    .expect("hand-eye");
    let scan = Command::new(bin)
        .args([
            "panda", "scan", "--target", "0.5", "0", "0.05", "--radius", "0.35",
        ])
        .args(["--views", "8", "--hand-eye"])
        .arg(d.join("he.json"))
        .arg("--out")
        .arg(d.join("scan.json"))
        .output()
        .expect("scan");
    assert!(
        scan.status.success(),
        "{}",
        String::from_utf8_lossy(&scan.stderr)
    );

    let port = free_port();
    let env = Env {
        master: format!("http://127.0.0.1:{port}"),
        home: d.join("ros_home"),
    };
    std::fs::create_dir_all(&env.home).expect("ros home");
    let _core = Guard(
        env.cmd("roscore")
            .args(["-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start roscore (install ros-core: .ci/ros-setup.sh)"),
    );
    let sim = |extra: &[&str]| {
        env.cmd(bin)
            .args([
                "sim-camera",
                "--seed",
                "3",
                "--objects",
                "3",
                "--trajectory",
            ])
            .arg(d.join("scan.json"))
            .arg("--hand-eye")
            .arg(d.join("he.json"))
            .args([
                "--size",
                "48",
                "--rate",
                "4",
                "--speed",
                "2",
                "--max-wait-s",
                "60",
            ])
            .args(extra)
            .output()
            .expect("sim-camera")
    };

    // 1. Capture with the 30 ms offset corrected.
    let log = d.join("capture.log");
    let capture = env
        .cmd(bin)
        .args(["capture", "--out"])
        .arg(d.join("cap"))
        .arg("--hand-eye")
        .arg(d.join("he.json"))
        .args([
            "--idle",
            "3",
            "--time-offset",
            "-0.03",
            "--max-wait-s",
            "60",
        ])
        .env("RUST_LOG", "info")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).expect("log"))
        .spawn()
        .expect("capture");
    let started = Instant::now();
    let s = sim(&[
        "--image-offset",
        "0.03",
        "--joint-noise",
        "0.0005",
        "--truth-out",
        d.join("truth.json").to_str().expect("utf-8"),
    ]);
    assert!(s.status.success(), "{}", String::from_utf8_lossy(&s.stderr));
    let out = capture.wait_with_output().expect("capture ends");
    let wall = started.elapsed().as_secs_f64();
    assert!(out.status.success(), "{}", read_log(&log));
    let printed = String::from_utf8_lossy(&out.stdout).to_string();

    let truth: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("truth.json")).expect("truth")).expect("json");
    let t: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("cap/transforms.json")).expect("transforms"))
            .expect("json");
    let frames = t["frames"].as_array().expect("frames");
    let published = truth.as_array().expect("list").len();
    assert!(
        frames.len() >= published / 2,
        "{} frames kept of {published}: {printed}",
        frames.len()
    );
    assert!(
        printed.contains("near-duplicate"),
        "the dwell at each view: {printed}"
    );
    let (mut max_t, mut max_r, mut sum_t) = (0.0f64, 0.0f64, 0.0f64);
    for f in frames {
        let stamp = f["stamp_s"].as_f64().expect("stamp");
        let gt = truth
            .as_array()
            .and_then(|l| {
                l.iter()
                    .find(|g| (g["stamp_s"].as_f64().unwrap_or(-1.0) - stamp).abs() < 1e-6)
            })
            .unwrap_or_else(|| panic!("no published image at {stamp}"));
        let (a, b) = (
            rows_of(&f["transform_matrix"]),
            rows_of(&gt["base_from_camera"]),
        );
        let dt = ((a[0][3] - b[0][3]).powi(2)
            + (a[1][3] - b[1][3]).powi(2)
            + (a[2][3] - b[2][3]).powi(2))
        .sqrt();
        max_t = max_t.max(dt);
        sum_t += dt;
        max_r = max_r.max(rotation_deg(&a, &b));
    }
    eprintln!(
        "capture: {} of {published} images kept in {wall:.1} s wall; pose error mean {:.2} mm, max {:.2} mm, max {:.3} deg",
        frames.len(),
        1e3 * sum_t / frames.len() as f64,
        1e3 * max_t,
        max_r
    );
    assert!(
        max_t < 0.005 && max_r < 0.5,
        "pose error {max_t} m / {max_r} deg"
    );
    // The dataset loads, in the base frame, with the images.
    let ds = clipgrasp_data_check(&d.join("cap/transforms.json"));
    assert_eq!(ds, frames.len());

    // 2. Joint states that never come: one error line, exit 2.
    let capture = env
        .cmd(bin)
        .args(["capture", "--out"])
        .arg(d.join("cap2"))
        .arg("--hand-eye")
        .arg(d.join("he.json"))
        .args([
            "--joint-topic",
            "/nobody/joint_states",
            "--joint-timeout",
            "1",
            "--max-wait-s",
            "60",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("capture");
    let _ = sim(&[]);
    let out = capture.wait_with_output().expect("capture ends");
    let e = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{e}");
    assert!(
        e.contains("no sensor_msgs/JointState on /nobody/joint_states"),
        "{e}"
    );
    let t: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("cap2/transforms.json")).expect("transforms"))
            .expect("json");
    assert_eq!(
        t["frames"].as_array().map(Vec::len),
        Some(0),
        "nothing posed without joints"
    );
}

/// Frames of a transforms file whose images exist.
fn clipgrasp_data_check(path: &Path) -> usize {
    let t: serde_json::Value =
        serde_json::from_slice(&std::fs::read(path).expect("read")).expect("json");
    let root = path.parent().expect("folder");
    t["frames"]
        .as_array()
        .expect("frames")
        .iter()
        .filter(|f| root.join(f["file_path"].as_str().expect("path")).is_file())
        .count()
}
