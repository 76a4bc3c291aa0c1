//! Throughput of the encoder with random weights in ViT-B/32 or ViT-B/16 shapes (no download).
//!
//!     cargo run --release -p clipgrasp-encoder --example bench -- <b32|b16> <forward|baseline|window|dense> [N]
//!
//! baseline (build with `--features bench-baseline`): the same as forward with
//! candle-transformers' CLIP (the reference point);
//! forward: N images of 224x224 through the image tower in batches of 32 (images/s);
//! window: the sliding-window encoder (window 40, stride 8) on a square image with N crops
//! (crops/s, crop + resize + forward); dense: N MaskCLIP passes on an 800x800 image at input
//! size 448 (images/s); regions: region mode (graph segmentation, three levels, stride 4) on
//! the image file given as the fourth argument (default: a synthetic 800x800 pattern), N
//! times (images/s; the JSON also gives the regions encoded and the proposal time). Prints one
//! JSON line; `rate_cpu` (forward) is the rate per CPU time, `threads / cpu seconds` per image,
//! steadier than `rate` on a VM whose cores are shared.

use std::time::Instant;

use candle_core::{Device, Tensor};
use clipgrasp_encoder::DenseParams;
use clipgrasp_encoder::{Clip, ClipConfig, ClipModel, WindowParams};
use image::RgbImage;

fn cfg_of(arch: &str) -> ClipConfig {
    match arch {
        "b16" => ClipConfig::vit_b16(),
        _ => ClipConfig::vit_b32(),
    }
}

/// CPU seconds (user + system) this process has used so far, from `/proc/self/stat` (Linux;
/// NaN elsewhere). On a shared VM whose vCPUs are stolen by neighbours the wall clock is
/// noisy; `threads / cpu seconds` per item is the rate with the cores to itself.
fn cpu_seconds() -> f64 {
    let Ok(stat) = std::fs::read_to_string("/proc/self/stat") else {
        return f64::NAN;
    };
    // fields after the command name (which ends with the last ')'): state is field 3,
    // utime and stime are fields 14 and 15, in clock ticks (100 per second on Linux)
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<&str> = rest.split_whitespace().collect();
    let tick = |i: usize| {
        f.get(i)
            .and_then(|v| v.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    (tick(11) + tick(12)) / 100.0
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().collect();
    let arch = args.get(1).map(String::as_str).unwrap_or("b32");
    let what = args.get(2).map(String::as_str).unwrap_or("forward");
    let n: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(64);
    let clip = Clip::from_model(ClipModel::random(cfg_of(arch), 1)?, arch)?;
    let img = |w: u32, h: u32| {
        RgbImage::from_fn(w, h, |x, y| {
            image::Rgb([(x * 7) as u8, (y * 5) as u8, ((x ^ y) * 3) as u8])
        })
    };
    let threads = rayon::current_num_threads();
    #[cfg(feature = "bench-baseline")]
    if what == "baseline" {
        // candle-transformers' CLIP image tower on the same random weights, same batches
        use candle_transformers::models::clip as ct;
        let map = ClipModel::random_tensors(&cfg_of(arch), 1)?;
        let vb = candle_nn::VarBuilder::from_tensors(map, candle_core::DType::F32, &Device::Cpu);
        let mut c = ct::ClipConfig::vit_base_patch32();
        if arch == "b16" {
            c.vision_config.patch_size = 16;
        }
        let m = ct::ClipModel::new(vb, &c)?;
        let b = 32usize;
        let x = Tensor::randn(0f32, 1f32, (b, 3, 224, 224), &Device::Cpu)?;
        m.get_image_features(&x.narrow(0, 0, 2)?)?;
        let t = Instant::now();
        let mut done = 0;
        while done < n {
            let k = b.min(n - done);
            m.get_image_features(&x.narrow(0, 0, k)?)?;
            done += k;
        }
        let secs = t.elapsed().as_secs_f64();
        println!(
            "{}",
            serde_json::json!({"arch": arch, "what": "baseline (candle-transformers clip)",
                "count": n, "seconds": secs, "rate": n as f64 / secs, "unit": "images/s",
                "threads": threads})
        );
        return Ok(());
    }
    let mut cpu0 = f64::NAN;
    let (count, secs, unit) = match what {
        "forward" => {
            let b = 32usize;
            let x = Tensor::randn(0f32, 1f32, (b, 3, 224, 224), &Device::Cpu)?;
            clip.model.vision.forward(&x.narrow(0, 0, 2)?)?; // warm-up
            cpu0 = cpu_seconds();
            let t = Instant::now();
            let mut done = 0;
            while done < n {
                let k = b.min(n - done);
                clip.model.vision.forward(&x.narrow(0, 0, k)?)?;
                done += k;
            }
            (n, t.elapsed().as_secs_f64(), "images/s")
        }
        "window" => {
            let side = ((n as f64).sqrt().ceil() as u32).max(1) * 8;
            let im = img(side, side);
            let p = WindowParams::default();
            let t = Instant::now();
            let fm = clip.window_features(&im, &p, &clipgrasp_core::Silent)?;
            (fm.h * fm.w, t.elapsed().as_secs_f64(), "crops/s")
        }
        "regions" => {
            use clipgrasp_encoder::{Felzenszwalb, RegionParams, RegionProposer};
            let im = match args.get(4) {
                Some(path) => clipgrasp_encoder::preprocess::load_rgb(std::path::Path::new(path))?,
                None => img(800, 800),
            };
            let fh = Felzenszwalb::default();
            let p = RegionParams::default();
            let t = Instant::now();
            let (mut rows, mut propose_s) = (0, 0.0);
            for _ in 0..n {
                let t0 = Instant::now();
                let levels = fh.propose(&im)?;
                propose_s += t0.elapsed().as_secs_f64();
                rows += clip
                    .region_features(&im, &levels, &p, &clipgrasp_core::Silent)?
                    .rows();
            }
            let secs = t.elapsed().as_secs_f64();
            println!(
                "{}",
                serde_json::json!({"arch": arch, "what": "regions", "images": n,
                    "size": [im.width(), im.height()], "seconds_per_image": secs / n as f64,
                    "propose_seconds_per_image": propose_s / n as f64,
                    "regions_per_image": rows as f64 / n as f64, "threads": threads})
            );
            return Ok(());
        }
        _ => {
            let im = img(800, 800);
            let p = DenseParams::default();
            clip.dense_features(&img(64, 64), &DenseParams { size: 64 })?;
            let t = Instant::now();
            for _ in 0..n {
                clip.dense_features(&im, &p)?;
            }
            (n, t.elapsed().as_secs_f64(), "images/s")
        }
    };
    println!(
        "{}",
        serde_json::json!({"arch": arch, "what": what, "count": count, "seconds": secs,
            "rate": count as f64 / secs, "unit": unit, "threads": threads,
            "rate_cpu": count as f64 * threads as f64 / (cpu_seconds() - cpu0)})
    );
    Ok(())
}
