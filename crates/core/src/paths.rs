//! Paths as a run folder's config files store them, so that a whole output folder (a demo's
//! or a benchmark's `run/`, `scene/`, `features/` and `model/` side by side) can be moved or
//! copied and still be reused and queried.
//!
//! A path that lies inside the run folder or beside it (inside the run folder's parent) is
//! stored relative to the run folder (`.`, `../scene/transforms_train.json`); any other path
//! is stored absolute. Reading joins a relative stored path onto the run folder, so files
//! written before paths were stored this way (all absolute) still read the same.

use std::path::{Component, Path, PathBuf};

/// `path` without `.` components and with each `..` folded into the folder before it (a
/// lexical cleanup: symbolic links are not followed).
pub fn clean_path(path: &Path) -> PathBuf {
    let mut out = PathBuf::new();
    for c in path.components() {
        match c {
            Component::CurDir => {}
            Component::ParentDir => {
                let folded = matches!(out.components().next_back(), Some(Component::Normal(_)));
                if folded {
                    out.pop();
                } else if !out.has_root() {
                    out.push("..");
                }
            }
            other => out.push(other.as_os_str()),
        }
    }
    if out.as_os_str().is_empty() {
        out.push(".");
    }
    out
}

/// `path` made absolute against the current directory ([`std::path::absolute`], no file
/// system access beyond reading the current directory) and cleaned by [`clean_path`].
pub fn absolute_clean(path: &Path) -> std::io::Result<PathBuf> {
    std::path::absolute(path).map(|p| clean_path(&p))
}

/// [`absolute_clean`], or `path` cleaned as it is when the current directory cannot be read.
fn absolute_or_clean(path: &Path) -> PathBuf {
    absolute_clean(path).unwrap_or_else(|_| clean_path(path))
}

/// How the config of the run folder `dir` stores `path` (see the module header).
pub fn store_path(dir: &Path, path: &Path) -> PathBuf {
    let dir = absolute_or_clean(dir);
    let path = absolute_or_clean(path);
    if let Ok(rest) = path.strip_prefix(&dir) {
        return clean_path(rest);
    }
    match dir.parent() {
        Some(parent) if parent.parent().is_some() => match path.strip_prefix(parent) {
            Ok(rest) => Path::new("..").join(rest),
            Err(_) => path,
        },
        _ => path,
    }
}

/// The path that the config of the run folder `dir` means by `stored` (cleaned by
/// [`clean_path`], also when it was stored absolute, as older files stored every path).
pub fn resolve_path(dir: &Path, stored: &Path) -> PathBuf {
    if stored.is_absolute() {
        clean_path(stored)
    } else {
        absolute_or_clean(&dir.join(stored))
    }
}

/// A model given as a folder or as a hub id: a folder is stored as [`store_path`] stores it,
/// anything else (a hub id such as `openai/clip-vit-base-patch32`) as it is.
pub fn store_model(dir: &Path, model: &str) -> String {
    if Path::new(model).is_dir() {
        store_path(dir, Path::new(model)).display().to_string()
    } else {
        model.to_string()
    }
}

/// The inverse of [`store_model`]: a relative entry naming a folder beside the run is that
/// folder; anything else (a hub id, an absolute folder) is kept as it is.
pub fn resolve_model(dir: &Path, stored: &str) -> String {
    let p = Path::new(stored);
    if p.is_relative() {
        let joined = resolve_path(dir, p);
        if joined.is_dir() {
            return joined.display().to_string();
        }
    }
    stored.to_string()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paths_beside_the_run_are_stored_relative_and_resolve_back() {
        let dir = Path::new("/data/demo/run");
        let cases = [
            ("/data/demo/run", "."),
            ("/data/demo/run/rgb.safetensors", "rgb.safetensors"),
            (
                "/data/demo/scene/transforms_train.json",
                "../scene/transforms_train.json",
            ),
            ("/data/demo/features", "../features"),
            ("/data/other/x.json", "/data/other/x.json"),
            ("/elsewhere/model", "/elsewhere/model"),
        ];
        for (path, want) in cases {
            let stored = store_path(dir, Path::new(path));
            assert_eq!(stored, Path::new(want), "{path}");
            assert_eq!(resolve_path(dir, &stored), Path::new(path), "{path}");
        }
        // Moved: the relative entries follow the folder, the absolute ones stay.
        let moved = Path::new("/mnt/copy/run");
        assert_eq!(
            resolve_path(moved, Path::new("../scene/transforms_train.json")),
            Path::new("/mnt/copy/scene/transforms_train.json")
        );
        assert_eq!(
            resolve_path(moved, Path::new("/elsewhere/model")),
            Path::new("/elsewhere/model")
        );
        // An older file's absolute path with `..` in it reads cleaned, as a new `--data` is.
        assert_eq!(
            resolve_path(dir, Path::new("/data/cwd/../scene/t.json")),
            Path::new("/data/scene/t.json")
        );
    }

    #[test]
    fn a_run_folder_at_the_top_stores_its_neighbours_absolute() {
        // The parent of `/run` is the root: nothing "beside" it is made relative.
        assert_eq!(
            store_path(Path::new("/run"), Path::new("/scene/t.json")),
            Path::new("/scene/t.json")
        );
    }

    #[test]
    fn absolute_clean_joins_the_current_directory_and_cleans() {
        let cwd = std::env::current_dir().expect("current dir");
        let got = absolute_clean(Path::new("a/./b/../c")).expect("absolute");
        assert_eq!(got, cwd.join("a/c"));
        assert_eq!(
            absolute_clean(Path::new("/x/../y")).expect("absolute"),
            Path::new("/y")
        );
    }

    #[test]
    fn lexical_cleanup() {
        assert_eq!(clean_path(Path::new("/a/b/../c/./d")), Path::new("/a/c/d"));
        assert_eq!(clean_path(Path::new("a/../../b")), Path::new("../b"));
        assert_eq!(clean_path(Path::new("/..")), Path::new("/"));
        assert_eq!(clean_path(Path::new("./")), Path::new("."));
    }

    #[test]
    fn hub_ids_are_kept_and_model_folders_follow_the_run() {
        let root = std::env::temp_dir().join(format!("cg-paths-{}", std::process::id()));
        let run = root.join("run");
        let model = root.join("model");
        std::fs::create_dir_all(&run).expect("run dir");
        std::fs::create_dir_all(&model).expect("model dir");
        let id = "openai/clip-vit-base-patch32";
        assert_eq!(store_model(&run, id), id);
        assert_eq!(resolve_model(&run, id), id);
        let stored = store_model(&run, &model.display().to_string());
        assert_eq!(stored, "../model");
        assert_eq!(resolve_model(&run, &stored), model.display().to_string());
        std::fs::remove_dir_all(&root).expect("cleanup");
    }
}
