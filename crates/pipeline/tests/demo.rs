//! The demo as a library call on a small scene (three cans and mugs, 30 views of 256 px), with
//! the bundled model, a step budget and a fast radiance-field schedule: every stage runs and
//! reports, `report.html`, `demo.json` and `grasp.json` are written and read back as their
//! types, and a second call reuses every trained stage. Seconds in release mode.

use clipgrasp_grasp::PickPlanFile;
use clipgrasp_pipeline::bench::{bench_grasp, GraspBench, GraspBenchOptions};
use clipgrasp_pipeline::demo::{run_demo, DemoOptions, DemoSummary};
use clipgrasp_pipeline::{Event, Recorder};
use clipgrasp_synth::SynthConfig;

/// The physics replay's settings when MuJoCo can be opened; `None` (said in one line) when it
/// cannot, unless CI requires it (`CLIPGRASP_REQUIRE_MUJOCO`).
fn physics() -> Option<clipgrasp_eval::TrialConfig> {
    match clipgrasp_eval::mujoco_library() {
        Ok(_) => Some(clipgrasp_eval::TrialConfig::default()),
        Err(e) => {
            assert!(
                std::env::var_os("CLIPGRASP_REQUIRE_MUJOCO").is_none(),
                "CLIPGRASP_REQUIRE_MUJOCO is set: {e}"
            );
            eprintln!("physics SKIPPED (MuJoCo missing): {e}");
            None
        }
    }
}

fn began(events: &[Event], what: &str) -> bool {
    events
        .iter()
        .any(|e| matches!(e, Event::Begin { task, .. } if task == what))
}

#[test]
fn demo_runs_every_stage_then_reuses_them() {
    let dir = tempfile::tempdir().expect("tmp");
    let rgb = dir.path().join("rgb.json");
    std::fs::write(
        &rgb,
        r#"{"batch_rays": 2048, "coarse_points": 32768, "coarse_steps": 100,
            "fine_points": [400000], "fine_at": [0.0], "log_every": 100}"#,
    )
    .expect("config");
    let o = DemoOptions {
        // The layout of `bench grasp` (`<out>/seed-<N>`), so that it can reuse the run below.
        out: dir.path().join("seed-3"),
        scene: SynthConfig {
            seed: 3,
            objects: 3,
            views: 30,
            size: 256,
            classes: Some(vec!["can".into(), "mug".into()]),
            samples_per_pixel: 1,
            ..SynthConfig::default()
        },
        rgb_steps: Some(800),
        rgb_config: Some(rgb),
        feature_steps: 100,
        queries: vec!["the lid of a can minus a can".into()],
        ..DemoOptions::default()
    };
    let rec = Recorder::new();
    let done =
        run_demo(&o, &rec).unwrap_or_else(|e| panic!("demo: {e}\n{}", rec.lines().join("\n")));
    let lines = rec.lines();
    for k in 1..=8 {
        let head = format!("[{k}/8] ");
        assert!(
            lines.iter().any(|l| l.starts_with(&head)),
            "{head}: {lines:?}"
        );
    }
    let ev = rec.events();
    for task in ["rendering", "encoding", "radiance field", "feature field"] {
        assert!(began(&ev, task), "{task} did not report");
    }
    let s = &done.summary;
    let stages: Vec<&str> = s.timings_s.iter().map(|t| t.stage.as_str()).collect();
    assert_eq!(
        stages,
        [
            "scene",
            "encode",
            "radiance field",
            "feature field",
            "queries",
            "grasp",
            "evaluation",
            "report"
        ]
    );
    // The queries of the scene (object, attribute, part) and then the user's part query.
    let user = s.queries.last().expect("queries");
    assert_eq!(s.queries[0].query.kind, "object");
    assert_eq!(user.query.kind, "user");
    assert_eq!(user.query.minus.as_deref(), Some("a can"), "{user:?}");
    assert_eq!(s.eval.len(), 3, "one row per opacity mode");
    assert_eq!(done.report.modes.len(), 3);
    // The files, read back as their types.
    let back: DemoSummary =
        serde_json::from_slice(&std::fs::read(o.out.join("demo.json")).expect("demo.json"))
            .expect("a DemoSummary");
    assert_eq!(&back, s);
    let grasp = s.grasp.as_ref().unwrap_or_else(|| {
        panic!(
            "a grasp for the object query {:?}: {:?}",
            s.queries[0].query.text, s.grasp_error
        )
    });
    let plan = PickPlanFile::load(&grasp.file).expect("grasp.json");
    assert_eq!(plan.query, s.queries[0].query.text);
    assert!(
        grasp.checks.is_some(),
        "the object query has targets to check"
    );
    let physics = physics();
    assert!(!grasp.physics_line.is_empty());
    if physics.is_some() {
        let t = grasp
            .physics
            .as_ref()
            .expect("the grasp replayed in MuJoCo");
        assert!(t.steps > 0 && !t.summary.is_empty(), "{t:?}");
        assert_eq!(t.held, t.failure.is_none());
        // `clipgrasp simulate` on the same plan: the same trial.
        let (sim, path) = clipgrasp_pipeline::simulate::simulate(
            &clipgrasp_pipeline::simulate::SimulateOptions {
                run: Some(o.out.join("run")),
                scene: None,
                plan: grasp.file.clone(),
                target: Some(t.target),
                trial: clipgrasp_eval::TrialConfig::default(),
                out: Some(dir.path().join("physics.json")),
            },
        )
        .expect("simulate");
        assert!(path.is_file());
        let strip = |t: &clipgrasp_eval::Trial| clipgrasp_eval::Trial {
            wall_ms: 0.0,
            ..t.clone()
        };
        assert_eq!(strip(&sim.trial), strip(t));
    }
    let html = std::fs::read_to_string(&done.html).expect("report.html");
    assert!(html.contains("<h2>Grasp</h2>") && html.contains("800 steps"));
    for q in &s.queries {
        for img in &q.images {
            assert!(o.out.join(img).is_file(), "{img}");
        }
    }

    // Again: scene, features and both fields are reused; queries and evaluation rerun.
    let rec = Recorder::new();
    let again = run_demo(&o, &rec).unwrap_or_else(|e| panic!("second demo: {e}"));
    let ev = rec.events();
    for task in ["rendering", "radiance field", "feature field"] {
        assert!(!began(&ev, task), "{task} ran again");
    }
    assert!(
        rec.lines()
            .iter()
            .any(|l| l.contains("30 cached, 0 to encode")),
        "{:?}",
        rec.lines()
    );
    // Same fields, same groundings.
    let best = |s: &DemoSummary| s.queries.iter().map(|q| q.best.clone()).collect::<Vec<_>>();
    assert_eq!(best(&again.summary), best(s));
    assert_eq!(again.summary.eval, s.eval);

    // The grasp benchmark on the same run: nothing is trained again; every object, colour and
    // part query of the scene is asked, and each has a ground-truth check or the reason why not.
    let rec = Recorder::new();
    let b = bench_grasp(
        &GraspBenchOptions {
            seeds: vec![3],
            out: dir.path().to_path_buf(),
            demo: o.clone(),
            pick: Default::default(),
            physics: physics.clone(),
        },
        &rec,
    )
    .unwrap_or_else(|e| panic!("bench: {e}\n{}", rec.lines().join("\n")));
    let ev = rec.events();
    for task in ["rendering", "radiance field", "feature field"] {
        assert!(!began(&ev, task), "bench: {task} ran again");
    }
    let gt = clipgrasp_synth::read_scene(&o.out.join("scene")).expect("scene");
    let kinds: Vec<&str> = b.kinds.iter().map(|k| k.kind.as_str()).collect();
    assert_eq!(kinds, ["object", "colour", "part"], "three cans and mugs");
    let objects = b.queries.iter().filter(|q| q.kind == "object").count();
    assert!(objects >= 1 && objects <= gt.objects.len());
    for q in &b.queries {
        assert!(
            q.ok == (q.check.as_ref().is_some_and(|c| c.ok)),
            "{}: ok without a passing check",
            q.text
        );
        assert!(
            q.ok || !q.failures.is_empty(),
            "{}: failed without a reason",
            q.text
        );
        if q.check.is_some() {
            assert!(q.plan_ms > 0.0 && q.patch.is_some_and(|p| (0.0..=1.0).contains(&p)));
            // Every checked grasp is also replayed, with its outcome named.
            assert_eq!(q.physics.is_some(), physics.is_some(), "{}", q.text);
        }
    }
    assert_eq!(
        b.kinds.iter().map(|k| k.queries).sum::<usize>(),
        b.queries.len()
    );
    let back: GraspBench = serde_json::from_slice(
        &std::fs::read(dir.path().join("grasp_bench.json")).expect("grasp_bench.json"),
    )
    .expect("a GraspBench");
    assert_eq!(back.queries.len(), b.queries.len());
    let md = std::fs::read_to_string(dir.path().join("grasp_bench.md")).expect("md");
    assert!(md.contains("| object |") && md.contains("| part |"), "{md}");
    if let Some(p) = &b.physics {
        assert!(
            md.contains("held in MuJoCo, on target") && md.contains("Physics against the checks")
        );
        let replayed = b.queries.iter().filter(|q| q.physics.is_some()).count();
        let failed = b
            .queries
            .iter()
            .filter(|q| q.physics.as_ref().is_some_and(|t| !t.held))
            .count();
        assert_eq!(p.failures.values().sum::<usize>(), failed);
        assert!(replayed > 0);
    }
}
