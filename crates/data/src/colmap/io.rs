//! Reading and writing a COLMAP model's `cameras`, `images` and `points3D` files, in the text
//! (`.txt`) and the binary (`.bin`, little endian) format.

use std::path::Path;

use super::model::{
    model_by_id, model_by_name, ColmapCamera, ColmapImage, ColmapModel, ColmapPoint, ModelFormat,
};
use super::{format_err, read_bytes};
use crate::{DataError, Result};

impl ColmapModel {
    /// Reads the model in `dir`: the binary files when `cameras.bin` and `images.bin` exist,
    /// else the text files. `points3D` is optional.
    pub fn read(dir: &Path) -> Result<(ColmapModel, ModelFormat)> {
        if !dir.is_dir() {
            return Err(format_err(
                dir,
                "is not a folder (give the COLMAP model folder, e.g. sparse/0)",
            ));
        }
        let file = |n: &str, ext: &str| dir.join(format!("{n}.{ext}"));
        let format = if file("cameras", "bin").is_file() && file("images", "bin").is_file() {
            ModelFormat::Binary
        } else if file("cameras", "txt").is_file() && file("images", "txt").is_file() {
            ModelFormat::Text
        } else {
            return Err(format_err(
                dir,
                "holds no COLMAP model (neither cameras.bin + images.bin nor cameras.txt + images.txt)",
            ));
        };
        let ext = match format {
            ModelFormat::Binary => "bin",
            ModelFormat::Text => "txt",
        };
        let text = |p: &Path| -> Result<String> {
            String::from_utf8(read_bytes(p)?)
                .map_err(|_| format_err(p, "is not UTF-8 text (a binary model is named .bin)"))
        };
        let (cameras_path, images_path, points_path) = (
            file("cameras", ext),
            file("images", ext),
            file("points3D", ext),
        );
        let (cameras, images) = match format {
            ModelFormat::Binary => (
                parse_cameras_bin(&cameras_path, &read_bytes(&cameras_path)?)?,
                parse_images_bin(&images_path, &read_bytes(&images_path)?)?,
            ),
            ModelFormat::Text => (
                parse_cameras_txt(&cameras_path, &text(&cameras_path)?)?,
                parse_images_txt(&images_path, &text(&images_path)?)?,
            ),
        };
        let points = match (points_path.is_file(), format) {
            (false, _) => Vec::new(),
            (true, ModelFormat::Binary) => {
                parse_points_bin(&points_path, &read_bytes(&points_path)?)?
            }
            (true, ModelFormat::Text) => parse_points_txt(&points_path, &text(&points_path)?)?,
        };
        let m = ColmapModel {
            cameras,
            images,
            points,
        };
        m.check(&images_path)?;
        Ok((m, format))
    }

    /// Ids unique, every image's camera present, at least one image.
    fn check(&self, images_path: &Path) -> Result<()> {
        if self.images.is_empty() {
            return Err(format_err(images_path, "registers no image"));
        }
        let mut cam_ids: Vec<u32> = self.cameras.iter().map(|c| c.id).collect();
        cam_ids.sort_unstable();
        if let Some(w) = cam_ids.windows(2).find(|w| w[0] == w[1]) {
            return Err(format_err(
                images_path,
                format!("camera id {} appears twice in cameras", w[0]),
            ));
        }
        let mut names: Vec<&str> = self.images.iter().map(|i| i.name.as_str()).collect();
        names.sort_unstable();
        if let Some(w) = names.windows(2).find(|w| w[0] == w[1]) {
            return Err(format_err(
                images_path,
                format!("image name {:?} appears twice", w[0]),
            ));
        }
        for im in &self.images {
            if cam_ids.binary_search(&im.camera_id).is_err() {
                return Err(format_err(
                    images_path,
                    format!(
                        "image {} ({}) refers to camera {}, which cameras does not have",
                        im.id, im.name, im.camera_id
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Writes `cameras.txt`, `images.txt` (no 2D points) and, when there are points,
    /// `points3D.txt` (empty tracks) into `dir`.
    pub fn write_text(&self, dir: &Path) -> Result<()> {
        create_dir(dir)?;
        let mut s = String::from("# Camera list with one line of data per camera:\n#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n");
        for c in &self.cameras {
            s.push_str(&format!("{} {} {} {}", c.id, c.model, c.width, c.height));
            for p in &c.params {
                s.push_str(&format!(" {p:?}"));
            }
            s.push('\n');
        }
        write_file(&dir.join("cameras.txt"), s.as_bytes())?;
        let mut s = String::from("# Image list with two lines of data per image:\n#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME\n#   POINTS2D[] as (X, Y, POINT3D_ID)\n");
        for im in &self.images {
            let [qw, qx, qy, qz] = im.qvec;
            let [tx, ty, tz] = im.tvec;
            s.push_str(&format!(
                "{} {qw:?} {qx:?} {qy:?} {qz:?} {tx:?} {ty:?} {tz:?} {} {}\n\n",
                im.id, im.camera_id, im.name
            ));
        }
        write_file(&dir.join("images.txt"), s.as_bytes())?;
        if !self.points.is_empty() {
            let mut s = String::from("# 3D point list with one line of data per point:\n#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)\n");
            for p in &self.points {
                let [x, y, z] = p.xyz;
                let [r, g, b] = p.rgb;
                s.push_str(&format!(
                    "{} {x:?} {y:?} {z:?} {r} {g} {b} {:?}\n",
                    p.id, p.error
                ));
            }
            write_file(&dir.join("points3D.txt"), s.as_bytes())?;
        }
        Ok(())
    }

    /// Writes `cameras.bin`, `images.bin` (no 2D points) and, when there are points,
    /// `points3D.bin` (empty tracks) into `dir`.
    pub fn write_binary(&self, dir: &Path) -> Result<()> {
        create_dir(dir)?;
        let mut b: Vec<u8> = Vec::new();
        b.extend((self.cameras.len() as u64).to_le_bytes());
        for c in &self.cameras {
            let id = model_by_name(&c.model).map_or(-1, |m| m.0);
            b.extend((c.id as i32).to_le_bytes());
            b.extend(id.to_le_bytes());
            b.extend(c.width.to_le_bytes());
            b.extend(c.height.to_le_bytes());
            for p in &c.params {
                b.extend(p.to_le_bytes());
            }
        }
        write_file(&dir.join("cameras.bin"), &b)?;
        let mut b: Vec<u8> = Vec::new();
        b.extend((self.images.len() as u64).to_le_bytes());
        for im in &self.images {
            b.extend((im.id as i32).to_le_bytes());
            for v in im.qvec.iter().chain(&im.tvec) {
                b.extend(v.to_le_bytes());
            }
            b.extend((im.camera_id as i32).to_le_bytes());
            b.extend(im.name.as_bytes());
            b.push(0);
            b.extend(0u64.to_le_bytes());
        }
        write_file(&dir.join("images.bin"), &b)?;
        if !self.points.is_empty() {
            let mut b: Vec<u8> = Vec::new();
            b.extend((self.points.len() as u64).to_le_bytes());
            for p in &self.points {
                b.extend(p.id.to_le_bytes());
                for v in p.xyz {
                    b.extend(v.to_le_bytes());
                }
                b.extend(p.rgb);
                b.extend(p.error.to_le_bytes());
                b.extend(0u64.to_le_bytes());
            }
            write_file(&dir.join("points3D.bin"), &b)?;
        }
        Ok(())
    }
}

fn create_dir(dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|cause| DataError::Io {
        path: dir.to_path_buf(),
        cause,
    })
}

fn write_file(path: &Path, bytes: &[u8]) -> Result<()> {
    Ok(clipgrasp_core::write_atomic(path, bytes)?)
}

// ---------------------------------------------------------------------------------------------
// Text format.

/// Non-empty, non-comment lines with their 1-based line numbers.
fn data_lines(text: &str) -> impl Iterator<Item = (usize, &str)> {
    text.lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l.trim()))
        .filter(|(_, l)| !l.is_empty() && !l.starts_with('#'))
}

fn parse_num<T: std::str::FromStr>(path: &Path, line: usize, what: &str, s: &str) -> Result<T> {
    s.parse::<T>()
        .map_err(|_| format_err(path, format!("line {line}: {what} {s:?} is not a number")))
}

fn parse_cameras_txt(path: &Path, text: &str) -> Result<Vec<ColmapCamera>> {
    let mut out = Vec::new();
    for (line, l) in data_lines(text) {
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 4 {
            return Err(format_err(
                path,
                format!("line {line}: expected CAMERA_ID MODEL WIDTH HEIGHT PARAMS[], got {l:?}"),
            ));
        }
        let model = f[1].to_string();
        let Some((_, _, n)) = model_by_name(&model) else {
            return Err(format_err(
                path,
                format!("line {line}: camera model {model:?} is not a COLMAP model"),
            ));
        };
        if f.len() != 4 + n {
            return Err(format_err(
                path,
                format!(
                    "line {line}: the {model} model has {n} parameters, the line has {}",
                    f.len() - 4
                ),
            ));
        }
        out.push(ColmapCamera {
            id: parse_num(path, line, "CAMERA_ID", f[0])?,
            model,
            width: parse_num(path, line, "WIDTH", f[2])?,
            height: parse_num(path, line, "HEIGHT", f[3])?,
            params: f[4..]
                .iter()
                .map(|s| parse_num(path, line, "parameter", s))
                .collect::<Result<_>>()?,
        });
    }
    Ok(out)
}

fn parse_images_txt(path: &Path, text: &str) -> Result<Vec<ColmapImage>> {
    // Two lines per image: the pose line, then the 2D points (possibly empty). As COLMAP's own
    // reader: comments and blank lines are skipped before a pose line; the line after it is
    // the points line whatever it holds.
    let mut out = Vec::new();
    let mut lines = text.lines().enumerate();
    while let Some((i, l)) = lines.next() {
        let l = l.trim();
        if l.is_empty() || l.starts_with('#') {
            continue;
        }
        let line = i + 1;
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 10 {
            return Err(format_err(
                path,
                format!(
                    "line {line}: expected IMAGE_ID QW QX QY QZ TX TY TZ CAMERA_ID NAME, got {l:?}"
                ),
            ));
        }
        let mut v = [0.0f64; 7];
        for (k, s) in f[1..8].iter().enumerate() {
            v[k] = parse_num(path, line, "pose value", s)?;
        }
        out.push(ColmapImage {
            id: parse_num(path, line, "IMAGE_ID", f[0])?,
            qvec: [v[0], v[1], v[2], v[3]],
            tvec: [v[4], v[5], v[6]],
            camera_id: parse_num(path, line, "CAMERA_ID", f[8])?,
            // A name may contain spaces: everything after CAMERA_ID.
            name: f[9..].join(" "),
        });
        lines.next();
    }
    Ok(out)
}

fn parse_points_txt(path: &Path, text: &str) -> Result<Vec<ColmapPoint>> {
    let mut out = Vec::new();
    for (line, l) in data_lines(text) {
        let f: Vec<&str> = l.split_whitespace().collect();
        if f.len() < 8 {
            return Err(format_err(
                path,
                format!("line {line}: expected POINT3D_ID X Y Z R G B ERROR TRACK[], got {l:?}"),
            ));
        }
        out.push(ColmapPoint {
            id: parse_num(path, line, "POINT3D_ID", f[0])?,
            xyz: [
                parse_num(path, line, "X", f[1])?,
                parse_num(path, line, "Y", f[2])?,
                parse_num(path, line, "Z", f[3])?,
            ],
            rgb: [
                parse_num(path, line, "R", f[4])?,
                parse_num(path, line, "G", f[5])?,
                parse_num(path, line, "B", f[6])?,
            ],
            error: parse_num(path, line, "ERROR", f[7])?,
        });
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------------------
// Binary format (little endian).

struct Reader<'a> {
    path: &'a Path,
    bytes: &'a [u8],
    at: usize,
}

impl<'a> Reader<'a> {
    fn new(path: &'a Path, bytes: &'a [u8]) -> Self {
        Reader { path, bytes, at: 0 }
    }

    fn take(&mut self, n: usize, what: &dyn Fn() -> String) -> Result<&'a [u8]> {
        let end = self.at.checked_add(n).filter(|&e| e <= self.bytes.len());
        match end {
            Some(e) => {
                let s = &self.bytes[self.at..e];
                self.at = e;
                Ok(s)
            }
            None => Err(format_err(
                self.path,
                format!(
                    "truncated: {} bytes, ends at byte {} while reading {}",
                    self.bytes.len(),
                    self.at,
                    what()
                ),
            )),
        }
    }

    fn arr<const N: usize>(&mut self, what: &dyn Fn() -> String) -> Result<[u8; N]> {
        let s = self.take(N, what)?;
        let mut a = [0u8; N];
        a.copy_from_slice(s);
        Ok(a)
    }

    fn u64(&mut self, what: &dyn Fn() -> String) -> Result<u64> {
        Ok(u64::from_le_bytes(self.arr(what)?))
    }

    fn i32(&mut self, what: &dyn Fn() -> String) -> Result<i32> {
        Ok(i32::from_le_bytes(self.arr(what)?))
    }

    fn f64(&mut self, what: &dyn Fn() -> String) -> Result<f64> {
        Ok(f64::from_le_bytes(self.arr(what)?))
    }

    /// A count of records each at least `min_size` bytes long, checked against what is left
    /// (a corrupt count must not allocate terabytes).
    fn count(&mut self, min_size: usize, what: &str) -> Result<usize> {
        let n = self.u64(&|| format!("the number of {what}"))?;
        let left = (self.bytes.len() - self.at) as u64;
        if n.saturating_mul(min_size as u64) > left {
            return Err(format_err(
                self.path,
                format!(
                    "says it holds {n} {what} but only {left} bytes follow (truncated or not a COLMAP file)"
                ),
            ));
        }
        Ok(n as usize)
    }

    fn id(&mut self, what: &dyn Fn() -> String) -> Result<u32> {
        let v = self.i32(what)?;
        u32::try_from(v).map_err(|_| format_err(self.path, format!("{} is {v}", what())))
    }

    fn finish(&self) -> Result<()> {
        if self.at != self.bytes.len() {
            return Err(format_err(
                self.path,
                format!(
                    "{} bytes of trailing data after byte {}",
                    self.bytes.len() - self.at,
                    self.at
                ),
            ));
        }
        Ok(())
    }
}

fn parse_cameras_bin(path: &Path, bytes: &[u8]) -> Result<Vec<ColmapCamera>> {
    let mut r = Reader::new(path, bytes);
    let n = r.count(24, "cameras")?;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let what = || format!("camera {k}");
        let id = r.id(&|| format!("camera {k}'s id"))?;
        let model_id = r.i32(&what)?;
        let Some((_, name, np)) = model_by_id(model_id) else {
            return Err(format_err(
                path,
                format!("camera {id}: model id {model_id} is not a COLMAP camera model"),
            ));
        };
        let width = r.u64(&what)?;
        let height = r.u64(&what)?;
        let mut params = Vec::with_capacity(np);
        for _ in 0..np {
            params.push(r.f64(&what)?);
        }
        out.push(ColmapCamera {
            id,
            model: name.into(),
            width,
            height,
            params,
        });
    }
    r.finish()?;
    Ok(out)
}

fn parse_images_bin(path: &Path, bytes: &[u8]) -> Result<Vec<ColmapImage>> {
    let mut r = Reader::new(path, bytes);
    let n = r.count(73, "images")?;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let what = || format!("image {k}");
        let id = r.id(&|| format!("image {k}'s id"))?;
        let mut v = [0.0f64; 7];
        for x in v.iter_mut() {
            *x = r.f64(&what)?;
        }
        let camera_id = r.id(&|| format!("image {k}'s camera id"))?;
        let rest = &bytes[r.at..];
        let Some(len) = rest.iter().position(|&b| b == 0) else {
            return Err(format_err(
                path,
                format!("image {id}: its name has no terminating NUL (truncated)"),
            ));
        };
        let name = std::str::from_utf8(&rest[..len])
            .map_err(|_| format_err(path, format!("image {id}: its name is not UTF-8")))?
            .to_string();
        r.at += len + 1;
        let np = r.count(24, "2D points")?;
        r.take(np * 24, &what)?;
        out.push(ColmapImage {
            id,
            qvec: [v[0], v[1], v[2], v[3]],
            tvec: [v[4], v[5], v[6]],
            camera_id,
            name,
        });
    }
    r.finish()?;
    Ok(out)
}

fn parse_points_bin(path: &Path, bytes: &[u8]) -> Result<Vec<ColmapPoint>> {
    let mut r = Reader::new(path, bytes);
    let n = r.count(51, "points")?;
    let mut out = Vec::with_capacity(n);
    for k in 0..n {
        let what = || format!("point {k}");
        let id = r.u64(&what)?;
        let xyz = [r.f64(&what)?, r.f64(&what)?, r.f64(&what)?];
        let rgb = r.arr::<3>(&what)?;
        let error = r.f64(&what)?;
        let track = r.count(8, "track entries")?;
        r.take(track * 8, &what)?;
        out.push(ColmapPoint {
            id,
            xyz,
            rgb,
            error,
        });
    }
    r.finish()?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn text_images_allow_empty_points_lines_and_spaces_in_names() {
        let p = Path::new("images.txt");
        let text =
            "# comment\n1 1 0 0 0 0 0 1 3 a b.png\n\n2 1 0 0 0 1 2 3 3 c.png\n10.0 20.0 -1\n";
        let v = parse_images_txt(p, text).expect("should work");
        assert_eq!(v.len(), 2);
        assert_eq!(v[0].name, "a b.png");
        assert_eq!(v[1].tvec, [1.0, 2.0, 3.0]);
        let e = parse_images_txt(p, "1 1 0 0 x 0 0 1 3 a.png\n").expect_err("should fail");
        assert!(e.to_string().contains("line 1: pose value \"x\""), "{e}");
    }

    #[test]
    fn binary_counts_are_checked_against_the_file() {
        let p = Path::new("cameras.bin");
        let mut b = u64::MAX.to_le_bytes().to_vec();
        b.extend([0u8; 30]);
        let e = parse_cameras_bin(p, &b)
            .expect_err("should fail")
            .to_string();
        assert!(e.contains("only 30 bytes follow"), "{e}");
        let e = parse_cameras_bin(p, &[1, 2, 3])
            .expect_err("should fail")
            .to_string();
        assert!(e.contains("truncated"), "{e}");
        // One camera with an unknown model id.
        let mut b = 1u64.to_le_bytes().to_vec();
        b.extend(1i32.to_le_bytes());
        b.extend(42i32.to_le_bytes());
        b.extend([0u8; 16]);
        let e = parse_cameras_bin(p, &b)
            .expect_err("should fail")
            .to_string();
        assert!(e.contains("model id 42"), "{e}");
    }
}
