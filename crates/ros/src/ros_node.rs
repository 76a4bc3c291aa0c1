//! The rosrust side of the node: connection, publishers, messages, and the watchdog that
//! registers the node's topics again with a restarted master; the query client's side.
//!
//! Every call to the master goes through [`Pending`]/[`bounded`]: rosrust's XML-RPC client has
//! no timeout, and a stopped master (SIGSTOP) accepts connections and never answers, so a call
//! runs on a helper thread and is waited for at most the master timeout. The watchdog never
//! waits at all: it polls its one call in flight and says "not answering (N s)" until the
//! master answers again.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use clipgrasp_grasp::nalgebra::{Isometry3, Point3};
use clipgrasp_grasp::panda::{self, EndFrame};
use clipgrasp_grasp::Calibration;
use clipgrasp_pipeline::service::{Answer, Service};
use rosrust_msg::{geometry_msgs, std_msgs, trajectory_msgs, visualization_msgs};

use crate::{MasterHealth, RosError, RosOptions};

const BASE_FRAME: &str = "panda_link0";

/// A call to the master running on its own thread; its answer comes on `rx`.
pub(crate) struct Pending<T> {
    call: String,
    since: Instant,
    rx: mpsc::Receiver<T>,
}

impl<T: Send + 'static> Pending<T> {
    /// Starts `f` (`call`, as messages name it) on a helper thread.
    pub(crate) fn start(
        call: &str,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> Result<Pending<T>, RosError> {
        let (tx, rx) = mpsc::sync_channel(1);
        std::thread::Builder::new()
            .name("ros-master-call".into())
            .spawn(move || {
                // Nobody listens when the call came back too late: its answer is dropped here.
                let _ = tx.send(f());
            })
            .map_err(|e| RosError::Ros(format!("{call}: cannot start a thread: {e}")))?;
        Ok(Pending {
            call: call.into(),
            since: Instant::now(),
            rx,
        })
    }
}

impl<T> Pending<T> {
    /// The answer if it comes within `wait` (`None`: not yet, still waiting for the master).
    pub(crate) fn wait(&self, wait: Duration) -> Result<Option<T>, RosError> {
        match self.rx.recv_timeout(wait) {
            Ok(v) => Ok(Some(v)),
            Err(mpsc::RecvTimeoutError::Timeout) => Ok(None),
            Err(mpsc::RecvTimeoutError::Disconnected) => Err(RosError::Ros(format!(
                "{}: the call ended without an answer (rosrust panicked)",
                self.call
            ))),
        }
    }

    fn waited(&self) -> Duration {
        self.since.elapsed()
    }
}

fn timed_out(call: &str, timeout: Duration) -> RosError {
    RosError::MasterTimeout {
        call: call.into(),
        master: master_uri(),
        timeout_s: timeout.as_secs_f64(),
    }
}

/// Runs `f`, a call to the master, on a helper thread and waits for it at most `timeout`. A
/// call that does not come back in time goes on alone, and what it returns late is dropped.
pub(crate) fn bounded<T: Send + 'static>(
    call: &str,
    timeout: Duration,
    f: impl FnOnce() -> Result<T, RosError> + Send + 'static,
) -> Result<T, RosError> {
    Pending::start(call, f)?
        .wait(timeout)?
        .ok_or_else(|| timed_out(call, timeout))?
}

/// Drops `value` (publishers, subscribers: dropping them unregisters them with the master) on
/// a helper thread, waiting at most `timeout`; a master that does not answer is logged.
pub(crate) fn release<T: Send + 'static>(what: &str, timeout: Duration, value: T) {
    if let Err(e) = bounded(what, timeout, move || {
        drop(value);
        Ok(())
    }) {
        tracing::warn!("{e}; not waiting for it");
    }
}

/// Publishers or subscribers that [`release`] drops, on every way out of a scope.
pub(crate) struct Registered<T: Send + 'static> {
    what: &'static str,
    timeout: Duration,
    value: Option<T>,
}

impl<T: Send + 'static> Registered<T> {
    pub(crate) fn new(what: &'static str, timeout: Duration, value: T) -> Registered<T> {
        Registered {
            what,
            timeout,
            value: Some(value),
        }
    }
}

impl<T: Send + 'static> std::ops::Deref for Registered<T> {
    type Target = T;
    fn deref(&self) -> &T {
        self.value.as_ref().expect("taken only when dropped")
    }
}

impl<T: Send + 'static> Drop for Registered<T> {
    fn drop(&mut self) {
        if let Some(v) = self.value.take() {
            release(self.what, self.timeout, v);
        }
    }
}

/// `rosrust::init` in flight. It holds rosrust's global lock until the master answers, so a
/// second attempt would only queue behind it: a later [`connect`] waits on this one instead.
type Init = Pending<Result<(), String>>;
static INIT: Mutex<Option<Init>> = Mutex::new(None);

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// How often a master that still does not answer is said again.
const REPORT_EVERY: Duration = Duration::from_secs(10);

pub(crate) fn connect(args: &RosOptions) -> Result<(), RosError> {
    let master = master_uri();
    let timeout = args.master_timeout()?;
    let retry =
        Duration::try_from_secs_f64(args.retry_s).map_err(|_| RosError::Retry(args.retry_s))?;
    let start = Instant::now();
    let over = || args.max_wait_s > 0.0 && start.elapsed().as_secs_f64() >= args.max_wait_s;
    let give_up = |cause: String| RosError::NoMaster {
        master: master.clone(),
        waited_s: start.elapsed().as_secs_f64(),
        cause,
    };
    let mut init = lock(&INIT);
    let mut said: Option<Instant> = None;
    loop {
        let pending = match init.take() {
            Some(p) => p,
            None => {
                let name = args.name.clone();
                Pending::start("rosrust::init", move || {
                    rosrust::try_init_with_options(&name, true).map_err(|e| e.to_string())
                })?
            }
        };
        match pending.wait(timeout)? {
            Some(Ok(())) => {
                tracing::info!("connected to the ROS master at {master} as /{}", args.name);
                return Ok(());
            }
            Some(Err(e)) => {
                if over() {
                    return Err(give_up(e));
                }
                tracing::warn!(
                    "ROS master at {master} not reachable ({e}); retrying in {:.1} s",
                    args.retry_s
                );
                std::thread::sleep(retry);
            }
            None => {
                let waited = pending.waited();
                // Still in flight: the next attempt (or the next connect) waits on it.
                *init = Some(pending);
                if over() {
                    return Err(give_up(timed_out("rosrust::init", timeout).to_string()));
                }
                if said.is_none_or(|t| t.elapsed() >= REPORT_EVERY) {
                    tracing::warn!(
                        "ROS master at {master} not answering ({:.0} s, rosrust::init); waiting for it",
                        waited.as_secs_f64()
                    );
                    said = Some(Instant::now());
                }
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

/// Whether the master lists `me` as a subscriber of each of `subscribes` and a publisher of
/// each of `publishes` (a restarted master lists none of them).
fn registered(
    state: &rosrust::api::SystemState,
    me: &str,
    subscribes: &[&str],
    publishes: &[&str],
) -> bool {
    let listed = |topics: &[(&str, &[String])], topic: &str| {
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
    subscribes.iter().all(|t| listed(&subscribers, t))
        && publishes.iter().all(|t| listed(&publishers, t))
}

/// What the watchdog keeps registered with the master, and how it registers it again.
struct Registration<E> {
    subscribes: &'static [&'static str],
    publishes: &'static [&'static str],
    register: Arc<dyn Fn() -> Result<E, RosError> + Send + Sync>,
}

/// The watchdog's one call to the master in flight.
enum Call<E> {
    State(Pending<Result<rosrust::api::SystemState, String>>),
    Register(Pending<Result<E, RosError>>),
}

/// Watches the master: says once when it went away, says (every [`REPORT_EVERY`]) that it
/// does not answer while a call hangs, registers the endpoints again when it answers without
/// knowing them. It never waits for the master (its calls run on helper threads, one at a
/// time) and never fails: what goes wrong is logged and tried again.
struct Watchdog<E> {
    master: String,
    me: String,
    timeout: Duration,
    what: Registration<E>,
    gone: bool,
    failures: usize,
    next: Instant,
    call: Option<Call<E>>,
    /// When "not answering" was last said (`None`: the master answers).
    said: Option<Instant>,
    health: MasterHealth,
}

impl<E: Send + 'static> Watchdog<E> {
    fn new(master: String, timeout: Duration, what: Registration<E>) -> Watchdog<E> {
        Watchdog {
            master,
            me: rosrust::name(),
            timeout,
            what,
            gone: false,
            failures: 0,
            next: Instant::now() + WATCHDOG_PERIOD,
            call: None,
            said: None,
            health: MasterHealth::Answering,
        }
    }

    /// Looks at the call in flight, or starts the next one when due; returns at once. True
    /// when `endpoints` were registered anew (the caller republishes what they carried).
    fn tick(&mut self, endpoints: &mut Option<E>) -> bool {
        let Some(call) = self.call.take() else {
            if Instant::now() >= self.next {
                self.next = Instant::now() + WATCHDOG_PERIOD;
                match Pending::start("getSystemState", || {
                    rosrust::state().map_err(|e| e.to_string())
                }) {
                    Ok(p) => self.call = Some(Call::State(p)),
                    Err(e) => tracing::warn!("{e}"),
                }
            }
            return false;
        };
        match call {
            Call::State(p) => match p.wait(Duration::ZERO) {
                Ok(None) => {
                    self.waiting(&p);
                    self.call = Some(Call::State(p));
                }
                Ok(Some(Ok(state))) => {
                    self.answered(&p);
                    let (subs, pubs) = (self.what.subscribes, self.what.publishes);
                    if endpoints.is_none() || !registered(&state, &self.me, subs, pubs) {
                        self.register(endpoints);
                    }
                }
                Ok(Some(Err(e))) => self.refused(e),
                Err(e) => tracing::warn!("{e}"),
            },
            Call::Register(p) => match p.wait(Duration::ZERO) {
                Ok(None) => {
                    self.waiting(&p);
                    self.call = Some(Call::Register(p));
                }
                Ok(Some(Ok(e))) => {
                    self.answered(&p);
                    *endpoints = Some(e);
                    tracing::info!("re-registered with the ROS master at {}", self.master);
                    self.failures = 0;
                    return true;
                }
                Ok(Some(Err(e))) => {
                    self.said = None;
                    self.failures += 1;
                    if self.failures == 1 {
                        tracing::warn!(
                            "cannot re-register with the ROS master at {} ({e}); retrying every {:.0} s",
                            self.master,
                            WATCHDOG_PERIOD.as_secs_f64()
                        );
                    } else {
                        tracing::debug!("re-registering failed again ({e})");
                    }
                }
                Err(e) => tracing::warn!("{e}"),
            },
        }
        false
    }

    /// Starts registering anew, on a helper thread that first drops the old endpoints: the new
    /// ones share their topics in rosrust, and the old ones' unregistering would take the new
    /// ones' registration with it.
    fn register(&mut self, endpoints: &mut Option<E>) {
        let old = endpoints.take();
        let register = Arc::clone(&self.what.register);
        match Pending::start("registering topics", move || {
            drop(old);
            register()
        }) {
            Ok(p) => self.call = Some(Call::Register(p)),
            Err(e) => tracing::warn!("{e}"),
        }
    }

    /// A call still in flight: past the timeout, the master is not answering.
    fn waiting<T>(&mut self, p: &Pending<T>) {
        let waited = p.waited();
        if waited < self.timeout {
            return;
        }
        self.health = MasterHealth::NotAnswering {
            master: self.master.clone(),
            call: p.call.clone(),
            waited_s: waited.as_secs_f64(),
        };
        if self.said.is_none_or(|t| t.elapsed() >= REPORT_EVERY) {
            tracing::warn!(
                "ROS master at {} not answering ({:.0} s, {}); keeping state, waiting for it",
                self.master,
                waited.as_secs_f64(),
                p.call
            );
            self.said = Some(Instant::now());
        }
    }

    fn answered<T>(&mut self, p: &Pending<T>) {
        if self.said.take().is_some() {
            tracing::info!(
                "ROS master at {} answers again ({} came back after {:.0} s)",
                self.master,
                p.call,
                p.waited().as_secs_f64()
            );
        } else if self.gone {
            tracing::info!("ROS master at {} answers again", self.master);
        }
        self.gone = false;
        self.health = MasterHealth::Answering;
    }

    fn refused(&mut self, e: String) {
        self.said = None;
        if !self.gone {
            tracing::warn!(
                "ROS master at {} went away ({e}); keeping state, waiting for it",
                self.master
            );
            self.gone = true;
        }
        self.health = MasterHealth::Gone {
            master: self.master.clone(),
            cause: e,
        };
    }
}

const NODE_PUBLISHES: &[&str] = &[POSE_TOPIC, TRAJECTORY_TOPIC, MARKERS_TOPIC, STATUS_TOPIC];

pub(crate) fn serve(args: &RosOptions, service: &Service) -> Result<usize, RosError> {
    let calib = &service.planner()?.calib;
    let timeout = args.master_timeout()?;
    connect(args)?;
    let (tx, rx) = mpsc::channel::<String>();
    let mut latched = Latched {
        status: "ok: ready".into(),
        answer: None,
    };
    let first = {
        let tx = tx.clone();
        bounded("registering the node's topics", timeout, move || {
            Endpoints::register(&tx)
        })?
    };
    first.send_status(&latched.status);
    let mut endpoints = Some(first);
    let register_tx = tx.clone();
    let mut watchdog = Watchdog::new(
        master_uri(),
        timeout,
        Registration {
            subscribes: &[QUERY_TOPIC],
            publishes: NODE_PUBLISHES,
            register: Arc::new(move || Endpoints::register(&register_tx)),
        },
    );
    tracing::info!("serving {QUERY_TOPIC}: {}", service.describe());
    let mut answered = 0usize;
    let mut seq = 0u32;
    while rosrust::is_ok() {
        if watchdog.tick(&mut endpoints) {
            if let Some(e) = &endpoints {
                e.republish(&latched);
            }
        }
        let Some(ends) = &endpoints else {
            // Not registered (a re-registration failed or is in flight): queries wait in the
            // channel.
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
    release("unregistering the node's topics", timeout, endpoints);
    Ok(answered)
}

/// The query client's registration: its query publisher and status subscription.
struct ClientEnds {
    publisher: rosrust::Publisher<std_msgs::String>,
    _sub: rosrust::Subscriber,
}

impl ClientEnds {
    /// Registers both; the status lines go to `tx`.
    fn register(tx: &mpsc::Sender<String>) -> Result<ClientEnds, RosError> {
        let ros = |topic: &'static str| {
            move |e: rosrust::error::Error| RosError::Ros(format!("{topic}: {e}"))
        };
        let publisher =
            rosrust::publish::<std_msgs::String>(QUERY_TOPIC, 10).map_err(ros(QUERY_TOPIC))?;
        let tx = tx.clone();
        let sub = rosrust::subscribe(STATUS_TOPIC, 10, move |m: std_msgs::String| {
            let _ = tx.send(m.data);
        })
        .map_err(ros(STATUS_TOPIC))?;
        Ok(ClientEnds {
            publisher,
            _sub: sub,
        })
    }
}

/// The query client: its registration (kept by its watchdog thread), the status lines, and
/// what the watchdog last saw of the master.
pub(crate) struct Client {
    ends: Arc<Mutex<Option<ClientEnds>>>,
    status: Mutex<mpsc::Receiver<String>>,
    health: Arc<Mutex<MasterHealth>>,
    stop: Arc<AtomicBool>,
}

impl Client {
    pub(crate) fn connect(args: &RosOptions) -> Result<Client, RosError> {
        let timeout = args.master_timeout()?;
        connect(args)?;
        let (tx, rx) = mpsc::channel::<String>();
        let first = {
            let tx = tx.clone();
            bounded("registering the query client", timeout, move || {
                ClientEnds::register(&tx)
            })?
        };
        let ends = Arc::new(Mutex::new(Some(first)));
        let health = Arc::new(Mutex::new(MasterHealth::Answering));
        let stop = Arc::new(AtomicBool::new(false));
        let mut watchdog = Watchdog::new(
            master_uri(),
            timeout,
            Registration {
                subscribes: &[STATUS_TOPIC],
                publishes: &[QUERY_TOPIC],
                register: Arc::new(move || ClientEnds::register(&tx)),
            },
        );
        let (e, h, s) = (Arc::clone(&ends), Arc::clone(&health), Arc::clone(&stop));
        let spawned = std::thread::Builder::new()
            .name("ros-client-watchdog".into())
            .spawn(move || {
                while !s.load(Ordering::Relaxed) {
                    watchdog.tick(&mut lock(&e));
                    *lock(&h) = watchdog.health.clone();
                    std::thread::sleep(POLL);
                }
                let last = lock(&e).take();
                release("unregistering the query client", timeout, last);
            });
        if let Err(err) = spawned {
            let last = lock(&ends).take();
            release("unregistering the query client", timeout, last);
            return Err(RosError::Ros(format!(
                "cannot start the query client's watchdog: {err}"
            )));
        }
        Ok(Client {
            ends,
            status: Mutex::new(rx),
            health,
            stop,
        })
    }

    pub(crate) fn health(&self) -> MasterHealth {
        lock(&self.health).clone()
    }

    /// Subscribers of the query publisher (0 while the watchdog registers it again).
    fn subscribers(&self) -> usize {
        lock(&self.ends)
            .as_ref()
            .map_or(0, |e| e.publisher.subscriber_count())
    }

    pub(crate) fn ask(&self, message: &str, timeout: Duration) -> Result<String, RosError> {
        let deadline = Instant::now() + timeout;
        let rx = lock(&self.status);
        // The node's subscriber connects to our publisher asynchronously.
        while self.subscribers() == 0 {
            if Instant::now() >= deadline {
                let master = match self.health() {
                    MasterHealth::Answering => String::new(),
                    h => format!(" ({h})"),
                };
                return Err(RosError::Ros(format!(
                    "no node subscribes to {QUERY_TOPIC}{master}: is `clipgrasp ros` running?"
                )));
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        // Statuses that came before this query (the latched one among them) are not its answer.
        std::thread::sleep(Duration::from_millis(100));
        while rx.try_recv().is_ok() {}
        let sent = lock(&self.ends).as_ref().map(|e| {
            e.publisher.send(std_msgs::String {
                data: message.to_string(),
            })
        });
        match sent {
            Some(Ok(())) => {}
            Some(Err(e)) => return Err(RosError::Ros(format!("publishing {QUERY_TOPIC}: {e}"))),
            None => {
                return Err(RosError::Ros(format!(
                    "publishing {QUERY_TOPIC}: the client is registering with the master again"
                )))
            }
        }
        let left = deadline.saturating_duration_since(Instant::now());
        rx.recv_timeout(left).map_err(|_| {
            RosError::Ros(format!(
                "no status from the node within {:.0} s",
                timeout.as_secs_f64()
            ))
        })
    }
}

impl Drop for Client {
    fn drop(&mut self) {
        // The watchdog thread unregisters the client (waiting at most the master timeout).
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// Progress of the node's stages, as log lines.
struct Log;

impl clipgrasp_pipeline::Progress for Log {
    fn log(&self, line: &str) {
        tracing::info!("{line}");
    }
}
