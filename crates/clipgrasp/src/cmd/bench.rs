//! `clipgrasp bench grasp`: text-to-grasp success on generated scenes
//! (`clipgrasp_pipeline::bench`).

use std::path::PathBuf;

use anyhow::Result;
use clap::{Args, Subcommand};
use clipgrasp_pipeline::bench::{bench_grasp, markdown, GraspBenchOptions};
use clipgrasp_pipeline::demo::{DemoOptions, DEFAULT_RGB_STEPS};

use crate::progress::Bars;

#[derive(Subcommand, Debug)]
pub enum BenchCommand {
    /// For each scene seed: the demo's pipeline (reused when built), then every object, colour
    /// and part query from the ground truth grounded, grasped and checked (hand and arm
    /// collisions, width, reach, on target); writes grasp_bench.json and grasp_bench.md.
    Grasp(GraspBenchArgs),
}

#[derive(Args, Debug)]
pub struct GraspBenchArgs {
    /// Scene seeds, comma separated (held-out seeds: not the bundled model's training seeds).
    #[arg(long, value_delimiter = ',', required = true)]
    pub seeds: Vec<u64>,
    /// Output folder: one demo folder per seed (seed-<N>, reused) and the results.
    #[arg(long, default_value = "runs/bench_grasp")]
    pub out: PathBuf,
    /// CLIP model folder or hub id (default: the bundled compact model).
    #[arg(long)]
    pub model: Option<String>,
    /// Radiance-field steps per scene.
    #[arg(long, default_value_t = DEFAULT_RGB_STEPS)]
    pub rgb_steps: u64,
    /// Feature-field steps per scene.
    #[arg(long, default_value_t = 500)]
    pub feature_steps: u64,
    /// Planner settings (`PickConfig` JSON; defaults otherwise).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Also replay every chosen grasp in MuJoCo (needs MuJoCo 4.2: `source .ci/mujoco-setup.sh`).
    #[arg(long)]
    pub physics: bool,
    /// Pad friction of the physics replay.
    #[arg(long, default_value_t = 0.5, requires = "physics")]
    pub friction: f64,
}

pub fn run(c: BenchCommand) -> Result<()> {
    match c {
        BenchCommand::Grasp(a) => {
            let trial = clipgrasp_pipeline::simulate::trial_config(a.friction)?;
            let o = GraspBenchOptions {
                physics: a.physics.then_some(trial),
                seeds: a.seeds,
                out: a.out.clone(),
                demo: DemoOptions {
                    model: a.model,
                    rgb_steps: Some(a.rgb_steps),
                    feature_steps: a.feature_steps,
                    ..DemoOptions::default()
                },
                pick: clipgrasp_pipeline::planner::pick_config(a.config.as_deref())?,
            };
            let b = bench_grasp(&o, &Bars::new())?;
            println!("{}", markdown(&b));
            println!(
                "results: {} and {}",
                a.out.join("grasp_bench.json").display(),
                a.out.join("grasp_bench.md").display()
            );
            Ok(())
        }
    }
}
