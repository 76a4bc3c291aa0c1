//! Writes the cameras of a `transforms*.json` (Blender or nerfstudio) as a COLMAP sparse
//! model, optionally seen through an arbitrary similarity (COLMAP's own frame is arbitrary),
//! so that `clipgrasp import colmap` can be checked against the original file
//! (`bench/colmap_lego.sh`). The model gets 3D points (`points3D`, no tracks) when given:
//!
//! * `--points FILE`: xyz in the frame of TRANSFORMS, a PLY (ascii or binary, the vertex
//!   element's `x y z`) or a text file (`x y z` per line, more columns and `#` lines ignored);
//! * `--points-from-depth DIR`: back-projected from `clipgrasp render` output of a radiance
//!   field trained on TRANSFORMS' frame (`<stem>_depth.png`, `<stem>_opacity.png` per frame;
//!   frames without a depth file are skipped): every pixel whose opacity is at least 0.95, at
//!   its rendered depth (surface points, as a sparse reconstruction's are).
//!
//! Either way at most `--max-points N` (default 5000) are kept, every k-th in file / frame
//! order, and they go through the same similarity as the cameras.
//!
//! usage: cargo run --release -p clipgrasp-data --example to_colmap -- \
//!            TRANSFORMS OUT_MODEL_DIR [text|binary] [--arbitrary-frame] \
//!            [--points FILE | --points-from-depth DIR] [--max-points N]
//! Image names are the file names relative to the folder of the first frame's image.

use std::path::{Path, PathBuf};

use clipgrasp_data::{load_transforms, ColmapModel, ColmapPoint, Dataset};
use glam::{DMat3, DQuat, DVec3, Mat4};

type Error = Box<dyn std::error::Error>;

const USAGE: &str = "usage: to_colmap TRANSFORMS OUT_MODEL_DIR [text|binary] [--arbitrary-frame] \
                     [--points FILE | --points-from-depth DIR] [--max-points N]";

/// Rendered opacity (8-bit) a pixel needs for its depth to count as a surface point.
const MIN_OPACITY_U8: u8 = 243; // 0.95 x 255

struct Args {
    transforms: PathBuf,
    out: PathBuf,
    text: bool,
    arbitrary: bool,
    points: Option<PathBuf>,
    depth: Option<PathBuf>,
    max_points: usize,
}

fn parse_args() -> Result<Args, Error> {
    let mut positional = Vec::new();
    let (mut arbitrary, mut points, mut depth, mut max_points) = (false, None, None, 5000);
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut value = |flag: &str| it.next().ok_or_else(|| format!("{flag} needs a value"));
        match a.as_str() {
            "--arbitrary-frame" => arbitrary = true,
            "--points" => points = Some(PathBuf::from(value("--points")?)),
            "--points-from-depth" => depth = Some(PathBuf::from(value("--points-from-depth")?)),
            "--max-points" => {
                max_points = value("--max-points")?
                    .parse()
                    .map_err(|e| format!("--max-points: {e}"))?
            }
            f if f.starts_with("--") => return Err(format!("unknown flag {f}; {USAGE}").into()),
            _ => positional.push(a),
        }
    }
    if positional.len() < 2 || positional.len() > 3 {
        return Err(USAGE.into());
    }
    let text = match positional.get(2).map(String::as_str) {
        None | Some("binary") => false,
        Some("text") => true,
        Some(f) => return Err(format!("format {f:?} is not text or binary; {USAGE}").into()),
    };
    if points.is_some() && depth.is_some() {
        return Err("give --points or --points-from-depth, not both".into());
    }
    Ok(Args {
        transforms: PathBuf::from(&positional[0]),
        out: PathBuf::from(&positional[1]),
        text,
        arbitrary,
        points,
        depth,
        max_points: max_points.max(1),
    })
}

fn main() -> Result<(), Error> {
    let args = parse_args()?;
    let ds = load_transforms(&args.transforms)?;
    let root = ds.frames[0]
        .image_path
        .parent()
        .ok_or("the first image has no folder")?
        .to_path_buf();
    // model_from_original: scale 0.37, a rotation with no special axis, an offset.
    let (s, r, t) = if args.arbitrary {
        (
            0.37,
            DMat3::from_quat(DQuat::from_euler(glam::EulerRot::XYZ, 0.9, -0.4, 2.2)),
            DVec3::new(3.0, -1.5, 0.7),
        )
    } else {
        (1.0, DMat3::IDENTITY, DVec3::ZERO)
    };
    let frames: Vec<(String, clipgrasp_core::Camera)> = ds
        .frames
        .iter()
        .map(|f| {
            let name = f
                .image_path
                .strip_prefix(&root)
                .unwrap_or(&f.image_path)
                .to_string_lossy()
                .into_owned();
            let mut cam = f.camera;
            let m = cam.world_from_camera.as_dmat4();
            let rot = r * DMat3::from_mat4(m);
            let o = s * (r * m.w_axis.truncate()) + t;
            cam.world_from_camera = Mat4::from_cols(
                rot.x_axis.as_vec3().extend(0.0),
                rot.y_axis.as_vec3().extend(0.0),
                rot.z_axis.as_vec3().extend(0.0),
                o.as_vec3().extend(1.0),
            );
            (name, cam)
        })
        .collect();
    let mut model = ColmapModel::from_cameras(&frames);

    let (points, from) = match (&args.points, &args.depth) {
        (Some(p), _) => (read_points(p)?, p.display().to_string()),
        (None, Some(dir)) => {
            let (pts, views) = points_from_depth(&ds, dir)?;
            (pts, format!("depth of {views} views in {}", dir.display()))
        }
        (None, None) => (Vec::new(), String::new()),
    };
    let every = points.len().div_ceil(args.max_points).max(1);
    model.points = points
        .iter()
        .step_by(every)
        .enumerate()
        .map(|(i, &p)| ColmapPoint {
            id: i as u64 + 1,
            xyz: (s * (r * p) + t).to_array(),
            rgb: [128; 3],
            error: 1.0,
        })
        .collect();
    if !points.is_empty() {
        println!(
            "{} 3D points (every {every}-th of {} from {from})",
            model.points.len(),
            points.len()
        );
    }

    if args.text {
        model.write_text(&args.out)?;
    } else {
        model.write_binary(&args.out)?;
    }
    println!(
        "{} images, {} cameras, {} points -> {} (images in {})",
        model.images.len(),
        model.cameras.len(),
        model.points.len(),
        args.out.display(),
        root.display()
    );
    Ok(())
}

/// Surface points back-projected from rendered depth (see the module header); returns the
/// points and the number of views that had a depth file.
fn points_from_depth(ds: &Dataset, dir: &Path) -> Result<(Vec<DVec3>, usize), Error> {
    let mut pts = Vec::new();
    let mut views = 0;
    for f in &ds.frames {
        let depth_path = dir.join(format!("{}_depth.png", f.stem));
        if !depth_path.is_file() {
            continue;
        }
        let depth = image::open(&depth_path)
            .map_err(|e| format!("{}: {e}", depth_path.display()))?
            .into_luma16();
        let op_path = dir.join(format!("{}_opacity.png", f.stem));
        let opacity = image::open(&op_path)
            .map_err(|e| format!("{}: {e}", op_path.display()))?
            .into_luma8();
        let k = (f.camera.width / depth.width().max(1)).max(1);
        let cam = f.camera.downscaled(k);
        if (cam.width, cam.height) != depth.dimensions()
            || opacity.dimensions() != depth.dimensions()
        {
            return Err(format!(
                "{}: {}x{} is not the camera's {}x{} divided by a whole factor (or the opacity differs)",
                depth_path.display(),
                depth.width(),
                depth.height(),
                f.camera.width,
                f.camera.height
            )
            .into());
        }
        views += 1;
        for (x, y, d) in depth.enumerate_pixels() {
            if d.0[0] == 0 || opacity.get_pixel(x, y).0[0] < MIN_OPACITY_U8 {
                continue;
            }
            let ray = cam.pixel_ray(x, y);
            let p = ray.origin.as_dvec3() + ray.dir.as_dvec3() * (d.0[0] as f64 / 1000.0);
            pts.push(p);
        }
    }
    if views == 0 {
        return Err(format!(
            "{}: no <stem>_depth.png for any frame of the transforms",
            dir.display()
        )
        .into());
    }
    Ok((pts, views))
}

/// xyz points of a PLY (the vertex element) or text file.
fn read_points(path: &Path) -> Result<Vec<DVec3>, Error> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let pts = if bytes.starts_with(b"ply") {
        read_ply(&bytes).map_err(|e| format!("{}: {e}", path.display()))?
    } else {
        let text = String::from_utf8_lossy(&bytes);
        let mut pts = Vec::new();
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            let v: Vec<f64> = line
                .split(|c: char| c.is_whitespace() || c == ',')
                .filter(|w| !w.is_empty())
                .take(3)
                .map(str::parse)
                .collect::<Result<_, _>>()
                .map_err(|e| format!("{} line {}: {e}", path.display(), i + 1))?;
            if v.len() < 3 {
                return Err(
                    format!("{} line {}: fewer than 3 numbers", path.display(), i + 1).into(),
                );
            }
            pts.push(DVec3::new(v[0], v[1], v[2]));
        }
        pts
    };
    if pts.iter().any(|p| !p.is_finite()) {
        return Err(format!("{}: a point is not finite", path.display()).into());
    }
    Ok(pts)
}

/// Size in bytes of a PLY scalar type.
fn ply_size(ty: &str) -> Option<usize> {
    Some(match ty {
        "char" | "uchar" | "int8" | "uint8" => 1,
        "short" | "ushort" | "int16" | "uint16" => 2,
        "int" | "uint" | "int32" | "uint32" | "float" | "float32" => 4,
        "double" | "float64" => 8,
        _ => return None,
    })
}

fn ply_value(ty: &str, b: &[u8], big: bool) -> f64 {
    macro_rules! num {
        ($t:ty, $n:literal) => {{
            let mut a = [0u8; $n];
            a.copy_from_slice(&b[..$n]);
            (if big {
                <$t>::from_be_bytes(a)
            } else {
                <$t>::from_le_bytes(a)
            }) as f64
        }};
    }
    match ty {
        "char" | "int8" => num!(i8, 1),
        "uchar" | "uint8" => num!(u8, 1),
        "short" | "int16" => num!(i16, 2),
        "ushort" | "uint16" => num!(u16, 2),
        "int" | "int32" => num!(i32, 4),
        "uint" | "uint32" => num!(u32, 4),
        "float" | "float32" => num!(f32, 4),
        _ => num!(f64, 8),
    }
}

/// A PLY element: name, count, properties (type, name; list properties have type "list").
type PlyElement = (String, usize, Vec<(String, String)>);

/// The vertex element's `x y z` of a PLY file. Elements before it must have fixed-size rows
/// (no list properties) in the binary formats.
fn read_ply(bytes: &[u8]) -> Result<Vec<DVec3>, String> {
    let end = bytes
        .windows(11)
        .position(|w| w == b"end_header\n")
        .ok_or("no end_header line")?
        + 11;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|_| "the header is not text")?;
    let mut format = "";
    let mut elements: Vec<PlyElement> = Vec::new();
    for line in header.lines() {
        let w: Vec<&str> = line.split_whitespace().collect();
        match w.as_slice() {
            ["format", f, ..] => format = f,
            ["element", name, count] => elements.push((
                name.to_string(),
                count
                    .parse()
                    .map_err(|_| format!("element count {count:?}"))?,
                Vec::new(),
            )),
            ["property", "list", ..] => {
                let e = elements.last_mut().ok_or("property before element")?;
                e.2.push(("list".into(), w.last().unwrap_or(&"").to_string()));
            }
            ["property", ty, name] => {
                let e = elements.last_mut().ok_or("property before element")?;
                e.2.push((ty.to_string(), name.to_string()));
            }
            _ => {}
        }
    }
    let vi = elements
        .iter()
        .position(|e| e.0 == "vertex")
        .ok_or("no vertex element")?;
    let props = &elements[vi].2;
    let col = |n: &str| {
        props
            .iter()
            .position(|p| p.1 == n)
            .ok_or(format!("the vertex element has no {n}"))
    };
    let (cx, cy, cz) = (col("x")?, col("y")?, col("z")?);
    let count = elements[vi].1;
    let mut pts = Vec::with_capacity(count);
    if format == "ascii" {
        let text = std::str::from_utf8(&bytes[end..]).map_err(|_| "the body is not text")?;
        let skip: usize = elements[..vi].iter().map(|e| e.1).sum();
        for (i, line) in text.lines().skip(skip).take(count).enumerate() {
            let v: Vec<&str> = line.split_whitespace().collect();
            let get = |c: usize| -> Result<f64, String> {
                v.get(c)
                    .and_then(|s| s.parse().ok())
                    .ok_or(format!("vertex {i}: no number in column {c}"))
            };
            pts.push(DVec3::new(get(cx)?, get(cy)?, get(cz)?));
        }
    } else {
        let big = match format {
            "binary_little_endian" => false,
            "binary_big_endian" => true,
            f => return Err(format!("format {f:?}")),
        };
        let row_size = |p: &[(String, String)]| -> Result<usize, String> {
            p.iter()
                .map(|(ty, name)| {
                    ply_size(ty).ok_or(format!("property {name} of type {ty} (lists unsupported)"))
                })
                .sum()
        };
        let mut at = end;
        for e in &elements[..vi] {
            at += e.1 * row_size(&e.2)?;
        }
        let offsets: Vec<usize> = props
            .iter()
            .scan(0, |o, (ty, _)| {
                let here = *o;
                *o += ply_size(ty).unwrap_or(0);
                Some(here)
            })
            .collect();
        let row = row_size(props)?;
        if bytes.len() < at + count * row {
            return Err(format!("{count} vertices announced, the file is shorter"));
        }
        for i in 0..count {
            let b = &bytes[at + i * row..];
            let get = |c: usize| ply_value(&props[c].0, &b[offsets[c]..], big);
            pts.push(DVec3::new(get(cx), get(cy), get(cz)));
        }
    }
    if pts.len() < count {
        return Err(format!("{count} vertices announced, {} read", pts.len()));
    }
    Ok(pts)
}
