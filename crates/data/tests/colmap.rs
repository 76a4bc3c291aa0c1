//! COLMAP models: both formats read back what was written, the import recovers the cameras
//! (hand-placed ring of cameras seen through an arbitrary similarity, as COLMAP's frame is),
//! `transforms.json` round trip, and the errors on bad models.

use std::path::Path;

use clipgrasp_core::{Camera, Distortion};
use clipgrasp_data::{
    import_colmap, load_transforms, nerfstudio_transforms, CentreSource, ColmapImport,
    ColmapImportConfig, ColmapModel, ColmapPoint, ModelFormat,
};
use glam::{DMat3, DQuat, DVec3, Mat4, Vec3};

const W: u32 = 40;
const H: u32 = 30;

/// OpenGL camera at `eye` looking at `target`, +Y towards `up`.
fn look_at(eye: DVec3, target: DVec3, up: DVec3) -> Mat4 {
    let back = (eye - target).normalize();
    let right = up.cross(back).normalize();
    let y = back.cross(right);
    Mat4::from_cols(
        right.as_vec3().extend(0.0),
        y.as_vec3().extend(0.0),
        back.as_vec3().extend(0.0),
        eye.as_vec3().extend(1.0),
    )
}

/// The "true" frame: 12 cameras on a ring of radius 4 at 30 degrees elevation around the
/// origin, +z up.
fn ring() -> Vec<(String, Camera)> {
    (0..12)
        .map(|i| {
            let az = i as f64 * std::f64::consts::TAU / 12.0;
            let el = 30f64.to_radians();
            let eye = 4.0 * DVec3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin());
            let cam = Camera {
                width: W,
                height: H,
                fx: 35.0,
                fy: 36.0,
                cx: 20.5,
                cy: 14.5,
                distortion: None,
                world_from_camera: look_at(eye, DVec3::ZERO, DVec3::Z),
            };
            (format!("img_{i:02}.png"), cam)
        })
        .collect()
}

/// COLMAP's arbitrary frame: model = S * true.
struct Sim {
    s: f64,
    r: DQuat,
    t: DVec3,
}

impl Sim {
    fn point(&self, p: DVec3) -> DVec3 {
        self.s * (self.r * p) + self.t
    }
}

fn arbitrary() -> Sim {
    Sim {
        s: 0.37,
        r: DQuat::from_euler(glam::EulerRot::XYZ, 0.9, -0.4, 2.2),
        t: DVec3::new(3.0, -1.5, 0.7),
    }
}

fn to_model(frames: &[(String, Camera)], sim: &Sim) -> Vec<(String, Camera)> {
    let rm = DMat3::from_quat(sim.r);
    frames
        .iter()
        .map(|(n, c)| {
            let m = c.world_from_camera.as_dmat4();
            let r = rm * DMat3::from_mat4(m);
            let o = sim.point(m.w_axis.truncate());
            let mut c = *c;
            c.world_from_camera = Mat4::from_cols(
                r.x_axis.as_vec3().extend(0.0),
                r.y_axis.as_vec3().extend(0.0),
                r.z_axis.as_vec3().extend(0.0),
                o.as_vec3().extend(1.0),
            );
            (n.clone(), c)
        })
        .collect()
}

fn write_images(dir: &Path, frames: &[(String, Camera)]) {
    std::fs::create_dir_all(dir).expect("mkdir");
    for (n, c) in frames {
        image::RgbImage::from_pixel(c.width, c.height, image::Rgb([90, 20, 30]))
            .save(dir.join(n))
            .expect("png");
    }
}

fn assert_same_camera(a: &Camera, b: &Camera, tol: f32) {
    assert_eq!((a.width, a.height), (b.width, b.height));
    for (x, y) in [(a.fx, b.fx), (a.fy, b.fy), (a.cx, b.cx), (a.cy, b.cy)] {
        assert!((x - y).abs() < 1e-4, "{x} vs {y}");
    }
    assert_eq!(a.distortion, b.distortion);
    let d = (a.world_from_camera - b.world_from_camera).abs();
    let max = d.to_cols_array().iter().fold(0.0f32, |m, v| m.max(*v));
    assert!(
        max < tol,
        "poses differ by {max}: {:?} vs {:?}",
        a.world_from_camera,
        b.world_from_camera
    );
}

/// `import_colmap` of `model` with the images in `<dir>/images` and the default settings.
fn import_default(model: &ColmapModel, dir: &Path) -> ColmapImport {
    import_colmap(
        model,
        dir,
        &dir.join("images"),
        &ColmapImportConfig::default(),
    )
    .expect("import")
}

#[test]
fn text_and_binary_round_trip_and_agree() {
    let dir = tempfile::tempdir().expect("tempdir");
    let frames = to_model(&ring(), &arbitrary());
    let mut model = ColmapModel::from_cameras(&frames);
    model.points = (0..30)
        .map(|i| ColmapPoint {
            id: i + 1,
            xyz: [i as f64 * 0.1, -0.5, 2.0],
            rgb: [1, 2, i as u8],
            error: 0.25,
        })
        .collect();
    assert_eq!(model.cameras.len(), 1, "one shared camera");
    model.write_text(&dir.path().join("txt")).expect("text");
    model.write_binary(&dir.path().join("bin")).expect("bin");
    let (t, tf) = ColmapModel::read(&dir.path().join("txt")).expect("read text");
    let (b, bf) = ColmapModel::read(&dir.path().join("bin")).expect("read bin");
    assert_eq!((tf, bf), (ModelFormat::Text, ModelFormat::Binary));
    assert_eq!(t, model, "text round trip is exact ({{:?}} floats)");
    assert_eq!(b, model, "binary round trip is exact");
}

#[test]
fn import_without_normalising_gives_back_the_cameras() {
    let dir = tempfile::tempdir().expect("tempdir");
    let frames = ring();
    write_images(&dir.path().join("images"), &frames);
    let model = ColmapModel::from_cameras(&frames);
    let cfg = ColmapImportConfig {
        normalize: false,
        ..Default::default()
    };
    let imp = import_colmap(&model, dir.path(), &dir.path().join("images"), &cfg).expect("import");
    assert_eq!(imp.frames.len(), 12);
    assert_eq!(imp.centre, CentreSource::None);
    for (f, (n, c)) in imp.frames.iter().zip(&frames) {
        assert_eq!(&f.name, n);
        assert_same_camera(&f.camera, c, 1e-5);
    }
    assert_eq!(imp.world_from_nerf.scale, 1.0);
}

#[test]
fn import_normalises_an_arbitrary_frame_and_maps_back() {
    let dir = tempfile::tempdir().expect("tempdir");
    let truth = ring();
    let sim = arbitrary();
    let frames = to_model(&truth, &sim);
    write_images(&dir.path().join("images"), &frames);
    let model = ColmapModel::from_cameras(&frames);
    model
        .write_binary(&dir.path().join("sparse"))
        .expect("write");
    let (model, _) = ColmapModel::read(&dir.path().join("sparse")).expect("read");
    let imp = import_colmap(
        &model,
        &dir.path().join("sparse"),
        &dir.path().join("images"),
        &ColmapImportConfig::default(),
    )
    .expect("import");
    assert_eq!(imp.centre, CentreSource::OpticalAxes);
    assert_eq!(imp.up_agreement, 1.0);
    for (f, (_, model_cam)) in imp.frames.iter().zip(&frames) {
        let o = f.camera.origin().as_dvec3();
        // Centred at the ring's centre, scaled to distance 4, +z up: 30 degrees elevation.
        assert!((o.length() - 4.0).abs() < 1e-4, "{o}");
        assert!((o.z / 4.0 - 0.5).abs() < 1e-4, "elevation: {o}");
        // world_from_nerf takes the camera back to the model's frame.
        let back = imp.world_from_nerf.point(o);
        assert!(
            (back - model_cam.origin().as_dvec3()).length() < 1e-4,
            "{back} vs {}",
            model_cam.origin()
        );
        // The same pixel's ray in both frames.
        let (rn, rm) = (f.camera.pixel_ray(3, 25), model_cam.pixel_ray(3, 25));
        let far = imp
            .world_from_nerf
            .point((rn.origin + rn.dir * 2.0).as_dvec3());
        let expect = rm.origin.as_dvec3() + rm.dir.as_dvec3() * 2.0 * imp.world_from_nerf.scale;
        assert!((far - expect).length() < 1e-4, "{far} vs {expect}");
    }
    // No points: the scene box is the cube of 0.375 x the camera distance.
    assert_eq!(imp.box_points, 0);
    assert!((imp.scene_aabb.max - Vec3::splat(1.5)).length() < 1e-4);
    assert!((imp.world_from_nerf.scale - sim.s).abs() < 1e-6);

    // Text gives the same import.
    model
        .write_text(&dir.path().join("sparse_txt"))
        .expect("text");
    let (mt, _) = ColmapModel::read(&dir.path().join("sparse_txt")).expect("read");
    let it = import_default(&mt, dir.path());
    for (a, b) in it.frames.iter().zip(&imp.frames) {
        assert_same_camera(&a.camera, &b.camera, 1e-5);
    }
}

#[test]
fn points_bound_the_scene_box() {
    let dir = tempfile::tempdir().expect("tempdir");
    let frames = ring();
    write_images(&dir.path().join("images"), &frames);
    let mut model = ColmapModel::from_cameras(&frames);
    // A 1 x 0.6 x 0.4 block of points centred at the origin plus two far outliers.
    let mut id = 0;
    for i in 0..10 {
        for j in 0..6 {
            for k in 0..4 {
                id += 1;
                model.points.push(ColmapPoint {
                    id,
                    xyz: [
                        -0.5 + i as f64 / 9.0,
                        -0.3 + 0.6 * j as f64 / 5.0,
                        -0.2 + 0.4 * k as f64 / 3.0,
                    ],
                    rgb: [0; 3],
                    error: 1.0,
                });
            }
        }
    }
    for x in [50.0, -80.0] {
        id += 1;
        model.points.push(ColmapPoint {
            id,
            xyz: [x, 0.0, 0.0],
            rgb: [0; 3],
            error: 1.0,
        });
    }
    let imp = import_default(&model, dir.path());
    assert_eq!(imp.box_points, 242);
    let size = imp.scene_aabb.size();
    // 2-98 % range (the outliers cut off) plus half of it on each side: about 2 x 1.2 x 0.8.
    assert!((size.x - 2.0).abs() < 0.08, "{size}");
    assert!((size.y - 1.2).abs() < 0.08, "{size}");
    assert!((size.z - 0.8).abs() < 0.08, "{size}");
    // A tighter margin: 10 % on each side, about 1.2 x 0.72 x 0.48.
    let tight = ColmapImportConfig {
        aabb_points_margin: 0.1,
        ..Default::default()
    };
    let imp =
        import_colmap(&model, dir.path(), &dir.path().join("images"), &tight).expect("import");
    let size = imp.scene_aabb.size();
    assert!((size.x - 1.2).abs() < 0.05, "{size}");
    assert!((size.y - 0.72).abs() < 0.05, "{size}");
    assert!((size.z - 0.48).abs() < 0.05, "{size}");
}

#[test]
fn transforms_json_round_trip_with_distortion_and_two_cameras() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut frames = ring();
    frames[3].1.distortion = Some(Distortion {
        k1: 0.05,
        k2: -0.01,
        p1: 0.001,
        p2: -0.002,
    });
    write_images(dir.path(), &frames);
    let model = ColmapModel::from_cameras(&frames);
    assert_eq!(model.cameras.len(), 2);
    assert_eq!(model.cameras[1].model, "OPENCV");
    let cfg = ColmapImportConfig {
        normalize: false,
        ..Default::default()
    };
    let imp = import_colmap(&model, dir.path(), dir.path(), &cfg).expect("import");
    let list: Vec<(String, &Camera)> = imp
        .frames
        .iter()
        .map(|f| (f.name.clone(), &f.camera))
        .collect();
    let json = nerfstudio_transforms(&list, Some(&imp.scene_aabb));
    let p = dir.path().join("transforms.json");
    std::fs::write(&p, serde_json::to_string(&json).expect("json")).expect("write");
    let ds = load_transforms(&p).expect("load");
    assert_eq!(ds.frames.len(), 12);
    for (f, (_, c)) in ds.frames.iter().zip(&frames) {
        assert_same_camera(&f.camera, c, 1e-5);
    }
    assert_eq!(ds.scene_aabb, Some(imp.scene_aabb));
}

fn import_err(model: &ColmapModel, images: &Path, cfg: &ColmapImportConfig) -> String {
    import_colmap(model, images, images, cfg)
        .expect_err("should fail")
        .to_string()
}

#[test]
fn bad_models_and_images_get_clear_errors() {
    let dir = tempfile::tempdir().expect("tempdir");
    let frames = ring();
    let images = dir.path().join("images");
    write_images(&images, &frames);
    let cfg = ColmapImportConfig::default();

    // An unsupported camera model names the camera and the fix.
    let mut m = ColmapModel::from_cameras(&frames);
    m.cameras[0].model = "OPENCV_FISHEYE".into();
    m.cameras[0].params = vec![35.0, 36.0, 20.0, 15.0, 0.0, 0.0, 0.0, 0.0];
    let e = import_err(&m, &images, &cfg);
    assert!(
        e.contains("camera 1 uses the OPENCV_FISHEYE model") && e.contains("image_undistorter"),
        "{e}"
    );

    // Missing images: an error naming the first and the count, or skipped with the reason.
    std::fs::remove_file(images.join("img_04.png")).expect("rm");
    std::fs::remove_file(images.join("img_07.png")).expect("rm");
    let m = ColmapModel::from_cameras(&frames);
    let e = import_err(&m, &images, &cfg);
    assert!(
        e.contains("2 of 12 images") && e.contains("img_04.png") && e.contains("--skip-missing"),
        "{e}"
    );
    let skip = ColmapImportConfig {
        skip_missing: true,
        ..Default::default()
    };
    let imp = import_colmap(&m, &images, &images, &skip).expect("skips");
    assert_eq!(imp.frames.len(), 10);
    assert_eq!(imp.skipped.len(), 2);
    assert_eq!(imp.skipped[0].0, "img_04.png");

    // An image of another size than its camera.
    image::RgbImage::new(W + 1, H)
        .save(images.join("img_04.png"))
        .expect("png");
    write_images(&images, &frames[7..8]);
    let e = import_err(&m, &images, &cfg);
    assert!(e.contains("img_04.png") && e.contains("41x30"), "{e}");
    write_images(&images, &frames[4..5]);

    // A model folder that holds no model; a text model with a bad line; a truncated binary.
    let e = ColmapModel::read(&images)
        .expect_err("no model")
        .to_string();
    assert!(e.contains("holds no COLMAP model"), "{e}");
    let txt = dir.path().join("txt");
    m.write_text(&txt).expect("text");
    std::fs::write(txt.join("cameras.txt"), "1 PINHOLE 40 30 35 36 20\n").expect("write");
    let e = ColmapModel::read(&txt).expect_err("bad line").to_string();
    assert!(
        e.contains("cameras.txt")
            && e.contains("line 1: the PINHOLE model has 4 parameters, the line has 3"),
        "{e}"
    );
    std::fs::write(txt.join("cameras.txt"), "2 PINHOLE 40 30 35 36 20 15\n").expect("write");
    let e = ColmapModel::read(&txt)
        .expect_err("no camera 1")
        .to_string();
    assert!(e.contains("refers to camera 1"), "{e}");
    let bin = dir.path().join("bin");
    m.write_binary(&bin).expect("bin");
    let bytes = std::fs::read(bin.join("images.bin")).expect("read");
    std::fs::write(bin.join("images.bin"), &bytes[..bytes.len() - 30]).expect("truncate");
    let e = ColmapModel::read(&bin).expect_err("truncated").to_string();
    assert!(e.contains("images.bin") && e.contains("truncated"), "{e}");
    // Every cut of the binary files is an error, never a panic.
    for name in ["cameras.bin", "images.bin"] {
        m.write_binary(&bin).expect("bin");
        let bytes = std::fs::read(bin.join(name)).expect("read");
        for cut in 0..bytes.len() {
            std::fs::write(bin.join(name), &bytes[..cut]).expect("write");
            assert!(ColmapModel::read(&bin).is_err(), "{name} cut at {cut}");
        }
    }
}

/// Deterministic uniform numbers in (0, 1) (xorshift64*).
struct Rng(u64);

impl Rng {
    fn uniform(&mut self) -> f64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        let v = self.0.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11;
        (v as f64 + 0.5) / (1u64 << 53) as f64
    }

    fn normal(&mut self) -> f64 {
        let (a, b) = (self.uniform(), self.uniform());
        (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
    }
}

/// The major horizontal axis of the truth-frame points used below.
fn elongated_axis() -> DVec3 {
    let a = 35f64.to_radians();
    DVec3::new(a.cos(), a.sin(), 0.0)
}

/// 2000 points in the true frame, long along `elongated_axis()` (a skewed spread: the longer
/// tail towards +axis), 0.3 across, 0.2 high.
fn elongated_points() -> Vec<DVec3> {
    let (u, v) = (elongated_axis(), DVec3::Z.cross(elongated_axis()));
    let mut rng = Rng(0x9E37_79B9_7F4A_7C15);
    (0..2000)
        .map(|_| {
            let along = 0.6 * (-rng.uniform().ln() - 1.0) + 0.3 * rng.normal();
            along * u + 0.3 * rng.normal() * v + DVec3::Z * 0.2 * rng.normal()
        })
        .collect()
}

fn with_points(frames: &[(String, Camera)], pts: &[DVec3]) -> ColmapModel {
    let mut model = ColmapModel::from_cameras(frames);
    model.points = pts
        .iter()
        .enumerate()
        .map(|(i, p)| ColmapPoint {
            id: i as u64 + 1,
            xyz: p.to_array(),
            rgb: [0; 3],
            error: 1.0,
        })
        .collect();
    model
}

/// `nerf_from_world`: the inverse of the import's `world_from_nerf`.
fn to_nerf(imp: &clipgrasp_data::ColmapImport, p: DVec3) -> DVec3 {
    let w = imp.world_from_nerf;
    let [x, y, z, s] = w.rotation_xyzw;
    DQuat::from_xyzw(x, y, z, s).conjugate() * (p - DVec3::from(w.translation)) / w.scale
}

/// The scene box rule: per-axis 2-98 % range (nearest rank), the default margin on each side.
fn box_of(pts: &[DVec3]) -> (DVec3, DVec3) {
    let pick = |k: usize, q: f64| {
        let mut v: Vec<f64> = pts.iter().map(|p| p[k]).collect();
        v.sort_by(f64::total_cmp);
        v[((v.len() - 1) as f64 * q).round() as usize]
    };
    let lo = DVec3::new(pick(0, 0.02), pick(1, 0.02), pick(2, 0.02));
    let hi = DVec3::new(pick(0, 0.98), pick(1, 0.98), pick(2, 0.98));
    let m = (hi - lo) * ColmapImportConfig::default().aabb_points_margin;
    (lo - m, hi + m)
}

#[test]
fn yaw_puts_the_points_major_axis_along_x() {
    let dir = tempfile::tempdir().expect("tempdir");
    let truth = ring();
    let sim = arbitrary();
    let frames = to_model(&truth, &sim);
    write_images(&dir.path().join("images"), &frames);
    let pts: Vec<DVec3> = elongated_points().iter().map(|&p| sim.point(p)).collect();
    let model = with_points(&frames, &pts);
    let imp = import_default(&model, dir.path());
    assert!(imp.canonical_yaw_deg.is_some(), "{}", imp.yaw_note);
    assert!(imp.yaw_note.contains("third moment"), "{}", imp.yaw_note);
    // The true long axis, seen in the imported frame, is +X (its longer tail on +X's side).
    let axis = to_nerf(&imp, sim.point(elongated_axis())) - to_nerf(&imp, sim.point(DVec3::ZERO));
    let axis = axis.normalize();
    assert!(
        axis.dot(DVec3::X) > 2f64.to_radians().cos(),
        "major axis {axis} ({})",
        imp.yaw_note
    );
    // Still +Z up (the ring's mean up is the true +Z) and world_from_nerf maps back.
    for (f, (_, model_cam)) in imp.frames.iter().zip(&frames) {
        let o = f.camera.origin().as_dvec3();
        assert!((o.z / 4.0 - 0.5).abs() < 1e-4, "elevation: {o}");
        let back = imp.world_from_nerf.point(o);
        assert!(
            (back - model_cam.origin().as_dvec3()).length() < 1e-4,
            "{back} vs {}",
            model_cam.origin()
        );
    }
    // The scene box is the box of the points turned into the imported frame.
    assert_eq!(imp.box_points, pts.len());
    let nerf: Vec<DVec3> = pts.iter().map(|&p| to_nerf(&imp, p)).collect();
    let (lo, hi) = box_of(&nerf);
    assert!(
        (imp.scene_aabb.min.as_dvec3() - lo).abs().max_element() < 1e-4
            && (imp.scene_aabb.max.as_dvec3() - hi).abs().max_element() < 1e-4,
        "{:?} vs {lo}..{hi}",
        imp.scene_aabb
    );
    let size = imp.scene_aabb.size();
    assert!(size.x > 2.0 * size.y, "long along +X: {size}");

    // The same scene given in its own (true) frame imports to the same cameras and box.
    let own = with_points(&truth, &elongated_points());
    let imp2 = import_default(&own, dir.path());
    for (a, b) in imp.frames.iter().zip(&imp2.frames) {
        assert_same_camera(&a.camera, &b.camera, 1e-3);
    }
    assert!((imp.scene_aabb.min - imp2.scene_aabb.min).length() < 1e-3);
    assert!((imp.scene_aabb.max - imp2.scene_aabb.max).length() < 1e-3);
}

#[test]
fn yaw_is_left_alone_without_a_clear_axis_or_enough_points() {
    let dir = tempfile::tempdir().expect("tempdir");
    let sim = arbitrary();
    let frames = to_model(&ring(), &sim);
    write_images(&dir.path().join("images"), &frames);
    let keep = ColmapImportConfig {
        canonical_yaw: false,
        ..Default::default()
    };
    let plain = import_colmap(
        &ColmapModel::from_cameras(&frames),
        dir.path(),
        &dir.path().join("images"),
        &keep,
    )
    .expect("import");
    assert_eq!(plain.canonical_yaw_deg, None);
    assert!(
        plain.yaw_note.contains("canonical_yaw = false"),
        "{}",
        plain.yaw_note
    );
    let import = |pts: &[DVec3]| {
        let m = with_points(&frames, pts);
        import_default(&m, dir.path())
    };
    let same_turn = |imp: &clipgrasp_data::ColmapImport| {
        for (a, b) in imp.frames.iter().zip(&plain.frames) {
            assert_same_camera(&a.camera, &b.camera, 1e-5);
        }
    };

    // A disc: random points in groups of four turned by 90 degrees about the vertical
    // (four-fold symmetric, so the horizontal spread is isotropic), 0.4 high.
    let mut rng = Rng(7);
    let disc: Vec<DVec3> = (0..150)
        .flat_map(|_| {
            let (r, a0, z) = (
                rng.uniform().sqrt(),
                rng.uniform() * 6.3,
                0.4 * rng.uniform() - 0.2,
            );
            (0..4).map(move |k| {
                let a = a0 + k as f64 * std::f64::consts::FRAC_PI_2;
                DVec3::new(r * a.cos(), r * a.sin(), z)
            })
        })
        .map(|p| sim.point(p))
        .collect();
    let imp = import(&disc);
    assert_eq!(imp.canonical_yaw_deg, None, "{}", imp.yaw_note);
    assert!(imp.yaw_note.contains("evenly"), "{}", imp.yaw_note);
    same_turn(&imp);
    assert_eq!(
        imp.box_points,
        disc.len(),
        "the box still comes from the points"
    );

    // An elongated set, but too few points.
    let few: Vec<DVec3> = elongated_points()
        .into_iter()
        .take(90)
        .map(|p| sim.point(p))
        .collect();
    let imp = import(&few);
    assert_eq!(imp.canonical_yaw_deg, None, "{}", imp.yaw_note);
    assert!(imp.yaw_note.contains("100 needed"), "{}", imp.yaw_note);
    same_turn(&imp);

    // No points at all: today's behaviour.
    let imp = import(&[]);
    assert_eq!(imp.canonical_yaw_deg, None);
    same_turn(&imp);
}
