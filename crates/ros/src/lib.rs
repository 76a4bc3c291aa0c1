//! clipgrasp-ros: the ROS1 node (rosrust) that answers text queries with a grasp, over
//! [`clipgrasp_pipeline::service::Service`] (which does the grounding and planning).
//!
//! Subscribes `/clipgrasp/query` (std_msgs/String: plain text, or JSON
//! `{"query": "...", "minus": "...", "within": "...", "level": K}`: a part as the paper's
//! difference or inside a grounded object, at a forced feature level); publishes `/clipgrasp/grasp_pose`
//! (geometry_msgs/PoseStamped, frame `panda_link0`), `/clipgrasp/trajectory`
//! (trajectory_msgs/JointTrajectory, joints `panda_joint1..7`), `/clipgrasp/markers`
//! (visualization_msgs/MarkerArray for RViz) and `/clipgrasp/status` (std_msgs/String, `ok: ...`
//! or `error: ...`). All four outputs are latched. A bad query gives an error status and the
//! node keeps serving; a master that is not up yet is retried with a log line.
//!
//! Every call to the master (`rosrust::init`, registering and unregistering topics, the
//! watchdog's system state) runs on a helper thread and is waited for at most
//! [`RosOptions::master_timeout_s`]: a master that accepts connections and never answers (a
//! `rosmaster` sent SIGSTOP) is reported as "not answering (N s)" and waited for, while the
//! node keeps serving the clients already connected to it (topics are peer to peer).
//!
//! [`QueryClient`] is the other side: it publishes query messages to a running node and waits
//! for its status line (the web viewer's "send to robot"), with a watchdog of its own
//! ([`QueryClient::master_health`]).
//!
//! [`capture`] records a wrist camera (`sensor_msgs/Image` + `CameraInfo`) posed by the arm's
//! `sensor_msgs/JointState` into a dataset in the base frame; [`simulate_wrist_camera`]
//! publishes those three topics from rendered views along a joint trajectory.
//!
//! [`cli`] holds the command line of all three (`clipgrasp ros`, `capture`, `sim-camera`).
//!
//! The node itself is built only with the feature `ros` (needs `ROSRUST_MSG_PATH`, see
//! `.ci/ros-setup.sh`); without it, [`serve`] says how to get it.

pub mod cli;

use clipgrasp_grasp::panda::Joints;
use clipgrasp_pipeline::capture::{Camera, Capture, CaptureRecord};
use clipgrasp_pipeline::service::Service;

/// How the node meets ROS.
#[derive(Clone, Debug)]
pub struct RosOptions {
    /// ROS node name.
    pub name: String,
    /// Seconds between attempts to reach the ROS master.
    pub retry_s: f64,
    /// Give up when no master answered for this many seconds (0: keep trying).
    pub max_wait_s: f64,
    /// Exit after answering this many queries (0: serve until shut down).
    pub max_queries: usize,
    /// Seconds one call to the ROS master (`rosrust::init`, a registration, the watchdog's
    /// system state) may take before the master counts as not answering.
    pub master_timeout_s: f64,
}

impl RosOptions {
    /// Checks the retry period and the master timeout.
    fn check(&self) -> Result<(), RosError> {
        if !(self.retry_s.is_finite() && self.retry_s > 0.0) {
            return Err(RosError::Retry(self.retry_s));
        }
        self.master_timeout().map(|_| ())
    }

    /// [`RosOptions::master_timeout_s`] as a duration.
    fn master_timeout(&self) -> Result<std::time::Duration, RosError> {
        let s = self.master_timeout_s;
        if !(s.is_finite() && s > 0.0) {
            return Err(RosError::MasterTimeoutOption(s));
        }
        std::time::Duration::try_from_secs_f64(s).map_err(|_| RosError::MasterTimeoutOption(s))
    }
}

impl Default for RosOptions {
    fn default() -> Self {
        Self {
            name: "clipgrasp".into(),
            retry_s: 1.0,
            max_wait_s: 0.0,
            max_queries: 0,
            master_timeout_s: 3.0,
        }
    }
}

/// Why the node stopped.
#[derive(Debug, thiserror::Error)]
pub enum RosError {
    #[error("this clipgrasp was built without ROS support: `source .ci/ros-setup.sh && cargo build --release -p clipgrasp --features ros`")]
    NotBuilt,
    #[error("--retry-s must be a positive number of seconds, got {0}")]
    Retry(f64),
    #[error("the ROS master timeout must be a positive number of seconds, got {0}")]
    MasterTimeoutOption(f64),
    /// A call to the master that did not come back in time (it may still come back later).
    #[error("ROS master at {master} not answering: {call} took more than {timeout_s:.1} s")]
    MasterTimeout {
        call: String,
        master: String,
        timeout_s: f64,
    },
    #[error("no ROS master at {master} after {waited_s:.0} s: {cause}")]
    NoMaster {
        master: String,
        waited_s: f64,
        cause: String,
    },
    #[error("ROS: {0}")]
    Ros(String),
    /// A pipeline error (boxed: it is large, and every ROS call returns this type).
    #[error(transparent)]
    Pipeline(Box<clipgrasp_pipeline::PipelineError>),
    /// What was being done when `cause` happened ("capture into data/scan").
    #[error("{what}: {cause}")]
    Into { what: String, cause: Box<RosError> },
}

/// What a watchdog last saw of the ROS master.
#[derive(Clone, Debug, PartialEq)]
pub enum MasterHealth {
    /// Its last call came back (or none was due yet).
    Answering,
    /// `call` has gone unanswered for `waited_s`, longer than the master timeout.
    NotAnswering {
        master: String,
        call: String,
        waited_s: f64,
    },
    /// It refused the last call (not running, or not reachable): `cause`.
    Gone { master: String, cause: String },
}

impl std::fmt::Display for MasterHealth {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            MasterHealth::Answering => write!(f, "ROS master answering"),
            MasterHealth::NotAnswering {
                master,
                call,
                waited_s,
            } => write!(
                f,
                "ROS master at {master} not answering ({waited_s:.0} s, {call})"
            ),
            MasterHealth::Gone { master, cause } => {
                write!(f, "ROS master at {master} gone ({cause})")
            }
        }
    }
}

impl From<clipgrasp_pipeline::PipelineError> for RosError {
    fn from(e: clipgrasp_pipeline::PipelineError) -> Self {
        RosError::Pipeline(Box::new(e))
    }
}

/// Topics and limits of [`capture`].
#[derive(Clone, Debug)]
pub struct CaptureOptions {
    pub ros: RosOptions,
    /// `sensor_msgs/Image` topic (rgb8, bgr8, rgba8, bgra8 or mono8).
    pub image_topic: String,
    /// `sensor_msgs/CameraInfo` topic of the same camera.
    pub info_topic: String,
    /// `sensor_msgs/JointState` topic with `panda_joint1..7`.
    pub joint_topic: String,
    /// Stop after this many seconds (0: no limit).
    pub duration_s: f64,
    /// Stop when no image or joint state came for this long after the first image (0: never).
    pub idle_s: f64,
    /// How long (wall clock) an image waits for the joint states after its stamp.
    pub wait_for_joints_s: f64,
    /// Fail when no joint state arrived this long after the first image.
    pub joint_timeout_s: f64,
}

impl Default for CaptureOptions {
    fn default() -> Self {
        Self {
            ros: RosOptions {
                name: "clipgrasp_capture".into(),
                ..RosOptions::default()
            },
            image_topic: "/camera/color/image_raw".into(),
            info_topic: "/camera/color/camera_info".into(),
            joint_topic: "/joint_states".into(),
            duration_s: 0.0,
            idle_s: 5.0,
            wait_for_joints_s: 1.0,
            joint_timeout_s: 5.0,
        }
    }
}

/// How [`simulate_wrist_camera`] publishes.
#[derive(Clone, Debug)]
pub struct SimCameraOptions {
    pub ros: RosOptions,
    pub image_topic: String,
    pub info_topic: String,
    pub joint_topic: String,
    /// Images per second of trajectory time.
    pub image_rate_hz: f64,
    /// Joint states per second of trajectory time.
    pub joint_rate_hz: f64,
    /// Each image is stamped this much later than the moment it shows (a clock offset).
    pub image_offset_s: f64,
    /// Uniform noise on every published joint position (radians, half width).
    pub joint_noise_rad: f64,
    /// Trajectory time per wall-clock second.
    pub speed: f64,
    /// Seed of the joint noise.
    pub seed: u64,
    /// Give up when the three topics have no subscriber after this long.
    pub wait_subscribers_s: f64,
}

impl Default for SimCameraOptions {
    fn default() -> Self {
        let c = CaptureOptions::default();
        Self {
            ros: RosOptions {
                name: "clipgrasp_sim_camera".into(),
                ..RosOptions::default()
            },
            image_topic: c.image_topic,
            info_topic: c.info_topic,
            joint_topic: c.joint_topic,
            image_rate_hz: 5.0,
            joint_rate_hz: 100.0,
            image_offset_s: 0.0,
            joint_noise_rad: 0.0,
            speed: 1.0,
            seed: 0,
            wait_subscribers_s: 30.0,
        }
    }
}

/// Records the wrist camera into `cap` until it is full, `duration_s` passed, the topics
/// went idle, or ROS shuts down; writes the dataset and returns its record.
pub fn capture(opts: &CaptureOptions, cap: Capture) -> Result<CaptureRecord, RosError> {
    opts.ros.check()?;
    #[cfg(feature = "ros")]
    {
        capture::capture(opts, cap)
    }
    #[cfg(not(feature = "ros"))]
    {
        let _ = cap;
        Err(RosError::NotBuilt)
    }
}

/// Publishes a simulated wrist camera along `trajectory` (`(time s, joints)`, time
/// increasing): joint states, and at each image time the view `render(q)` gives. Returns
/// each image's stamp with the true joints it shows.
pub fn simulate_wrist_camera(
    opts: &SimCameraOptions,
    trajectory: &[(f64, Joints)],
    render: &dyn Fn(&Joints) -> (Camera, Vec<u8>),
) -> Result<Vec<(f64, Joints)>, RosError> {
    opts.ros.check()?;
    if !(opts.image_rate_hz > 0.0 && opts.joint_rate_hz > 0.0 && opts.speed > 0.0) {
        return Err(RosError::Ros(format!(
            "image rate {} Hz, joint rate {} Hz and speed {} must be positive",
            opts.image_rate_hz, opts.joint_rate_hz, opts.speed
        )));
    }
    #[cfg(feature = "ros")]
    {
        capture::simulate(opts, trajectory, render)
    }
    #[cfg(not(feature = "ros"))]
    {
        let _ = (trajectory, render);
        Err(RosError::NotBuilt)
    }
}

/// Serves `service` over ROS until shut down (or `max_queries` answers); returns the number
/// of queries answered.
pub fn serve(opts: &RosOptions, service: &Service) -> Result<usize, RosError> {
    opts.check()?;
    serve_ros(opts, service)
}

#[cfg(not(feature = "ros"))]
fn serve_ros(_opts: &RosOptions, _service: &Service) -> Result<usize, RosError> {
    Err(RosError::NotBuilt)
}

#[cfg(feature = "ros")]
fn serve_ros(opts: &RosOptions, service: &Service) -> Result<usize, RosError> {
    ros_node::serve(opts, service)
}

/// A client of a running node: publishes on `/clipgrasp/query`, reads `/clipgrasp/status`.
pub struct QueryClient {
    #[cfg(feature = "ros")]
    inner: ros_node::Client,
}

impl QueryClient {
    /// Joins the ROS master as node `opts.name` (retrying as [`serve`] does), and starts the
    /// client's watchdog: every second it asks the master (at most `opts.master_timeout_s`
    /// per call) whether it still knows the client, and registers it again after a master
    /// restart.
    pub fn connect(opts: &RosOptions) -> Result<QueryClient, RosError> {
        opts.check()?;
        #[cfg(feature = "ros")]
        {
            Ok(QueryClient {
                inner: ros_node::Client::connect(opts)?,
            })
        }
        #[cfg(not(feature = "ros"))]
        {
            Err(RosError::NotBuilt)
        }
    }

    /// Publishes `message` (plain text or the query JSON) and returns the node's next status
    /// line; an error when no node subscribes or none answers within `timeout`. Queries sent
    /// by other clients at the same moment may answer first: the status is the next one. It
    /// does not need the master: a node already connected answers while the master hangs.
    pub fn ask(&self, message: &str, timeout: std::time::Duration) -> Result<String, RosError> {
        #[cfg(feature = "ros")]
        {
            self.inner.ask(message, timeout)
        }
        #[cfg(not(feature = "ros"))]
        {
            let _ = (message, timeout);
            Err(RosError::NotBuilt)
        }
    }

    /// What the client's watchdog last saw of the master.
    pub fn master_health(&self) -> MasterHealth {
        #[cfg(feature = "ros")]
        {
            self.inner.health()
        }
        #[cfg(not(feature = "ros"))]
        {
            MasterHealth::Answering
        }
    }
}

#[cfg(feature = "ros")]
mod capture;
#[cfg(feature = "ros")]
mod ros_node;
