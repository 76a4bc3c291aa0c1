//! The compact CLIP trained on generated scenes, fine-tuned on region crops and then on
//! centre-labelled part windows (`models/clipgrasp-tiny-parts`, see its README), built into
//! the library so that the demo runs offline from any folder.

use std::path::{Path, PathBuf};

use crate::error::{create_dir, Result};

/// `(file name, bytes)` of the bundled model folder.
pub const FILES: [(&str, &[u8]); 5] = [
    (
        "config.json",
        include_bytes!("../../../models/clipgrasp-tiny-parts/config.json"),
    ),
    (
        "model.safetensors",
        include_bytes!("../../../models/clipgrasp-tiny-parts/model.safetensors"),
    ),
    (
        "preprocessor_config.json",
        include_bytes!("../../../models/clipgrasp-tiny-parts/preprocessor_config.json"),
    ),
    (
        "training_words.json",
        include_bytes!("../../../models/clipgrasp-tiny-parts/training_words.json"),
    ),
    (
        "query_defaults.json",
        include_bytes!("../../../models/clipgrasp-tiny-parts/query_defaults.json"),
    ),
];

/// Writes the bundled model into `<out>/model` (files that already hold the same bytes are
/// left alone) and returns that folder.
pub fn bundled_model_dir(out: &Path) -> Result<PathBuf> {
    let dir = out.join("model");
    create_dir(&dir)?;
    for (name, bytes) in FILES {
        let p = dir.join(name);
        if std::fs::read(&p).map(|b| b != *bytes).unwrap_or(true) {
            clipgrasp_core::write_atomic(&p, bytes)?;
        }
    }
    Ok(dir)
}
