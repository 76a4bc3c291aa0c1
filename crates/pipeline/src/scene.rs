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
