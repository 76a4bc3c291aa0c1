//! `clipgrasp bench grasp`: text-to-grasp success on generated scenes, with the feature field in
//! the loop. For each seed, the demo's pipeline builds the run (scene, encoding with the given or
//! bundled model, radiance field, feature field: reused when already there); then every query
//! the ground truth allows is asked as a user would type it, grounded, planned in the radiance
//! field's σ1 geometry and the chosen grasp checked against the ground truth
//! ([`clipgrasp_eval::score_plan`]: centre in the target's box, width, hand and whole-arm
//! collisions with every object's box and the table, joints reaching the pose).
//!
//! Query kinds (from `scene.json`):
//! - `object`: "a red mug" for every object; its targets are the objects of that colour and
//!   class;
//! - `colour`: "a red object" for every colour; its targets are the objects of that colour;
//! - `part`: "the handle of a mug" within "a red mug" (the object-conditioned part query) for
//!   every part that is not an object's main part; success needs the grasp centre in the part's
//!   box.
//!
//! With `physics` (`--physics`), every chosen grasp is also replayed in MuJoCo on the scene's
//! `scene.xml` ([`clipgrasp_eval::judge_plan`]: approach, close at 70 N, lift 10 cm, shake),
//! and the physics outcome is reported beside the ground-truth checks, with how many of the
//! checks' successes the physics rejects and why.
//!
//! Writes `<out>/seed-<N>/` (the demo's layout, reused), `<out>/grasp_bench.json`
//! ([`GraspBench`]) and `<out>/grasp_bench.md`.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::PathBuf;
use std::time::Instant;

use clipgrasp_core::{write_atomic, write_json_atomic, Progress};
use clipgrasp_eval::{add_force_closure, judge_plan, score_plan, GraspCheck, Trial, TrialConfig};
use clipgrasp_grasp::PickConfig;
use clipgrasp_synth::{with_article, SceneGt, SynthConfig};
use serde::{Deserialize, Serialize};

use crate::demo::{build_run, in_target, DemoOptions, Stages};
use crate::error::{create_dir, invalid, Result};
use crate::query::Query;
use crate::service::{Service, ServiceOptions};

/// Settings of the grasp benchmark.
#[derive(Clone, Debug)]
pub struct GraspBenchOptions {
    /// Scene seeds.
    pub seeds: Vec<u64>,
    /// Output folder.
    pub out: PathBuf,
    /// The demo settings used to build each run: `out` is set per seed, and `scene` is the
    /// template whose seed is replaced (the demo's scene by default: five objects, 60 views of
    /// 256 px).
    pub demo: DemoOptions,
    /// Planner settings.
    pub pick: PickConfig,
    /// Replay every chosen grasp in MuJoCo with these settings (`--physics`).
    pub physics: Option<TrialConfig>,
}

/// One benchmark query.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchQuery {
    pub seed: u64,
    /// `object`, `colour` or `part`.
    pub kind: String,
    pub text: String,
    /// The object of an object-conditioned part query.
    pub within: Option<String>,
    /// Ground-truth objects that count as the target.
    pub targets: Vec<u16>,
    /// Part name for part queries.
    pub part: Option<String>,
    /// Every check passed.
    pub ok: bool,
    /// The grounding's best point lies in a target (object box, or part box; 1 cm margin).
    pub grounded_on_target: bool,
    /// What failed: the grounding, the planner, or the ground-truth checks' failures.
    pub failures: Vec<String>,
    /// The ground-truth check of the chosen grasp (absent when no grasp came out).
    pub check: Option<GraspCheck>,
    /// Width, antipodal quality and contact patch of the chosen grasp.
    pub width_m: Option<f64>,
    pub antipodal: Option<f64>,
    pub patch: Option<f64>,
    /// The grounding yielded no grasp; the planner widened it (`grasp.widen_radius`).
    #[serde(default)]
    pub widened: bool,
    /// Grounding time (ms).
    pub ground_ms: f64,
    /// Planning time, grounding excluded (ms).
    pub plan_ms: f64,
    /// The physics replay of the chosen grasp (with `--physics`, when a grasp came out).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub physics: Option<Trial>,
}

impl BenchQuery {
    /// Held in the physics replay with the grasp on the target (its centre in the object's or,
    /// for a part query, the part's box): a part query held by the object's body does not
    /// count. False without a replay.
    pub fn held(&self) -> bool {
        self.physics.as_ref().is_some_and(|t| t.held)
            && self.check.as_ref().is_some_and(|c| c.inside)
    }
}

/// Success of one query kind.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct KindRate {
    pub kind: String,
    pub queries: usize,
    pub ok: usize,
    pub rate: f64,
    /// Queries whose grounding landed on the target.
    pub grounded: usize,
    /// Queries whose grasp held in the physics replay (with `--physics`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub held_rate: Option<f64>,
}

/// The physics replay against the ground-truth checks (`--physics`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhysicsSummary {
    /// Pad friction of the replay.
    pub friction: f64,
    /// Queries that pass every ground-truth check, and how many of them the physics rejects.
    pub checks_ok: usize,
    pub checks_ok_rejected: usize,
    /// Replayed queries whose force closure on the true surfaces (pads' centres) says what
    /// the physics says (holds and held, or not and not), of those where it was computed.
    pub closure_agrees: usize,
    pub closure_computed: usize,
    /// Queries the physics holds that fail an earlier ground-truth check.
    pub held_failing_checks: usize,
    /// Failures of the replay by reason (every replayed query).
    pub failures: BTreeMap<String, usize>,
    /// Failures of the replay among the queries that pass every ground-truth check.
    pub rejected_by_reason: BTreeMap<String, usize>,
    /// Wall time of one replay (ms).
    pub trial_ms_mean: f64,
    pub trial_ms_max: f64,
}

/// `grasp_bench.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct GraspBench {
    pub seeds: Vec<u64>,
    pub model: String,
    pub kinds: Vec<KindRate>,
    pub queries: Vec<BenchQuery>,
    /// Planning time per query, grounding excluded (ms).
    pub plan_ms_mean: f64,
    pub plan_ms_max: f64,
    /// Loading the σ1 geometry, per seed (ms).
    pub geometry_ms: Vec<f64>,
    /// The planner settings used.
    pub pick: PickConfig,
    /// The physics replay (with `--physics`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub physics: Option<PhysicsSummary>,
}

/// A query before it is asked.
struct Asked {
    kind: &'static str,
    text: String,
    within: Option<String>,
    targets: Vec<u16>,
    part: Option<String>,
}

/// The queries of a scene (see the module header).
fn queries_of(gt: &SceneGt) -> Vec<Asked> {
    let mut out = Vec::new();
    let same = |class: &str, colour: &str| -> Vec<u16> {
        gt.objects
            .iter()
            .filter(|x| x.class == class && x.colour == colour)
            .map(|x| x.id)
            .collect()
    };
    let mut seen_object = Vec::new();
    for o in &gt.objects {
        let text = with_article(&format!("{} {}", o.colour, o.noun));
        if !seen_object.contains(&text) {
            seen_object.push(text.clone());
            out.push(Asked {
                kind: "object",
                text,
                within: None,
                targets: same(&o.class, &o.colour),
                part: None,
            });
        }
    }
    let mut colours: Vec<&str> = gt.objects.iter().map(|o| o.colour.as_str()).collect();
    colours.sort_unstable();
    colours.dedup();
    for c in colours {
        out.push(Asked {
            kind: "colour",
            text: with_article(&format!("{c} object")),
            within: None,
            targets: gt
                .objects
                .iter()
                .filter(|x| x.colour == c)
                .map(|x| x.id)
                .collect(),
            part: None,
        });
    }
    let mut seen_part = Vec::new();
    for o in &gt.objects {
        for p in o.parts.iter().filter(|p| !p.main) {
            let within = with_article(&format!("{} {}", o.colour, o.noun));
            let text = format!("the {} of {}", p.name, with_article(&o.noun));
            if seen_part.contains(&(text.clone(), within.clone())) {
                continue;
            }
            seen_part.push((text.clone(), within.clone()));
            out.push(Asked {
                kind: "part",
                text,
                within: Some(within),
                targets: same(&o.class, &o.colour),
                part: Some(p.name.clone()),
            });
        }
    }
    out
}

/// Runs the benchmark (see the module header).
pub fn bench_grasp(o: &GraspBenchOptions, progress: &dyn Progress) -> Result<GraspBench> {
    if o.seeds.is_empty() {
        return Err(invalid!("--seeds: give at least one scene seed"));
    }
    if o.physics.is_some() {
        // Before any work: a missing MuJoCo says what to install.
        clipgrasp_eval::mujoco_library().map_err(clipgrasp_eval::EvalError::from)?;
    }
    create_dir(&o.out)?;
    let mut all = Vec::new();
    let mut geometry_ms = Vec::new();
    let mut model = String::new();
    for &seed in &o.seeds {
        progress.log(&format!("seed {seed}"));
        let demo = DemoOptions {
            out: o.out.join(format!("seed-{seed}")),
            scene: SynthConfig {
                seed,
                ..o.demo.scene.clone()
            },
            ..o.demo.clone()
        };
        let mut st = Stages::new(progress, 5);
        let built = build_run(&demo, &mut st)?;
        model.clone_from(&built.model);
        st.begin("grounding and grasping every query");
        let service = Service::open(&ServiceOptions {
            run: Some(built.run.clone()),
            model: Some(built.model.clone()),
            calib: Some(built.scene.join("scene.json")),
            pick: o.pick.clone(),
            ..ServiceOptions::default()
        })?;
        geometry_ms.push(service.planner()?.build_ms);
        let dir = demo.out.join("bench");
        create_dir(&dir)?;
        for (k, q) in queries_of(&built.gt).into_iter().enumerate() {
            let r = ask(&service, &built.gt, &built.scene, &q, o, seed, &dir, k)?;
            progress.log(&format!(
                "      {:<7} {:?}{}: {}",
                r.kind,
                r.text,
                r.within
                    .as_ref()
                    .map(|w| format!(" within {w:?}"))
                    .unwrap_or_default(),
                if r.ok {
                    "ok".to_string()
                } else {
                    format!("FAILED ({})", r.failures.join("; "))
                },
            ));
            if let Some(t) = &r.physics {
                progress.log(&format!("              physics: {}", t.summary));
            }
            all.push(r);
        }
        st.done("grasps");
    }
    let bench = summarise(o, model, all, geometry_ms);
    write_json_atomic(&o.out.join("grasp_bench.json"), &bench)?;
    write_atomic(&o.out.join("grasp_bench.md"), markdown(&bench).as_bytes())?;
    Ok(bench)
}

#[allow(clippy::too_many_arguments)]
fn ask(
    service: &Service,
    gt: &SceneGt,
    scene_dir: &std::path::Path,
    q: &Asked,
    o: &GraspBenchOptions,
    seed: u64,
    dir: &std::path::Path,
    k: usize,
) -> Result<BenchQuery> {
    let mut r = BenchQuery {
        seed,
        kind: q.kind.into(),
        text: q.text.clone(),
        within: q.within.clone(),
        targets: q.targets.clone(),
        part: q.part.clone(),
        ok: false,
        grounded_on_target: false,
        failures: Vec::new(),
        check: None,
        width_m: None,
        antipodal: None,
        patch: None,
        widened: false,
        ground_ms: 0.0,
        plan_ms: 0.0,
        physics: None,
    };
    let query = Query {
        text: q.text.clone(),
        within: q.within.clone(),
        ..Query::default()
    };
    let t = Instant::now();
    let g = service.ground(&query, &clipgrasp_core::Silent)?;
    r.ground_ms = t.elapsed().as_secs_f64() * 1e3;
    r.grounded_on_target = g
        .best
        .as_ref()
        .is_some_and(|b| in_target(gt, &q.targets, q.part.as_deref(), b.point));
    if g.clusters.is_empty() {
        r.failures.push("nothing grounded".into());
        return Ok(r);
    }
    let t = Instant::now();
    let planned = service.plan(&g);
    r.plan_ms = t.elapsed().as_secs_f64() * 1e3;
    let (plan, file) = match planned {
        Ok(a) => (a.plan, a.file),
        Err(e) => {
            r.failures.push(format!("no grasp: {e}"));
            return Ok(r);
        }
    };
    file.write(&dir.join(format!("{k:02}_grasp.json")))?;
    let chosen = &plan.grasps[plan.chosen];
    r.width_m = Some(chosen.width);
    r.antipodal = Some(chosen.antipodal);
    r.patch = Some(chosen.patch);
    r.widened = plan.widened;
    // The target whose box holds the grasp centre, else the first.
    let mut best: Option<GraspCheck> = None;
    for &id in &q.targets {
        let Some(obj) = gt.object(id) else { continue };
        let c = score_plan(
            gt,
            obj,
            q.part.as_deref(),
            &file,
            &o.pick.hand,
            &o.pick.grasp.arm,
        )?;
        let inside = c.inside;
        if best.is_none() || inside {
            best = Some(c);
        }
        if inside {
            break;
        }
    }
    if let Some(mut c) = best {
        if let Some(cfg) = &o.physics {
            add_force_closure(&mut c, scene_dir, &file, &cfg.hand)?;
            r.physics = Some(judge_plan(gt, scene_dir, &file, Some(c.object), cfg)?);
        }
        r.ok = c.ok;
        r.failures.extend(c.failures.iter().cloned());
        r.check = Some(c);
    }
    Ok(r)
}

fn summarise(
    o: &GraspBenchOptions,
    model: String,
    queries: Vec<BenchQuery>,
    geometry_ms: Vec<f64>,
) -> GraspBench {
    let mut by: BTreeMap<&str, (usize, usize, usize, usize)> = BTreeMap::new();
    for q in &queries {
        let e = by.entry(q.kind.as_str()).or_default();
        e.0 += 1;
        e.1 += usize::from(q.ok);
        e.2 += usize::from(q.grounded_on_target);
        e.3 += usize::from(q.held());
    }
    let physics = o.physics.is_some();
    let order = ["object", "colour", "part"];
    let mut kinds: Vec<KindRate> = by
        .into_iter()
        .map(|(kind, (n, ok, grounded, held))| KindRate {
            kind: kind.into(),
            queries: n,
            ok,
            rate: ok as f64 / n.max(1) as f64,
            grounded,
            held: physics.then_some(held),
            held_rate: physics.then_some(held as f64 / n.max(1) as f64),
        })
        .collect();
    kinds.sort_by_key(|k| {
        order
            .iter()
            .position(|x| *x == k.kind)
            .unwrap_or(order.len())
    });
    let planned: Vec<f64> = queries
        .iter()
        .filter(|q| q.plan_ms > 0.0)
        .map(|q| q.plan_ms)
        .collect();
    let physics = o.physics.as_ref().map(|cfg| physics_summary(cfg, &queries));
    GraspBench {
        physics,
        seeds: o.seeds.clone(),
        model,
        kinds,
        plan_ms_mean: planned.iter().sum::<f64>() / planned.len().max(1) as f64,
        plan_ms_max: planned.iter().copied().fold(0.0, f64::max),
        queries,
        geometry_ms,
        pick: o.pick.clone(),
    }
}

fn physics_summary(cfg: &TrialConfig, queries: &[BenchQuery]) -> PhysicsSummary {
    let reason = |t: &Trial| {
        t.failure
            .as_ref()
            .map_or("held", |f| f.phrase())
            .to_string()
    };
    let mut failures = BTreeMap::new();
    let mut rejected_by_reason = BTreeMap::new();
    let (mut checks_ok, mut rejected, mut held_failing) = (0, 0, 0);
    let (mut closure_agrees, mut closure_computed) = (0, 0);
    let mut ms = Vec::new();
    for q in queries {
        checks_ok += usize::from(q.ok);
        let held = q.held();
        let Some(t) = &q.physics else {
            if q.ok {
                rejected += 1;
                *rejected_by_reason.entry("not replayed".into()).or_insert(0) += 1;
            }
            continue;
        };
        ms.push(t.wall_ms);
        if let Some(fc) = q.check.as_ref().and_then(|c| c.force_closure.as_ref()) {
            closure_computed += 1;
            closure_agrees += usize::from(fc.holds == t.held);
        }
        if !t.held {
            *failures.entry(reason(t)).or_insert(0) += 1;
        }
        if q.ok && !held {
            rejected += 1;
            *rejected_by_reason.entry(reason(t)).or_insert(0) += 1;
        } else if held && !q.ok {
            held_failing += 1;
        }
    }
    PhysicsSummary {
        friction: cfg.hand.friction,
        checks_ok,
        checks_ok_rejected: rejected,
        closure_agrees,
        closure_computed,
        held_failing_checks: held_failing,
        failures,
        rejected_by_reason,
        trial_ms_mean: ms.iter().sum::<f64>() / ms.len().max(1) as f64,
        trial_ms_max: ms.iter().copied().fold(0.0, f64::max),
    }
}

/// `grasp_bench.md`: the rate per kind, then one row per query.
pub fn markdown(b: &GraspBench) -> String {
    let seeds: Vec<String> = b.seeds.iter().map(u64::to_string).collect();
    let mut s = format!(
        "Grasp benchmark, seeds {}, model {}: planning {:.0} ms mean / {:.0} ms max per query (grounding excluded)\n\n",
        seeds.join(", "),
        b.model,
        b.plan_ms_mean,
        b.plan_ms_max
    );
    let held_head = match &b.physics {
        Some(p) => format!(" held in MuJoCo, on target (friction {}) |", p.friction),
        None => String::new(),
    };
    let _ = writeln!(
        s,
        "| kind | queries | grounded on target | grasp passes every check |{held_head}\n|---|---|---|---|{}",
        if b.physics.is_some() { "---|" } else { "" }
    );
    for k in &b.kinds {
        let held = match (k.held, k.held_rate) {
            (Some(h), Some(r)) => format!(" {h} ({:.0}%) |", 100.0 * r),
            _ => String::new(),
        };
        let _ = writeln!(
            s,
            "| {} | {} | {} ({:.0}%) | {} ({:.0}%) |{held}",
            k.kind,
            k.queries,
            k.grounded,
            100.0 * k.grounded as f64 / k.queries.max(1) as f64,
            k.ok,
            100.0 * k.rate
        );
    }
    if let Some(p) = &b.physics {
        let list = |m: &BTreeMap<String, usize>| {
            m.iter()
                .map(|(k, v)| format!("{k} {v}"))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let _ = writeln!(
            s,
            "\nPhysics against the checks: {} queries pass every check (box, width, collisions, reach), the physics rejects {} of them ({}); {} held that fail one. Force closure on the true surfaces at the pads' centres says what the physics says for {} of {}. Replay {:.0} ms mean / {:.0} ms max. Failures of the replay: {}.",
            p.checks_ok,
            p.checks_ok_rejected,
            list(&p.rejected_by_reason),
            p.held_failing_checks,
            p.closure_agrees,
            p.closure_computed,
            p.trial_ms_mean,
            p.trial_ms_max,
            list(&p.failures)
        );
    }
    s += "\n| seed | kind | query | grounded | ok | physics | width mm | antipodal | patch | plan ms | widened | failures |\n|---|---|---|---|---|---|---|---|---|---|---|---|\n";
    let f = |x: Option<f64>, m: f64, d: usize| x.map_or("-".into(), |v| format!("{:.*}", d, v * m));
    for q in &b.queries {
        let text = match &q.within {
            Some(w) => format!("{} within {}", q.text, w),
            None => q.text.clone(),
        };
        let physics = q
            .physics
            .as_ref()
            .map_or("-".to_string(), |t| t.summary.clone());
        let _ = writeln!(
            s,
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.0} | {} | {} |",
            q.seed,
            q.kind,
            text,
            if q.grounded_on_target { "yes" } else { "no" },
            if q.ok { "yes" } else { "no" },
            physics,
            f(q.width_m, 1e3, 0),
            f(q.antipodal, 1.0, 2),
            f(q.patch, 1.0, 2),
            q.plan_ms,
            if q.widened { "yes" } else { "" },
            q.failures.join("; ")
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn queries_cover_objects_colours_and_parts() {
        let cfg = clipgrasp_synth::SynthConfig {
            seed: 3,
            objects: 3,
            views: 2,
            size: 16,
            classes: Some(vec!["mug".into(), "chair".into()]),
            ..Default::default()
        };
        let scene = clipgrasp_synth::generate(&cfg).expect("scene");
        let gt = clipgrasp_synth::scene_gt(&scene, &cfg, &clipgrasp_synth::cameras(&cfg));
        let qs = queries_of(&gt);
        let kinds = |k: &str| qs.iter().filter(|q| q.kind == k).count();
        // One object query per distinct colour + class, one colour query per colour, one
        // part query per non-main part of each distinct object (mug: handle; chair: back,
        // legs).
        let mut objects: Vec<(String, String)> = gt
            .objects
            .iter()
            .map(|o| (o.colour.clone(), o.class.clone()))
            .collect();
        objects.sort();
        objects.dedup();
        let mut colours: Vec<&str> = gt.objects.iter().map(|o| o.colour.as_str()).collect();
        colours.sort_unstable();
        colours.dedup();
        let parts: usize = objects
            .iter()
            .map(|(_, c)| if c == "mug" { 1 } else { 2 })
            .sum();
        assert_eq!(kinds("object"), objects.len());
        assert_eq!(kinds("colour"), colours.len());
        assert_eq!(kinds("part"), parts);
        for q in &qs {
            assert!(!q.targets.is_empty(), "{}", q.text);
            if q.kind == "part" {
                assert!(q.within.is_some() && q.part.is_some());
            }
        }
    }
}
