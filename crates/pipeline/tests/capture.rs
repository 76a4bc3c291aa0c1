//! The capture core without ROS: joint-state pairing (hand-computed interpolation, the gap
//! bound, waiting, giving up), blur and near-duplicate skips with their reasons, the written
//! dataset posed by FK x hand-eye, CameraInfo intrinsics.

use clipgrasp_core::Camera;
use clipgrasp_data::load_transforms;
use clipgrasp_grasp::nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use clipgrasp_grasp::HandEye;
use clipgrasp_pipeline::capture::{
    camera_from_info, sharpness, CameraImage, Capture, CaptureConfig, JointSample, Offer,
};

const READY: [f64; 7] = [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785];

fn hand_eye() -> HandEye {
    HandEye::new(Isometry3::from_parts(
        Translation3::new(0.05, 0.0, 0.04),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.3),
    ))
}

fn intrinsics() -> Camera {
    camera_from_info(
        32,
        24,
        &[30.0, 0.0, 15.5, 0.0, 30.0, 11.5, 0.0, 0.0, 1.0],
        "plumb_bob",
        &[],
    )
    .expect("camera")
}

/// A checkerboard of 4 px squares: sharp.
fn checker() -> Vec<u8> {
    let mut v = Vec::with_capacity(32 * 24 * 3);
    for y in 0..24 {
        for x in 0..32 {
            let on = ((x / 4) + (y / 4)) % 2 == 0;
            v.extend([if on { 230 } else { 20 }; 3]);
        }
    }
    v
}

/// The checkerboard averaged over 7x7 boxes: blurred.
fn blurred() -> Vec<u8> {
    let c = checker();
    let mut v = vec![0u8; c.len()];
    for y in 0..24i32 {
        for x in 0..32i32 {
            let (mut s, mut n) = (0u32, 0u32);
            for dy in -3..=3 {
                for dx in -3..=3 {
                    let (xx, yy) = (x + dx, y + dy);
                    if (0..32).contains(&xx) && (0..24).contains(&yy) {
                        s += c[((yy * 32 + xx) * 3) as usize] as u32;
                        n += 1;
                    }
                }
            }
            let g = (s / n) as u8;
            let i = ((y * 32 + x) * 3) as usize;
            v[i..i + 3].copy_from_slice(&[g; 3]);
        }
    }
    v
}

fn image(stamp_s: f64, rgb: Vec<u8>) -> CameraImage {
    CameraImage {
        stamp_s,
        camera: intrinsics(),
        rgb,
    }
}

fn joints(stamp_s: f64, j1: f64) -> JointSample {
    let mut q = READY;
    q[0] = j1;
    JointSample {
        stamp_s,
        positions: q,
    }
}

#[test]
fn pairing_interpolates_within_the_gap_and_says_why_not() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut c = Capture::new(dir.path(), hand_eye(), CaptureConfig::default()).expect("new");
    c.push_joints(joints(1.04, 0.4));
    c.push_joints(joints(1.00, 0.0)); // out of order on purpose
    c.push_joints(joints(1.50, 0.4));
    // 1.01 lies a quarter of the way from 1.00 to 1.04: joint 1 = 0.1, the others as READY.
    let q = c.joints_at(1.01).expect("paired");
    assert!((q[0] - 0.1).abs() < 1e-12, "{q:?}");
    assert!((q[3] - READY[3]).abs() < 1e-12);
    // 1.2: 160 ms after 1.04, 300 ms before 1.5: beyond the 50 ms bound.
    let e = c.joints_at(1.2).expect_err("gap").expect("a reason");
    assert!(e.contains("160 ms before and 300 ms after"), "{e}");
    // Before the first state: skipped; after the last: wait.
    let e = c.joints_at(0.9).expect_err("early").expect("a reason");
    assert!(e.contains("100 ms older than the first joint state"), "{e}");
    assert_eq!(c.joints_at(1.6), Err(None));
    // The offer of an image after the last state waits, then gives up with a reason.
    let late = image(1.6, checker());
    assert_eq!(c.offer(&late).expect("offer"), Offer::Wait);
    match c.give_up(&late, 0.5) {
        Offer::Skipped { reason } => {
            assert!(
                reason.contains("within 0.5 s (the last is 100 ms before it)"),
                "{reason}"
            )
        }
        o => panic!("{o:?}"),
    }
    // A time offset moves the image onto the joint states.
    let dir2 = tempfile::tempdir().expect("tmp");
    let cfg = CaptureConfig {
        time_offset_s: -0.59,
        ..Default::default()
    };
    let mut c = Capture::new(dir2.path(), hand_eye(), cfg).expect("new");
    c.push_joints(joints(1.00, 0.0));
    c.push_joints(joints(1.04, 0.4));
    assert_eq!(
        c.offer(&image(1.6, checker())).expect("offer"),
        Offer::Kept { index: 0 }
    );
}

#[test]
fn kept_frames_are_posed_by_fk_and_hand_eye_and_skips_have_reasons() {
    let dir = tempfile::tempdir().expect("tmp");
    let mut c = Capture::new(dir.path(), hand_eye(), CaptureConfig::default()).expect("new");
    for k in 0..=40 {
        c.push_joints(joints(k as f64 * 0.025, k as f64 * 0.02));
    }
    assert_eq!(
        c.offer(&image(0.1, checker())).expect("offer"),
        Offer::Kept { index: 0 }
    );
    // The same place again: a near-duplicate.
    match c.offer(&image(0.1, checker())).expect("offer") {
        Offer::Skipped { reason } => {
            assert!(reason.contains("near-duplicate of frame 0"), "{reason}")
        }
        o => panic!("{o:?}"),
    }
    // Elsewhere but blurred.
    match c.offer(&image(0.5, blurred())).expect("offer") {
        Offer::Skipped { reason } => assert!(reason.starts_with("blurred"), "{reason}"),
        o => panic!("{o:?}"),
    }
    assert_eq!(
        c.offer(&image(0.9, checker())).expect("offer"),
        Offer::Kept { index: 1 }
    );
    // A buffer of the wrong size.
    match c.offer(&image(0.7, vec![0; 10])).expect("offer") {
        Offer::Skipped { reason } => assert!(
            reason.contains("does not match its size 32x24x3"),
            "{reason}"
        ),
        o => panic!("{o:?}"),
    }
    assert!(sharpness(32, 24, &checker()) > 10.0 * sharpness(32, 24, &blurred()));

    let record = c.write_files().expect("final write");
    assert_eq!((record.frames_kept, record.frames_offered), (2, 5));
    // The dataset on disk: two frames, posed as FK(q(t)) * flange_from_camera.
    let ds = load_transforms(&dir.path().join("transforms.json")).expect("load");
    assert_eq!(ds.frames.len(), 2);
    for (f, (t, j1)) in ds.frames.iter().zip([(0.1, 0.08), (0.9, 0.72)]) {
        let mut q = READY;
        q[0] = j1;
        let want = hand_eye().base_from_camera(&q);
        let got = f.camera.origin();
        let w = want.translation.vector;
        let err = ((got.x as f64 - w.x).powi(2)
            + (got.y as f64 - w.y).powi(2)
            + (got.z as f64 - w.z).powi(2))
        .sqrt();
        assert!(err < 1e-5, "frame at {t}: {got} vs {w:?}");
        assert_eq!(
            (f.camera.cx, f.camera.cy),
            (16.0, 12.0),
            "ROS K centre + 0.5"
        );
        assert!(f.image_path.is_file());
    }
    let rec: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("capture.json")).expect("read"))
            .expect("json");
    assert_eq!(rec["frames_kept"], 2);
    assert_eq!(rec["skipped"].as_array().map(Vec::len), Some(3));
    assert!(dir.path().join("calibration.json").is_file());
    // A second capture into the same folder is refused.
    let e = Capture::new(dir.path(), hand_eye(), CaptureConfig::default())
        .err()
        .expect("refused")
        .to_string();
    assert!(e.contains("already holds a capture"), "{e}");
}

#[test]
fn camera_info_intrinsics_and_their_errors() {
    let k = [500.0, 0.0, 319.5, 0.0, 501.0, 239.5, 0.0, 0.0, 1.0];
    let c = camera_from_info(640, 480, &k, "plumb_bob", &[0.1, -0.05, 0.001, 0.002, 0.0])
        .expect("camera");
    assert_eq!((c.fx, c.fy, c.cx, c.cy), (500.0, 501.0, 320.0, 240.0));
    assert_eq!(c.distortion.map(|d| d.k2), Some(-0.05));
    let e = camera_from_info(640, 480, &k, "equidistant", &[])
        .expect_err("fisheye")
        .to_string();
    assert!(e.contains("\"equidistant\" is not supported"), "{e}");
    let e = camera_from_info(640, 480, &k, "plumb_bob", &[0.0, 0.0, 0.0, 0.0, 0.3])
        .expect_err("k3")
        .to_string();
    assert!(e.contains("only k1 k2 p1 p2"), "{e}");
    let e = camera_from_info(640, 480, &[0.0; 9], "plumb_bob", &[])
        .expect_err("K")
        .to_string();
    assert!(e.contains("no positive focal length"), "{e}");
}
