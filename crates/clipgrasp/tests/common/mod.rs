//! Helpers shared by the kill and full-disk tests.

use std::path::Path;

/// A safetensors file as (header, tensor bytes): the header parsed, because its metadata map
/// is written in no fixed key order (two encodings of one image differ in bytes, not in
/// content).
pub fn safetensors_parts(p: &Path) -> (serde_json::Value, Vec<u8>) {
    let b = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let n = u64::from_le_bytes(b[..8].try_into().expect("8 bytes")) as usize;
    let header = serde_json::from_slice(&b[8..8 + n]).expect("header json");
    (header, b[8 + n..].to_vec())
}
