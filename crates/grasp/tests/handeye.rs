//! Hand-eye file and `AX = XB` solver: a hand-computed case, a known transform recovered from
//! noisy random poses, degenerate input, the file's round trip and its errors.

use std::f64::consts::FRAC_PI_2;
use std::path::Path;

use clipgrasp_grasp::nalgebra::{
    Isometry3, Matrix4, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use clipgrasp_grasp::panda::{self, EndFrame, Joints, DOF};
use clipgrasp_grasp::{load_pairs, solve_hand_eye, GraspError, HandEye, HandEyePair};

fn iso(rows: [[f64; 4]; 4]) -> Isometry3<f64> {
    let m = Matrix4::from_fn(|r, c| rows[r][c]);
    let r = Rotation3::from_matrix(&m.fixed_view::<3, 3>(0, 0).into_owned());
    Isometry3::from_parts(
        Translation3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]),
        UnitQuaternion::from_rotation_matrix(&r),
    )
}

fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    (
        a.rotation.angle_to(&b.rotation).to_degrees(),
        (a.translation.vector - b.translation.vector).norm(),
    )
}

/// Small deterministic generator (SplitMix64).
struct Rng(u64);
impl Rng {
    fn f(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn unit(&mut self) -> Vector3<f64> {
        loop {
            let v = Vector3::new(self.f() - 0.5, self.f() - 0.5, self.f() - 0.5);
            if v.norm() > 0.05 && v.norm() <= 0.5 {
                return v.normalize();
            }
        }
    }
}

#[test]
fn hand_computed_case_is_solved_exactly() {
    // X = flange_from_camera: 90 deg about z, then (0.1, 0, 0.05). The board sits at
    // base (0.5, 0, 0), unrotated. Poses: A0 = I, A1 = RotX(90 deg), A2 = RotY(90 deg). By hand,
    // B_i = base_from_target^-1 A_i X:
    //   B0 = [Rz | (-0.4, 0, 0.05)]
    //   B1 = [Rx Rz | Rx t - (0.5, 0, 0)] = rows (0 -1 0 -0.4) (0 0 -1 -0.05) (1 0 0 0)
    //   B2 = [Ry Rz | Ry t - (0.5, 0, 0)] = rows (0 0 1 -0.45) (1 0 0 0) (0 1 0 -0.1)
    let last = [0.0, 0.0, 0.0, 1.0];
    let a = [
        [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
            last,
        ],
        [
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, -1.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            last,
        ],
        [
            [0.0, 0.0, 1.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [-1.0, 0.0, 0.0, 0.0],
            last,
        ],
    ];
    let b = [
        [
            [0.0, -1.0, 0.0, -0.4],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.05],
            last,
        ],
        [
            [0.0, -1.0, 0.0, -0.4],
            [0.0, 0.0, -1.0, -0.05],
            [1.0, 0.0, 0.0, 0.0],
            last,
        ],
        [
            [0.0, 0.0, 1.0, -0.45],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, -0.1],
            last,
        ],
    ];
    // The same pairs through the pairs file (matrix and bare-rows forms).
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("pairs.json");
    let list: Vec<serde_json::Value> = (0..3)
        .map(|i| serde_json::json!({"base_from_flange": {"matrix": a[i]}, "target_from_camera": b[i]}))
        .collect();
    std::fs::write(&path, serde_json::to_string(&list).expect("json")).expect("write");
    let pairs = load_pairs(&path).expect("pairs");
    for (i, p) in pairs.iter().enumerate() {
        assert!(close(&p.base_from_flange, &iso(a[i])).0 < 1e-9);
        assert!(close(&p.target_from_camera, &iso(b[i])).1 < 1e-12);
    }
    let s = solve_hand_eye(&pairs).expect("solvable");
    let x = Isometry3::from_parts(
        Translation3::new(0.1, 0.0, 0.05),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), FRAC_PI_2),
    );
    let (dr, dt) = close(&s.flange_from_camera, &x);
    assert!(dr < 1e-9 && dt < 1e-12, "{dr} deg {dt} m");
    let (dr, dt) = close(&s.base_from_target, &Isometry3::translation(0.5, 0.0, 0.0));
    assert!(dr < 1e-9 && dt < 1e-12, "{dr} deg {dt} m");
    assert_eq!((s.residuals.poses, s.residuals.motions), (3, 3));
    assert!(s.residuals.rotation_max_deg < 1e-9 && s.residuals.translation_max_m < 1e-12);
    // Axes x, y and the composite: far from one axis.
    assert!(
        s.residuals.axis_spread_deg > 45.0,
        "{}",
        s.residuals.axis_spread_deg
    );
}

fn noisy_pairs(x: &Isometry3<f64>, rng: &mut Rng, n: usize, deg: f64, m: f64) -> Vec<HandEyePair> {
    let base_from_target = Isometry3::from_parts(
        Translation3::new(0.55, -0.1, 0.0),
        UnitQuaternion::from_euler_angles(0.0, 0.0, 0.4),
    );
    (0..n)
        .map(|_| {
            let q: Joints = std::array::from_fn(|i| {
                (panda::Q_READY[i] + (rng.f() - 0.5) * 1.0).clamp(panda::Q_MIN[i], panda::Q_MAX[i])
            });
            let a = panda::fk(&q, EndFrame::Flange);
            let b = base_from_target.inverse() * a * x;
            let noise = Isometry3::from_parts(
                Translation3::from(rng.unit() * m),
                UnitQuaternion::from_scaled_axis(rng.unit() * deg.to_radians()),
            );
            HandEyePair {
                base_from_flange: a,
                target_from_camera: b * noise,
            }
        })
        .collect()
}

#[test]
fn known_transform_is_recovered_from_noisy_random_poses() {
    // A wrist camera 6 cm off the flange axis, looking along the flange's +z.
    let x = Isometry3::from_parts(
        Translation3::new(0.06, -0.02, 0.035),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, -0.3),
    );
    let mut rng = Rng(7);
    let mut worst = (0.0f64, 0.0f64);
    // Ten poses each, noise of 0.1 deg and 0.5 mm on every board pose, 20 trials.
    for trial in 0..20 {
        let pairs = noisy_pairs(&x, &mut rng, 10, 0.1, 0.0005);
        let s = solve_hand_eye(&pairs).expect("solvable");
        let (dr, dt) = close(&s.flange_from_camera, &x);
        worst = (worst.0.max(dr), worst.1.max(dt));
        if trial == 0 {
            eprintln!("trial 0 residuals: {:?}", s.residuals);
        }
        assert!(s.residuals.rotation_rms_deg < 0.5 && s.residuals.translation_rms_m < 0.005);
    }
    eprintln!(
        "worst over 20 trials: rotation {:.4} deg, translation {:.2} mm",
        worst.0,
        worst.1 * 1e3
    );
    assert!(worst.0 < 0.2 && worst.1 < 0.003, "{worst:?}");
    // Without noise: exact.
    let s = solve_hand_eye(&noisy_pairs(&x, &mut rng, 10, 0.0, 0.0)).expect("solvable");
    let (dr, dt) = close(&s.flange_from_camera, &x);
    assert!(dr < 1e-8 && dt < 1e-9, "{dr} {dt}");
}

#[test]
fn degenerate_input_is_rejected() {
    let x = Isometry3::from_parts(
        Translation3::new(0.05, 0.0, 0.03),
        UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
    );
    let t = Isometry3::translation(0.5, 0.0, 0.0);
    let pair = |a: Isometry3<f64>| HandEyePair {
        base_from_flange: a,
        target_from_camera: t.inverse() * a * x,
    };
    // Two poses.
    let two = vec![
        pair(Isometry3::identity()),
        pair(Isometry3::rotation(Vector3::x())),
    ];
    assert!(matches!(
        solve_hand_eye(&two),
        Err(GraspError::TooFewPoses { poses: 2, .. })
    ));
    // Rotations about one axis only (the base z axis: joint 1 alone), translations varied.
    let one_axis: Vec<HandEyePair> = (0..6)
        .map(|i| {
            let mut q = panda::Q_READY;
            q[0] = -0.6 + 0.25 * i as f64;
            pair(panda::fk(&q, EndFrame::Flange))
        })
        .collect();
    let e = solve_hand_eye(&one_axis).expect_err("one axis");
    assert!(
        matches!(e, GraspError::Degenerate { spread_deg, .. } if spread_deg < 1.0),
        "{e:?}"
    );
    assert!(e.to_string().contains("not observable"), "{e}");
    // Pure translations.
    let still: Vec<HandEyePair> = (0..4)
        .map(|i| pair(Isometry3::translation(0.1 * i as f64, 0.0, 0.5)))
        .collect();
    assert!(matches!(
        solve_hand_eye(&still),
        Err(GraspError::Degenerate { largest_deg, .. }) if largest_deg < 1e-9
    ));
}

fn write(dir: &Path, name: &str, text: &str) -> std::path::PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

#[test]
fn file_round_trip_and_bad_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let x = Isometry3::from_parts(
        Translation3::new(0.06, -0.02, 0.035),
        UnitQuaternion::from_euler_angles(3.0, 0.1, -0.3),
    );
    let mut rng = Rng(3);
    let solved = solve_hand_eye(&noisy_pairs(&x, &mut rng, 6, 0.1, 0.0005)).expect("solve");
    let he = HandEye {
        flange_from_camera: solved.flange_from_camera,
        residuals: Some(solved.residuals),
    };
    let path = dir.path().join("hand_eye.json");
    he.save(&path).expect("save");
    assert!(!dir.path().join("hand_eye.json.tmp").exists());
    let back = HandEye::load(&path).expect("load");
    let (dr, dt) = close(&back.flange_from_camera, &he.flange_from_camera);
    assert!(dr < 1e-9 && dt < 1e-15, "{dr} {dt}");
    assert_eq!(back.residuals, he.residuals);
    let text = std::fs::read_to_string(&path).expect("read");
    assert!(text.contains("\"camera_convention\": \"opengl\""), "{text}");

    // The other accepted forms.
    for form in [
        r#"{"flange_from_camera": {"matrix": [[1,0,0,0.05],[0,-1,0,0],[0,0,-1,0.03],[0,0,0,1]]}}"#,
        r#"{"flange_from_camera": [[1,0,0,0.05],[0,-1,0,0],[0,0,-1,0.03],[0,0,0,1]]}"#,
        r#"{"flange_from_camera": {"rotation_xyzw": [1,0,0,0], "translation": [0.05,0,0.03]}}"#,
    ] {
        let p = write(dir.path(), "form.json", form);
        let h = HandEye::load(&p).expect(form);
        let (dr, dt) = close(
            &h.flange_from_camera,
            &Isometry3::from_parts(
                Translation3::new(0.05, 0.0, 0.03),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            ),
        );
        assert!(dr < 1e-9 && dt < 1e-12, "{form}");
        assert_eq!(h.residuals, None);
    }

    // Errors: each names the file, the key, and reads once.
    let once = |e: &GraspError, p: &Path, key: &str| {
        let msg = e.to_string();
        assert_eq!(msg.matches(&p.display().to_string()).count(), 1, "{msg}");
        if !key.is_empty() {
            assert_eq!(msg.matches(key).count(), 1, "{msg}");
        }
        assert!(std::error::Error::source(e).is_none(), "{msg}");
        msg
    };
    let p = write(dir.path(), "not.json", "flange_from_camera = 1");
    let e = HandEye::load(&p).expect_err("not JSON");
    assert!(matches!(e, GraspError::HandEyeJson { .. }), "{e:?}");
    once(&e, &p, "");
    let p = write(
        dir.path(),
        "missing.json",
        r#"{"world_from_base": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#,
    );
    let e = HandEye::load(&p).expect_err("missing");
    assert!(
        matches!(&e, GraspError::HandEyeMissing { key, .. } if key == "flange_from_camera"),
        "{e:?}"
    );
    once(&e, &p, "flange_from_camera");
    let p = write(
        dir.path(),
        "scaled.json",
        r#"{"flange_from_camera": {"scale": 2, "rotation_xyzw": [0,0,0,1], "translation": [0,0,0]}}"#,
    );
    let e = HandEye::load(&p).expect_err("scaled");
    assert!(
        matches!(&e, GraspError::HandEyeBad { key, .. } if key == "flange_from_camera"),
        "{e:?}"
    );
    assert!(once(&e, &p, "flange_from_camera").contains("rigid"));
    let p = write(
        dir.path(),
        "scaled_matrix.json",
        r#"{"flange_from_camera": [[1.001,0,0,0],[0,1.001,0,0],[0,0,1.001,0],[0,0,0,1]]}"#,
    );
    let e = HandEye::load(&p).expect_err("scaled matrix");
    assert!(
        matches!(&e, GraspError::HandEyeBad { .. }) && e.to_string().contains("rigid"),
        "{e}"
    );
    let p = write(
        dir.path(),
        "nan.json",
        r#"{"flange_from_camera": [[NaN,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#,
    );
    let e = HandEye::load(&p).expect_err("NaN");
    assert!(matches!(e, GraspError::HandEyeJson { .. }), "{e:?}");
    once(&e, &p, "");
    let p = write(
        dir.path(),
        "null.json",
        r#"{"flange_from_camera": [[null,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#,
    );
    let e = HandEye::load(&p).expect_err("null");
    assert!(
        matches!(&e, GraspError::HandEyeBad { key, .. } if key == "flange_from_camera"),
        "{e:?}"
    );
    let p = write(
        dir.path(),
        "opencv.json",
        r#"{"camera_convention": "opencv", "flange_from_camera": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}"#,
    );
    let e = HandEye::load(&p).expect_err("opencv");
    assert!(
        matches!(&e, GraspError::HandEyeBad { key, .. } if key == "camera_convention"),
        "{e:?}"
    );
    let e = HandEye::load(&dir.path().join("absent.json")).expect_err("absent");
    assert!(matches!(e, GraspError::HandEyeRead { .. }), "{e:?}");

    // Pairs file errors.
    let p = write(
        dir.path(),
        "pairs.json",
        r#"[{"joints": [0, 0, 0], "target_from_camera": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]"#,
    );
    let e = load_pairs(&p).expect_err("short joints");
    assert!(
        matches!(&e, GraspError::HandEyeBad { key, .. } if key == "pairs[0].joints"),
        "{e:?}"
    );
    let q = [0.0, -0.5, 0.0, -2.0, 0.0, 1.5, 0.7];
    let p = write(
        dir.path(),
        "pairs.json",
        &format!(r#"[{{"joints": {q:?}}}]"#),
    );
    let e = load_pairs(&p).expect_err("no camera");
    assert!(
        matches!(&e, GraspError::HandEyeMissing { key, .. } if key == "pairs[0].target_from_camera"),
        "{e:?}"
    );
    let p = write(
        dir.path(),
        "pairs.json",
        &format!(
            r#"{{"pairs": [{{"joints": {q:?}, "target_from_camera": {{"rotation_xyzw": [0,0,0,1], "translation": [0,0,0.4]}}}}]}}"#
        ),
    );
    let pairs = load_pairs(&p).expect("joints form");
    let fk = panda::fk(&q, EndFrame::Flange);
    assert!(close(&pairs[0].base_from_flange, &fk).1 < 1e-15);
    assert_eq!(DOF, 7);
}
