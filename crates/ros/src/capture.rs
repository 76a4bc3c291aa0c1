//! Capture over ROS1 (feature `ros`): `sensor_msgs/Image` + `CameraInfo` from the wrist
//! camera and `sensor_msgs/JointState` from the arm, fed to the transport-free
//! [`clipgrasp_pipeline::capture::Capture`] (pairing, blur and duplicate skips, writing); and
//! the simulated wrist camera that publishes the same three topics from rendered views along a
//! joint trajectory (tests, and trying a setup without a robot). Their registrations with the
//! master are bounded by the master timeout (`crate::ros_node::bounded`).

use std::collections::VecDeque;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use clipgrasp_grasp::panda::{Joints, DOF};
use clipgrasp_pipeline::capture::{
    camera_from_info, Camera, CameraImage, Capture, CaptureRecord, JointSample, Offer,
};
use rosrust_msg::{sensor_msgs, std_msgs};

use crate::ros_node::{bounded, Registered};
use crate::{CaptureOptions, RosError, SimCameraOptions};

enum Msg {
    Joints(JointSample),
    Image {
        stamp_s: f64,
        width: u32,
        height: u32,
        rgb: Result<Vec<u8>, String>,
    },
    Info(Result<Camera, clipgrasp_pipeline::PipelineError>),
}

fn stamp_s(t: &rosrust::Time) -> f64 {
    t.sec as f64 + t.nsec as f64 * 1e-9
}

/// The seven arm joints of a JointState: by name (`panda_joint1..7`, any order, other joints
/// ignored), or the first seven positions when the message has no names.
fn arm_joints(m: &sensor_msgs::JointState) -> Option<Joints> {
    let mut q = [0.0; DOF];
    if m.name.is_empty() {
        if m.position.len() < DOF {
            return None;
        }
        q.copy_from_slice(&m.position[..DOF]);
        return Some(q);
    }
    for (k, v) in q.iter_mut().enumerate() {
        let name = format!("panda_joint{}", k + 1);
        let i = m.name.iter().position(|n| *n == name)?;
        *v = *m.position.get(i)?;
    }
    Some(q)
}

/// RGB bytes of an Image (rgb8, bgr8, rgba8, bgra8, mono8), honouring its row `step`.
fn rgb_of(m: &sensor_msgs::Image) -> Result<Vec<u8>, String> {
    let channels = match m.encoding.as_str() {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" => 1,
        e => {
            return Err(format!(
                "image encoding {e:?} is not supported (rgb8, bgr8, rgba8, bgra8, mono8)"
            ))
        }
    };
    let (w, h, step) = (m.width as usize, m.height as usize, m.step as usize);
    if step < w * channels || m.data.len() < step * h {
        return Err(format!(
            "image {}x{} {} with step {} has {} bytes",
            w,
            h,
            m.encoding,
            step,
            m.data.len()
        ));
    }
    let bgr = m.encoding.starts_with("bgr");
    let mut out = Vec::with_capacity(w * h * 3);
    for row in 0..h {
        let r = &m.data[row * step..row * step + w * channels];
        for px in r.chunks_exact(channels) {
            match channels {
                1 => out.extend([px[0]; 3]),
                _ if bgr => out.extend([px[2], px[1], px[0]]),
                _ => out.extend([px[0], px[1], px[2]]),
            }
        }
    }
    Ok(out)
}

/// Records until `max_frames` kept, `duration_s` passed, or ROS shuts down.
pub(crate) fn capture(opts: &CaptureOptions, mut cap: Capture) -> Result<CaptureRecord, RosError> {
    let timeout = opts.ros.master_timeout()?;
    crate::ros_node::connect(&opts.ros)?;
    let ros = |e: rosrust::error::Error| RosError::Ros(e.to_string());
    let (tx, rx) = mpsc::channel::<Msg>();
    let t = tx.clone();
    let on_joints = move |m: sensor_msgs::JointState| {
        if let Some(q) = arm_joints(&m) {
            let _ = t.send(Msg::Joints(JointSample {
                stamp_s: stamp_s(&m.header.stamp),
                positions: q,
            }));
        }
    };
    let t = tx.clone();
    let on_info = move |m: sensor_msgs::CameraInfo| {
        let _ = t.send(Msg::Info(camera_from_info(
            m.width,
            m.height,
            &m.K,
            &m.distortion_model,
            &m.D,
        )));
    };
    let t = tx;
    let on_image = move |m: sensor_msgs::Image| {
        let _ = t.send(Msg::Image {
            stamp_s: stamp_s(&m.header.stamp),
            width: m.width,
            height: m.height,
            rgb: rgb_of(&m),
        });
    };
    let topics = [
        opts.joint_topic.clone(),
        opts.info_topic.clone(),
        opts.image_topic.clone(),
    ];
    // Registered with the master on a helper thread (at most the master timeout), and
    // unregistered the same way on every way out.
    let _subscribers = Registered::new(
        "unregistering the capture's subscribers",
        timeout,
        bounded("subscribing the capture's topics", timeout, move || {
            let [joints, info, image] = &topics;
            Ok((
                rosrust::subscribe(joints, 5000, on_joints).map_err(ros)?,
                rosrust::subscribe(info, 10, on_info).map_err(ros)?,
                rosrust::subscribe(image, 200, on_image).map_err(ros)?,
            ))
        })?,
    );
    tracing::info!(
        "capturing {} + {} with joints from {}",
        opts.image_topic,
        opts.info_topic,
        opts.joint_topic
    );

    let start = Instant::now();
    let mut info: Option<Result<Camera, clipgrasp_pipeline::PipelineError>> = None;
    let mut pending: VecDeque<(CameraImage, Instant)> = VecDeque::new();
    let mut first_image: Option<Instant> = None;
    let wait = Duration::from_secs_f64(opts.wait_for_joints_s);
    let mut last_message = Instant::now();
    let mut warned = false;
    let result = loop {
        if !rosrust::is_ok() || cap.full() {
            break Ok(());
        }
        if opts.duration_s > 0.0 && start.elapsed().as_secs_f64() >= opts.duration_s {
            break Ok(());
        }
        if opts.idle_s > 0.0
            && first_image.is_some()
            && last_message.elapsed().as_secs_f64() >= opts.idle_s
        {
            tracing::info!("no message for {:.1} s: stopping", opts.idle_s);
            break Ok(());
        }
        match rx.recv_timeout(Duration::from_millis(20)) {
            Ok(Msg::Joints(s)) => {
                last_message = Instant::now();
                cap.push_joints(s);
            }
            Ok(Msg::Info(i)) => info = Some(i),
            Ok(Msg::Image {
                stamp_s,
                width,
                height,
                rgb,
            }) => {
                last_message = Instant::now();
                first_image.get_or_insert_with(Instant::now);
                match (&info, rgb) {
                    (Some(Ok(cam)), Ok(rgb)) => {
                        if (cam.width, cam.height) != (width, height) {
                            tracing::warn!(
                                "skipped an image of {width}x{height}: CameraInfo says {}x{}",
                                cam.width,
                                cam.height
                            );
                        } else {
                            pending.push_back((
                                CameraImage {
                                    stamp_s,
                                    camera: *cam,
                                    rgb,
                                },
                                Instant::now(),
                            ));
                        }
                    }
                    (Some(Err(e)), _) => {
                        break Err(RosError::Ros(format!("{}: {e}", opts.info_topic)))
                    }
                    (None, _) => tracing::debug!("image before any CameraInfo: dropped"),
                    (_, Err(e)) => break Err(RosError::Ros(format!("{}: {e}", opts.image_topic))),
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break Ok(()),
        }
        // Offer what is pending, oldest first.
        while let Some((img, since)) = pending.front() {
            let offer = match cap.offer(img)? {
                Offer::Wait if since.elapsed() < wait => break,
                Offer::Wait => cap.give_up(img, opts.wait_for_joints_s),
                o => o,
            };
            match offer {
                Offer::Kept { index } => tracing::info!("frame {index} kept"),
                Offer::Skipped { reason } => tracing::info!("frame skipped: {reason}"),
                Offer::Wait => {}
            }
            pending.pop_front();
            if cap.full() {
                break;
            }
        }
        if let Some(t0) = first_image {
            if cap.joint_states() == 0 && t0.elapsed().as_secs_f64() >= opts.joint_timeout_s {
                break Err(RosError::Ros(format!(
                    "no sensor_msgs/JointState on {} within {:.0} s of the first image (is the robot's joint state publisher running?)",
                    opts.joint_topic, opts.joint_timeout_s
                )));
            }
        }
        if !warned && first_image.is_none() && start.elapsed().as_secs_f64() >= 10.0 {
            tracing::warn!(
                "no image yet on {} (CameraInfo on {}: {})",
                opts.image_topic,
                opts.info_topic,
                if info.is_some() {
                    "received"
                } else {
                    "none yet"
                }
            );
            warned = true;
        }
    };
    for (img, _) in pending.drain(..) {
        cap.give_up(&img, opts.wait_for_joints_s);
    }
    let record = cap.write_files()?;
    result.map(|()| record)
}

fn header(stamp_s: f64, seq: u32, frame: &str) -> std_msgs::Header {
    std_msgs::Header {
        seq,
        stamp: rosrust::Time::from_nanos((stamp_s * 1e9).round() as i64),
        frame_id: frame.into(),
    }
}

/// Publishes the simulated wrist camera: `render(q)` gives the view (intrinsics + RGB bytes)
/// at joints `q`; the joint states at `joint_rate_hz` along `trajectory` (time, joints), with
/// each image stamped `image_offset_s` later than the moment it shows. Returns each published
/// image's stamp (as the receiver reads it) with the true joints it was rendered at.
pub(crate) fn simulate(
    opts: &SimCameraOptions,
    trajectory: &[(f64, Joints)],
    render: &dyn Fn(&Joints) -> (Camera, Vec<u8>),
) -> Result<Vec<(f64, Joints)>, RosError> {
    let timeout = opts.ros.master_timeout()?;
    crate::ros_node::connect(&opts.ros)?;
    let ros = |e: rosrust::error::Error| RosError::Ros(e.to_string());
    let topics = [
        opts.joint_topic.clone(),
        opts.image_topic.clone(),
        opts.info_topic.clone(),
    ];
    let publishers = Registered::new(
        "unregistering the simulated camera's publishers",
        timeout,
        bounded(
            "advertising the simulated camera's topics",
            timeout,
            move || {
                let [joints, image, info] = &topics;
                Ok((
                    rosrust::publish::<sensor_msgs::JointState>(joints, 1000).map_err(ros)?,
                    rosrust::publish::<sensor_msgs::Image>(image, 100).map_err(ros)?,
                    rosrust::publish::<sensor_msgs::CameraInfo>(info, 100).map_err(ros)?,
                ))
            },
        )?,
    );
    let (joints, image, info) = &*publishers;
    // Wait for the capture to subscribe to the camera (its joint subscription is not
    // required: a capture listening elsewhere must fail on its own).
    let deadline = Instant::now() + Duration::from_secs_f64(opts.wait_subscribers_s);
    while image.subscriber_count() == 0 || info.subscriber_count() == 0 {
        if Instant::now() > deadline {
            return Err(RosError::Ros(format!(
                "nobody subscribed to {} and {} within {:.0} s",
                opts.image_topic, opts.info_topic, opts.wait_subscribers_s
            )));
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    std::thread::sleep(Duration::from_millis(300));
    let Some(&(t_end, _)) = trajectory.last() else {
        return Ok(Vec::new());
    };
    let at = |t: f64| -> Joints {
        let i = trajectory
            .partition_point(|p| p.0 <= t)
            .clamp(1, trajectory.len().max(2) - 1);
        if trajectory.len() == 1 {
            return trajectory[0].1;
        }
        let (a, b) = (&trajectory[i - 1], &trajectory[i]);
        let f = ((t - a.0) / (b.0 - a.0).max(1e-9)).clamp(0.0, 1.0);
        let mut q = [0.0; DOF];
        for k in 0..DOF {
            q[k] = a.1[k] + f * (b.1[k] - a.1[k]);
        }
        q
    };
    let t0 = rosrust::now();
    let base = stamp_s(&t0);
    let names: Vec<String> = (1..=DOF).map(|k| format!("panda_joint{k}")).collect();
    let send_joints = |t: f64, seq: u32, q: &Joints| {
        joints
            .send(sensor_msgs::JointState {
                header: header(base + t, seq, ""),
                name: names.clone(),
                position: q.to_vec(),
                velocity: vec![],
                effort: vec![],
            })
            .map_err(ros)
    };
    let dt_joint = 1.0 / opts.joint_rate_hz;
    let dt_image = 1.0 / opts.image_rate_hz;
    let (mut t_joint, mut t_image, mut seq) = (0.0f64, 0.0f64, 0u32);
    let mut published = Vec::new();
    let wall = Instant::now();
    let mut rng_state = opts
        .seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    let mut noise = || {
        // Uniform in [-1, 1] (LCG; reproducible).
        rng_state = rng_state
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((rng_state >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
    };
    // One joint state per tick, paced in wall time (a robot publishes steadily; rosrust's
    // subscriber drops messages that arrive in bursts of more than 8 per connection), and
    // each image at the first tick at or after its time.
    while t_joint <= t_end + 1e-9 {
        if !rosrust::is_ok() {
            break;
        }
        let mut q = at(t_joint);
        for v in q.iter_mut() {
            *v += opts.joint_noise_rad * noise();
        }
        send_joints(t_joint, seq, &q)?;
        seq += 1;
        if t_image <= t_joint + 1e-9 && t_image <= t_end {
            let q_true = at(t_image);
            let (cam, rgb) = render(&q_true);
            let h = header(base + t_image + opts.image_offset_s, seq, "wrist_camera");
            published.push((stamp_s(&h.stamp), q_true));
            let k = [
                cam.fx as f64,
                0.0,
                cam.cx as f64 - 0.5,
                0.0,
                cam.fy as f64,
                cam.cy as f64 - 0.5,
                0.0,
                0.0,
                1.0,
            ];
            info.send(sensor_msgs::CameraInfo {
                header: h.clone(),
                height: cam.height,
                width: cam.width,
                distortion_model: "plumb_bob".into(),
                D: vec![0.0; 5],
                K: k,
                R: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                P: [
                    k[0], 0.0, k[2], 0.0, 0.0, k[4], k[5], 0.0, 0.0, 0.0, 1.0, 0.0,
                ],
                ..Default::default()
            })
            .map_err(ros)?;
            image
                .send(sensor_msgs::Image {
                    header: h,
                    height: cam.height,
                    width: cam.width,
                    encoding: "rgb8".into(),
                    is_bigendian: 0,
                    step: cam.width * 3,
                    data: rgb,
                })
                .map_err(ros)?;
            seq += 1;
            t_image += dt_image;
        }
        t_joint += dt_joint;
        let ahead = t_joint / opts.speed - wall.elapsed().as_secs_f64();
        if ahead > 0.0 {
            std::thread::sleep(Duration::from_secs_f64(ahead));
        }
    }
    // Joint states past the last image so that it can be paired.
    for _ in 0..5 {
        std::thread::sleep(Duration::from_secs_f64(dt_joint / opts.speed));
        send_joints(t_joint, seq, &at(t_end))?;
        seq += 1;
        t_joint += dt_joint;
    }
    std::thread::sleep(Duration::from_millis(500));
    Ok(published)
}
