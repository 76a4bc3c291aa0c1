//! ASCII slice of a run's σ1 occupancy at height z (debugging aid):
//! `cargo run --release -p clipgrasp-grasp --example field_slice -- RUN Z X0 X1 Y0 Y1 [ALPHA]`
//! `#` solid in density mode (with filling), `+` solid only in visibility mode, `.` free.
use clipgrasp_grasp::nalgebra::Point3;
use clipgrasp_grasp::SceneGeometry;
use clipgrasp_grasp::Similarity;
use clipgrasp_grasp::{FieldGeometryConfig, FieldScene, OccupancyMode};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let a: Vec<String> = std::env::args().collect();
    if a.len() < 7 {
        return Err("usage: field_slice RUN Z X0 X1 Y0 Y1 [ALPHA]".into());
    }
    let f: Vec<f64> = a[2..7]
        .iter()
        .map(|s| s.parse())
        .collect::<Result<_, _>>()?;
    let alpha: f32 = a.get(7).map_or(Ok(0.5), |s| s.parse())?;
    let loaded = clipgrasp_field::open_rgb(std::path::Path::new(&a[1]))?;
    let mk = |mode| {
        FieldScene::new(
            &loaded.field,
            Similarity::identity(),
            None,
            &FieldGeometryConfig {
                occupancy: mode,
                alpha_threshold: alpha,
                visibility_threshold: alpha,
                ..Default::default()
            },
        )
    };
    let (raw, filled) = (mk(OccupancyMode::Density)?, mk(OccupancyMode::Visibility)?);
    let step = 0.004;
    let mut y = f[3];
    while y <= f[4] {
        let mut line = String::new();
        let mut x = f[1];
        while x <= f[2] {
            let p = Point3::new(x, y, f[0]);
            line.push(if raw.occupied(&p) {
                '#'
            } else if filled.occupied(&p) {
                '+'
            } else {
                '.'
            });
            x += step;
        }
        println!("{y:+.3} {line}");
        y += step;
    }
    Ok(())
}
