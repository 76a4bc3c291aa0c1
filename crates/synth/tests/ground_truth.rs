//! End-to-end checks of the generated ground truth: determinism, metric depth of known
//! primitives, mask/depth consistency, back-projection into the boxes, camera conventions of
//! the written transforms files, and the descriptions.

use std::fs;
use std::path::Path;

use glam::{Affine3A, Mat4, Vec3};
use serde::Deserialize;

use clipgrasp_core::{rigid_from_rows, Camera};
use clipgrasp_synth::{
    describe_pixel, describe_window, generate, read_depth_png, read_scene, read_view, render_view,
    scene_mjcf, write_dataset, write_scene_mjcf, ClassKind, Colour, Scene, SynthConfig, SynthError,
    SCENE_XML,
};
use clipgrasp_synth::{look_at, write_view, LightGt, PartGeom, Placement, Shape, Solid, Target};

fn small(seed: u64, objects: usize, views: u32, size: u32) -> SynthConfig {
    SynthConfig {
        seed,
        objects,
        views,
        size,
        ..SynthConfig::default()
    }
}

fn files(dir: &Path) -> Vec<(String, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in fs::read_dir(&d).expect("readable") {
            let p = e.expect("entry").path();
            if p.is_dir() {
                stack.push(p);
            } else {
                let rel = p.strip_prefix(dir).expect("inside").display().to_string();
                out.push((rel, fs::read(&p).expect("file")));
            }
        }
    }
    out.sort();
    out
}

#[test]
fn same_seed_same_bytes_other_seed_other_scene() {
    let a = tempfile::tempdir().expect("tmp");
    let b = tempfile::tempdir().expect("tmp");
    let c = tempfile::tempdir().expect("tmp");
    let cfg = small(11, 4, 3, 40);
    write_dataset(&cfg, a.path(), false, &clipgrasp_core::Silent).expect("a");
    // One worker thread instead of the default pool: same bytes (no scheduling effects).
    rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .expect("pool")
        .install(|| write_dataset(&cfg, b.path(), false, &clipgrasp_core::Silent))
        .expect("b");
    write_dataset(
        &small(12, 4, 3, 40),
        c.path(),
        false,
        &clipgrasp_core::Silent,
    )
    .expect("c");
    let (fa, fb, fc) = (files(a.path()), files(b.path()), files(c.path()));
    assert_eq!(
        fa.len(),
        1 + 4 + 1 + 1 + 5 * 3,
        "marker, 4 transforms, scene.json, scene.xml, 5 maps x 3"
    );
    assert_eq!(fa, fb);
    // scene.xml is the MuJoCo model of the generated scene, one free body per object.
    let xml = fa.iter().find(|f| f.0 == SCENE_XML).expect("scene.xml");
    let text = String::from_utf8(xml.1.clone()).expect("utf-8");
    assert_eq!(text, scene_mjcf(&generate(&cfg).expect("scene")));
    assert_eq!(text.matches("<freejoint").count(), 4);
    let scene_a = fa.iter().find(|f| f.0 == "scene.json").expect("scene");
    let scene_c = fc.iter().find(|f| f.0 == "scene.json").expect("scene");
    assert_ne!(scene_a.1, scene_c.1);
    let img_a = fa
        .iter()
        .find(|f| f.0.ends_with("frame_0001.png") && f.0.starts_with("images"));
    let img_c = fc
        .iter()
        .find(|f| f.0.ends_with("frame_0001.png") && f.0.starts_with("images"));
    assert_ne!(img_a, img_c);
}

#[test]
fn write_scene_mjcf_adds_scene_xml_to_a_matching_folder_only() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = small(21, 3, 1, 16);
    write_dataset(&cfg, dir.path(), false, &clipgrasp_core::Silent).expect("write");
    let xml = dir.path().join(SCENE_XML);
    let first = fs::read(&xml).expect("scene.xml");
    // An older folder without scene.xml gets the same file back.
    fs::remove_file(&xml).expect("remove");
    let p = write_scene_mjcf(&cfg, dir.path()).expect("regenerated");
    assert_eq!(p, xml);
    assert_eq!(fs::read(&xml).expect("scene.xml"), first);
    // Another seed does not describe this folder's scene.json: nothing is written.
    fs::remove_file(&xml).expect("remove");
    let err = write_scene_mjcf(&small(22, 3, 1, 16), dir.path()).expect_err("other scene");
    assert!(matches!(err, SynthError::BadFile { .. }), "{err}");
    assert!(err.to_string().contains("seed 21"), "{err}");
    assert!(!xml.exists());
    // A folder without scene.json just gets the model.
    let bare = tempfile::tempdir().expect("tmp");
    write_scene_mjcf(&cfg, bare.path()).expect("bare");
    assert_eq!(
        fs::read(bare.path().join(SCENE_XML)).expect("scene.xml"),
        first
    );
}

fn fixed_light() -> LightGt {
    LightGt {
        direction_to_light: Vec3::new(0.3, 0.2, 0.9).normalize(),
        ambient: 0.35,
        intensity: 1.0,
        specular: 0.15,
        shininess: 40.0,
        background: [1.0; 3],
    }
}

fn ball_at(centre: Vec3, r: f32) -> Placement {
    Placement {
        class: ClassKind::Ball,
        colour: Colour::Red,
        accent: None,
        world_from_object: Mat4::from_translation(Vec3::new(centre.x, centre.y, 0.0)),
        geoms: vec![PartGeom {
            part: 0,
            outer: Solid::new(Shape::Sphere { radius: r }),
            inner: None,
            object_from_local: Affine3A::from_translation(Vec3::new(0.0, 0.0, centre.z)),
        }],
    }
}

/// Exact (f64) z-depth of the pixel-centre ray on a sphere, if it hits.
fn sphere_z_depth(cam: &Camera, u: u32, v: u32, c: Vec3, r: f32) -> Option<f64> {
    let ray = cam.pixel_ray(u, v);
    let o = ray.origin.as_dvec3();
    let d = ray.dir.as_dvec3().normalize();
    let oc = o - c.as_dvec3();
    let b = oc.dot(d);
    let disc = b * b - (oc.length_squared() - (r as f64).powi(2));
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    let forward = -cam
        .world_from_camera
        .z_axis
        .truncate()
        .as_dvec3()
        .normalize();
    Some(t * d.dot(forward))
}

#[test]
fn depth_of_known_primitives_within_a_millimetre() {
    let (c, r) = (Vec3::new(0.05, -0.02, 0.06), 0.06);
    let scene = Scene::from_placements(0, &[ball_at(c, r)], fixed_light());
    let dir = tempfile::tempdir().expect("tmp");
    for sub in ["images", "depth", "instance", "class", "part"] {
        fs::create_dir_all(dir.path().join(sub)).expect("mkdir");
    }
    // Camera straight above at height 1.0 looking down (identity rotation looks down -Z),
    // and an oblique look-at camera.
    let cams = [
        Camera::from_fov_x(
            65,
            65,
            0.7,
            Mat4::from_translation(Vec3::new(0.05, -0.02, 1.0)),
        ),
        Camera::from_fov_x(64, 48, 0.9, look_at(Vec3::new(0.5, 0.4, 0.45), c)),
    ];
    for (k, cam) in cams.iter().enumerate() {
        let view = render_view(&scene, cam, 1, k as u32);
        write_view(dir.path(), k, &view).expect("write");
        let depth =
            read_depth_png(&dir.path().join(format!("depth/frame_{k:04}.png"))).expect("depth png");
        let (mut n_ball, mut n_table) = (0, 0);
        for v in 0..cam.height {
            for u in 0..cam.width {
                let i = (v * cam.width + u) as usize;
                let got = depth.metres[i] as f64;
                match view.instance[i] {
                    2 => {
                        let want = sphere_z_depth(cam, u, v, c, r).expect("ball pixel hits");
                        assert!((got - want).abs() < 1e-3, "ball ({u},{v}): {got} vs {want}");
                        n_ball += 1;
                    }
                    1 if k == 0 => {
                        // The table top z = 0 is parallel to the image plane: z-depth 1.0.
                        assert!((got - 1.0).abs() < 1e-3, "table ({u},{v}): {got}");
                        n_table += 1;
                    }
                    _ => {}
                }
            }
        }
        assert!(n_ball > 50, "view {k}: ball covers {n_ball} px");
        if k == 0 {
            assert!(n_table > 1000);
            // Centre pixel looks straight at the ball's top: depth 1 - 0.12.
            let centre = (32 * 65 + 32) as usize;
            assert!((depth.metres[centre] - (1.0 - (c.z + r))).abs() < 1e-3);
        }
    }
}

#[test]
fn masks_agree_with_depth_and_back_projections_lie_in_boxes() {
    for seed in [3u64, 4, 5] {
        let dir = tempfile::tempdir().expect("tmp");
        let cfg = small(seed, 6, 4, 96);
        write_dataset(&cfg, dir.path(), false, &clipgrasp_core::Silent).expect("write");
        let gt = read_scene(dir.path()).expect("scene.json");
        let mut seen_parts = std::collections::HashSet::new();
        for k in 0..gt.views.len() {
            let view = read_view(dir.path(), &gt, k).expect("view");
            for v in 0..view.height() {
                for u in 0..view.width() {
                    let i = (v * view.width() + u) as usize;
                    let (inst, class, part) = (view.instance[i], view.class[i], view.part[i]);
                    let d = view.depth[i];
                    assert_eq!(inst == 0, d == 0.0, "seed {seed} view {k} ({u},{v})");
                    assert_eq!(inst == 0, class == 0);
                    assert_eq!(inst == 0, part == 0);
                    let Some(p) = view.back_project(u, v) else {
                        continue;
                    };
                    if inst == 1 {
                        assert_eq!((class, part), (1, 1));
                        assert!(gt.table.aabb.expanded(0.005).contains(p), "table {p}");
                        continue;
                    }
                    let obj = gt.object(inst).expect("instance listed in scene.json");
                    assert_eq!(class, obj.class_id);
                    assert!(
                        obj.aabb.expanded(0.005).contains(p),
                        "seed {seed} view {k} ({u},{v}): {} point {p} outside {:?}",
                        obj.class,
                        obj.aabb
                    );
                    assert!(obj.obb.contains(p, 0.005));
                    let pt = obj
                        .parts
                        .iter()
                        .find(|q| q.id == part)
                        .expect("part of object");
                    assert!(
                        pt.aabb.expanded(0.005).contains(p) && pt.obb.contains(p, 0.005),
                        "{} {}: {p} outside {:?}",
                        obj.class,
                        pt.name,
                        pt.aabb
                    );
                    seen_parts.insert(part);
                    assert!(gt.scene_aabb[0].cmple(p).all() && p.cmple(gt.scene_aabb[1]).all());
                }
            }
        }
        assert!(
            seen_parts.len() >= 4,
            "seed {seed}: parts seen {seen_parts:?}"
        );
    }
}

#[derive(Deserialize)]
struct NsFrame {
    file_path: String,
    transform_matrix: [[f32; 4]; 4],
}

#[derive(Deserialize)]
struct NsTransforms {
    fl_x: f32,
    fl_y: f32,
    cx: f32,
    cy: f32,
    w: u32,
    h: u32,
    scene_aabb: [[f32; 3]; 2],
    frames: Vec<NsFrame>,
}

#[derive(Deserialize)]
struct BlenderTransforms {
    camera_angle_x: f32,
    frames: Vec<NsFrame>,
}

#[test]
fn camera_convention_round_trips_through_transforms_files() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = SynthConfig {
        classes: Some(vec!["ball".into()]),
        ..small(21, 3, 16, 80)
    };
    write_dataset(&cfg, dir.path(), false, &clipgrasp_core::Silent).expect("write");
    let gt = read_scene(dir.path()).expect("scene");
    let read = |f: &str| fs::read_to_string(dir.path().join(f)).expect("json");
    let ns: NsTransforms = serde_json::from_str(&read("transforms.json")).expect("nerfstudio");
    let train: BlenderTransforms =
        serde_json::from_str(&read("transforms_train.json")).expect("blender train");
    let test: BlenderTransforms =
        serde_json::from_str(&read("transforms_test.json")).expect("blender test");
    assert_eq!(ns.frames.len(), 16);
    assert_eq!((train.frames.len(), test.frames.len()), (14, 2));
    assert_eq!(ns.scene_aabb[0], gt.scene_aabb[0].to_array());
    let mut checked = 0;
    for (k, f) in ns.frames.iter().enumerate() {
        assert!(dir.path().join(&f.file_path).is_file(), "{}", f.file_path);
        let pose = rigid_from_rows(&f.transform_matrix).expect("rigid pose");
        let cam = Camera {
            width: ns.w,
            height: ns.h,
            fx: ns.fl_x,
            fy: ns.fl_y,
            cx: ns.cx,
            cy: ns.cy,
            distortion: None,
            world_from_camera: pose,
        };
        // The Blender file of the same view gives the same camera.
        let split = if k % 8 == 0 { &test } else { &train };
        let bf = split
            .frames
            .iter()
            .find(|b| format!("{}.png", b.file_path) == f.file_path)
            .expect("view in its Blender split");
        let bcam = Camera::from_fov_x(ns.w, ns.h, split.camera_angle_x, {
            rigid_from_rows(&bf.transform_matrix).expect("rigid")
        });
        let view = read_view(dir.path(), &gt, k).expect("view");
        for obj in &gt.objects {
            let centre = obj.obb.center;
            let r = obj.obb.half_extents.x;
            let (uv, _) = cam.project(centre).expect("in front");
            let (buv, _) = bcam.project(centre).expect("in front");
            assert!((uv - buv).length() < 1e-2, "{uv} vs {buv}");
            let (u, v) = (uv.x.floor() as u32, uv.y.floor() as u32);
            let i = (v * ns.w + u) as usize;
            if view.instance[i] != obj.id {
                continue; // occluded by another ball
            }
            let want = sphere_z_depth(&cam, u, v, centre, r).expect("centre pixel hits");
            assert!(
                (view.depth[i] as f64 - want).abs() < 1e-3,
                "view {k} ball {}: depth {} vs {want}",
                obj.id,
                view.depth[i]
            );
            checked += 1;
        }
    }
    assert!(checked >= 40, "only {checked} of 48 ball centres visible");
}

#[test]
fn descriptions_name_objects_parts_and_table() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = SynthConfig {
        classes: Some(vec!["mug".into()]),
        ..small(2, 2, 8, 128)
    };
    write_dataset(&cfg, dir.path(), false, &clipgrasp_core::Silent).expect("write");
    let gt = read_scene(dir.path()).expect("scene");
    let mugs: Vec<_> = gt.objects.iter().collect();
    assert_eq!(mugs.len(), 2);
    assert_ne!(mugs[0].colour, mugs[1].colour, "two mugs, two colours");
    let handle_id = ClassKind::Mug.part_id(1);
    let (mut handles, mut bodies, mut tables) = (0, 0, 0);
    for k in 0..gt.views.len() {
        let view = read_view(dir.path(), &gt, k).expect("view");
        for v in 0..view.height() {
            for u in 0..view.width() {
                let i = (v * view.width() + u) as usize;
                let d = describe_pixel(&gt, &view, u, v).expect("in image");
                let obj = gt.object(view.instance[i]);
                match (view.instance[i], view.part[i]) {
                    (0, _) => assert_eq!(d.target, Target::Background),
                    (1, _) => {
                        assert_eq!(d.text, "the table");
                        tables += 1;
                    }
                    (_, p) if p == handle_id => {
                        assert_eq!(d.text, "the handle of a mug");
                        let o = obj.expect("object");
                        assert!(d
                            .phrasings
                            .contains(&format!("the handle of the {} mug", o.colour)));
                        handles += 1;
                    }
                    _ => {
                        let o = obj.expect("object");
                        let want = clipgrasp_synth::with_article(&format!("{} mug", o.colour));
                        assert_eq!(d.text, want);
                        assert!(d.phrasings.contains(&format!("the {} mug", o.colour)));
                        assert!(d
                            .phrasings
                            .iter()
                            .any(|s| s.ends_with(&format!("{} object", o.colour))));
                        bodies += 1;
                    }
                }
            }
        }
        // The whole image is mostly table; a window around a mug's projected body is the mug.
        let whole = describe_window(&gt, &view, 0, 0, view.width(), view.height()).expect("w");
        assert_eq!(whole.text, "the table");
        assert!(whole.fraction > 0.3 && whole.fraction <= 1.0);
        let o = mugs[0];
        let body_centre = o.parts[0].obb.center;
        if let Some((uv, _)) = view.camera.project(body_centre) {
            let (u, v) = (uv.x as i64 - 2, uv.y as i64 - 2);
            if u >= 0 && v >= 0 {
                let win = describe_window(&gt, &view, u as u32, v as u32, 5, 5).expect("w");
                if win.instance == o.id {
                    assert_eq!(win.target, Target::Object);
                    assert!(win.text.ends_with(&format!("{} mug", o.colour)));
                }
            }
        }
    }
    assert!(
        handles > 20 && bodies > 500 && tables > 10000,
        "{handles} {bodies} {tables}"
    );
    assert!(describe_pixel(&gt, &read_view(dir.path(), &gt, 0).expect("v"), 128, 0).is_err());
}

#[test]
fn dataset_loaders_read_the_scene_with_the_same_cameras() {
    let dir = tempfile::tempdir().expect("tmp");
    let cfg = SynthConfig {
        classes: Some(vec!["ball".into()]),
        ..small(33, 3, 9, 64)
    };
    write_dataset(&cfg, dir.path(), false, &clipgrasp_core::Silent).expect("write");
    let gt = read_scene(dir.path()).expect("scene");
    let all = clipgrasp_data::load_transforms(&dir.path().join("transforms.json"))
        .expect("nerfstudio loader");
    let train = clipgrasp_data::load_transforms(&dir.path().join("transforms_train.json"))
        .expect("blender loader");
    let test = clipgrasp_data::load_transforms(&dir.path().join("transforms_test.json"))
        .expect("blender loader");
    assert_eq!(all.frames.len(), 9);
    assert_eq!((train.frames.len(), test.frames.len()), (7, 2));
    let aabb = all.scene_aabb.expect("scene_aabb read");
    assert_eq!([aabb.min, aabb.max], gt.scene_aabb);
    assert_eq!(train.scene_aabb, Some(aabb));
    let mut checked = 0;
    for f in train.frames.iter().chain(&test.frames) {
        assert!(f.image_path.is_file(), "{}", f.image_path.display());
        let k: usize = f.stem.trim_start_matches("frame_").parse().expect("index");
        let ns = &all.frames[k].camera;
        // Both formats give the camera the renderer used.
        let ours = clipgrasp_synth::view_camera(&gt, k).expect("camera");
        for cam in [&f.camera, ns] {
            assert_eq!((cam.width, cam.height), (64, 64));
            assert!((cam.fx - ours.fx).abs() < 1e-3 && (cam.cx - ours.cx).abs() < 1e-6);
            assert!(cam
                .world_from_camera
                .abs_diff_eq(ours.world_from_camera, 1e-6));
        }
        // Project each ball's centre with the loader's camera and find the ball there.
        let view = read_view(dir.path(), &gt, k).expect("view");
        for obj in &gt.objects {
            let (uv, _) = f.camera.project(obj.obb.center).expect("in front");
            let (u, v) = (uv.x as u32, uv.y as u32);
            let i = (v * 64 + u) as usize;
            if view.instance[i] == obj.id {
                let want = sphere_z_depth(&f.camera, u, v, obj.obb.center, obj.obb.half_extents.x)
                    .expect("hits");
                assert!((view.depth[i] as f64 - want).abs() < 1e-3);
                checked += 1;
            }
        }
    }
    assert!(checked >= 20, "{checked} of 27 ball centres found");
}

/// Bilinear sample of an RGB image at continuous pixel coordinates (centres at +0.5).
fn bilinear(img: &image::RgbImage, x: f32, y: f32) -> [f32; 3] {
    let (x, y) = (x - 0.5, y - 0.5);
    let (x0, y0) = (x.floor().max(0.0) as u32, y.floor().max(0.0) as u32);
    let (x0, y0) = (x0.min(img.width() - 2), y0.min(img.height() - 2));
    let (fx, fy) = (
        (x - x0 as f32).clamp(0.0, 1.0),
        (y - y0 as f32).clamp(0.0, 1.0),
    );
    let mut out = [0.0; 3];
    for (dx, dy, w) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        let p = img.get_pixel(x0 + dx, y0 + dy);
        for c in 0..3 {
            out[c] += w * p[c] as f32 / 255.0;
        }
    }
    out
}

/// PSNR of test views against their two nearest train views, warped with ground-truth depth
/// and poses (visible points only). `flip_v` mirrors the projection as a wrong convention.
fn reprojection_psnr(dir: &Path, flip_v: bool) -> (f64, usize) {
    let gt = read_scene(dir).expect("scene");
    let rgb: Vec<image::RgbImage> = gt
        .views
        .iter()
        .map(|v| image::open(dir.join(&v.rgb)).expect("png").to_rgb8())
        .collect();
    let views: Vec<_> = (0..gt.views.len())
        .map(|k| read_view(dir, &gt, k).expect("view"))
        .collect();
    let (mut sq, mut n) = (0.0f64, 0usize);
    for t in (0..gt.views.len()).filter(|&k| gt.views[k].split == "test") {
        let origin = views[t].camera.origin();
        let mut train: Vec<usize> = (0..gt.views.len())
            .filter(|&k| gt.views[k].split == "train")
            .collect();
        train.sort_by(|&a, &b| {
            let da = (views[a].camera.origin() - origin).length();
            let db = (views[b].camera.origin() - origin).length();
            da.total_cmp(&db)
        });
        let (w, h) = (views[t].width(), views[t].height());
        for &j in &train[..2] {
            let cam = &views[j].camera;
            for v in 0..h {
                for u in 0..w {
                    let Some(p) = views[t].back_project(u, v) else {
                        continue;
                    };
                    let Some((mut uv, z)) = cam.project(p) else {
                        continue;
                    };
                    if flip_v {
                        uv.y = h as f32 - uv.y;
                    }
                    if uv.x < 1.0 || uv.y < 1.0 || uv.x > w as f32 - 1.0 || uv.y > h as f32 - 1.0 {
                        continue;
                    }
                    let k = (uv.y as u32 * w + uv.x as u32) as usize;
                    if (views[j].depth[k] - z).abs() > 0.003 {
                        continue; // occluded in the train view
                    }
                    let a = rgb[t].get_pixel(u, v);
                    let b = bilinear(&rgb[j], uv.x, uv.y);
                    for c in 0..3 {
                        let e = (a[c] as f32 / 255.0 - b[c]) as f64;
                        sq += e * e;
                    }
                    n += 1;
                }
            }
        }
    }
    (10.0 * (3.0 * n as f64 / sq).log10(), n)
}

#[test]
fn test_views_are_photo_consistent_with_train_views_through_depth_and_poses() {
    // End-to-end check of poses, intrinsics and depth, and of how close to Lambertian the
    // images are (what a radiance field needs): warp every test pixel into the nearest train
    // views with the ground truth and compare colours.
    let dir = tempfile::tempdir().expect("tmp");
    write_dataset(
        &small(7, 5, 32, 160),
        dir.path(),
        false,
        &clipgrasp_core::Silent,
    )
    .expect("write");
    let (psnr, n) = reprojection_psnr(dir.path(), false);
    println!("reprojection PSNR {psnr:.2} dB over {n} pixels");
    assert!(n > 50_000, "{n} consistent pixels");
    assert!(psnr > 28.0, "reprojection PSNR {psnr:.2} dB");
    // A wrong convention (image v mirrored) is caught.
    let (bad, _) = reprojection_psnr(dir.path(), true);
    println!("with v mirrored: {bad:.2} dB");
    assert!(bad < psnr - 8.0, "mirrored {bad:.2} vs {psnr:.2}");
}
