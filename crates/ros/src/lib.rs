//! clipgrasp-ros: the ROS1 node (rosrust) that answers text queries with a grasp, over
//! [`clipgrasp_pipeline::node::Node`] (which does the grounding and planning).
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
//! [`QueryClient`] is the other side: it publishes query messages to a running node and waits
//! for its status line (the web viewer's "send to robot").
//!
//! The node itself is built only with the feature `ros` (needs `ROSRUST_MSG_PATH`, see
//! `.ci/ros-setup.sh`); without it, [`serve`] says how to get it.

use clipgrasp_pipeline::node::Node;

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
}

impl Default for RosOptions {
    fn default() -> Self {
        Self {
            name: "clipgrasp".into(),
            retry_s: 1.0,
            max_wait_s: 0.0,
            max_queries: 0,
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
    #[error("no ROS master at {master} after {waited_s:.0} s: {cause}")]
    NoMaster {
        master: String,
        waited_s: f64,
        cause: String,
    },
    #[error("ROS: {0}")]
    Ros(String),
}

/// Serves `node` over ROS until shut down (or `max_queries` answers); returns the number of
/// queries answered.
pub fn serve(opts: &RosOptions, node: &Node) -> Result<usize, RosError> {
    if !(opts.retry_s.is_finite() && opts.retry_s > 0.0) {
        return Err(RosError::Retry(opts.retry_s));
    }
    serve_ros(opts, node)
}

#[cfg(not(feature = "ros"))]
fn serve_ros(_opts: &RosOptions, _node: &Node) -> Result<usize, RosError> {
    Err(RosError::NotBuilt)
}

#[cfg(feature = "ros")]
fn serve_ros(opts: &RosOptions, node: &Node) -> Result<usize, RosError> {
    ros_node::serve(opts, node)
}

/// A client of a running node: publishes on `/clipgrasp/query`, reads `/clipgrasp/status`.
pub struct QueryClient {
    #[cfg(feature = "ros")]
    inner: ros_node::Client,
}

impl QueryClient {
    /// Joins the ROS master as node `opts.name` (retrying as [`serve`] does).
    pub fn connect(opts: &RosOptions) -> Result<QueryClient, RosError> {
        if !(opts.retry_s.is_finite() && opts.retry_s > 0.0) {
            return Err(RosError::Retry(opts.retry_s));
        }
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
    /// by other clients at the same moment may answer first: the status is the next one.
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
}

#[cfg(feature = "ros")]
mod ros_node;
