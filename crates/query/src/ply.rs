//! Point clouds as PLY (binary little endian): `x y z` (float), `relevancy` (float) and a
//! Turbo colour `red green blue` (uchar) of the relevancy normalised to the cloud's range, so
//! that viewers (MeshLab, CloudCompare, Open3D) show the heatmap directly.

use std::path::Path;

use clipgrasp_encoder::turbo;

/// Serialises `[x, y, z, relevancy]` points.
pub fn ply_bytes(points: &[[f32; 4]]) -> Vec<u8> {
    let lo = points.iter().map(|p| p[3]).fold(f32::INFINITY, f32::min);
    let hi = points
        .iter()
        .map(|p| p[3])
        .fold(f32::NEG_INFINITY, f32::max);
    let span = (hi - lo).max(1e-12);
    let mut out = Vec::with_capacity(256 + points.len() * 19);
    let header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment clipgrasp grounding: world frame, relevancy per point\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\nproperty float relevancy\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n",
        points.len()
    );
    out.extend_from_slice(header.as_bytes());
    for p in points {
        for v in p {
            out.extend_from_slice(&v.to_le_bytes());
        }
        out.extend_from_slice(&turbo((p[3] - lo) / span));
    }
    out
}

/// Writes a PLY file atomically.
pub fn write_ply(path: &Path, points: &[[f32; 4]]) -> Result<(), clipgrasp_core::CoreError> {
    clipgrasp_core::write_atomic(path, &ply_bytes(points))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn header_and_binary_layout() {
        let b = ply_bytes(&[[1.0, 2.0, 3.0, 0.5], [0.0, 0.0, 0.0, 1.0]]);
        let text = String::from_utf8_lossy(&b);
        assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert!(text.contains("element vertex 2\n"));
        let body = &b[text.find("end_header\n").map(|i| i + 11).unwrap_or(0)..];
        assert_eq!(body.len(), 2 * 19);
        assert_eq!(
            f32::from_le_bytes([body[4], body[5], body[6], body[7]]),
            2.0
        );
        assert_eq!(
            f32::from_le_bytes([body[12], body[13], body[14], body[15]]),
            0.5
        );
        assert_eq!(&body[16..19], &turbo(0.0));
        assert_eq!(&body[35..38], &turbo(1.0));
    }
}
