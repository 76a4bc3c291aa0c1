//! Parsing of both formats, and the one-line errors on bad input.

use std::path::Path;

use clipgrasp_data::{load_transforms, DataError};

fn write_png(path: &Path, w: u32, h: u32) {
    image::RgbaImage::from_pixel(w, h, image::Rgba([10, 20, 30, 255]))
        .save(path)
        .expect("save png");
}

const IDENTITY_AT_Z4: &str = "[[1,0,0,0],[0,1,0,0],[0,0,1,4],[0,0,0,1]]";

#[test]
fn blender_format_rays_match_known_camera() {
    let dir = tempfile::tempdir().expect("tempdir");
    std::fs::create_dir(dir.path().join("train")).expect("mkdir");
    write_png(&dir.path().join("train/r_0.png"), 8, 6);
    let json = format!(
        r#"{{"camera_angle_x": 1.5707963, "frames": [{{"file_path": "./train/r_0", "transform_matrix": {IDENTITY_AT_Z4}}}]}}"#
    );
    let p = dir.path().join("transforms_train.json");
    std::fs::write(&p, json).expect("write");
    let ds = load_transforms(&p).expect("parse");
    assert_eq!(ds.frames.len(), 1);
    let f = &ds.frames[0];
    assert_eq!(f.stem, "r_0");
    assert_eq!((f.camera.width, f.camera.height), (8, 6));
    assert!(
        (f.camera.fx - 4.0).abs() < 1e-4,
        "90 degree fov over 8 px: fx = 4"
    );
    // Pixel (7, 3): centre at u = 7.5 -> x = (7.5 - 4) / 4 = 0.875; v = 3.5 -> y = (3.5-3)/4.
    let r = f.camera.pixel_ray(7, 3);
    let expect = glam::Vec3::new(0.875, -0.125, -1.0).normalize();
    assert!((r.dir - expect).length() < 1e-5, "{:?}", r.dir);
    assert_eq!(r.origin, glam::Vec3::new(0.0, 0.0, 4.0));
    let imgs = ds.load_images([1.0; 3], 1).expect("images");
    assert_eq!(imgs[0].1.width, 8);
    assert_eq!(ds.default_aabb(), clipgrasp_core::Aabb::cube(1.5));
}

#[test]
fn nerfstudio_format_with_overrides_and_distortion() {
    let dir = tempfile::tempdir().expect("tempdir");
    write_png(&dir.path().join("a.png"), 10, 10);
    write_png(&dir.path().join("b.png"), 20, 10);
    let json = format!(
        r#"{{"fl_x": 5.0, "fl_y": 6.0, "cx": 5.0, "cy": 5.0, "w": 10, "h": 10, "k1": 0.1,
            "scene_aabb": [[-1,-1,-1],[1,1,2]],
            "frames": [
              {{"file_path": "a.png", "transform_matrix": {IDENTITY_AT_Z4}}},
              {{"file_path": "b.png", "w": 20, "cx": 10.0, "fl_x": 7.0, "transform_matrix": {IDENTITY_AT_Z4}}}
            ]}}"#
    );
    let p = dir.path().join("transforms.json");
    std::fs::write(&p, json).expect("write");
    let ds = load_transforms(&p).expect("parse");
    let (a, b) = (&ds.frames[0].camera, &ds.frames[1].camera);
    assert_eq!((a.fx, a.fy, a.width), (5.0, 6.0, 10));
    assert_eq!((b.fx, b.fy, b.cx, b.width), (7.0, 6.0, 10.0, 20));
    assert!(a.distortion.is_some());
    // Principal ray is undistorted.
    let r = a.ray_at(5.0, 5.0);
    assert!((r.dir - glam::Vec3::NEG_Z).length() < 1e-6);
    // Off-centre: the distorted pixel maps back through projection.
    let r = a.ray_at(9.0, 2.0);
    let (uv, _) = a.project(r.at(3.0)).expect("front");
    assert!((uv - glam::Vec2::new(9.0, 2.0)).length() < 1e-3);
    assert_eq!(ds.default_aabb().max.z, 2.0);
    ds.load_images([1.0; 3], 2)
        .expect("both images load at their own size");
}

fn err_of(json: &str, files: &[(&str, u32, u32)]) -> String {
    let dir = tempfile::tempdir().expect("tempdir");
    for (name, w, h) in files {
        write_png(&dir.path().join(name), *w, *h);
    }
    let p = dir.path().join("transforms.json");
    std::fs::write(&p, json).expect("write");
    match load_transforms(&p).and_then(|ds| ds.load_images([1.0; 3], 1).map(|_| ())) {
        Ok(()) => panic!("expected an error for {json}"),
        Err(e) => {
            let s = e.to_string();
            assert!(!s.contains('\n'), "one line: {s}");
            s
        }
    }
}

#[test]
fn bad_inputs_give_one_line_errors_naming_the_file() {
    let e = err_of("{ not json", &[]);
    assert!(
        e.contains("transforms.json") && e.contains("malformed JSON"),
        "{e}"
    );
    let e = err_of(r#"{"camera_angle_x": 0.7, "frames": []}"#, &[]);
    assert!(e.contains("empty"), "{e}");
    let e = err_of(
        r#"{"camera_angle_x": 0.7, "frames": [{"file_path": "missing", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#,
        &[],
    );
    assert!(e.contains("missing.png"), "{e}");
    let e = err_of(
        r#"{"camera_angle_x": 0.7, "frames": [{"file_path": "a", "transform_matrix": [[1,0,0,0],[0,2,0,0],[0,0,1,0],[0,0,0,1]]}]}"#,
        &[("a.png", 4, 4)],
    );
    assert!(e.contains("frame 0") && e.contains("orthonormal"), "{e}");
    let e = err_of(
        r#"{"camera_angle_x": 0.7, "frames": [{"file_path": "a", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,1e400],[0,0,0,1]]}]}"#,
        &[("a.png", 4, 4)],
    );
    assert!(
        e.contains("malformed JSON") || e.contains("non-finite"),
        "{e}"
    );
    let e = err_of(
        r#"{"camera_angle_x": 0.7, "frames": [
            {"file_path": "a", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]},
            {"file_path": "b", "transform_matrix": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}]}"#,
        &[("a.png", 4, 4), ("b.png", 6, 4)],
    );
    assert!(e.contains("b.png") && e.contains("6x4"), "{e}");
    let _ = DataError::Format {
        path: "x".into(),
        message: String::new(),
    };
}
