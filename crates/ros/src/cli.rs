//! The ROS front end's command line, as the `clipgrasp` binary mounts it (rerun's way: the
//! front-end crate owns its arguments; the binary dispatches):
//!
//! - `clipgrasp ros`: the ROS1 node over the pipeline's [`Service`]: text queries in on
//!   `/clipgrasp/query`, grasp pose, trajectory, markers and status out;
//! - `clipgrasp capture`: record a wrist camera posed by the arm's joint states into a dataset
//!   in the robot base frame ([`crate::capture`] over `clipgrasp_pipeline::capture`);
//! - `clipgrasp sim-camera`: the simulated wrist camera, a generated scene rendered along a
//!   `panda scan` trajectory and published on the same topics.
//!
//! Without the `ros` feature each says how to get it ([`RosError::NotBuilt`]).

use std::path::PathBuf;

use clap::Args;
use clipgrasp_grasp::{isometry_rows, HandEye};
use clipgrasp_pipeline::capture::{capture_config, Capture};
use clipgrasp_pipeline::planner::pick_config;
use clipgrasp_pipeline::service::{Queries, Service, ServiceOptions};
use clipgrasp_pipeline::PipelineError;

use crate::{CaptureOptions, RosError, RosOptions, SimCameraOptions};

/// The wrist camera's and the arm's topics (the same flags for `capture` and `sim-camera`).
#[derive(Args, Debug)]
pub struct Topics {
    /// sensor_msgs/Image topic.
    #[arg(long, default_value = "/camera/color/image_raw")]
    pub image_topic: String,
    /// sensor_msgs/CameraInfo topic.
    #[arg(long, default_value = "/camera/color/camera_info")]
    pub info_topic: String,
    /// sensor_msgs/JointState topic (panda_joint1..7).
    #[arg(long, default_value = "/joint_states")]
    pub joint_topic: String,
}

/// Arguments of `clipgrasp capture`.
#[derive(Args, Debug)]
pub struct CaptureArgs {
    /// Output dataset folder (images/, transforms.json in the base frame, capture.json).
    #[arg(long)]
    pub out: PathBuf,
    /// The hand-eye file (`flange_from_camera`; `clipgrasp panda hand-eye`).
    #[arg(long)]
    pub hand_eye: PathBuf,
    /// Capture settings (`CaptureConfig` JSON); the flags below override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub topics: Topics,
    /// Stop after this many kept frames (0: no limit).
    #[arg(long, default_value_t = 0)]
    pub frames: usize,
    /// Stop after this many seconds (0: no limit).
    #[arg(long, default_value_t = 0.0)]
    pub duration: f64,
    /// Stop when the topics are silent this long after the first image (0: never).
    #[arg(long, default_value_t = 5.0)]
    pub idle: f64,
    /// Added to image stamps before pairing with joint states (s).
    #[arg(long, allow_negative_numbers = true)]
    pub time_offset: Option<f64>,
    /// Largest gap to the joint states an image is interpolated between (s).
    #[arg(long)]
    pub max_joint_gap: Option<f64>,
    /// Scene box in the base frame, `X0 Y0 Z0 X1 Y1 Z1` (metres): the workspace the fields
    /// are trained in (default: a cube around where the cameras look).
    #[arg(long, num_args = 6, value_names = ["X0", "Y0", "Z0", "X1", "Y1", "Z1"], allow_negative_numbers = true)]
    pub scene_box: Option<Vec<f32>>,
    /// Fail when no joint state came this long after the first image (s).
    #[arg(long, default_value_t = 5.0)]
    pub joint_timeout: f64,
    /// ROS node name.
    #[arg(long, default_value = "clipgrasp_capture")]
    pub name: String,
    /// Give up when no ROS master answered for this many seconds (0: keep trying).
    #[arg(long, default_value_t = 0.0)]
    pub max_wait_s: f64,
}

/// Run `clipgrasp capture`.
pub fn run_capture(a: CaptureArgs) -> Result<(), RosError> {
    let hand_eye = HandEye::load(&a.hand_eye).map_err(PipelineError::from)?;
    let cfg = capture_config(
        a.config.as_deref(),
        a.time_offset,
        a.max_joint_gap,
        a.frames,
        a.scene_box.as_deref(),
    )?;
    let cap = Capture::new(&a.out, hand_eye, cfg)?;
    let opts = CaptureOptions {
        ros: RosOptions {
            name: a.name,
            max_wait_s: a.max_wait_s,
            ..RosOptions::default()
        },
        image_topic: a.topics.image_topic,
        info_topic: a.topics.info_topic,
        joint_topic: a.topics.joint_topic,
        duration_s: a.duration,
        idle_s: a.idle,
        joint_timeout_s: a.joint_timeout,
        ..CaptureOptions::default()
    };
    let r = crate::capture(&opts, cap).map_err(|cause| RosError::Into {
        what: format!("capture into {}", a.out.display()),
        cause: Box::new(cause),
    })?;
    for line in r.summary(&a.out) {
        println!("{line}");
    }
    Ok(())
}

/// Arguments of `clipgrasp sim-camera`.
#[derive(Args, Debug)]
pub struct SimCameraArgs {
    /// Seed of the generated scene (as `clipgrasp synth --seed`).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Objects on the table (as `clipgrasp synth --objects`).
    #[arg(long, default_value_t = 5)]
    pub objects: usize,
    /// Restrict to these classes, comma separated (as `clipgrasp synth --classes`).
    #[arg(long, value_delimiter = ',')]
    pub classes: Option<Vec<String>>,
    /// The scan plan to follow (`clipgrasp panda scan --out`).
    #[arg(long)]
    pub trajectory: PathBuf,
    /// The hand-eye file of the simulated camera.
    #[arg(long)]
    pub hand_eye: PathBuf,
    /// Image width and height (pixels).
    #[arg(long, default_value_t = 128)]
    pub size: u32,
    /// Horizontal field of view (degrees).
    #[arg(long, default_value_t = 60.0)]
    pub fov: f32,
    /// Images per second of trajectory time.
    #[arg(long, default_value_t = 5.0)]
    pub rate: f64,
    /// Joint states per second.
    #[arg(long, default_value_t = 100.0)]
    pub joint_rate: f64,
    /// Stamp images this much later than the moment they show (s).
    #[arg(long, default_value_t = 0.0, allow_negative_numbers = true)]
    pub image_offset: f64,
    /// Uniform joint noise (radians, half width).
    #[arg(long, default_value_t = 0.0)]
    pub joint_noise: f64,
    /// Trajectory seconds per wall-clock second.
    #[arg(long, default_value_t = 1.0)]
    pub speed: f64,
    /// Write the true pose of every published image here (JSON).
    #[arg(long)]
    pub truth_out: Option<PathBuf>,
    #[command(flatten)]
    pub topics: Topics,
    /// Give up when no ROS master answered for this many seconds (0: keep trying).
    #[arg(long, default_value_t = 0.0)]
    pub max_wait_s: f64,
}

/// Run `clipgrasp sim-camera`.
pub fn run_sim_camera(a: SimCameraArgs) -> Result<(), RosError> {
    let hand_eye = HandEye::load(&a.hand_eye).map_err(PipelineError::from)?;
    let trajectory = clipgrasp_pipeline::panda::scan_trajectory(&a.trajectory)?;
    let synth = clipgrasp_pipeline::scene::SimScene::generate(
        a.seed,
        a.objects,
        a.classes.clone(),
        a.size,
        a.fov,
    )?;
    let opts = SimCameraOptions {
        ros: RosOptions {
            name: "clipgrasp_sim_camera".into(),
            max_wait_s: a.max_wait_s,
            ..RosOptions::default()
        },
        image_topic: a.topics.image_topic,
        info_topic: a.topics.info_topic,
        joint_topic: a.topics.joint_topic,
        image_rate_hz: a.rate,
        joint_rate_hz: a.joint_rate,
        image_offset_s: a.image_offset,
        joint_noise_rad: a.joint_noise,
        speed: a.speed,
        seed: a.seed,
        ..SimCameraOptions::default()
    };
    let render = |q: &[f64; 7]| synth.render_base_camera(&hand_eye.base_from_camera(q));
    let published = crate::simulate_wrist_camera(&opts, &trajectory, &render)?;
    if let Some(p) = &a.truth_out {
        let list: Vec<serde_json::Value> = published
            .iter()
            .map(|(stamp, q)| {
                serde_json::json!({
                    "stamp_s": stamp,
                    "joints": q,
                    "base_from_camera": isometry_rows(&hand_eye.base_from_camera(q)),
                })
            })
            .collect();
        clipgrasp_core::write_json_atomic(p, &list).map_err(PipelineError::from)?;
    }
    println!(
        "published {} images along {:.1} s of trajectory (scene seed {})",
        published.len(),
        trajectory.last().map_or(0.0, |t| t.0),
        a.seed
    );
    Ok(())
}

/// `clipgrasp ros ...`
#[derive(Args, Debug)]
pub struct RosArgs {
    /// Radiance-field run folder: its σ1 is the scene geometry.
    #[arg(long)]
    run: Option<PathBuf>,
    /// Scene geometry with object `names` (world frame): the ground-truth grounding stand-in
    /// when the run has no feature field, and the geometry when no --run is given.
    #[arg(long)]
    scene_geometry: Option<PathBuf>,
    /// Calibration with `world_from_base` (and optional `world_from_nerf`, `table_height`);
    /// with --run it defaults to the `scene.json` beside the run's training data.
    #[arg(long)]
    calib: Option<PathBuf>,
    /// Planner settings (`PickConfig` JSON).
    #[arg(long)]
    config: Option<PathBuf>,
    /// ROS node name.
    #[arg(long, default_value = "clipgrasp")]
    name: String,
    /// Seconds between attempts to reach the ROS master.
    #[arg(long, default_value_t = 1.0)]
    retry_s: f64,
    /// Give up when no master answered for this many seconds (0: keep trying).
    #[arg(long, default_value_t = 0.0)]
    max_wait_s: f64,
    /// Exit after answering this many queries (0: serve until shut down).
    #[arg(long, default_value_t = 0)]
    max_queries: usize,
}

/// Run `clipgrasp ros`: everything a query needs is loaded before the node comes up.
pub fn run_ros(a: RosArgs) -> Result<(), RosError> {
    let ros = RosOptions {
        name: a.name,
        retry_s: a.retry_s,
        max_wait_s: a.max_wait_s,
        max_queries: a.max_queries,
        ..RosOptions::default()
    };
    let service = Service::open(&ServiceOptions {
        pick: pick_config(a.config.as_deref())?,
        run: a.run,
        scene_geometry: a.scene_geometry,
        calib: a.calib,
        queries: Queries::Required,
        ..ServiceOptions::default()
    })?;
    service.planner()?;
    crate::serve(&ros, &service)?;
    Ok(())
}
