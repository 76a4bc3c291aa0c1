//! `import colmap` end to end on a generated scene: its views written as one COLMAP model in
//! an arbitrary frame (scaled, turned, offset, as COLMAP's frame is) with 3D points on the
//! scene box, imported, and trained; the held-out PSNR matches training on the original
//! poses, and `calibration.json`'s `world_from_nerf` (read by the grasp stage's calibration
//! parser) maps the imported cameras back onto the model's. Seconds in release mode.

use std::path::Path;

use clipgrasp_core::Camera;
use clipgrasp_data::{load_transforms, ColmapModel, ColmapPoint};
use clipgrasp_grasp::nalgebra::Point3;
use clipgrasp_grasp::Calibration;
use clipgrasp_pipeline::eval::eval_rgb;
use clipgrasp_pipeline::import::{import_colmap_model, ColmapImportConfig, ColmapImportOptions};
use clipgrasp_pipeline::train::{train_rgb, Budget, RgbOptions};
use clipgrasp_pipeline::Silent;
use clipgrasp_synth::SynthConfig;
use glam::{DMat3, DQuat, DVec3, Mat4};

const RGB_CONFIG: &str = r#"{"max_steps": 400, "batch_rays": 2048, "coarse_points": 32768,
    "coarse_steps": 100, "fine_points": [300000], "fine_at": [0.0], "log_every": 100}"#;

/// model_from_original.
fn to_model(p: DVec3) -> DVec3 {
    0.37 * (rot() * p) + DVec3::new(3.0, -1.5, 0.7)
}

fn rot() -> DMat3 {
    DMat3::from_quat(DQuat::from_euler(glam::EulerRot::XYZ, 0.9, -0.4, 2.2))
}

fn camera_to_model(c: &Camera) -> Camera {
    let m = c.world_from_camera.as_dmat4();
    let r = rot() * DMat3::from_mat4(m);
    let o = to_model(m.w_axis.truncate());
    let mut c = *c;
    c.world_from_camera = Mat4::from_cols(
        r.x_axis.as_vec3().extend(0.0),
        r.y_axis.as_vec3().extend(0.0),
        r.z_axis.as_vec3().extend(0.0),
        o.as_vec3().extend(1.0),
    );
    c
}

fn train_and_eval(root: &Path, name: &str, train: &Path, test: &Path) -> f64 {
    let opts = RgbOptions {
        data: Some(train.to_path_buf()),
        out: root.join(name),
        budget: Budget {
            config: Some(root.join("rgb.json")),
            max_steps: Some(400),
            ..Budget::default()
        },
        ..RgbOptions::default()
    };
    train_rgb(&opts, &Silent).expect("train");
    let (e, _) = eval_rgb(&root.join(name), test, None, None, None, &Silent).expect("eval");
    e.mean_psnr
}

#[test]
fn colmap_import_trains_like_the_original_poses_and_maps_back() {
    let dir = tempfile::tempdir().expect("tmp");
    let root = dir.path();
    let cfg = SynthConfig {
        seed: 5,
        objects: 2,
        views: 24,
        size: 64,
        samples_per_pixel: 1,
        ..SynthConfig::default()
    };
    let scene = root.join("scene");
    clipgrasp_pipeline::scene::synth_scene(&cfg, &scene, false, &Silent).expect("synth");
    std::fs::write(root.join("rgb.json"), RGB_CONFIG).expect("config");
    let train = load_transforms(&scene.join("transforms_train.json")).expect("train");
    let test = load_transforms(&scene.join("transforms_test.json")).expect("test");
    let aabb = train.scene_aabb.expect("synth writes a scene box");

    // One model of every view, names relative to the scene folder, points on a 6^3 lattice
    // filling the scene box.
    let frames: Vec<(String, Camera)> = train
        .frames
        .iter()
        .chain(&test.frames)
        .map(|f| {
            let rel = f.image_path.strip_prefix(&scene).expect("inside the scene");
            (
                rel.to_string_lossy().into_owned(),
                camera_to_model(&f.camera),
            )
        })
        .collect();
    let mut model = ColmapModel::from_cameras(&frames);
    let (lo, size) = (aabb.min.as_dvec3(), aabb.size().as_dvec3());
    for i in 0..216u64 {
        let f = DVec3::new((i % 6) as f64, ((i / 6) % 6) as f64, (i / 36) as f64) / 5.0;
        model.points.push(ColmapPoint {
            id: i + 1,
            xyz: to_model(lo + f * size).to_array(),
            rgb: [128; 3],
            error: 0.5,
        });
    }
    model
        .write_text(&root.join("sparse/0"))
        .expect("write model");

    let out = root.join("imported");
    let opts = ColmapImportOptions {
        model: root.join("sparse/0"),
        images: Some(scene.clone()),
        out: out.clone(),
        copy_images: true,
        force: false,
        config: ColmapImportConfig::default(),
    };
    let o = import_colmap_model(&opts, &Silent).expect("import");
    assert_eq!(o.record.frames, 24);
    assert_eq!(o.record.box_points, 216);
    assert!(
        out.join("images").join(&frames[0].0).is_file(),
        "images copied"
    );

    // Split the imported frames as the scene was split (by name) and compare PSNR.
    let test_names: Vec<String> = frames[train.frames.len()..]
        .iter()
        .map(|(n, _)| format!("images/{n}"))
        .collect();
    let all: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&o.transforms).expect("read")).expect("json");
    for (split, in_test) in [("train", false), ("test", true)] {
        let mut t = all.clone();
        let frames = t["frames"].as_array().expect("frames").clone();
        t["frames"] = frames
            .into_iter()
            .filter(|f| {
                f["file_path"]
                    .as_str()
                    .is_some_and(|p| test_names.iter().any(|n| n == p) == in_test)
            })
            .collect();
        std::fs::write(
            out.join(format!("transforms_{split}.json")),
            serde_json::to_string(&t).expect("json"),
        )
        .expect("write");
    }
    let imported = load_transforms(&out.join("transforms_test.json")).expect("imported test");
    assert_eq!(imported.frames.len(), test.frames.len());
    let original = train_and_eval(
        root,
        "run_original",
        &scene.join("transforms_train.json"),
        &scene.join("transforms_test.json"),
    );
    let colmap = train_and_eval(
        root,
        "run_colmap",
        &out.join("transforms_train.json"),
        &out.join("transforms_test.json"),
    );
    eprintln!("held-out PSNR: original poses {original:.2} dB, COLMAP import {colmap:.2} dB");
    assert!(
        original > 20.0,
        "the original run learns the scene: {original:.2} dB"
    );
    assert!(
        (original - colmap).abs() < 0.5,
        "held-out PSNR {original:.2} (original poses) vs {colmap:.2} dB (COLMAP import)"
    );

    // calibration.json + the robot base: the grasp stage maps imported cameras to the model.
    let mut cal: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&o.calibration).expect("read")).expect("json");
    cal["world_from_base"] =
        serde_json::json!([[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]);
    let cal = Calibration::from_json_str(&cal.to_string(), &o.calibration).expect("calibration");
    for (f, (_, model_cam)) in imported.frames.iter().zip(&frames[train.frames.len()..]) {
        let p = f.camera.origin();
        let back = cal
            .world_from_nerf
            .point(&Point3::new(p.x as f64, p.y as f64, p.z as f64));
        let want = model_cam.origin().as_dvec3();
        let err = (DVec3::new(back.x, back.y, back.z) - want).length();
        assert!(err < 1e-4, "{back:?} vs {want}");
    }
}
