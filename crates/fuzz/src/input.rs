//! Fuzz inputs: a bundle of named files, written into a folder before each execution and read
//! back from a saved crash folder for replay.

use std::path::Path;

/// What a file holds; picks the structure-aware mutations applied to it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// JSON text.
    Json,
    /// Whitespace-separated text with numeric fields (COLMAP `.txt`, `merges.txt`).
    Text,
    /// A safetensors file (8-byte little-endian header length, JSON header, data).
    Safetensors,
    /// A PNG image (chunks with CRCs).
    Png,
    /// Any other bytes (JPEG, COLMAP `.bin`).
    Bytes,
}

impl Kind {
    /// The kind a file name suggests.
    pub fn of_name(name: &str) -> Kind {
        let ext = name.rsplit('.').next().unwrap_or("");
        match ext {
            "json" => Kind::Json,
            "txt" => Kind::Text,
            "safetensors" => Kind::Safetensors,
            "png" => Kind::Png,
            _ => Kind::Bytes,
        }
    }
}

/// One file of an input: a path relative to the input's folder (may hold `/`), and bytes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct FileInput {
    /// Relative path, e.g. `train/r_0.png`.
    pub name: String,
    /// How it is mutated.
    pub kind: Kind,
    /// Its content.
    pub bytes: Vec<u8>,
}

impl FileInput {
    /// A file whose kind follows from its name.
    pub fn new(name: impl Into<String>, bytes: impl Into<Vec<u8>>) -> Self {
        let name = name.into();
        Self {
            kind: Kind::of_name(&name),
            name,
            bytes: bytes.into(),
        }
    }
}

/// A fuzz input: the files a target reads.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct Input {
    /// The files, in a fixed order.
    pub files: Vec<FileInput>,
}

impl Input {
    /// An input of one file.
    pub fn single(name: &str, bytes: impl Into<Vec<u8>>) -> Self {
        Self {
            files: vec![FileInput::new(name, bytes)],
        }
    }

    /// Reads every file under `dir` (recursively; `message.txt`, written next to saved
    /// findings, is skipped).
    pub fn read_dir(dir: &Path) -> std::io::Result<Input> {
        fn walk(root: &Path, dir: &Path, out: &mut Vec<FileInput>) -> std::io::Result<()> {
            let mut entries: Vec<_> = std::fs::read_dir(dir)?.collect::<Result<_, _>>()?;
            entries.sort_by_key(|e| e.file_name());
            for e in entries {
                let p = e.path();
                if p.is_dir() {
                    walk(root, &p, out)?;
                } else {
                    let rel = p.strip_prefix(root).unwrap_or(&p).to_string_lossy();
                    let rel = rel.replace('\\', "/");
                    if rel != "message.txt" {
                        out.push(FileInput::new(rel, std::fs::read(&p)?));
                    }
                }
            }
            Ok(())
        }
        let mut files = Vec::new();
        walk(dir, dir, &mut files)?;
        Ok(Input { files })
    }

    /// Writes every file under `dir` (created, with the files' sub-folders).
    pub fn write_to(&self, dir: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(dir)?;
        for f in &self.files {
            let p = dir.join(&f.name);
            if let Some(parent) = p.parent() {
                std::fs::create_dir_all(parent)?;
            }
            std::fs::write(&p, &f.bytes)?;
        }
        Ok(())
    }

    /// Total size in bytes.
    pub fn len(&self) -> usize {
        self.files.iter().map(|f| f.bytes.len()).sum()
    }

    /// No file, or only empty ones.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The file named `name`.
    pub fn file(&self, name: &str) -> Option<&FileInput> {
        self.files.iter().find(|f| f.name == name)
    }
}
