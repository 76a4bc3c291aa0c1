//! Importing posed images made elsewhere, as a stage: a COLMAP sparse model (text or binary;
//! `clipgrasp_data::import_colmap` does the conversion) becomes a dataset folder that every
//! later stage reads: a nerfstudio `transforms.json` with the scene box, the optional
//! train/test split, `calibration.json` with `world_from_nerf` (the normalisation undone, in
//! metres when `metres_per_unit` is known), and `import.json` (what was read, what was
//! skipped and why, the settings).

use std::path::{Path, PathBuf};

use clipgrasp_core::{write_atomic_with, write_json_atomic, Camera, Progress};
use clipgrasp_data::{import_colmap, nerfstudio_transforms, ColmapModel};
pub use clipgrasp_data::{CentreSource, ColmapImportConfig, ModelFormat, SimilarityParts};
use serde::{Deserialize, Serialize};

use crate::error::{create_dir, invalid, PipelineError, Result};

/// What to import and where to.
#[derive(Clone, Debug)]
pub struct ColmapImportOptions {
    /// The model folder (`sparse/0`: `cameras`, `images`, optional `points3D`, `.bin` or `.txt`).
    pub model: PathBuf,
    /// The image folder the model's image names are relative to; `None`: `images/` beside
    /// the model's `sparse/` folder (COLMAP's project layout), else beside the model.
    pub images: Option<PathBuf>,
    /// Output dataset folder.
    pub out: PathBuf,
    /// Copy the images into `<out>/images/` (a self-contained folder) instead of referring to
    /// them by absolute path.
    pub copy_images: bool,
    /// Write into a non-empty folder that is not an earlier import.
    pub force: bool,
    /// Placement of the scene.
    pub config: ColmapImportConfig,
}

/// `import.json`: the record of an import.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ImportRecord {
    /// The model folder read.
    pub model: PathBuf,
    /// Its format.
    pub format: ModelFormat,
    /// The image folder.
    pub images: PathBuf,
    /// Images registered in the model, 3D points in it.
    pub model_images: usize,
    pub model_points: usize,
    /// Frames written to `transforms.json`.
    pub frames: usize,
    /// Frames of `transforms_train.json` / `transforms_test.json` (0 without a split).
    pub train_frames: usize,
    pub test_frames: usize,
    /// Images left out: name and reason.
    pub skipped: Vec<(String, String)>,
    /// How the scene centre was found.
    pub centre: CentreSource,
    /// Fraction of cameras whose up agrees with +Z within 60 degrees after the import.
    pub up_agreement: f64,
    /// The turn about +Z (degrees) that put the 3D points' major horizontal axis along +X
    /// (`None`: not normalised, `canonical_yaw = false`, or no clear axis).
    #[serde(default)]
    pub canonical_yaw_deg: Option<f64>,
    /// How the turn about +Z was chosen, or why it was left alone.
    #[serde(default)]
    pub yaw_note: String,
    /// 3D points the scene box came from (0: a cube from the camera distance).
    pub box_points: usize,
    /// The scene box in the dataset's frame.
    pub scene_aabb: [[f32; 3]; 2],
    /// Maps the dataset's frame to the model's frame (times `metres_per_unit`).
    pub world_from_nerf: SimilarityParts,
    /// Images copied into `<out>/images/`.
    pub copied_images: bool,
    /// The settings.
    pub config: ColmapImportConfig,
}

/// What [`import_colmap_model`] wrote.
#[derive(Clone, Debug)]
pub struct ColmapImportOutcome {
    pub record: ImportRecord,
    /// `<out>/transforms.json`.
    pub transforms: PathBuf,
    /// `<out>/calibration.json`.
    pub calibration: PathBuf,
}

impl ColmapImportOutcome {
    /// What the import read and chose, as the lines the command line prints.
    pub fn summary(&self) -> Vec<String> {
        let r = &self.record;
        let mut lines = vec![format!(
            "{} images of {} ({:?} model, {} points) -> {}{}",
            r.frames,
            r.model_images,
            r.format,
            r.model_points,
            self.transforms.display(),
            if r.test_frames > 0 {
                format!(" ({} train / {} test)", r.train_frames, r.test_frames)
            } else {
                String::new()
            }
        )];
        lines.extend(
            r.skipped
                .iter()
                .map(|(name, why)| format!("  skipped {name}: {why}")),
        );
        let [lo, hi] = r.scene_aabb;
        lines.push(format!(
            "centre from {:?}, up agreement {:.0} %, scene box {:?}..{:?} ({}), world_from_nerf scale {:.4} -> {}",
            r.centre,
            100.0 * r.up_agreement,
            lo,
            hi,
            if r.box_points > 0 {
                format!("from {} points", r.box_points)
            } else {
                "from the camera distance".to_string()
            },
            r.world_from_nerf.scale,
            self.calibration.display()
        ));
        lines.push(format!("turn about +Z: {}", r.yaw_note));
        lines
    }
}

/// The image folder of a COLMAP project: `<project>/images` for `<project>/sparse/0`, or
/// `images` beside the model folder.
fn default_images(model: &Path) -> Option<PathBuf> {
    let candidates = [
        model
            .parent()
            .and_then(Path::parent)
            .map(|p| p.join("images")),
        model.parent().map(|p| p.join("images")),
        Some(model.join("images")),
    ];
    candidates.into_iter().flatten().find(|p| p.is_dir())
}

fn check_out(out: &Path, force: bool) -> Result<()> {
    let Ok(mut entries) = std::fs::read_dir(out) else {
        return Ok(());
    };
    let non_empty = entries.next().is_some();
    if non_empty && !force && !out.join("import.json").is_file() {
        return Err(invalid!(
            "{}: is not empty and holds no earlier import (import.json); choose another --out or pass --force",
            out.display()
        ));
    }
    Ok(())
}

fn copy_image(from: &Path, to: &Path) -> Result<()> {
    if let Some(dir) = to.parent() {
        create_dir(dir)?;
    }
    write_atomic_with(to, |tmp| std::fs::copy(from, tmp).map(|_| ()))?;
    Ok(())
}

/// Reads the model, converts it ([`clipgrasp_data::import_colmap`]) and writes the dataset
/// folder. Nothing is written before the model and every image have been checked.
pub fn import_colmap_model(
    opts: &ColmapImportOptions,
    progress: &dyn Progress,
) -> Result<ColmapImportOutcome> {
    let (model, format) = ColmapModel::read(&opts.model)?;
    let images = match &opts.images {
        Some(p) => p.clone(),
        None => default_images(&opts.model).ok_or_else(|| {
            invalid!(
                "{}: no image folder found beside the model (looked for ../../images, ../images); pass --images",
                opts.model.display()
            )
        })?,
    };
    let imported = import_colmap(&model, &opts.model, &images, &opts.config)?;
    check_out(&opts.out, opts.force)?;
    create_dir(&opts.out)?;
    let images_abs = std::fs::canonicalize(&images).map_err(|cause| PipelineError::Read {
        path: images.clone(),
        cause,
    })?;

    progress.begin(
        if opts.copy_images {
            "copying images"
        } else {
            "checking images"
        },
        imported.frames.len() as u64,
        "images",
    );
    let mut listed: Vec<(String, &Camera)> = Vec::with_capacity(imported.frames.len());
    for f in &imported.frames {
        let file_path = if opts.copy_images {
            let rel = Path::new("images").join(&f.name);
            copy_image(&f.image_path, &opts.out.join(&rel))?;
            rel.to_string_lossy().into_owned()
        } else {
            images_abs.join(&f.name).to_string_lossy().into_owned()
        };
        listed.push((file_path, &f.camera));
        progress.advance(1);
    }
    progress.end();

    let aabb = imported.scene_aabb;
    let transforms = opts.out.join("transforms.json");
    write_json_atomic(&transforms, &nerfstudio_transforms(&listed, Some(&aabb)))?;
    let (mut train, mut test) = (Vec::new(), Vec::new());
    let every = opts.config.test_every;
    if every > 0 {
        for (i, f) in listed.iter().enumerate() {
            if i % every == 0 {
                test.push(f.clone());
            } else {
                train.push(f.clone());
            }
        }
        if train.is_empty() {
            return Err(invalid!(
                "test_every = {every} leaves no training frame out of {}",
                listed.len()
            ));
        }
        write_json_atomic(
            &opts.out.join("transforms_train.json"),
            &nerfstudio_transforms(&train, Some(&aabb)),
        )?;
        write_json_atomic(
            &opts.out.join("transforms_test.json"),
            &nerfstudio_transforms(&test, Some(&aabb)),
        )?;
    }
    let calibration = opts.out.join("calibration.json");
    write_json_atomic(
        &calibration,
        &serde_json::json!({
            "world_from_nerf": imported.world_from_nerf,
            "_note": "world_from_nerf maps this dataset's frame to the COLMAP model's frame \
                      (times metres_per_unit). Add world_from_base, the robot base's pose in \
                      that frame, before planning grasps.",
        }),
    )?;
    let record = ImportRecord {
        model: opts.model.clone(),
        format,
        images: images_abs,
        model_images: model.images.len(),
        model_points: model.points.len(),
        frames: listed.len(),
        train_frames: train.len(),
        test_frames: test.len(),
        skipped: imported.skipped.clone(),
        centre: imported.centre,
        up_agreement: imported.up_agreement,
        canonical_yaw_deg: imported.canonical_yaw_deg,
        yaw_note: imported.yaw_note.clone(),
        box_points: imported.box_points,
        scene_aabb: [aabb.min.to_array(), aabb.max.to_array()],
        world_from_nerf: imported.world_from_nerf,
        copied_images: opts.copy_images,
        config: opts.config.clone(),
    };
    write_json_atomic(&opts.out.join("import.json"), &record)?;
    Ok(ColmapImportOutcome {
        record,
        transforms,
        calibration,
    })
}
