//! Time of `SamProposer::propose` on one image with random weights (no checkpoint needed):
//! `cargo run --release -p clipgrasp-encoder --example sam_timing -- VARIANT POINTS_PER_SIDE
//! [SIDE] [RUNS]` with VARIANT `vit_b` or `tiny` (default: tiny 16 800 1). Filters are off
//! (thresholds 0), so every mask is upsampled, scored and NMS'd: the worst case of the
//! post-processing. Prints one JSON line per run.

use std::time::Instant;

use clipgrasp_encoder::{RegionProposer, SamParams, SamProposer, SamVariant};
use image::RgbImage;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let variant = match args.first().map(String::as_str).unwrap_or("tiny") {
        "vit_b" => SamVariant::VitB,
        "tiny" => SamVariant::Tiny,
        v => return Err(format!("variant {v}: vit_b or tiny").into()),
    };
    let pps: usize = args.get(1).map(|s| s.parse()).transpose()?.unwrap_or(16);
    let side: u32 = args.get(2).map(|s| s.parse()).transpose()?.unwrap_or(800);
    let runs: usize = args.get(3).map(|s| s.parse()).transpose()?.unwrap_or(1);
    let dir = tempfile::tempdir()?;
    let weights = dir.path().join("sam-random.safetensors");
    variant.write_random_weights(&weights)?;
    let t = Instant::now();
    let sam = SamProposer::load(&SamParams {
        weights,
        variant,
        points_per_side: pps,
        pred_iou_thresh: 0.0,
        stability_score_thresh: 0.0,
        ..SamParams::default()
    })?;
    let load_s = t.elapsed().as_secs_f64();
    let img = RgbImage::from_fn(side, side, |x, y| {
        image::Rgb([(x % 256) as u8, (y % 256) as u8, ((x + y) % 256) as u8])
    });
    for run in 0..runs {
        let t = Instant::now();
        let levels = sam.propose(&img)?;
        let s = t.elapsed().as_secs_f64();
        let regions: Vec<usize> = levels.iter().map(|l| l.regions.len()).collect();
        println!(
            "{}",
            serde_json::json!({"variant": variant.name(), "points_per_side": pps,
                "image": format!("{side}x{side}"), "run": run, "propose_s": s,
                "load_s": load_s, "regions_per_level": regions,
                "threads": rayon::current_num_threads()})
        );
    }
    Ok(())
}
