//! The real-model floor (issue 41): the demo with the bundled CLIP model on two fixed small
//! generated scenes, and `bench grasp` on one of them, must still find what they find today.
//! Everything is step-budgeted (radiance field, feature field, encoder windows), so a seed
//! gives the same figures on every machine; the floors sit a few points under the figures
//! measured when they were set (each constant below says what was measured).
//! A change that breaks grounding (the relevancy's sign flipped) or grasping (the closing
//! direction turned) fails here (measured: docs/BENCHMARKS.md, "Real-model floor").
//!
//! Measured, and re-measured whenever a floor moves, with
//! `cargo test --workspace --release --features clipgrasp/ros --test floor -- --nocapture`
//! (the figures are printed as `floor: ...` lines).

use clipgrasp_field::Opacity;
use clipgrasp_pipeline::bench::{bench_grasp, GraspBenchOptions};
use clipgrasp_pipeline::demo::{run_demo, DemoOptions, DemoSummary};
use clipgrasp_pipeline::Recorder;
use clipgrasp_synth::SynthConfig;

/// The seeds of the floor: not among the demo's (0), the tuning seeds or the held-out bench
/// seeds of docs/BENCHMARKS.md.
const SEEDS: [u64; 2] = [71, 72];

/// The physics replay; CI requires it (`CLIPGRASP_REQUIRE_MUJOCO`, set by
/// `.ci/mujoco-setup.sh`), elsewhere its floors are skipped with one line.
fn physics() -> Option<clipgrasp_eval::TrialConfig> {
    match clipgrasp_eval::mujoco_library() {
        Ok(_) => Some(clipgrasp_eval::TrialConfig::default()),
        Err(e) => {
            assert!(
                std::env::var_os("CLIPGRASP_REQUIRE_MUJOCO").is_none()
                    && std::env::var_os("CI").is_none(),
                "MuJoCo is required here: {e}"
            );
            eprintln!("floor: physics SKIPPED (not in CI, MuJoCo missing): {e}");
            None
        }
    }
}

/// The demo at a small, fixed budget: five objects, 32 views of 192 px, the bundled model.
fn options(root: &std::path::Path, seed: u64) -> DemoOptions {
    let rgb = root.join("rgb.json");
    std::fs::write(
        &rgb,
        r#"{"batch_rays": 2048, "coarse_points": 32768, "coarse_steps": 100,
            "fine_points": [400000], "fine_at": [0.0], "log_every": 200}"#,
    )
    .expect("config");
    DemoOptions {
        // The layout of `bench grasp` (`<out>/seed-<N>`), so that it reuses the run.
        out: root.join(format!("seed-{seed}")),
        scene: SynthConfig {
            seed,
            objects: 5,
            views: 32,
            size: 192,
            samples_per_pixel: 1,
            ..SynthConfig::default()
        },
        rgb_steps: Some(800),
        rgb_config: Some(rgb),
        feature_steps: 300,
        ..DemoOptions::default()
    }
}

/// The paper's opacity (`sigma1 * sigma2`): the mode the demo's report leads with.
fn product(s: &DemoSummary) -> &clipgrasp_pipeline::demo::ModeSummary {
    s.eval
        .iter()
        .find(|m| m.opacity == Opacity::Product)
        .expect("a sigma1*sigma2 row")
}

/// Floors on the mean over the two seeds of the 3D localisation (sigma1 * sigma2) of class,
/// colour+class and part queries. Measured when set: 0.875, 0.90, 0.50 (seed 71: 1.0, 1.0,
/// 1.0; seed 72: 0.75, 0.80, 0.0).
const LOC_FLOORS: [(&str, f32); 3] = [("class", 0.75), ("colour+class", 0.75), ("part", 0.33)];

/// The demo's grasp (for the scene's first object query), over the two seeds: how many pass
/// every ground-truth check, and how many MuJoCo holds. Measured when set: 1 and 1 (seed 71:
/// a grey box, checks pass, slips on lift; seed 72: a grey bowl, held, its TCP outside the
/// bowl's box).
const DEMO_GRASP_FLOORS: (usize, usize) = (1, 1);

#[test]
fn the_bundled_model_finds_and_grasps_what_it_found_when_the_floors_were_set() {
    let dir = tempfile::tempdir().expect("tmp");
    let physics = physics();
    let mut failures = Vec::new();
    let (mut loc, mut checks, mut held) = ([0f32; 3], 0, 0);
    for seed in SEEDS {
        let o = options(dir.path(), seed);
        let rec = Recorder::new();
        let done = run_demo(&o, &rec)
            .unwrap_or_else(|e| panic!("demo seed {seed}: {e}\n{}", rec.lines().join("\n")));
        let s = &done.summary;
        let m = product(s);
        let g = s.grasp.as_ref();
        let checks_ok = g.and_then(|g| g.checks.as_ref()).is_some_and(|c| c.ok);
        println!(
            "floor: demo seed {seed} ({:.0} s): loc3d class {:?} colour+class {:?} part {:?} (2D {:?} {:?} {:?}); grasp {:?}: checks {checks_ok}, {}",
            s.total_s,
            m.loc_3d.class,
            m.loc_3d.colour_class,
            m.loc_3d.part,
            m.loc_2d.class,
            m.loc_2d.colour_class,
            m.loc_2d.part,
            s.queries.first().map(|q| q.query.text.clone()),
            g.map_or("no grasp".to_string(), |g| g.physics_line.clone()),
        );
        for (sum, got) in loc
            .iter_mut()
            .zip([m.loc_3d.class, m.loc_3d.colour_class, m.loc_3d.part])
        {
            *sum += got.unwrap_or(0.0) / SEEDS.len() as f32;
        }
        checks += usize::from(checks_ok);
        held += usize::from(g.and_then(|g| g.physics.as_ref()).is_some_and(|t| t.held));
    }
    for ((kind, floor), got) in LOC_FLOORS.iter().zip(loc) {
        println!("floor: demo 3D localisation {kind}: {got:.3} (floor {floor})");
        if got + 1e-6 < *floor {
            failures.push(format!(
                "demo {kind} localisation {got:.3} under its floor {floor}"
            ));
        }
    }
    println!("floor: demo grasps passing their checks {checks}, held {held}");
    if checks < DEMO_GRASP_FLOORS.0 {
        failures.push(format!(
            "{checks} demo grasps pass their checks, floor {}",
            DEMO_GRASP_FLOORS.0
        ));
    }
    if physics.is_some() && held < DEMO_GRASP_FLOORS.1 {
        failures.push(format!(
            "{held} demo grasps held in MuJoCo, floor {}",
            DEMO_GRASP_FLOORS.1
        ));
    }

    // `bench grasp` on the first seed (reusing its run): every object, colour and part query.
    let seed = SEEDS[0];
    let rec = Recorder::new();
    let b = bench_grasp(
        &GraspBenchOptions {
            seeds: vec![seed],
            out: dir.path().to_path_buf(),
            demo: options(dir.path(), seed),
            pick: Default::default(),
            physics: physics.clone(),
        },
        &rec,
    )
    .unwrap_or_else(|e| panic!("bench: {e}\n{}", rec.lines().join("\n")));
    let mut closures = 0;
    for k in &b.kinds {
        let closure = b
            .queries
            .iter()
            .filter(|q| q.kind == k.kind)
            .filter(|q| {
                q.check
                    .as_ref()
                    .and_then(|c| c.force_closure.as_ref())
                    .is_some_and(|f| f.holds)
            })
            .count();
        println!(
            "floor: bench grasp seed {seed} {}: {} queries, grounded {}, checks ok {}, force closure {closure}, held {:?}",
            k.kind, k.queries, k.grounded, k.ok, k.held
        );
        closures += closure;
    }
    if physics.is_some() && closures < BENCH_CLOSURE_FLOOR {
        failures.push(format!(
            "bench: {closures} grasps in force closure on the true surfaces, floor {BENCH_CLOSURE_FLOOR}"
        ));
    }
    for (kind, ok, held) in BENCH_FLOORS {
        let Some(k) = b.kinds.iter().find(|k| k.kind == kind) else {
            failures.push(format!("bench: no {kind} queries"));
            continue;
        };
        if k.ok < ok {
            failures.push(format!(
                "bench {kind}: {} of {} pass the checks, floor {ok}",
                k.ok, k.queries
            ));
        }
        if let Some(h) = k.held.filter(|_| physics.is_some()) {
            if h < held {
                failures.push(format!(
                    "bench {kind}: {h} of {} held in MuJoCo, floor {held}",
                    k.queries
                ));
            }
        }
    }
    assert!(failures.is_empty(), "{}", failures.join("\n"));
}

/// `bench grasp` on the first seed: grasps whose pads meet the target's true surfaces in force
/// closure (MuJoCo's geoms; recorded beside the checks). Measured when set: 6 of 11 (object 1,
/// colour 2, part 3); with the closing direction turned 90 degrees, 3.
const BENCH_CLOSURE_FLOOR: usize = 5;

/// `bench grasp` on the first seed: (kind, queries passing every check, held in MuJoCo).
/// Measured when set: object 5 queries, 5 pass, 2 held; colour 3, 3, 2; part 3, 3, 3.
const BENCH_FLOORS: [(&str, usize, usize); 3] =
    [("object", 4, 1), ("colour", 2, 1), ("part", 2, 2)];
