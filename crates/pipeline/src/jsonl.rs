//! JSON-lines logs appended to as training goes (`train_log.jsonl`): one object a line, each
//! line written whole, so a killed run leaves every finished line readable. A resumed run
//! first cuts its log back to the checkpoint it resumed from ([`JsonLog::resume`]): the lines a
//! killed run wrote after its last checkpoint describe steps that are done again, and a half
//! line at the end is dropped.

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
    /// A new log at `path` (an earlier one, of a run that never reached a checkpoint, is
    /// replaced).
    pub(crate) fn create(path: PathBuf) -> Result<Self> {
        clipgrasp_core::write_atomic(&path, b"")?;
        Self::open(path)
    }

    /// The log of a run resumed at step `step`: the lines whose `key` is at most `step` are kept
    /// (rewritten atomically), the rest and any line that does not parse are dropped, and the
    /// log is opened for appending.
    pub(crate) fn resume(path: PathBuf, key: &str, step: u64) -> Result<Self> {
        let text = std::fs::read_to_string(&path).unwrap_or_default();
        let mut kept = String::with_capacity(text.len());
        for line in text.lines() {
            let at = serde_json::from_str::<serde_json::Value>(line)
                .ok()
                .and_then(|v| v.get(key).and_then(serde_json::Value::as_u64));
            if at.is_some_and(|s| s <= step) {
                kept.push_str(line);
                kept.push('\n');
            }
        }
        if kept != text {
            clipgrasp_core::write_atomic(&path, kept.as_bytes())?;
        }
        Self::open(path)
    }

    /// Opens `path` for appending (created when missing).
    fn open(path: PathBuf) -> Result<Self> {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&path)
            .map_err(|cause| clipgrasp_core::CoreError::Write {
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
        written.map_err(|cause| clipgrasp_core::CoreError::Write {
            path: self.path.clone(),
            cause,
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Serialize)]
    struct Line {
        step: u64,
    }

    fn read(p: &std::path::Path) -> String {
        std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{e}"))
    }

    #[test]
    fn resume_keeps_the_lines_up_to_the_checkpoint_and_drops_a_half_line() {
        let d = tempfile::tempdir().unwrap_or_else(|e| panic!("{e}"));
        let p = d.path().join("log.jsonl");
        std::fs::write(&p, "{\"step\":5}\n{\"step\":10}\n{\"step\":15}\n{\"st")
            .unwrap_or_else(|e| panic!("{e}"));
        let mut log = JsonLog::resume(p.clone(), "step", 10).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read(&p), "{\"step\":5}\n{\"step\":10}\n");
        log.append(&Line { step: 15 })
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read(&p), "{\"step\":5}\n{\"step\":10}\n{\"step\":15}\n");
        // A missing log resumes empty; `create` replaces an old one.
        let q = d.path().join("new.jsonl");
        JsonLog::resume(q.clone(), "step", 3).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read(&q), "");
        JsonLog::create(p.clone()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(read(&p), "");
    }
}
