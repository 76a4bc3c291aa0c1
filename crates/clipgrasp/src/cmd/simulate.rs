//! `clipgrasp simulate`: a plan replayed in MuJoCo on its generated scene
//! (`clipgrasp_pipeline::simulate`).

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use clipgrasp_pipeline::simulate::{simulate, trial_config, SimulateOptions};

#[derive(Args, Debug)]
#[command(group(clap::ArgGroup::new("on").required(true).args(["run", "scene"])))]
pub struct SimulateArgs {
    /// The run the plan was made on (trained on a generated scene).
    #[arg(long)]
    pub run: Option<PathBuf>,
    /// Or the generated scene folder itself (`scene.json` and `scene.xml`).
    #[arg(long)]
    pub scene: Option<PathBuf>,
    /// The plan (`grasp.json` of `clipgrasp grasp`, the demo or the benchmark).
    #[arg(long)]
    pub plan: PathBuf,
    /// Pad friction (sliding coefficient).
    #[arg(long, default_value_t = 0.5)]
    pub friction: f64,
    /// The target object's instance id (default: the object at the grasp).
    #[arg(long)]
    pub target: Option<u16>,
    /// Output file (default: `<plan stem>_physics.json` beside the plan).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

pub fn run(a: SimulateArgs) -> Result<()> {
    let trial = trial_config(a.friction)?;
    let o = SimulateOptions {
        run: a.run,
        scene: a.scene,
        plan: a.plan,
        target: a.target,
        trial,
        out: a.out,
    };
    let (sim, out) = simulate(&o)?;
    let t = &sim.trial;
    println!(
        "object {}: {} ({} steps, {:.1} s simulated in {:.0} ms)",
        t.target, t.summary, t.steps, t.sim_s, t.wall_ms
    );
    println!("wrote {}", out.display());
    Ok(())
}
