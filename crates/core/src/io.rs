//! The one atomic writer of clipgrasp: every result, checkpoint, cache entry and image is
//! written to `<name>.tmp` beside its destination, flushed to disk, then renamed over it. A
//! reader (or a later `--resume`) therefore sees either the previous file or the new one,
//! never a half-written one, even after a SIGKILL; a failed write leaves the previous file in
//! place and removes its temp file.

use std::io::Write;
use std::path::{Path, PathBuf};

use crate::error::CoreError;

/// `<path>.tmp`: the temp file beside `path` (same folder, so the rename is atomic).
pub fn temp_path(path: &Path) -> PathBuf {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    PathBuf::from(tmp)
}

/// Writes `path` atomically: `write` fills the temp file it is given (by path, for writers
/// such as safetensors' that open files themselves), which is then synced and renamed over
/// `path`. On failure the temp file is removed and `path` is untouched.
pub fn write_atomic_with<F>(path: &Path, write: F) -> Result<(), CoreError>
where
    F: FnOnce(&Path) -> std::io::Result<()>,
{
    let tmp = temp_path(path);
    let done = write(&tmp)
        .and_then(|()| std::fs::File::open(&tmp)?.sync_all())
        .and_then(|()| std::fs::rename(&tmp, path));
    done.map_err(|cause| {
        let _ = std::fs::remove_file(&tmp);
        CoreError::Write {
            path: path.to_path_buf(),
            cause,
        }
    })
}

/// Writes `bytes` to `path` atomically.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), CoreError> {
    write_atomic_with(path, |tmp| {
        let mut f = std::fs::File::create(tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    })
}

/// Writes `value` as pretty-printed JSON (with a final newline) to `path` atomically.
pub fn write_json_atomic<T: serde::Serialize + ?Sized>(
    path: &Path,
    value: &T,
) -> Result<(), CoreError> {
    let mut text = serde_json::to_vec_pretty(value).map_err(|e| CoreError::Write {
        path: path.to_path_buf(),
        cause: std::io::Error::other(e),
    })?;
    text.push(b'\n');
    write_atomic(path, &text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_and_leaves_no_temp() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("a.json");
        write_atomic(&p, b"one").expect("first write");
        write_json_atomic(&p, &serde_json::json!({"k": 2})).expect("second write");
        assert_eq!(
            std::fs::read_to_string(&p).expect("read"),
            "{\n  \"k\": 2\n}\n"
        );
        assert!(!temp_path(&p).exists());
        assert_eq!(temp_path(&p), dir.path().join("a.json.tmp"));
    }

    #[test]
    fn a_failed_write_keeps_the_old_file_and_removes_the_temp() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("ckpt.bin");
        write_atomic(&p, b"old").expect("first write");
        let e = write_atomic_with(&p, |tmp| {
            std::fs::write(tmp, b"half")?;
            Err(std::io::Error::other("disk full"))
        })
        .expect_err("the write fails");
        assert_eq!(std::fs::read(&p).expect("read"), b"old");
        assert!(!temp_path(&p).exists());
        assert_eq!(
            e.to_string(),
            format!("cannot write {}: disk full", p.display())
        );
        // The cause is in the message once, not repeated as a source.
        assert!(std::error::Error::source(&e).is_none());
    }

    #[test]
    fn a_missing_folder_names_the_destination() {
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join("no/such/dir/x.json");
        let e = write_atomic(&p, b"x").expect_err("no folder");
        assert!(matches!(e, CoreError::Write { path, .. } if path == p));
    }
}
