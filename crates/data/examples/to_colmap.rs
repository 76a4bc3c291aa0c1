//! Writes the cameras of a `transforms*.json` (Blender or nerfstudio) as a COLMAP sparse
//! model, optionally seen through an arbitrary similarity (COLMAP's own frame is arbitrary),
//! so that `clipgrasp import colmap` can be checked against the original file
//! (`bench/colmap_lego.sh`).
//!
//! usage: cargo run --release -p clipgrasp-data --example to_colmap -- \
//!            TRANSFORMS OUT_MODEL_DIR [text|binary] [--arbitrary-frame]
//! Image names are the file names relative to the folder of the first frame's image.

use std::path::Path;

use clipgrasp_data::{load_transforms, ColmapModel};
use glam::{DMat3, DQuat, DVec3, Mat4};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 2 {
        return Err(
            "usage: to_colmap TRANSFORMS OUT_MODEL_DIR [text|binary] [--arbitrary-frame]".into(),
        );
    }
    let ds = load_transforms(Path::new(&args[0]))?;
    let root = ds.frames[0]
        .image_path
        .parent()
        .ok_or("the first image has no folder")?
        .to_path_buf();
    let arbitrary = args.iter().any(|a| a == "--arbitrary-frame");
    // model_from_original: scale 0.37, a rotation with no special axis, an offset.
    let (s, r, t) = (
        0.37,
        DMat3::from_quat(DQuat::from_euler(glam::EulerRot::XYZ, 0.9, -0.4, 2.2)),
        DVec3::new(3.0, -1.5, 0.7),
    );
    let frames: Vec<(String, clipgrasp_core::Camera)> = ds
        .frames
        .iter()
        .map(|f| {
            let name = f
                .image_path
                .strip_prefix(&root)
                .unwrap_or(&f.image_path)
                .to_string_lossy()
                .into_owned();
            let mut cam = f.camera;
            if arbitrary {
                let m = cam.world_from_camera.as_dmat4();
                let rot = r * DMat3::from_mat4(m);
                let o = s * (r * m.w_axis.truncate()) + t;
                cam.world_from_camera = Mat4::from_cols(
                    rot.x_axis.as_vec3().extend(0.0),
                    rot.y_axis.as_vec3().extend(0.0),
                    rot.z_axis.as_vec3().extend(0.0),
                    o.as_vec3().extend(1.0),
                );
            }
            (name, cam)
        })
        .collect();
    let model = ColmapModel::from_cameras(&frames);
    let out = Path::new(&args[1]);
    match args.get(2).map(String::as_str) {
        Some("text") => model.write_text(out)?,
        _ => model.write_binary(out)?,
    }
    println!(
        "{} images, {} cameras -> {} (images in {})",
        model.images.len(),
        model.cameras.len(),
        out.display(),
        root.display()
    );
    Ok(())
}
