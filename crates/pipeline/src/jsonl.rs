//! JSON-lines logs appended to as training goes (`train_log.jsonl`): one object a line, each
//! line written whole, so a killed run leaves every finished line readable.

use std::io::Write as _;
use std::path::PathBuf;

use serde::Serialize;

use crate::error::Result;

/// An open JSON-lines log.
pub(crate) struct JsonLog {
    file: std::fs::File,
    path: PathBuf,
}

impl JsonLog {
    /// Opens `path` for appending (created when missing).
    pub(crate) fn open(path: PathBuf) -> Result<Self> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|cause| clipgrasp_core::WriteError {
                path: path.clone(),
                cause,
            })?;
        Ok(Self { file, path })
    }

    /// Appends `line` as one line of JSON.
    pub(crate) fn append(&mut self, line: &impl Serialize) -> Result<()> {
        let written = serde_json::to_vec(line)
            .map_err(std::io::Error::other)
            .and_then(|mut text| {
                text.push(b'\n');
                self.file.write_all(&text)
            });
        written.map_err(|cause| clipgrasp_core::WriteError {
            path: self.path.clone(),
            cause,
        })?;
        Ok(())
    }
}
