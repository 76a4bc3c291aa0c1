//! Viewer latency on one run, without HTTP: `cargo run --release -p clipgrasp-viewer --example
//! latency -- <RUN> "<QUERY>[;<QUERY>...]" [ROUNDS]`. Per round (query texts taken in turn, so a
//! text repeats only every n rounds), at the first training camera shifted a little each round
//! so no render cache answers: a new query (text embedding + grounding), a full (400 px) and
//! a preview (96 px) render, the same with the query's relevancy overlay (the colour render
//! then comes from the cache, as when a user asks a new query without moving), and a grasp.
//! Prints medians (ms). `EXACT=1` renders with the run's own march. First it compares the
//! display march with the run's own on the first two training views (time, PSNR, max
//! difference).

use std::path::PathBuf;
use std::time::Instant;

use clipgrasp_pipeline::query::Query;
use clipgrasp_viewer::state::RenderBody;
use clipgrasp_viewer::Viewer;

/// One timed call.
type Job<'a> = Box<dyn Fn() -> Result<(), clipgrasp_viewer::ApiError> + 'a>;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The display march against the run's own on the first two training views.
fn compare_marches(run: &std::path::Path) -> Result<(), Box<dyn std::error::Error>> {
    use clipgrasp_field::{open_rgb, render_view};
    use clipgrasp_viewer::state::RenderQuality;
    let rgb = open_rgb(run)?;
    let frames = clipgrasp_data::load_transforms(&rgb.config.data)?.frames;
    let march = RenderQuality::Display.march(&rgb.march);
    let occ = rgb.field.occupancy(march.step, march.weight_threshold);
    for f in frames.iter().take(2) {
        let t = Instant::now();
        let exact = rgb.render(&f.camera);
        let t_exact = t.elapsed().as_secs_f64();
        let t = Instant::now();
        let fast = render_view(&rgb.field, &occ, &f.camera, &march);
        let t_fast = t.elapsed().as_secs_f64();
        let (mut se, mut max) = (0.0f64, 0.0f32);
        for (a, b) in fast.rgb.iter().zip(&exact.rgb) {
            for c in 0..3 {
                let d = a[c] - b[c];
                se += (d as f64).powi(2);
                max = max.max(d.abs());
            }
        }
        let mse = se / (3 * exact.rgb.len()) as f64;
        println!(
            "{} ({}x{}): exact march {:.0} ms, display march {:.0} ms ({:.2}x), PSNR {:.1} dB, max difference {max:.3}",
            f.stem,
            f.camera.width,
            f.camera.height,
            t_exact * 1e3,
            t_fast * 1e3,
            t_exact / t_fast,
            -10.0 * mse.log10()
        );
    }
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() < 3 {
        return Err("usage: latency <RUN> <QUERY> [ROUNDS]".into());
    }
    let run = PathBuf::from(&args[1]);
    let rounds: usize = args.get(3).map_or(Ok(5), |r| r.parse())?;
    let quality = if std::env::var_os("EXACT").is_some() {
        clipgrasp_viewer::state::RenderQuality::Exact
    } else {
        clipgrasp_viewer::state::RenderQuality::Display
    };
    compare_marches(&run)?;
    let v = Viewer::open(&run, quality, None)?;
    let scene = v.scene();
    let cam0 = scene.cameras.first().ok_or("no cameras")?.camera.clone();
    let texts: Vec<&str> = args[2].split(';').collect();
    let time = |f: &mut dyn FnMut() -> Result<(), clipgrasp_viewer::ApiError>| {
        let t = Instant::now();
        f().map(|()| t.elapsed().as_secs_f64() * 1e3)
    };
    let mut rows: Vec<(&str, Vec<f64>)> = [
        "query",
        "full",
        "preview",
        "full+query",
        "preview+query",
        "grasp",
    ]
    .iter()
    .map(|n| (*n, vec![]))
    .collect();
    let failed_grasps = std::cell::Cell::new(0usize);
    for r in 0..rounds {
        let q = Query::new(texts[r % texts.len()]);
        let mut cam = cam0.clone();
        // A small shift per round: every render is new.
        cam.world_from_camera[0][3] += 1e-3 * (r as f32 + 1.0);
        let body = |side: u32, query: bool| RenderBody {
            camera: clipgrasp_viewer::CameraJson {
                width: side,
                height: side,
                ..cam.clone()
            },
            query: query.then(|| q.clone()),
        };
        let specs: [(usize, Job<'_>); 6] = [
            (0, Box::new(|| v.query(&q).map(|_| ()))),
            (1, Box::new(|| v.render(&body(400, false)).map(|_| ()))),
            (2, Box::new(|| v.render(&body(96, false)).map(|_| ()))),
            (3, Box::new(|| v.render(&body(400, true)).map(|_| ()))),
            (4, Box::new(|| v.render(&body(96, true)).map(|_| ()))),
            // A query without a feasible pick still costs its planning time.
            (
                5,
                Box::new(|| {
                    if v.grasp(&q).is_err() {
                        failed_grasps.set(failed_grasps.get() + 1);
                    }
                    Ok(())
                }),
            ),
        ];
        for (i, f) in specs.iter() {
            let ms = time(&mut || f())?;
            rows[*i].1.push(ms);
        }
    }
    for (name, v) in rows {
        println!(
            "{name:>14}: median {:8.1} ms  (min {:.1}, max {:.1}, {} rounds)",
            median(v.clone()),
            v.iter().copied().fold(f64::INFINITY, f64::min),
            v.iter().copied().fold(0.0, f64::max),
            v.len()
        );
    }
    println!(
        "grasps without a feasible pick: {} of {rounds}",
        failed_grasps.get()
    );
    Ok(())
}
