//! `clipgrasp simulate`: any plan (`grasp.json`) replayed in MuJoCo on the generated scene its
//! run was trained on ([`clipgrasp_eval::judge_plan`]): the scene's `scene.xml`, a floating
//! Franka Hand, approach, close at the force limit, lift, shake; held or why not. Writes the
//! outcome with its settings beside the plan (`<plan>_physics.json`, atomically), after every
//! input has been checked.

use std::path::{Path, PathBuf};

use clipgrasp_core::write_json_atomic;
use clipgrasp_eval::{judge_plan, EvalError, Trial, TrialConfig};
use clipgrasp_grasp::PickPlanFile;
use serde::{Deserialize, Serialize};

use crate::error::{invalid, Result};

/// Settings of `clipgrasp simulate`.
#[derive(Clone, Debug)]
pub struct SimulateOptions {
    /// The run the plan was made on (a generated scene's), or the scene folder itself.
    pub run: Option<PathBuf>,
    pub scene: Option<PathBuf>,
    pub plan: PathBuf,
    /// The target object's instance id (default: the object at the grasp).
    pub target: Option<u16>,
    pub trial: TrialConfig,
    /// Output file (default: `<plan stem>_physics.json` beside the plan).
    pub out: Option<PathBuf>,
}

/// `<plan>_physics.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Simulation {
    pub plan: PathBuf,
    pub scene: PathBuf,
    pub config: TrialConfig,
    pub trial: Trial,
}

/// The trial's settings with pad friction `friction`, a coefficient in (0, 2].
pub fn trial_config(friction: f64) -> Result<TrialConfig> {
    if !(friction.is_finite() && friction > 0.0 && friction <= 2.0) {
        return Err(invalid!(
            "--friction {friction}: give a coefficient in (0, 2]"
        ));
    }
    let mut t = TrialConfig::default();
    t.hand.friction = friction;
    Ok(t)
}

/// The generated scene folder a run was trained on.
pub fn scene_of_run(run: &Path) -> Result<PathBuf> {
    let cfg = clipgrasp_field::read_run_config(run)?;
    match cfg.data.parent() {
        Some(d) if d.join("scene.json").is_file() => Ok(d.to_path_buf()),
        _ => Err(invalid!(
            "the run {} was trained on {}, which is not a generated scene (no scene.json beside it): physics needs the scene's true shapes",
            run.display(),
            cfg.data.display()
        )),
    }
}

/// Replays the plan (see the module header).
pub fn simulate(o: &SimulateOptions) -> Result<(Simulation, PathBuf)> {
    clipgrasp_eval::mujoco_library().map_err(EvalError::from)?;
    let scene = match (&o.scene, &o.run) {
        (Some(s), _) => s.clone(),
        (None, Some(r)) => scene_of_run(r)?,
        (None, None) => return Err(invalid!("give --run or --scene")),
    };
    let gt = clipgrasp_synth::read_scene(&scene)?;
    let plan = PickPlanFile::load(&o.plan)?;
    let trial = judge_plan(&gt, &scene, &plan, o.target, &o.trial)?;
    let out = o.out.clone().unwrap_or_else(|| {
        let stem = o
            .plan
            .file_stem()
            .map_or("grasp".into(), |s| s.to_string_lossy().into_owned());
        o.plan.with_file_name(format!("{stem}_physics.json"))
    });
    let sim = Simulation {
        plan: o.plan.clone(),
        scene,
        config: o.trial.clone(),
        trial,
    };
    write_json_atomic(&out, &sim)?;
    Ok((sim, out))
}
