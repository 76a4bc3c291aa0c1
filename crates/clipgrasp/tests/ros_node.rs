//! `clipgrasp ros` against a real ROS1 master (Debian `ros-core`), driven with the standard
//! `rostopic` tool. Built only with `--features ros` (see `.ci/ros-setup.sh`), and then it needs
//! `roscore` and `rostopic` on PATH: it fails, it does not skip, when they are missing.
//!
//! The node is started before the master (it must retry and say so), then a private `roscore`
//! on a free port; a bad query must give an error status and leave the node serving; a good
//! query must give a pose in `panda_link0` inside the target's box; the viewer's robot link
//! (`clipgrasp_ros::QueryClient`) must get the node's status lines back.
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
