//! `clipgrasp synth`: generate a ground-truth tabletop scene (`clipgrasp_pipeline::scene`).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use clipgrasp_synth::SynthConfig;

use crate::progress::Bars;

/// Arguments of `clipgrasp synth`.
#[derive(Args, Debug)]
pub struct SynthArgs {
    /// Seed: same seed, same bytes.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output folder (created; must be empty or a previous synth output unless --force).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of objects on the table.
    #[arg(long, default_value_t = 5)]
    pub objects: usize,
    /// Number of views.
    #[arg(long, default_value_t = 60)]
    pub views: u32,
    /// Image width and height in pixels.
    #[arg(long, default_value_t = 256)]
    pub size: u32,
    /// Restrict to these classes, comma separated (e.g. mug,bottle).
    #[arg(long, value_delimiter = ',')]
    pub classes: Option<Vec<String>>,
    /// Anti-aliasing rays per pixel.
    #[arg(long, default_value_t = 4)]
    pub spp: u32,
    /// Write into a non-empty folder that is not a synth output.
    #[arg(long)]
    pub force: bool,
}

pub fn run(args: SynthArgs) -> anyhow::Result<()> {
    let cfg = SynthConfig {
        seed: args.seed,
        objects: args.objects,
        views: args.views,
        size: args.size,
        classes: args.classes,
        samples_per_pixel: args.spp,
        ..SynthConfig::default()
    };
    let start = Instant::now();
    let summary = clipgrasp_pipeline::scene::synth_scene(&cfg, &args.out, args.force, &Bars::new())
        .with_context(|| format!("synth into {}", args.out.display()))?;
    let objects: Vec<String> = summary
        .gt
        .objects
        .iter()
        .map(|o| format!("{} {}", o.colour, o.noun))
        .collect();
    println!(
        "scene seed {}: {} objects ({}), {} views {}x{} ({} train / {} test) -> {} in {:.1} s",
        cfg.seed,
        objects.len(),
        objects.join(", "),
        cfg.views,
        cfg.size,
        cfg.size,
        summary.train_views,
        summary.test_views,
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
