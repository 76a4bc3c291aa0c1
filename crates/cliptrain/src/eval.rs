//! Zero-shot window accuracy on held-out scenes (evaluation seeds, below 1000): windows cut
//! exactly as the sliding-window encoder cuts them (a stride-8 cell, side 40 by default),
//! labelled by `describe_window`, kept when the described thing covers at least
//! `min_fraction` of the window; top-1 is correct when the canonical description scores
//! highest among a task's candidate texts (cosine similarity of L2-normalised embeddings).
//!
//! Tasks (candidates in brackets):
//! - `class`: object windows [`a <noun>` for the 10 classes, `the table`, `the background`].
//! - `colour+class (scene)`: object windows [the canonical texts of the scene's objects,
//!   `the table`, `the background`].
//! - `colour+class (world)`: object windows [`a <colour> <noun>` for every colour a class can
//!   take, `the table`, `the background`].
//! - `colour`: object windows [`a <colour> object` for the 11 colours].
//! - `part (scene)`: part windows [the scene's object and part texts, table, background].
//! - `part (world)`: part windows [the 8 part texts `the <part> of a <noun>`, the 10 class
//!   texts, table, background].
//! - `table/background`: windows of either [the `class` candidates].
//! - `all (scene)`: every window [the scene's vocabulary: its objects, parts, table, background].
//! - `class (region crops)`, `part (scene, region crops)`, `part (world, region crops)`: the
//!   same candidates for every ground-truth object and part mask of each view (at least
//!   `data::MIN_REGION_PIXELS` pixels), cut as `encode --mode regions` cuts a proposal
//!   (`data::Crop::Region`: box plus context, square, outside white). What the region encoder
//!   would see with perfect proposals.

use std::collections::HashMap;

use candle_core::{Device, Tensor};
use clipgrasp_encoder::l2_normalize;
use clipgrasp_encoder::Clip;
use clipgrasp_synth::{hash_words, with_article, Rng};
use clipgrasp_synth::{ClassKind, Description, SceneGt, Target};
use serde::{Deserialize, Serialize};

use crate::data::{around, describe_region, Crop, ScenePool};
use crate::error::{Result, TrainError};

/// What to evaluate on.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// Scene seeds (must be below 1000, the evaluation range).
    #[serde(default = "d_seeds")]
    pub seeds: Vec<u64>,
    /// Objects per scene.
    #[serde(default = "d_objects")]
    pub objects: usize,
    /// Views per scene.
    #[serde(default = "d_views")]
    pub views: u32,
    /// View side in pixels.
    #[serde(default = "d_px")]
    pub view_px: u32,
    /// Window side (the encoder's default 40).
    #[serde(default = "d_window")]
    pub window: u32,
    /// Grid stride of the cells (the encoder's 8).
    #[serde(default = "d_stride")]
    pub stride: u32,
    /// Cells drawn per view (30 % on part pixels, 40 % on object pixels, 30 % anywhere;
    /// duplicates dropped).
    #[serde(default = "d_cells")]
    pub cells_per_view: usize,
    /// Keep a window when its description covers at least this share of it.
    #[serde(default = "d_min_fraction")]
    pub min_fraction: f32,
}

fn d_seeds() -> Vec<u64> {
    (0..20).collect()
}
fn d_objects() -> usize {
    5
}
fn d_views() -> u32 {
    4
}
fn d_px() -> u32 {
    256
}
fn d_window() -> u32 {
    40
}
fn d_stride() -> u32 {
    8
}
fn d_cells() -> usize {
    40
}
fn d_min_fraction() -> f32 {
    0.5
}

impl Default for EvalConfig {
    fn default() -> Self {
        serde_json::from_str("{}").unwrap_or_else(|_| unreachable!("all fields have defaults"))
    }
}

/// Top-1 accuracy of one task.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TaskScore {
    /// Task name (see the module docs).
    pub task: String,
    /// Windows scored.
    pub windows: usize,
    /// Windows whose canonical description ranked first.
    pub correct: usize,
    /// `correct / windows` (0 when there were none).
    pub accuracy: f64,
    /// Mean number of candidate texts.
    pub mean_candidates: f64,
}

/// The result of [`eval_windows`].
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct EvalReport {
    /// Model id or folder.
    pub model: String,
    /// What was evaluated.
    pub config: EvalConfig,
    /// Windows kept over all scenes.
    pub windows: usize,
    /// One score per task.
    pub tasks: Vec<TaskScore>,
}

impl EvalReport {
    /// The report as the lines the command line prints: the windows, then one line a task.
    pub fn summary(&self) -> Vec<String> {
        let mut lines = vec![format!(
            "zero-shot top-1 on {} windows (seeds {:?}..{:?}, window {} px):",
            self.windows,
            self.config.seeds.first().copied().unwrap_or(0),
            self.config.seeds.last().map_or(0, |s| s + 1),
            self.config.window
        )];
        lines.extend(self.tasks.iter().map(|t| {
            format!(
                "  {:<22} {:>6.1} %  ({}/{} windows, {:.1} candidates)",
                t.task,
                100.0 * t.accuracy,
                t.correct,
                t.windows,
                t.mean_candidates
            )
        }));
        lines
    }

    /// The score of `task`, if it was measured.
    pub fn task(&self, task: &str) -> Option<&TaskScore> {
        self.tasks.iter().find(|t| t.task == task)
    }
}

const TABLE: &str = "the table";
const BACKGROUND: &str = "the background";

fn class_texts() -> Vec<String> {
    let mut v: Vec<String> = ClassKind::ALL
        .iter()
        .map(|k| with_article(k.noun()))
        .collect();
    v.push(TABLE.into());
    v.push(BACKGROUND.into());
    v
}

fn world_colour_class_texts() -> Vec<String> {
    let mut v: Vec<String> = ClassKind::ALL
        .iter()
        .flat_map(|k| {
            k.colours()
                .iter()
                .map(move |c| with_article(&format!("{} {}", c.name(), k.noun())))
        })
        .collect();
    v.push(TABLE.into());
    v.push(BACKGROUND.into());
    v
}

fn colour_texts() -> Vec<String> {
    clipgrasp_synth::Colour::ALL
        .iter()
        .map(|c| with_article(&format!("{} object", c.name())))
        .collect()
}

fn world_part_texts() -> Vec<String> {
    let mut v: Vec<String> = ClassKind::ALL
        .iter()
        .flat_map(|k| {
            k.parts()
                .iter()
                .filter(|p| !p.main)
                .map(move |p| format!("the {} of {}", p.name, with_article(k.noun())))
        })
        .collect();
    v.extend(class_texts());
    v
}

/// The anchor texts every training batch holds when `anchor_weight > 0`: what a window
/// shows, without colour (the 8 part texts "the <part> of a <noun>", the 10 classes "a
/// <noun>", "the table", "the background"). They are the `part (world)` candidates, whose
/// first part is the `class` task's.
pub fn anchor_texts() -> Vec<String> {
    world_part_texts()
}

/// The scene's vocabulary: canonical texts of its objects (`objects`) and parts (`parts`).
fn scene_texts(scene: &SceneGt) -> (Vec<String>, Vec<String>) {
    let mut objects = Vec::new();
    let mut parts = Vec::new();
    for o in &scene.objects {
        let t = with_article(&format!("{} {}", o.colour, o.noun));
        if !objects.contains(&t) {
            objects.push(t);
        }
        for p in o.parts.iter().filter(|p| !p.main) {
            let t = format!("the {} of {}", p.name, with_article(&o.noun));
            if !parts.contains(&t) {
                parts.push(t);
            }
        }
    }
    (objects, parts)
}

struct Scored {
    task: &'static str,
    windows: usize,
    correct: usize,
    candidates: usize,
}

/// Measure zero-shot top-1 window accuracy of `clip` on the scenes of `cfg`.
pub fn eval_windows(clip: &Clip, cfg: &EvalConfig) -> Result<EvalReport> {
    if let Some(s) = cfg.seeds.iter().find(|&&s| s >= 1000) {
        return Err(TrainError::Config(format!(
            "evaluation seed {s} is in the training range 1000..=1999; use seeds below 1000"
        )));
    }
    if cfg.seeds.is_empty() || cfg.window == 0 || cfg.stride == 0 || cfg.cells_per_view == 0 {
        return Err(TrainError::Config(
            "evaluation needs seeds, a window, a stride and cells_per_view > 0".into(),
        ));
    }
    let input = clip.model.vision.image_size;
    let per = 3 * input * input;
    let (mean, std) = (clip.preprocess.mean, clip.preprocess.std);
    let mut text_cache: HashMap<String, Vec<f32>> = HashMap::new();
    let mut embed = |t: &str| -> Result<Vec<f32>> {
        if let Some(e) = text_cache.get(t) {
            return Ok(e.clone());
        }
        let e = clip.embed_text(t)?.1;
        text_cache.insert(t.to_string(), e.clone());
        Ok(e)
    };
    let order = [
        "class",
        "colour+class (scene)",
        "colour+class (world)",
        "colour",
        "part (scene)",
        "part (world)",
        "table/background",
        "all (scene)",
        "class (region crops)",
        "part (scene, region crops)",
        "part (world, region crops)",
    ];
    let mut scores: Vec<Scored> = order
        .iter()
        .map(|&task| Scored {
            task,
            windows: 0,
            correct: 0,
            candidates: 0,
        })
        .collect();
    let mut total = 0;
    for &seed in &cfg.seeds {
        let pool = ScenePool::render(
            &[seed],
            (cfg.objects, cfg.objects),
            cfg.views,
            cfg.view_px,
            2,
        )?;
        let scene = &pool.scenes[0];
        let (objs, parts) = scene_texts(scene);
        let mut scene_all = objs.clone();
        scene_all.extend(parts.iter().cloned());
        scene_all.push(TABLE.into());
        scene_all.push(BACKGROUND.into());
        let mut scene_obj = objs.clone();
        scene_obj.push(TABLE.into());
        scene_obj.push(BACKGROUND.into());
        let mut windows: Vec<(Crop, Description)> = Vec::new();
        let s = cfg.stride as usize;
        for (vi, v) in pool.views.iter().enumerate() {
            let (w, h) = (v.gt.width() as usize, v.gt.height() as usize);
            let (gh, gw) = (h / s, w / s);
            let mut rng = Rng::new(hash_words(&[seed, vi as u64, 0xE7A1]));
            let mut seen = std::collections::BTreeSet::new();
            for _ in 0..cfg.cells_per_view {
                let r = rng.f32();
                let px = if r < 0.3 && !v.part_pixels.is_empty() {
                    Some(v.part_pixels[rng.index(v.part_pixels.len())] as usize)
                } else if r < 0.7 && !v.object_pixels.is_empty() {
                    Some(v.object_pixels[rng.index(v.object_pixels.len())] as usize)
                } else {
                    None
                };
                let (i, j) = match px {
                    Some(p) => (((p / w) / s).min(gh - 1), ((p % w) / s).min(gw - 1)),
                    None => (rng.index(gh), rng.index(gw)),
                };
                if !seen.insert((i, j)) {
                    continue;
                }
                let c = (
                    (s * j) as f64 + s as f64 / 2.0,
                    (s * i) as f64 + s as f64 / 2.0,
                );
                let win = around(vi, c.0, c.1, cfg.window);
                let d = pool.label(vi, win.x0, win.y0, win.side)?;
                if d.fraction >= cfg.min_fraction {
                    windows.push((Crop::Window(win), d));
                }
            }
            for &(instance, part) in &v.regions {
                let d = describe_region(scene, instance, part);
                let crop = Crop::Region {
                    view: vi,
                    instance,
                    part,
                    window: None,
                };
                windows.push((crop, d));
            }
        }
        total += windows
            .iter()
            .filter(|(c, _)| matches!(c, Crop::Window(_)))
            .count();
        // image embeddings, in batches of 64
        let mut img_emb: Vec<Vec<f32>> = Vec::with_capacity(windows.len());
        for chunk in windows.chunks(64) {
            let mut buf = vec![0f32; chunk.len() * per];
            for (k, (c, _)) in chunk.iter().enumerate() {
                pool.prepare_with(c, input, &mean, &std, &mut buf[k * per..(k + 1) * per]);
            }
            let x = Tensor::from_vec(buf, (chunk.len(), 3, input, input), &Device::Cpu)?;
            let e = l2_normalize(&clip.model.vision.forward(&x)?)?.to_vec2::<f32>()?;
            img_emb.extend(e);
        }
        for ((c, d), e) in windows.iter().zip(&img_emb) {
            let mut tasks: Vec<(usize, Vec<String>, String)> = Vec::new();
            if let Crop::Region { instance, .. } = c {
                if d.target == Target::Part {
                    tasks.push((9, scene_all.clone(), d.text.clone()));
                    tasks.push((10, world_part_texts(), d.text.clone()));
                } else {
                    let noun = scene
                        .object(*instance)
                        .map(|o| o.noun.clone())
                        .unwrap_or_default();
                    tasks.push((8, class_texts(), with_article(&noun)));
                }
            }
            let tasks_windows = matches!(c, Crop::Window(_));
            match d.target {
                _ if !tasks_windows => {}
                Target::Object => {
                    let noun = scene
                        .object(d.instance)
                        .map(|o| o.noun.clone())
                        .unwrap_or_default();
                    let colour = d.colour.clone().unwrap_or_default();
                    tasks.push((0, class_texts(), with_article(&noun)));
                    tasks.push((1, scene_obj.clone(), d.text.clone()));
                    tasks.push((2, world_colour_class_texts(), d.text.clone()));
                    tasks.push((3, colour_texts(), with_article(&format!("{colour} object"))));
                }
                Target::Part => {
                    tasks.push((4, scene_all.clone(), d.text.clone()));
                    tasks.push((5, world_part_texts(), d.text.clone()));
                }
                Target::Table | Target::Background => {
                    tasks.push((6, class_texts(), d.text.clone()));
                }
            }
            if tasks_windows {
                tasks.push((7, scene_all.clone(), d.text.clone()));
            }
            for (k, cands, want) in tasks {
                let mut best = (f32::NEG_INFINITY, String::new());
                for c in &cands {
                    let te = embed(c)?;
                    let sim: f32 = te.iter().zip(e).map(|(a, b)| a * b).sum();
                    if sim > best.0 {
                        best = (sim, c.clone());
                    }
                }
                let sc = &mut scores[k];
                sc.windows += 1;
                sc.candidates += cands.len();
                if best.1 == want {
                    sc.correct += 1;
                }
            }
        }
    }
    let tasks = scores
        .into_iter()
        .map(|s| TaskScore {
            task: s.task.to_string(),
            windows: s.windows,
            correct: s.correct,
            accuracy: if s.windows > 0 {
                s.correct as f64 / s.windows as f64
            } else {
                0.0
            },
            mean_candidates: if s.windows > 0 {
                s.candidates as f64 / s.windows as f64
            } else {
                0.0
            },
        })
        .collect();
    Ok(EvalReport {
        model: clip.model_id.clone(),
        config: cfg.clone(),
        windows: total,
        tasks,
    })
}
