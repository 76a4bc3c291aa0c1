//! The demo: the whole mission offline, text to grasp, on a generated scene. It generates the
//! scene, encodes it with the bundled compact CLIP (or another model), trains the radiance
//! field and the feature field, answers a few queries (an object, an attribute, a part),
//! grounds them in 3D, plans a Franka Panda grasp for the object, measures everything against
//! the scene's ground truth and writes `report.html` and `demo.json` ([`DemoSummary`]). Each
//! stage is one of the library's stage functions; a stage whose output already exists in the
//! output folder is reused, so an interrupted demo continues where it stopped.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::time::Instant;

use clipgrasp_core::glam::Vec3;
use clipgrasp_core::{write_atomic, write_json_atomic, Camera, Progress};
use clipgrasp_encoder::{DenseParams, FeatureIndex, RegionParams, WindowParams};
use clipgrasp_eval::{
    add_force_closure, judge_plan, markdown, score_plan, ByKind, EvalError, EvalParams, EvalReport,
    GraspCheck, PhysicsError, Trial, TrialConfig,
};
use clipgrasp_field::{Opacity, RenderedView};
use clipgrasp_grasp::nalgebra::Point3;
use clipgrasp_query::{draw_box, draw_line, overlay, write_ply, BestPoint, Grounding};
use clipgrasp_synth::{read_scene, view_camera, SceneGt, SynthConfig};
use serde::{Deserialize, Serialize};

use crate::encode::{EncodeMode, EncodeOptions, Proposer};
use crate::error::{create_dir, invalid, PipelineError, Result};
use crate::query::{heatmap_scorer, Query};
use crate::service::{Service, ServiceOptions};
use crate::train::{Budget, FeatureOptions, RgbOptions};

/// Settings of the demo.
#[derive(Clone, Debug)]
pub struct DemoOptions {
    /// Output folder (reused stage by stage when it exists).
    pub out: PathBuf,
    /// CLIP model folder or hub id (default: the bundled compact model).
    pub model: Option<String>,
    /// Extra queries; "X minus Y" is a part (difference) query.
    pub queries: Vec<String>,
    /// The generated scene (its seed, objects, views, image size); the demo's scene by default.
    pub scene: SynthConfig,
    /// Training time of the radiance field in seconds, used when `rgb_steps` is `None`.
    pub rgb_seconds: f64,
    /// Train the radiance field for this many steps (default 800: a budget that does not
    /// depend on the machine's speed, so a seed gives the same table anywhere); `None`
    /// trains for `rgb_seconds`.
    pub rgb_steps: Option<u64>,
    /// Training steps of the feature field.
    pub feature_steps: u64,
    /// A JSON file of `RgbConfig` fields for the radiance field (defaults otherwise).
    pub rgb_config: Option<PathBuf>,
    /// Encoder mode (window: the paper's sliding window; dense: MaskCLIP; regions).
    pub mode: EncodeMode,
    /// Window mode: sides (one level per side), stride, batch.
    pub window: WindowParams,
    /// Regions mode: crops and sampling grid, and the proposer.
    pub regions: RegionParams,
    pub proposer: Proposer,
}

impl Default for DemoOptions {
    fn default() -> Self {
        Self {
            out: PathBuf::from("runs/demo"),
            model: None,
            queries: vec![],
            scene: demo_scene(0),
            rgb_seconds: 120.0,
            rgb_steps: Some(DEFAULT_RGB_STEPS),
            feature_steps: 500,
            rgb_config: None,
            mode: EncodeMode::Window,
            // Two levels, chosen by measurement on scene seeds 0 and 21 (docs/BENCHMARKS.md,
            // "Feature levels"): 24 px windows (parts) and 40 px windows (objects); graph
            // regions with the fine-tuned model found fewer parts on seed 21.
            window: WindowParams {
                window: 40,
                scales: vec![24, 40],
                stride: 8,
                batch: 64,
                ..WindowParams::default()
            },
            regions: RegionParams {
                batch: 64,
                ..RegionParams::default()
            },
            proposer: Proposer::default(),
        }
    }
}

/// Radiance-field steps of the demo (and of `clipgrasp bench grasp`) by default: 800, 2-3.5
/// min on the 2-core VM (docs/BENCHMARKS.md, "Demo end to end"). Against 400 steps on
/// the grasp benchmark's ten held-out seeds, the sharper σ1 (chair legs, a tail, a banana
/// stem; bowl openings without haze) took part grasps from 17 to 21 of 33 and colour grasps
/// from 37 to 40 of 45 (docs/history/benchmarks-log.md, "A radiance field trained twice as long").
pub const DEFAULT_RGB_STEPS: u64 = 800;

/// The demo's scene of `seed`: five objects, 60 views of 256 x 256 px, 4 rays per pixel.
pub fn demo_scene(seed: u64) -> SynthConfig {
    SynthConfig {
        seed,
        objects: 5,
        views: 60,
        size: 256,
        samples_per_pixel: 4,
        ..SynthConfig::default()
    }
}

/// Stages of the demo, for the progress headers.
const STAGES: usize = 8;

/// One demo query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemoQuery {
    /// object, attribute, part or user.
    pub kind: String,
    pub text: String,
    pub minus: Option<String>,
    /// Object-conditioned part query: scored only inside this object.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub within: Option<String>,
    /// Instance ids the query should find (from the scene's ground truth).
    pub targets: Vec<u16>,
    /// The part it should find, for a part query.
    pub part: Option<String>,
}

impl DemoQuery {
    /// The query it asks.
    pub fn query(&self) -> Query {
        Query {
            text: self.text.clone(),
            minus: self.minus.clone(),
            within: self.within.clone(),
            ..Query::default()
        }
    }
}

/// The demo's queries of a scene: the first object by colour and class, the second object's
/// colour alone, and the first part that is not an object's main part, asked as a user would
/// ("the handle of a mug") and scored within the object ("a mug", LERF-TOGO's
/// object-conditioned query).
pub fn default_queries(gt: &SceneGt) -> Vec<DemoQuery> {
    let article = clipgrasp_synth::with_article;
    let mut v = Vec::new();
    if let Some(o) = gt.objects.first() {
        v.push(DemoQuery {
            kind: "object".into(),
            text: article(&format!("{} {}", o.colour, o.noun)),
            minus: None,
            within: None,
            targets: gt
                .objects
                .iter()
                .filter(|x| x.class == o.class && x.colour == o.colour)
                .map(|x| x.id)
                .collect(),
            part: None,
        });
    }
    if let Some(o) = gt.objects.get(1).or(gt.objects.first()) {
        v.push(DemoQuery {
            kind: "attribute".into(),
            text: article(&format!("{} object", o.colour)),
            minus: None,
            within: None,
            targets: gt
                .objects
                .iter()
                .filter(|x| x.colour == o.colour)
                .map(|x| x.id)
                .collect(),
            part: None,
        });
    }
    if let Some((o, p)) = gt
        .objects
        .iter()
        .find_map(|o| o.parts.iter().find(|p| !p.main).map(|p| (o, p)))
    {
        v.push(DemoQuery {
            kind: "part".into(),
            text: format!("the {} of {}", p.name, article(&o.noun)),
            minus: None,
            within: Some(article(&o.noun)),
            targets: gt
                .objects
                .iter()
                .filter(|x| x.class == o.class)
                .map(|x| x.id)
                .collect(),
            part: Some(p.name.clone()),
        });
    }
    v
}

/// A folder name for a query.
fn slug(s: &str) -> String {
    let mut out: String = s
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() {
                c.to_ascii_lowercase()
            } else {
                '_'
            }
        })
        .collect();
    out.truncate(48);
    out
}

/// Does one of the `targets` (objects, or their `part`) contain `p` (1 cm margin)?
pub(crate) fn in_target(gt: &SceneGt, targets: &[u16], part: Option<&str>, p: [f32; 3]) -> bool {
    let p = Vec3::from_array(p);
    targets.iter().any(|&id| {
        gt.object(id).is_some_and(|o| match part {
            None => o.obb.contains(p, 0.01),
            Some(name) => o
                .parts
                .iter()
                .any(|x| x.name == name && x.obb.contains(p, 0.01)),
        })
    })
}

/// One stage's wall time.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StageTime {
    pub stage: String,
    pub seconds: f64,
}

/// One answered query of `demo.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QueryAnswer {
    #[serde(flatten)]
    pub query: DemoQuery,
    pub best: Option<BestPoint>,
    /// Whether the best 3D point lies on a target (`None` without targets or a best point).
    pub on_target: Option<bool>,
    pub clusters: usize,
    pub ground_ms: f64,
    /// Heatmap images, relative to the demo folder.
    pub images: Vec<String>,
}

/// What the demo shows of the grasp it planned.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemoGrasp {
    /// One line for the report.
    pub summary: String,
    /// TCP position, pre-grasp position and the two finger contacts, world frame.
    pub tcp_world: [f32; 3],
    pub pregrasp_world: [f32; 3],
    pub fingers_world: Vec<[f32; 3]>,
    /// The grasp against the ground truth of the target (`None`: no target to check).
    pub checks: Option<GraspCheck>,
    /// The grasp replayed in MuJoCo (`None`: no target, or MuJoCo is not installed).
    #[serde(default)]
    pub physics: Option<Trial>,
    /// One line: held in MuJoCo, or why not, or why it was not judged.
    #[serde(default)]
    pub physics_line: String,
    /// Where `grasp.json` was written.
    pub file: PathBuf,
}

/// The headline metrics of one opacity mode.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModeSummary {
    pub opacity: Opacity,
    pub loc_3d: ByKind,
    pub loc_2d: ByKind,
    pub miou: Option<f32>,
}

/// `demo.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DemoSummary {
    pub seed: u64,
    pub model: String,
    pub encoder_mode: EncodeMode,
    pub timings_s: Vec<StageTime>,
    pub total_s: f64,
    pub queries: Vec<QueryAnswer>,
    pub grasp: Option<DemoGrasp>,
    /// Why the object query got no grasp (the planner found no pick, or the grounding had no
    /// points); `grasp` is then `None`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_error: Option<String>,
    pub eval: Vec<ModeSummary>,
}

/// What the demo produced.
#[derive(Clone, Debug)]
pub struct DemoOutcome {
    pub summary: DemoSummary,
    /// The grounding evaluation against the ground truth (every opacity mode).
    pub report: EvalReport,
    /// `report.html`.
    pub html: PathBuf,
}

/// "120 s" or "1500 steps".
fn rgb_budget(a: &DemoOptions) -> String {
    match a.rgb_steps {
        Some(n) => format!("{n} steps"),
        None => format!("{:.0}s", a.rgb_seconds),
    }
}

/// Times the stages and announces them ("[n/total] what").
pub(crate) struct Stages<'a> {
    pub(crate) progress: &'a dyn Progress,
    n: usize,
    total: usize,
    started: Instant,
    pub(crate) timings: Vec<StageTime>,
}

impl<'a> Stages<'a> {
    pub(crate) fn new(progress: &'a dyn Progress, total: usize) -> Self {
        Self {
            progress,
            n: 0,
            total,
            started: Instant::now(),
            timings: Vec::new(),
        }
    }

    pub(crate) fn begin(&mut self, what: &str) {
        self.n += 1;
        self.progress
            .log(&format!("[{}/{}] {what}", self.n, self.total));
        self.started = Instant::now();
    }

    pub(crate) fn done(&mut self, name: &str) {
        let seconds = self.started.elapsed().as_secs_f64();
        self.progress.log(&format!("      {name}: {seconds:.1}s"));
        self.timings.push(StageTime {
            stage: name.into(),
            seconds,
        });
    }
}

/// What [`build_run`] leaves: the generated scene, the model and the trained run.
pub struct BuiltRun {
    /// The scene folder (`<out>/scene`).
    pub scene: PathBuf,
    /// Its ground truth.
    pub gt: SceneGt,
    /// The CLIP model folder or hub id used.
    pub model: String,
    /// The run folder (`<out>/run`) with both fields.
    pub run: PathBuf,
}

/// The files of a run's feature field and its cached surface clouds (the radiance field's stay).
fn remove_feature_field(run_dir: &Path) -> Result<()> {
    let entries = std::fs::read_dir(run_dir).map_err(|cause| PipelineError::Read {
        path: run_dir.to_path_buf(),
        cause,
    })?;
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        if name.starts_with("feature") || name.starts_with("surface_") {
            std::fs::remove_file(e.path()).map_err(|cause| PipelineError::Remove {
                path: e.path(),
                cause,
            })?;
        }
    }
    Ok(())
}

/// The demo's first four stages in `a.out`: the scene, the encoding, the radiance field and the
/// feature field, each reused when its output is already there (so a second call costs
/// seconds). Shared by the demo and `clipgrasp bench grasp`.
pub(crate) fn build_run(a: &DemoOptions, st: &mut Stages) -> Result<BuiltRun> {
    let progress = st.progress;
    create_dir(&a.out)?;
    // 1. Scene.
    let scene = a.out.join("scene");
    st.begin(&format!(
        "generating scene seed {} -> {}",
        a.scene.seed,
        scene.display()
    ));
    match read_scene(&scene) {
        Ok(gt) if gt.seed == a.scene.seed => {
            if !clipgrasp_eval::scene_xml(&scene).is_file() {
                // A scene folder made before the generator wrote its MuJoCo model.
                clipgrasp_synth::write_scene_mjcf(&a.scene, &scene)?;
            }
        }
        Ok(_) => {
            return Err(invalid!(
                "{}: holds a scene of another seed; choose another --out",
                scene.display()
            ))
        }
        Err(_) => {
            crate::scene::synth_scene(&a.scene, &scene, false, progress)?;
        }
    }
    let gt = read_scene(&scene)?;
    st.done("scene");

    // 2. Encoder.
    let model = match &a.model {
        Some(m) => m.clone(),
        None => crate::bundled::bundled_model_dir(&a.out)?
            .display()
            .to_string(),
    };
    let features = a.out.join("features");
    st.begin(&format!(
        "encoding {} views with {model} ({} mode)",
        gt.views.len(),
        a.mode.name()
    ));
    crate::encode::encode(
        &EncodeOptions {
            data: Some(scene.join("transforms.json")),
            scene: None,
            model: model.clone(),
            mode: a.mode,
            window: a.window.clone(),
            dense: DenseParams { size: 448 },
            regions: a.regions.clone(),
            proposer: a.proposer.clone(),
            out: features.clone(),
        },
        progress,
    )?;
    st.done("encode");

    // 3. Radiance field.
    let run_dir = a.out.join("run");
    st.begin(&format!(
        "training the radiance field for {}",
        rgb_budget(a)
    ));
    let rgb_done = clipgrasp_field::open_rgb(&run_dir).is_ok_and(|r| match a.rgb_steps {
        Some(n) => {
            r.config.rgb.max_seconds.is_none() && r.config.rgb.max_steps == n && r.state.step >= n
        }
        None => {
            r.config.rgb.max_seconds == Some(a.rgb_seconds)
                && r.state.train_seconds >= a.rgb_seconds
        }
    });
    if !rgb_done {
        crate::train::train_rgb(
            &RgbOptions {
                data: Some(scene.join("transforms_train.json")),
                out: run_dir.clone(),
                budget: Budget {
                    max_seconds: a.rgb_steps.is_none().then_some(a.rgb_seconds),
                    max_steps: a.rgb_steps,
                    seed: Some(a.scene.seed),
                    config: a.rgb_config.clone(),
                    // Continues a run killed in this stage; starts afresh when nothing is
                    // there yet.
                    resume: true,
                },
                ..RgbOptions::default()
            },
            progress,
        )?;
    }
    st.done("radiance field");

    // 4. Feature field.
    st.begin(&format!(
        "training the feature field ({} steps)",
        a.feature_steps
    ));
    let index = FeatureIndex::read(&features)?;
    let levels: Vec<String> = index.levels.iter().map(|l| l.name.clone()).collect();
    match clipgrasp_field::open_feature(&run_dir) {
        // Trained on features of other weights (a newer bundled model, another --model in
        // the same folder) or of other levels (other window sides): trained again, from
        // scratch.
        Ok(f)
            if f.config.model_sha256 != index.model_sha256
                || (f.config.levels != levels
                    && !(f.config.levels.is_empty() && levels.len() <= 1)) =>
        {
            progress.log(&format!(
                "the feature field in {} was trained on other features (model weights or \
                 levels {:?}, now {:?}): training it again",
                run_dir.display(),
                f.config.levels,
                levels
            ));
            remove_feature_field(&run_dir)?;
        }
        _ => {}
    }
    if clipgrasp_field::open_feature(&run_dir).is_err() {
        crate::train::train_feature(
            &FeatureOptions {
                features: features.clone(),
                out: run_dir.clone(),
                budget: Budget {
                    max_steps: Some(a.feature_steps),
                    seed: Some(a.scene.seed),
                    resume: true,
                    ..Budget::default()
                },
                ..FeatureOptions::default()
            },
            progress,
        )?;
    }
    st.done("feature field");
    Ok(BuiltRun {
        scene,
        gt,
        model,
        run: run_dir,
    })
}

/// Runs the demo (see the module header).
pub fn run_demo(a: &DemoOptions, progress: &dyn Progress) -> Result<DemoOutcome> {
    let t_all = Instant::now();
    if a.rgb_seconds.is_nan()
        || a.rgb_seconds <= 0.0
        || a.feature_steps == 0
        || a.rgb_steps == Some(0)
    {
        return Err(invalid!(
            "--rgb-seconds, --rgb-steps and --feature-steps must be positive"
        ));
    }
    // The user's queries are checked before anything is built.
    for q in &a.queries {
        Query::parse(q, &[]).map_err(|e| invalid!("--query {q:?}: {e}"))?;
    }
    let mut st = Stages::new(progress, STAGES);
    let BuiltRun {
        scene,
        gt,
        model,
        run: run_dir,
    } = build_run(a, &mut st)?;

    // 5. Queries.
    st.begin("answering the queries");
    let service = Service::open(&ServiceOptions {
        run: Some(run_dir.clone()),
        model: Some(model.clone()),
        calib: Some(scene.join("scene.json")),
        ..ServiceOptions::default()
    })?;
    let engine = service.require_engine()?;
    let mut queries = default_queries(&gt);
    for q in &a.queries {
        let q = service.parse(q)?;
        queries.push(DemoQuery {
            kind: "user".into(),
            text: q.text,
            minus: q.minus,
            within: q.within,
            targets: vec![],
            part: None,
        });
    }
    let cams: Vec<Camera> = (0..gt.views.len())
        .filter(|&k| gt.views[k].split == "test")
        .take(2)
        .map(|k| view_camera(&gt, k))
        .collect::<Result<_, _>>()?;
    let renders: Vec<RenderedView> = cams.iter().map(|c| engine.render_rgb(c)).collect();
    let qdir = a.out.join("queries");
    create_dir(&qdir)?;
    let mut answered: Vec<(QueryAnswer, Grounding)> = Vec::new();
    for q in &queries {
        let query = q.query();
        let g = service.ground(&query, progress)?;
        let dir = qdir.join(slug(&q.text));
        create_dir(&dir)?;
        write_json_atomic(&dir.join("grounding.json"), &g)?;
        write_ply(&dir.join("points.ply"), &g.points)?;
        let (scorer, _, neutral) = heatmap_scorer(engine, &query, &g)?;
        let mut images = Vec::new();
        for (k, (cam, rgb)) in cams.iter().zip(&renders).enumerate() {
            let scores = engine.heatmap(cam, &scorer, Opacity::Product);
            let mut img = overlay(&rgb.rgb, &scores, cam.width, cam.height, neutral);
            if let Some(c) = g.clusters.first() {
                draw_box(
                    &mut img,
                    cam,
                    c.obb.center,
                    c.obb.axes,
                    c.obb.half_extents,
                    [0, 255, 0],
                );
            }
            let name = format!("heatmap_{k}.png");
            crate::render::save_png(&img, &dir.join(&name))?;
            images.push(format!("queries/{}/{name}", slug(&q.text)));
        }
        let hit = g
            .best
            .as_ref()
            .map(|b| in_target(&gt, &q.targets, q.part.as_deref(), b.point));
        progress.log(&format!(
            "      {}: best point {:?}{}",
            query.describe(),
            g.best.as_ref().map(|b| b.point),
            match hit {
                Some(true) if !q.targets.is_empty() => " (on the target)",
                Some(false) if !q.targets.is_empty() => " (MISSED the target)",
                _ => "",
            }
        ));
        let answer = QueryAnswer {
            query: q.clone(),
            best: g.best.clone(),
            on_target: hit,
            clusters: g.clusters.len(),
            ground_ms: g.timing_ms.ground,
            images,
        };
        answered.push((answer, g));
    }
    st.done("queries");

    // 6. Grasp for the object query.
    st.begin("planning a Franka Panda grasp for the object query");
    // A grasp the planner cannot find (or a grounding with no points) is reported, not fatal:
    // the evaluation and the report still follow, and say why.
    let (grasp, grasp_error) = match answered.first() {
        Some((q, g)) => match demo_grasp(&service, &gt, &scene, g, &q.query.targets, &a.out) {
            Ok(gr) => {
                progress.log(&format!("      {}", gr.physics_line));
                (Some(gr), None)
            }
            Err(e @ (crate::PipelineError::NoPick { .. } | crate::PipelineError::Invalid(_))) => {
                let why = e.to_string();
                progress.log(&format!("      no grasp: {why}"));
                // No stale grasp of an earlier run beside this report.
                for f in ["grasp.json", "grasp.png"] {
                    let _ = std::fs::remove_file(a.out.join(f));
                }
                (None, Some(why))
            }
            Err(e) => return Err(e),
        },
        None => (None, None),
    };
    st.done("grasp");

    // 7. Metrics against the ground truth.
    st.begin("evaluating grounding against the ground truth");
    let report = crate::eval::evaluate_grounding(
        engine,
        &scene,
        None,
        &EvalParams::default(),
        &Indent(progress),
    )?;
    write_json_atomic(&a.out.join("eval_grounding.json"), &report)?;
    st.done("evaluation");

    // 8. Report.
    st.begin("writing the report");
    let html = report_html(
        a,
        &gt,
        &model,
        &answered,
        grasp.as_ref(),
        grasp_error.as_deref(),
        &report,
        &st.timings,
        &renders,
        &cams,
    )?;
    let path = a.out.join("report.html");
    write_atomic(&path, html.as_bytes())?;
    st.done("report");
    let summary = DemoSummary {
        seed: a.scene.seed,
        model,
        encoder_mode: a.mode,
        timings_s: st.timings,
        total_s: t_all.elapsed().as_secs_f64(),
        queries: answered.into_iter().map(|(q, _)| q).collect(),
        grasp,
        grasp_error,
        eval: report
            .modes
            .iter()
            .map(|m| ModeSummary {
                opacity: m.opacity,
                loc_3d: m.loc_3d.clone(),
                loc_2d: m.loc_2d.clone(),
                miou: m.miou,
            })
            .collect(),
    };
    write_json_atomic(&a.out.join("demo.json"), &summary)?;
    Ok(DemoOutcome {
        summary,
        report,
        html: path,
    })
}

/// Forwards log lines indented under the current demo stage.
struct Indent<'a>(&'a dyn Progress);

impl Progress for Indent<'_> {
    fn log(&self, line: &str) {
        self.0.log(&format!("      {line}"));
    }
}

/// Plans the pick of a grounded query in a run (σ1 geometry, the scene's calibration), writes
/// `grasp.json` and scores the grasp against the ground truth of the target objects (the first
/// one whose box holds the grasp centre, else the first).
fn demo_grasp(
    service: &Service,
    gt: &SceneGt,
    scene: &Path,
    g: &Grounding,
    targets: &[u16],
    out: &Path,
) -> Result<DemoGrasp> {
    let answer = service.plan(g)?;
    let (plan, file) = (&answer.plan, &answer.file);
    let cfg = &service.planner()?.cfg;
    let path = out.join("grasp.json");
    file.write(&path)?;
    let chosen = &plan.grasps[plan.chosen];
    let w = chosen.world_from_tcp;
    let c = w.translation.vector;
    let pre = w * Point3::new(0.0, 0.0, -cfg.motion.pregrasp_distance);
    let mut checks: Option<GraspCheck> = None;
    for &id in targets {
        let Some(o) = gt.object(id) else { continue };
        let s = score_plan(gt, o, None, file, &cfg.hand, &cfg.grasp.arm)?;
        let inside = s.inside;
        if checks.is_none() || inside {
            checks = Some(s);
        }
        if inside {
            break;
        }
    }
    let cfg_trial = TrialConfig::default();
    if let (Some(c), true) = (checks.as_mut(), clipgrasp_eval::mujoco_library().is_ok()) {
        // Force closure on the true surfaces, reported beside the checks.
        add_force_closure(c, scene, file, &cfg_trial.hand)?;
    }
    let summary = format!(
        "{:?}: grasp centre ({:.3}, {:.3}, {:.3}) m in the world, width {:.3} m, a joint solution, trajectory {:.1} s; against the ground truth: {}",
        g.query,
        c.x,
        c.y,
        c.z,
        chosen.width,
        file.duration(),
        match &checks {
            Some(s) if s.ok => "inside the target box, within the hand's width, collision-free, reachable".to_string(),
            Some(s) => format!("FAILED ({})", s.failures.join("; ")),
            None => "no target to check".to_string(),
        }
    ) + if plan.widened {
        " (the grounded region gave no grasp of its own: planned on the surface around it)"
    } else {
        ""
    };
    // The physics judge: a missing MuJoCo is said, not fatal.
    let (physics, physics_line) = match checks.as_ref() {
        None => (
            None,
            "physics: no target to replay the grasp on".to_string(),
        ),
        Some(c) => match judge_plan(gt, scene, file, Some(c.object), &cfg_trial) {
            Ok(t) => {
                let line = format!(
                    "physics (MuJoCo, floating Franka Hand, {} N per finger, friction {}): {}",
                    cfg_trial.hand.force, cfg_trial.hand.friction, t.summary
                );
                (Some(t), line)
            }
            Err(EvalError::Physics(PhysicsError::Missing(_))) => (
                None,
                "physics: not judged (MuJoCo 4.2 is not installed: `source .ci/mujoco-setup.sh`)"
                    .to_string(),
            ),
            Err(e) => return Err(e.into()),
        },
    };
    let f32s = |x: f64, y: f64, z: f64| [x as f32, y as f32, z as f32];
    Ok(DemoGrasp {
        physics,
        physics_line,
        summary,
        tcp_world: f32s(c.x, c.y, c.z),
        pregrasp_world: f32s(pre.x, pre.y, pre.z),
        fingers_world: chosen
            .contacts
            .iter()
            .map(|p| f32s(p.x, p.y, p.z))
            .collect(),
        checks,
        file: path,
    })
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

#[allow(clippy::too_many_arguments)]
fn report_html(
    a: &DemoOptions,
    gt: &SceneGt,
    model: &str,
    answered: &[(QueryAnswer, Grounding)],
    grasp: Option<&DemoGrasp>,
    grasp_error: Option<&str>,
    report: &EvalReport,
    timings: &[StageTime],
    renders: &[RenderedView],
    cams: &[Camera],
) -> Result<String> {
    let mut h = String::new();
    let _ = write!(
        h,
        "<!doctype html><html><head><meta charset=\"utf-8\"><title>clipgrasp demo</title>\
         <style>body{{font-family:sans-serif;margin:2em;max-width:1100px}}img{{margin:4px;border:1px solid #ccc}}\
         table{{border-collapse:collapse}}td,th{{border:1px solid #bbb;padding:3px 8px}}.miss{{color:#b00}}.hit{{color:#070}}</style>\
         </head><body><h1>clipgrasp demo</h1><p>Scene seed {} ({} objects: {}), model <code>{}</code>, encoder {}; \
         radiance field {}, feature field {} steps.</p>",
        a.scene.seed,
        gt.objects.len(),
        esc(&gt.objects.iter().map(|o| format!("{} {}", o.colour, o.noun)).collect::<Vec<_>>().join(", ")),
        esc(model),
        a.mode.name(),
        rgb_budget(a),
        a.feature_steps
    );
    h += "<h2>Stages</h2><table><tr><th>stage</th><th>seconds</th></tr>";
    for t in timings {
        let _ = write!(
            h,
            "<tr><td>{}</td><td>{:.1}</td></tr>",
            esc(&t.stage),
            t.seconds
        );
    }
    h += "</table><h2>Queries</h2><p>Heatmaps: LERF relevancy of the rendered features (product opacity \
          sigma1&middot;sigma2) on held-out views, green box: the best 3D cluster projected.</p>";
    for (q, g) in answered {
        let verdict = match (q.on_target, q.query.targets.is_empty()) {
            (Some(true), false) => "<span class=hit>best 3D point on the target</span>",
            (Some(false), false) => "<span class=miss>best 3D point missed the target</span>",
            _ => "",
        };
        let _ = write!(
            h,
            "<h3>{} &ldquo;{}&rdquo;{}</h3><p>{verdict}; {} clusters, grounding {:.1} ms",
            q.query.kind,
            esc(&q.query.text),
            q.query
                .minus
                .as_ref()
                .map(|m| format!(" minus &ldquo;{}&rdquo;", esc(m)))
                .or(q
                    .query
                    .within
                    .as_ref()
                    .map(|w| format!(" within &ldquo;{}&rdquo;", esc(w))))
                .unwrap_or_default(),
            q.clusters,
            q.ground_ms
        );
        if let Some(c) = g.clusters.first() {
            let _ = write!(
                h,
                "; best cluster centroid ({:.3}, {:.3}, {:.3}) m, {} points",
                c.centroid[0], c.centroid[1], c.centroid[2], c.points
            );
        }
        h += "</p>";
        for i in &q.images {
            let _ = write!(h, "<img src=\"{i}\" width=304>");
        }
    }
    if let Some(why) = grasp_error {
        let _ = write!(
            h,
            "<h2>Grasp</h2><p>No grasp for the object query: {}</p>",
            esc(why)
        );
    }
    if let Some(gr) = grasp {
        h += "<h2>Grasp</h2>";
        let _ = write!(
            h,
            "<p>{}</p><p>{}</p>",
            esc(&gr.summary),
            esc(&gr.physics_line)
        );
        if let (Some(cam), Some(rgb)) = (cams.first(), renders.first()) {
            // The plain render (no relevancy, so no colour bar) under the grasp's lines.
            let mut img = image::RgbImage::from_fn(cam.width, cam.height, |x, y| {
                image::Rgb(rgb.rgb[(y * cam.width + x) as usize].map(clipgrasp_data::quantize8))
            });
            for pair in gr.fingers_world.windows(2) {
                if let (Some((p, _)), Some((q, _))) = (
                    cam.project(Vec3::from_array(pair[0])),
                    cam.project(Vec3::from_array(pair[1])),
                ) {
                    draw_line(&mut img, p.to_array(), q.to_array(), [255, 0, 0], 3);
                }
            }
            if let (Some((p, _)), Some((q, _))) = (
                cam.project(Vec3::from_array(gr.tcp_world)),
                cam.project(Vec3::from_array(gr.pregrasp_world)),
            ) {
                draw_line(&mut img, p.to_array(), q.to_array(), [255, 255, 0], 2);
            }
            crate::render::save_png(&img, &a.out.join("grasp.png"))?;
            h += "<p>Red: the fingers' contact line; yellow: approach from the pre-grasp.</p><img src=\"grasp.png\" width=608>";
        }
    }
    h += "<h2>Grounding against ground truth</h2><pre>";
    h += &esc(&markdown(report));
    h += "</pre></body></html>\n";
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs() {
        assert_eq!(slug("A red mug!"), "a_red_mug_");
        assert_eq!(slug(&"x".repeat(60)).len(), 48);
    }
}
