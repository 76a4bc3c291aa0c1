//! Generating a ground-truth tabletop scene (ToyBox-style, as evaluated in the paper via
//! NeSF's ToyBox13) with `clipgrasp-synth`, as a stage.

use std::path::Path;

use clipgrasp_core::Progress;
use clipgrasp_synth::{write_dataset, DatasetSummary, SynthConfig};

use crate::error::Result;

/// Checks `cfg`, then renders the scene's views with their ground truth into `out` (which
/// must be empty or an earlier synth output unless `force`).
pub fn synth_scene(
    cfg: &SynthConfig,
    out: &Path,
    force: bool,
    progress: &dyn Progress,
) -> Result<DatasetSummary> {
    // Check everything before touching the output folder.
    cfg.validate()?;
    progress.begin("rendering", cfg.views as u64, "views");
    let summary = write_dataset(cfg, out, force, progress);
    progress.end();
    Ok(summary?)
}

/// A generated scene held in memory to render arbitrary views: the simulated wrist camera
/// (`clipgrasp sim-camera`) renders what a camera on the arm would see.
pub struct SimScene {
    pub scene: clipgrasp_synth::Scene,
    size: u32,
    fov_x_deg: f32,
}

impl SimScene {
    /// The scene `clipgrasp synth --seed S --objects N [--classes ..]` generates, to be
    /// rendered at `size` x `size` pixels with a horizontal field of view `fov_x_deg`.
    pub fn generate(
        seed: u64,
        objects: usize,
        classes: Option<Vec<String>>,
        size: u32,
        fov_x_deg: f32,
    ) -> Result<SimScene> {
        let cfg = SynthConfig {
            seed,
            objects,
            classes,
            size,
            ..SynthConfig::default()
        };
        cfg.validate()?;
        if !(fov_x_deg > 1.0 && fov_x_deg < 170.0) {
            return Err(crate::error::invalid!(
                "field of view {fov_x_deg} degrees is not in (1, 170)"
            ));
        }
        Ok(SimScene {
            scene: clipgrasp_synth::generate(&cfg)?,
            size,
            fov_x_deg,
        })
    }

    /// The view of a camera at `base_from_camera` (robot base frame, OpenGL camera): its
    /// intrinsics and sRGB bytes (one sample per pixel).
    pub fn render_base_camera(
        &self,
        base_from_camera: &clipgrasp_grasp::nalgebra::Isometry3<f64>,
    ) -> (clipgrasp_core::Camera, Vec<u8>) {
        let h = base_from_camera.to_homogeneous();
        let mut cols = [0f32; 16];
        for c in 0..4 {
            for r in 0..4 {
                cols[c * 4 + r] = h[(r, c)] as f32;
            }
        }
        let world_from_camera = self.scene.world_from_base * glam::Mat4::from_cols_array(&cols);
        let cam = clipgrasp_core::Camera::from_fov_x(
            self.size,
            self.size,
            self.fov_x_deg.to_radians(),
            world_from_camera,
        );
        let view = clipgrasp_synth::render_view(&self.scene, &cam, 1, 0);
        let mut intrinsics = cam;
        intrinsics.world_from_camera = glam::Mat4::IDENTITY;
        (intrinsics, view.rgb)
    }
}
