//! The rosrust side of the node: connection, publishers, messages, and the watchdog that
//! registers the node's topics again with a restarted master.

use std::sync::mpsc;
use std::time::{Duration, Instant};

use clipgrasp_grasp::nalgebra::{Isometry3, Point3};
use clipgrasp_grasp::panda::{self, EndFrame};
use clipgrasp_grasp::Calibration;
use clipgrasp_pipeline::service::{Answer, Service};
use rosrust_msg::{geometry_msgs, std_msgs, trajectory_msgs, visualization_msgs};

use crate::{RosError, RosOptions};

const BASE_FRAME: &str = "panda_link0";

pub(crate) fn connect(args: &RosOptions) -> Result<(), RosError> {
    let master = master_uri();
    let start = Instant::now();
    loop {
        match rosrust::try_init_with_options(&args.name, true) {
            Ok(()) => {
                tracing::info!("connected to the ROS master at {master} as /{}", args.name);
                return Ok(());
            }
            Err(e) => {
                let waited = start.elapsed().as_secs_f64();
                if args.max_wait_s > 0.0 && waited >= args.max_wait_s {
                    return Err(RosError::NoMaster {
                        master,
                        waited_s: waited,
                        cause: e.to_string(),
                    });
                }
                tracing::warn!(
                    "ROS master at {master} not reachable ({e}); retrying in {:.1} s",
                    args.retry_s
                );
                std::thread::sleep(Duration::from_secs_f64(args.retry_s));
            }
        }
    }
}

fn header(stamp: rosrust::Time, seq: u32) -> std_msgs::Header {
    std_msgs::Header {
        seq,
        stamp,
        frame_id: BASE_FRAME.into(),
    }
}

fn pose_msg(p: &Isometry3<f64>) -> geometry_msgs::Pose {
    let t = p.translation.vector;
    let q = p.rotation.coords;
    geometry_msgs::Pose {
        position: geometry_msgs::Point {
            x: t.x,
            y: t.y,
            z: t.z,
        },
        orientation: geometry_msgs::Quaternion {
            x: q.x,
            y: q.y,
            z: q.z,
            w: q.w,
        },
    }
}

fn point_msg(p: &Point3<f64>) -> geometry_msgs::Point {
    geometry_msgs::Point {
        x: p.x,
        y: p.y,
        z: p.z,
    }
}

fn color(r: f32, g: f32, b: f32, a: f32) -> std_msgs::ColorRGBA {
    std_msgs::ColorRGBA { r, g, b, a }
}

fn trajectory_msg(a: &Answer, h: std_msgs::Header) -> trajectory_msgs::JointTrajectory {
    let m = &a.plan.motion;
    trajectory_msgs::JointTrajectory {
        header: h,
        joint_names: m.joint_names.iter().map(|s| s.to_string()).collect(),
        points: m
            .points
            .iter()
            .map(|p| trajectory_msgs::JointTrajectoryPoint {
                positions: p.positions.to_vec(),
                velocities: p.velocities.to_vec(),
                accelerations: Vec::new(),
                effort: Vec::new(),
                time_from_start: rosrust::Duration::from_nanos(
                    (p.time_from_start * 1e9).round() as i64
                ),
            })
            .collect(),
    }
}

/// A marker of `type_` in namespace `ns` drawn through `points` (base frame, identity pose).
fn marker(
    h: &std_msgs::Header,
    ns: &str,
    id: i32,
    type_: impl Into<i32>,
    points: Vec<geometry_msgs::Point>,
    scale: [f64; 3],
    rgba: std_msgs::ColorRGBA,
) -> visualization_msgs::Marker {
    use visualization_msgs::Marker;
    Marker {
        header: h.clone(),
        ns: ns.into(),
        id,
        type_: type_.into(),
        action: i32::from(Marker::ADD),
        pose: geometry_msgs::Pose {
            orientation: geometry_msgs::Quaternion {
                w: 1.0,
                ..Default::default()
            },
            ..Default::default()
        },
        points,
        scale: geometry_msgs::Vector3 {
            x: scale[0],
            y: scale[1],
            z: scale[2],
        },
        color: rgba,
        ..Default::default()
    }
}

fn markers_msg(
    a: &Answer,
    calib: &Calibration,
    h: &std_msgs::Header,
) -> visualization_msgs::MarkerArray {
    use visualization_msgs::Marker;
    let base_from_world = calib.world_from_base.inverse();
    let mut markers = vec![Marker {
        header: h.clone(),
        ns: "clipgrasp".into(),
        action: i32::from(Marker::DELETEALL),
        ..Default::default()
    }];
    for (i, g) in a.plan.grasps.iter().enumerate() {
        // An arrow along the approach ending at the TCP.
        let tip = Point3::from(g.base_from_tcp.translation.vector);
        let tail = g.base_from_tcp * Point3::new(0.0, 0.0, -0.1);
        let rgba = if i == a.plan.chosen {
            color(0.1, 0.9, 0.2, 1.0)
        } else {
            color(0.9, 0.7, 0.1, 0.6)
        };
        let points = vec![point_msg(&tail), point_msg(&tip)];
        markers.push(marker(
            h,
            "grasps",
            i as i32,
            Marker::ARROW,
            points,
            [0.008, 0.016, 0.02],
            rgba,
        ));
    }
    let g = &a.plan.grasps[a.plan.chosen];
    let contacts = g
        .contacts
        .iter()
        .map(|c| point_msg(&(base_from_world * c)))
        .collect();
    markers.push(marker(
        h,
        "contacts",
        0,
        Marker::SPHERE_LIST,
        contacts,
        [0.012; 3],
        color(0.9, 0.1, 0.1, 1.0),
    ));
    let path = a
        .plan
        .motion
        .points
        .iter()
        .map(|p| {
            point_msg(&Point3::from(
                panda::fk(&p.positions, EndFrame::Tcp).translation.vector,
            ))
        })
        .collect();
    markers.push(marker(
        h,
        "tcp_path",
        0,
        Marker::LINE_STRIP,
        path,
        [0.004, 0.0, 0.0],
        color(0.2, 0.4, 1.0, 1.0),
    ));
    visualization_msgs::MarkerArray { markers }
}

/// How often the serve loop asks the master whether it still knows this node. A master that
/// went away and came back (a restarted `roscore`) knows nothing of our topics; within one
/// period of its return the node registers them again, with no reload of its state.
const WATCHDOG_PERIOD: Duration = Duration::from_secs(1);

/// How long the serve loop waits for a query before it looks at the watchdog again.
const POLL: Duration = Duration::from_millis(200);

const QUERY_TOPIC: &str = "/clipgrasp/query";
const POSE_TOPIC: &str = "/clipgrasp/grasp_pose";
const TRAJECTORY_TOPIC: &str = "/clipgrasp/trajectory";
const MARKERS_TOPIC: &str = "/clipgrasp/markers";
const STATUS_TOPIC: &str = "/clipgrasp/status";

/// The master the node talks to, as `ROS_MASTER_URI` names it.
fn master_uri() -> String {
    std::env::var("ROS_MASTER_URI").unwrap_or_else(|_| "http://localhost:11311 (default)".into())
}

/// What the latched topics carry now: republished when the node registers again.
struct Latched {
    status: String,
    answer: Option<(
        geometry_msgs::PoseStamped,
        trajectory_msgs::JointTrajectory,
        visualization_msgs::MarkerArray,
    )>,
}

/// The node's publishers (all latched) and its query subscriber, registered with the master
/// together. Dropping them unregisters them.
struct Endpoints {
    pose: rosrust::Publisher<geometry_msgs::PoseStamped>,
    trajectory: rosrust::Publisher<trajectory_msgs::JointTrajectory>,
    markers: rosrust::Publisher<visualization_msgs::MarkerArray>,
    status: rosrust::Publisher<std_msgs::String>,
    _query: rosrust::Subscriber,
}

impl Endpoints {
    /// Creates (and so registers) the four publishers and the subscriber, whose queries go to
    /// `tx`. What was created before an error is dropped, and so unregistered, again.
    fn register(tx: &mpsc::Sender<String>) -> Result<Endpoints, RosError> {
        let ros = |topic: &str| {
            let topic = topic.to_string();
            move |e: rosrust::error::Error| RosError::Ros(format!("{topic}: {e}"))
        };
        let mut pose = rosrust::publish(POSE_TOPIC, 10).map_err(ros(POSE_TOPIC))?;
        let mut trajectory =
            rosrust::publish(TRAJECTORY_TOPIC, 10).map_err(ros(TRAJECTORY_TOPIC))?;
        let mut markers = rosrust::publish(MARKERS_TOPIC, 10).map_err(ros(MARKERS_TOPIC))?;
        let mut status = rosrust::publish(STATUS_TOPIC, 10).map_err(ros(STATUS_TOPIC))?;
        pose.set_latching(true);
        trajectory.set_latching(true);
        markers.set_latching(true);
        status.set_latching(true);
        let tx = tx.clone();
        let query = rosrust::subscribe(QUERY_TOPIC, 10, move |m: std_msgs::String| {
            // The receiver only goes away when the node shuts down.
            let _ = tx.send(m.data);
        })
        .map_err(ros(QUERY_TOPIC))?;
        Ok(Endpoints {
            pose,
            trajectory,
            markers,
            status,
            _query: query,
        })
    }

    fn send_status(&self, text: &str) {
        if let Err(e) = self.status.send(std_msgs::String { data: text.into() }) {
            tracing::warn!("cannot publish {STATUS_TOPIC}: {e}");
        }
    }

    fn send_answer(&self, latched: &Latched) -> rosrust::error::Result<()> {
        match &latched.answer {
            Some((pose, trajectory, markers)) => self
                .pose
                .send(pose.clone())
                .and_then(|()| self.trajectory.send(trajectory.clone()))
                .and_then(|()| self.markers.send(markers.clone())),
            None => Ok(()),
        }
    }

    /// Publishes what the latched topics carried before, after a re-registration.
    fn republish(&self, latched: &Latched) {
        if let Err(e) = self.send_answer(latched) {
            tracing::warn!("cannot republish the last answer: {e}");
        }
        self.send_status(&latched.status);
    }
}

/// Whether the master lists `me` as the subscriber of the query topic and the publisher of
/// the four others (a restarted master lists none of them).
fn registered(state: &rosrust::api::SystemState, me: &str) -> bool {
    let by_topic = |topics: &[(&str, &[String])], topic: &str| {
        topics
            .iter()
            .any(|(name, nodes)| *name == topic && nodes.iter().any(|n| n == me))
    };
    let subscribers: Vec<(&str, &[String])> = state
        .subscribers
        .iter()
        .map(|t| (t.name.as_str(), t.connections.as_slice()))
        .collect();
    let publishers: Vec<(&str, &[String])> = state
        .publishers
        .iter()
        .map(|t| (t.name.as_str(), t.connections.as_slice()))
        .collect();
    by_topic(&subscribers, QUERY_TOPIC)
        && [POSE_TOPIC, TRAJECTORY_TOPIC, MARKERS_TOPIC, STATUS_TOPIC]
            .iter()
            .all(|t| by_topic(&publishers, t))
}

/// Watches the master: says once when it went away, registers the endpoints again when it
/// answers without knowing them. Never fails: what goes wrong is logged and tried again.
struct Watchdog {
    master: String,
    me: String,
    gone: bool,
    failures: usize,
    next: Instant,
}

impl Watchdog {
    fn new(master: String) -> Watchdog {
        Watchdog {
            master,
            me: rosrust::name(),
            gone: false,
            failures: 0,
            next: Instant::now() + WATCHDOG_PERIOD,
        }
    }

    fn due(&self) -> bool {
        Instant::now() >= self.next
    }

    fn tick(
        &mut self,
        endpoints: &mut Option<Endpoints>,
        tx: &mpsc::Sender<String>,
        latched: &Latched,
    ) {
        self.next = Instant::now() + WATCHDOG_PERIOD;
        let master = &self.master;
        let state = match rosrust::state() {
            Ok(s) => s,
            Err(e) => {
                if !self.gone {
                    tracing::warn!(
                        "ROS master at {master} went away ({e}); keeping state, waiting for it"
                    );
                    self.gone = true;
                }
                return;
            }
        };
        if self.gone {
            tracing::info!("ROS master at {master} answers again");
            self.gone = false;
        }
        if endpoints.is_some() && registered(&state, &self.me) {
            return;
        }
        // Drop the old endpoints first: the new ones share their topics in rosrust, and the
        // old ones' unregistering would take the new ones' registration with it.
        *endpoints = None;
        match Endpoints::register(tx) {
            Ok(e) => {
                e.republish(latched);
                *endpoints = Some(e);
                tracing::info!("re-registered with the ROS master at {master}");
                self.failures = 0;
            }
            Err(e) => {
                self.failures += 1;
                if self.failures == 1 {
                    tracing::warn!(
                        "cannot re-register with the ROS master at {master} ({e}); retrying every {:.0} s",
                        WATCHDOG_PERIOD.as_secs_f64()
                    );
                } else {
                    tracing::debug!("re-registering failed again ({e})");
                }
            }
        }
    }
}

pub(crate) fn serve(args: &RosOptions, service: &Service) -> Result<usize, RosError> {
    let calib = &service.planner()?.calib;
    connect(args)?;
    let (tx, rx) = mpsc::channel::<String>();
    let mut latched = Latched {
        status: "ok: ready".into(),
        answer: None,
    };
    let first = Endpoints::register(&tx)?;
    first.send_status(&latched.status);
    let mut endpoints = Some(first);
    let mut watchdog = Watchdog::new(master_uri());
    tracing::info!("serving {QUERY_TOPIC}: {}", service.describe());
    let mut answered = 0usize;
    let mut seq = 0u32;
    while rosrust::is_ok() {
        if watchdog.due() {
            watchdog.tick(&mut endpoints, &tx, &latched);
        }
        let Some(ends) = &endpoints else {
            // Not registered (a re-registration failed): queries wait in the channel.
            std::thread::sleep(POLL);
            continue;
        };
        let data = match rx.recv_timeout(POLL) {
            Ok(d) => d,
            Err(mpsc::RecvTimeoutError::Timeout) => continue,
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        };
        tracing::info!("query {data:?}");
        match service.parse(&data).and_then(|q| service.answer(&q, &Log)) {
            Ok(a) => {
                seq = seq.wrapping_add(1);
                let h = header(rosrust::now(), seq);
                let g = &a.plan.grasps[a.plan.chosen];
                latched.answer = Some((
                    geometry_msgs::PoseStamped {
                        header: h.clone(),
                        pose: pose_msg(&g.base_from_tcp),
                    },
                    trajectory_msg(&a, h.clone()),
                    markers_msg(&a, calib, &h),
                ));
                match ends.send_answer(&latched) {
                    Ok(()) => {
                        tracing::info!("{}: {}", a.target, a.summary);
                        latched.status = a.summary;
                    }
                    Err(e) => latched.status = format!("error: publishing failed: {e}"),
                }
            }
            Err(e) => {
                tracing::warn!("query {data:?}: {e}");
                latched.status = format!("error: {e}");
            }
        }
        ends.send_status(&latched.status);
        answered += 1;
        if args.max_queries > 0 && answered >= args.max_queries {
            // Give latched subscribers a moment to receive the last messages.
            std::thread::sleep(Duration::from_millis(500));
            break;
        }
    }
    tracing::info!("shutting down after {answered} queries");
    Ok(answered)
}

/// The query client's publisher and status subscription.
pub(crate) struct Client {
    publisher: rosrust::Publisher<std_msgs::String>,
    status: std::sync::Mutex<mpsc::Receiver<String>>,
    _sub: rosrust::Subscriber,
}

impl Client {
    pub(crate) fn connect(args: &RosOptions) -> Result<Client, RosError> {
        connect(args)?;
        let ros = |e: rosrust::error::Error| RosError::Ros(e.to_string());
        let publisher =
            rosrust::publish::<std_msgs::String>("/clipgrasp/query", 10).map_err(ros)?;
        let (tx, rx) = mpsc::channel::<String>();
        let sub = rosrust::subscribe("/clipgrasp/status", 10, move |m: std_msgs::String| {
            let _ = tx.send(m.data);
        })
        .map_err(ros)?;
        Ok(Client {
            publisher,
            status: std::sync::Mutex::new(rx),
            _sub: sub,
        })
    }

    pub(crate) fn ask(&self, message: &str, timeout: Duration) -> Result<String, RosError> {
        let deadline = Instant::now() + timeout;
        let rx = self.status.lock().unwrap_or_else(|e| e.into_inner());
        // The node's subscriber connects to our publisher asynchronously.
        while self.publisher.subscriber_count() == 0 {
            if Instant::now() >= deadline {
                return Err(RosError::Ros(
                    "no node subscribes to /clipgrasp/query: is `clipgrasp ros` running?".into(),
                ));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // Statuses that came before this query (the latched one among them) are not its answer.
        std::thread::sleep(Duration::from_millis(100));
        while rx.try_recv().is_ok() {}
        self.publisher
            .send(std_msgs::String {
                data: message.to_string(),
            })
            .map_err(|e| RosError::Ros(format!("publishing /clipgrasp/query: {e}")))?;
        let left = deadline.saturating_duration_since(Instant::now());
        rx.recv_timeout(left).map_err(|_| {
            RosError::Ros(format!(
                "no status from the node within {:.0} s",
                timeout.as_secs_f64()
            ))
        })
    }
}

/// Progress of the node's stages, as log lines.
struct Log;

impl clipgrasp_pipeline::Progress for Log {
    fn log(&self, line: &str) {
        tracing::info!("{line}");
    }
}
