//! `clipgrasp ros` against a real ROS1 master (Debian `ros-core`), driven with the standard
//! `rostopic` tool. Built only with `--features ros` (see `.ci/ros-setup.sh`), and then it needs
//! `roscore` and `rostopic` on PATH: it fails, it does not skip, when they are missing.
//!
//! The node is started before the master (it must retry and say so), then a private `roscore`
//! on a free port; a bad query must give an error status and leave the node serving; a good
//! query must give a pose in `panda_link0` inside the target's box; the viewer's robot link
//! (`clipgrasp_ros::QueryClient`) must get the node's status lines back. The second test
//! records a simulated wrist camera with `clipgrasp capture` (issue 17). The third restarts the
//! master under a running node (issue 19 item 4): it must re-register and answer again. The
//! fourth stops the master with SIGSTOP under a running node and query client (issue 41): both
//! must say it is not answering, keep working, and recover when it goes on.
#![cfg(feature = "ros")]

use std::io::{BufRead, BufReader, Read, Write};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, Stdio};
use std::sync::mpsc;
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

/// The node tests' scene (a red can and a green box as analytic geometry), calibration, a
/// free port and the ROS environment of a private master on it.
fn node_fixture(dir: &Path) -> (PathBuf, PathBuf, u16, Env) {
    let geom = dir.join("geom.json");
    std::fs::write(
        &geom,
        r#"{"table_z": 0.0, "names": ["red can", "green box"], "shapes": [
            {"cylinder": {"base": [0.05, -0.05, 0.0], "radius": 0.03, "height": 0.12}},
            {"box": {"center": [0.05, 0.09, 0.05], "half": [0.025, 0.03, 0.05], "yaw": 0.2}}]}"#,
    )
    .expect("geometry");
    let calib = dir.join("calib.json");
    std::fs::write(
        &calib,
        r#"{"world_from_base": {"rotation_xyzw": [0, 0, 0, 1], "translation": [-0.45, 0, 0]}}"#,
    )
    .expect("calib");
    let port = free_port();
    let env = Env {
        master: format!("http://127.0.0.1:{port}"),
        home: dir.join("ros_home"),
    };
    std::fs::create_dir_all(&env.home).expect("ros home");
    (geom, calib, port, env)
}

/// `clipgrasp ros` on the fixture's scene, logging to `log`, retrying the master every 0.5 s
/// for `max_wait_s`.
fn start_node(env: &Env, geom: &Path, calib: &Path, log: &Path, max_wait_s: &str) -> Guard {
    Guard(
        env.cmd(env!("CARGO_BIN_EXE_clipgrasp"))
            .args(["ros", "--scene-geometry"])
            .arg(geom)
            .arg("--calib")
            .arg(calib)
            .args(["--retry-s", "0.5", "--max-wait-s", max_wait_s])
            .env("RUST_LOG", "info")
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(log).expect("log file"))
            .spawn()
            .expect("start node"),
    )
}

#[test]
fn node_answers_queries_over_a_real_master() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (geom, calib, port, env) = node_fixture(dir.path());

    // 1. The node first: no master yet.
    let log = dir.path().join("node.log");
    let node = start_node(&env, &geom, &calib, &log, "120");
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

/// Processes (pid, command line) whose command line names `rosmaster` and `-p <port>`.
fn rosmasters_on(port: u16) -> Vec<(u32, String)> {
    let port = port.to_string();
    let mut found = Vec::new();
    for entry in std::fs::read_dir("/proc").into_iter().flatten().flatten() {
        let Ok(raw) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<String> = raw
            .split(|b| *b == 0)
            .map(|a| String::from_utf8_lossy(a).to_string())
            .collect();
        let on_port = args.windows(2).any(|w| w[0] == "-p" && w[1] == port);
        let pid = entry.file_name().to_string_lossy().parse::<u32>();
        match pid {
            Ok(pid) if on_port && args.iter().any(|a| a.ends_with("rosmaster")) => {
                found.push((pid, args.join(" ")));
            }
            _ => {}
        }
    }
    found
}

fn start_roscore(env: &Env, port: u16) -> Guard {
    Guard(
        env.cmd("roscore")
            .args(["-p", &port.to_string()])
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start roscore (install ros-core: .ci/ros-setup.sh)"),
    )
}

/// Issue 19 item 4: the master restarts under a running node. The node notices the master is
/// gone (one warning, still running, state kept), and when a new master comes up on the same
/// port it registers its topics again (the latched status and answer republished) and answers
/// the next query, in the same process, without loading anything again.
#[test]
fn node_survives_a_master_restart() {
    let started = Instant::now();
    let dir = tempfile::tempdir().expect("tempdir");
    let (geom, calib, port, env) = node_fixture(dir.path());

    // 1. A master, the node, one answer.
    let core = start_roscore(&env, port);
    let log = dir.path().join("node.log");
    let mut node = start_node(&env, &geom, &calib, &log, "60");
    let pid = node.0.id();
    wait_log(&log, "serving /clipgrasp/query", 60);
    env.wait_status(|s| s.contains("ok: ready"), "ready");
    env.publish_query("the red can");
    let first = env.wait_status(|s| s.contains("ok:") && s.contains("red can"), "the answer");

    // 2. The master goes: roscore stopped with SIGINT (its rosmaster with it).
    drop(core);
    let deadline = Instant::now() + Duration::from_secs(10);
    while !rosmasters_on(port).is_empty() {
        assert!(
            Instant::now() < deadline,
            "rosmaster still running: {:?}",
            rosmasters_on(port)
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    assert!(
        std::net::TcpStream::connect(("127.0.0.1", port)).is_err(),
        "something still listens on {port}"
    );
    let gone = wait_log(&log, "went away", 15);
    assert!(
        gone.contains(&format!("ROS master at {} went away", env.master))
            && gone.contains("keeping state, waiting for it"),
        "{gone}"
    );
    // Still running a few watchdog periods later, and said so once.
    std::thread::sleep(Duration::from_secs(3));
    assert!(
        matches!(node.0.try_wait(), Ok(None)),
        "the node exited without a master:\n{}",
        read_log(&log)
    );
    assert_eq!(read_log(&log).matches("went away").count(), 1, "{gone}");

    // 3. A new master on the same port: the node registers again and answers.
    let restarted = Instant::now();
    let _core = start_roscore(&env, port);
    let up_deadline = Instant::now() + Duration::from_secs(30);
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            Instant::now() < up_deadline,
            "the new roscore never listened"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
    let up_s = restarted.elapsed().as_secs_f64();
    wait_log(&log, "re-registered with the ROS master", 30);
    let rereg_s = restarted.elapsed().as_secs_f64();
    // The latched status (the last answer) is there again for a new subscriber.
    let again = env.wait_status(|s| s.contains("red can"), "the last status republished");
    assert_eq!(again, first);
    let pose = env.rostopic(&["echo", "-n", "1", "/clipgrasp/grasp_pose"], 10);
    assert!(pose.contains("frame_id: \"panda_link0\""), "{pose}");
    env.publish_query("the green box");
    env.wait_status(
        |s| s.contains("ok:") && s.contains("green box"),
        "the answer after the restart",
    );

    // 4. The same process throughout: connected, loaded and registered once at start.
    assert!(matches!(node.0.try_wait(), Ok(None)), "{}", read_log(&log));
    assert_eq!(node.0.id(), pid);
    let text = read_log(&log);
    assert_eq!(
        text.matches("connected to the ROS master").count(),
        1,
        "{text}"
    );
    assert_eq!(
        text.matches("serving /clipgrasp/query").count(),
        1,
        "{text}"
    );
    assert_eq!(text.matches("re-registered").count(), 1, "{text}");
    eprintln!(
        "master restart: new master listening {up_s:.2} s after roscore started, node \
         re-registered {rereg_s:.2} s after it (watchdog {:.2} s after listening); test {:.1} s wall",
        rereg_s - up_s,
        started.elapsed().as_secs_f64()
    );
    drop(node);
}

/// Set in the environment of this test binary when it runs as the query client of
/// [`node_and_query_client_survive_a_stopped_master`]: rosrust joins one master once per
/// process, and the first test's client does so in this one.
const CLIENT_ROLE: &str = "CLIPGRASP_TEST_QUERY_CLIENT";
const STOPPED_MASTER_TEST: &str = "node_and_query_client_survive_a_stopped_master";

/// A process stopped with SIGSTOP, continued (SIGCONT) when dropped, a failed assertion
/// included: no stopped rosmaster outlives the test.
struct Stopped(String);

impl Stopped {
    fn new(pid: u32) -> Stopped {
        let pid = pid.to_string();
        let status = Command::new("kill")
            .args(["-STOP", &pid])
            .status()
            .expect("kill -STOP");
        assert!(status.success(), "kill -STOP {pid}: {status}");
        Stopped(pid)
    }
}

impl Drop for Stopped {
    fn drop(&mut self) {
        let _ = Command::new("kill").args(["-CONT", &self.0]).status();
    }
}

/// This test binary run again as a `QueryClient` in a process of its own, driven by lines on
/// its stdin (`ask <message>`, `health`); it answers each with one line `client: <reply>`.
struct ClientProcess {
    child: Child,
    stdin: Option<ChildStdin>,
    replies: mpsc::Receiver<String>,
}

impl ClientProcess {
    fn start(env: &Env) -> ClientProcess {
        let exe = std::env::current_exe().expect("the test binary");
        let mut child = env
            .cmd(exe.to_str().expect("utf-8 path"))
            .args([STOPPED_MASTER_TEST, "--exact", "--nocapture"])
            .env(CLIENT_ROLE, "1")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .expect("start the query client");
        let stdout = child.stdout.take().expect("client stdout");
        let (tx, replies) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                // The test harness may print "test ... " on the same line first.
                if let Some((_, reply)) = line.split_once("client: ") {
                    if tx.send(reply.to_string()).is_err() {
                        break;
                    }
                }
            }
        });
        let stdin = child.stdin.take();
        let client = ClientProcess {
            child,
            stdin,
            replies,
        };
        assert_eq!(client.reply(), "connected");
        client
    }

    /// The next reply; a generous bound that only catches a hang.
    fn reply(&self) -> String {
        self.replies
            .recv_timeout(Duration::from_secs(60))
            .expect("the query client answers (it hung or exited)")
    }

    fn request(&mut self, line: &str) -> String {
        let stdin = self.stdin.as_mut().expect("client stdin");
        writeln!(stdin, "{line}")
            .and_then(|()| stdin.flush())
            .expect("write to the query client");
        self.reply()
    }

    /// Asks for the client's view of the master until it contains `want`.
    fn wait_health(&mut self, want: &str) -> String {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let health = self.request("health");
            if health.contains(want) {
                return health;
            }
            assert!(
                Instant::now() < deadline,
                "the client never saw {want:?}: {health}"
            );
            std::thread::sleep(Duration::from_millis(200));
        }
    }
}

impl Drop for ClientProcess {
    fn drop(&mut self) {
        // End of its input: its loop ends, and the process with it.
        drop(self.stdin.take());
        let deadline = Instant::now() + Duration::from_secs(20);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The client side of [`node_and_query_client_survive_a_stopped_master`].
fn query_client_role() {
    let client = clipgrasp_ros::QueryClient::connect(&clipgrasp_ros::RosOptions {
        name: "stopped_master_client".into(),
        max_wait_s: 60.0,
        ..clipgrasp_ros::RosOptions::default()
    })
    .expect("query client");
    let say = |s: &str| {
        println!("client: {}", s.replace('\n', " "));
        let _ = std::io::stdout().flush();
    };
    say("connected");
    for line in std::io::stdin().lines() {
        let line = line.expect("client stdin");
        if let Some(message) = line.strip_prefix("ask ") {
            match client.ask(message, Duration::from_secs(30)) {
                Ok(status) => say(&format!("ok {status}")),
                Err(e) => say(&format!("err {e}")),
            }
        } else if line == "health" {
            say(&client.master_health().to_string());
        } else {
            say(&format!("unknown request {line:?}"));
        }
    }
}

/// Issue 41: the master hangs (its rosmaster stopped with SIGSTOP: it accepts connections and
/// never answers) under a running node and a query client. The node keeps running and says the
/// master is not answering, once its call took the master timeout (3 s); the client's watchdog
/// says so too, and the node still answers the client (topics are peer to peer). When the
/// master goes on (SIGCONT) both see it answer again, nothing is registered anew, and a query
/// goes through the master end to end again.
#[test]
fn node_and_query_client_survive_a_stopped_master() {
    if std::env::var_os(CLIENT_ROLE).is_some() {
        query_client_role();
        return;
    }
    let dir = tempfile::tempdir().expect("tempdir");
    let (geom, calib, port, env) = node_fixture(dir.path());

    // 1. A master, the node, the client, one answer.
    let _core = start_roscore(&env, port);
    let log = dir.path().join("node.log");
    let mut node = start_node(&env, &geom, &calib, &log, "60");
    let pid = node.0.id();
    wait_log(&log, "serving /clipgrasp/query", 60);
    env.wait_status(|s| s.contains("ok: ready"), "ready");
    let mut client = ClientProcess::start(&env);
    assert_eq!(client.request("health"), "ROS master answering");
    let r = client.request("ask the red can");
    assert!(r.starts_with("ok ok:") && r.contains("red can"), "{r}");

    // 2. The master hangs.
    let masters = rosmasters_on(port);
    assert_eq!(masters.len(), 1, "{masters:?}");
    let stopped = Stopped::new(masters[0].0);
    let stopped_at = Instant::now();
    let hung = wait_log(&log, "not answering", 30);
    let hung_s = stopped_at.elapsed().as_secs_f64();
    let said = format!("ROS master at {} not answering (", env.master);
    assert!(
        hung.contains(&said) && hung.contains("keeping state, waiting for it"),
        "{hung}"
    );
    // Said only once the call took the timeout (the seconds it names).
    let waited: f64 = hung
        .split(&said)
        .nth(1)
        .and_then(|rest| rest.split(' ').next())
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no seconds in {hung}"));
    assert!(waited >= 3.0, "{hung}");
    assert!(
        matches!(node.0.try_wait(), Ok(None)),
        "the node exited with a hung master:\n{}",
        read_log(&log)
    );
    let health = client.wait_health("not answering (");
    assert!(health.contains(&env.master), "{health}");
    // The node still answers the client it is connected to, without the master.
    let r = client.request(r#"ask {"query": "the green box"}"#);
    assert!(r.starts_with("ok ok:") && r.contains("green box"), "{r}");
    let r = client.request("ask a banana");
    assert!(r.starts_with("ok error:"), "{r}");

    // 3. The master goes on: both see it answer, and a query goes through it end to end.
    let stop_s = stopped_at.elapsed().as_secs_f64();
    drop(stopped);
    let continued = Instant::now();
    let back = wait_log(&log, "answers again", 30);
    let back_s = continued.elapsed().as_secs_f64();
    assert!(
        back.contains(&format!("ROS master at {} answers again", env.master)),
        "{back}"
    );
    assert_eq!(client.wait_health("answering"), "ROS master answering");
    env.publish_query("the red can");
    env.wait_status(
        |s| s.contains("ok:") && s.contains("red can"),
        "the answer after the master went on",
    );
    let r = client.request("ask the green box");
    assert!(r.starts_with("ok ok:") && r.contains("green box"), "{r}");

    // 4. The same process throughout; the master kept its registrations.
    assert!(matches!(node.0.try_wait(), Ok(None)), "{}", read_log(&log));
    assert_eq!(node.0.id(), pid);
    let text = read_log(&log);
    for (line, count) in [
        ("connected to the ROS master", 1),
        ("re-registered", 0),
        ("went away", 0),
    ] {
        assert_eq!(text.matches(line).count(), count, "{line}: {text}");
    }
    let said: Vec<&str> = text
        .lines()
        .filter(|l| l.contains("not answering") || l.contains("answers again"))
        .collect();
    eprintln!(
        "stopped master: the node said so {hung_s:.1} s after SIGSTOP, stopped {stop_s:.1} s, \
         answered again {back_s:.1} s after SIGCONT:\n{}",
        said.join("\n")
    );
    drop(client);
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
            "panda", "scan", "--target", "0.4", "0.03", "0.08", "--radius", "0.45",
        ])
        .args(["--views", "12", "--hand-eye"])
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
                CLOSED_LOOP_SEED,
                "--objects",
                "3",
                "--trajectory",
            ])
            .arg(d.join("scan.json"))
            .arg("--hand-eye")
            .arg(d.join("he.json"))
            .args([
                "--size",
                "96",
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
            "--scene-box",
            CLOSED_LOOP_BOX[0],
            CLOSED_LOOP_BOX[1],
            CLOSED_LOOP_BOX[2],
            CLOSED_LOOP_BOX[3],
            CLOSED_LOOP_BOX[4],
            CLOSED_LOOP_BOX[5],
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
    closed_loop(d, bin);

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
/// The scene of the capture test: "purple bottle, red mug, black chair".
const CLOSED_LOOP_SEED: &str = "40";
/// The workspace in panda_link0: the table top around the scan target, 0.6 x 0.6 x 0.35 m.
const CLOSED_LOOP_BOX: [&str; 6] = ["0.1", "-0.27", "-0.05", "0.7", "0.33", "0.3"];
/// A small radiance field: 6 mm voxels in the 0.6 x 0.6 x 0.35 m workspace.
const CLOSED_LOOP_RGB: &str =
    r#"{"fine_points": [524288], "fine_at": [0.0], "coarse_steps": 150, "log_every": 50}"#;
const CLOSED_LOOP_RGB_STEPS: &str = "400";
const CLOSED_LOOP_FEATURE: &str = r#"{"grid_points": 262144}"#;
const CLOSED_LOOP_FEATURE_STEPS: &str = "300";

fn run_ok(bin: &str, dir: &Path, args: &[&str]) -> String {
    let o = Command::new(bin)
        .args(args)
        .current_dir(dir)
        .output()
        .expect("run clipgrasp");
    let e = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{args:?}: {e}");
    e
}

/// The ground-truth box of the scene's object of `class`, carried from the generated scene's
/// world into panda_link0 (the scene stands on the table rotation-free: base = world minus
/// the base's position).
fn gt_box_in_base(scene: &serde_json::Value, class: &str) -> ([f64; 3], [f64; 3]) {
    let world_from_base = rows_of(&scene["world_from_base"]);
    let o = scene["objects"]
        .as_array()
        .expect("objects")
        .iter()
        .find(|o| o["class"] == class)
        .unwrap_or_else(|| panic!("the scene has no {class}"));
    let corner = |k: &str| -> [f64; 3] {
        std::array::from_fn(|i| {
            o["aabb"][k][i].as_f64().expect("coordinate") - world_from_base[i][3]
        })
    };
    (corner("min"), corner("max"))
}

fn assert_in_box(what: &str, p: &[f64; 3], (lo, hi): &([f64; 3], [f64; 3])) {
    eprintln!(
        "closed loop: {what} at ({:.3}, {:.3}, {:.3}) in panda_link0, ground-truth box \
         ({:.3}, {:.3}, {:.3})..({:.3}, {:.3}, {:.3})",
        p[0], p[1], p[2], lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]
    );
    assert!(
        (0..3).all(|i| p[i] >= lo[i] - 0.01 && p[i] <= hi[i] + 0.01),
        "{what} {p:?} is not in its ground-truth box {lo:?}..{hi:?} (base frame)"
    );
}

/// The closed loop on the capture in `d/cap` (issue 17): both fields trained on it, "the red
/// mug" grounded and "the purple bottle" grasped with the capture's own calibration
/// (identity: the run lives in the base frame), both checked against the generated scene's
/// ground-truth boxes carried into the base frame. (The red mug's grasp is not planned on
/// this field yet: no antipodal pair or every candidate colliding at 4-6 mm voxels, see
/// docs/BENCHMARKS.md "Capture over ROS".)
fn closed_loop(d: &Path, bin: &str) {
    let t0 = Instant::now();
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/clipgrasp-tiny");
    let model = model.to_str().expect("utf-8");
    std::fs::write(d.join("rgb.json"), CLOSED_LOOP_RGB).expect("rgb config");
    run_ok(
        bin,
        d,
        &[
            "train",
            "rgb",
            "--data",
            "cap/transforms.json",
            "--out",
            "run",
            "--config",
            "rgb.json",
            "--max-steps",
            CLOSED_LOOP_RGB_STEPS,
        ],
    );
    let t_rgb = t0.elapsed().as_secs_f64();
    run_ok(
        bin,
        d,
        &[
            "encode",
            "--data",
            "cap/transforms.json",
            "--model",
            model,
            "--out",
            "feats",
        ],
    );
    std::fs::write(d.join("feat.json"), CLOSED_LOOP_FEATURE).expect("feature config");
    run_ok(
        bin,
        d,
        &[
            "train",
            "feature",
            "--features",
            "feats",
            "--out",
            "run",
            "--config",
            "feat.json",
            "--max-steps",
            CLOSED_LOOP_FEATURE_STEPS,
        ],
    );
    eprintln!(
        "closed loop: fields trained in {:.0} s ({t_rgb:.0} s radiance field)",
        t0.elapsed().as_secs_f64()
    );
    // The ground truth: the same generated scene, its boxes in the scene's world.
    run_ok(
        bin,
        d,
        &[
            "synth",
            "--seed",
            CLOSED_LOOP_SEED,
            "--objects",
            "3",
            "--views",
            "1",
            "--size",
            "16",
            "--out",
            "gt",
        ],
    );
    let gt = read_json(&d.join("gt/scene.json"));
    run_ok(
        bin,
        d,
        &[
            "query",
            "--run",
            "run",
            "--views",
            "none",
            "--out",
            "mug",
            "the red mug",
        ],
    );
    let g = read_json(&d.join("mug/grounding.json"));
    let best: [f64; 3] =
        std::array::from_fn(|i| g["clusters"][0]["centroid"][i].as_f64().expect("centroid"));
    assert_in_box(
        "\"the red mug\" grounded",
        &best,
        &gt_box_in_base(&gt, "mug"),
    );
    for (text, class) in [("the red mug", "mug"), ("the purple bottle", "bottle")] {
        let out = format!("grasp_{class}.json");
        run_ok(
            bin,
            d,
            &[
                "grasp",
                text,
                "--run",
                "run",
                "--calib",
                "cap/calibration.json",
                "--out",
                &out,
            ],
        );
        let g = read_json(&d.join(&out));
        let chosen = &g["grasps"][g["chosen"].as_u64().expect("chosen") as usize];
        let p: [f64; 3] =
            std::array::from_fn(|i| chosen["base"]["position"][i].as_f64().expect("position"));
        assert_in_box(
            &format!("{text:?} grasped"),
            &p,
            &gt_box_in_base(&gt, class),
        );
    }
}

fn read_json(p: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display())))
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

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
