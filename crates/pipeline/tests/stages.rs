//! The stage functions end to end on a small generated scene (two cans and a mug), called as
//! a library with typed options and outcomes: scene -> radiance field (and its resume) ->
//! oracle features from the bag-of-words test CLIP -> feature field -> grounding -> grasp
//! plan and its ground-truth score -> the node that answers queries; plus the refusals of
//! the training stages and the progress each stage reports. Seconds in release mode.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use clipgrasp_encoder::{DenseParams, FeatureIndex, WindowParams};
use clipgrasp_grasp::{PickConfig, PickPlanFile};
use clipgrasp_pipeline::encode::{encode, EncodeMode, EncodeOptions};
use clipgrasp_pipeline::query::Query;
use clipgrasp_pipeline::service::{Service, ServiceOptions};
use clipgrasp_pipeline::train::{train_feature, train_rgb, Budget, FeatureOptions, RgbOptions};
use clipgrasp_pipeline::{Event, PipelineError, Recorder, Silent};
use clipgrasp_query::QueryEngine;
use clipgrasp_synth::{read_scene, SceneGt, SynthConfig};

struct Fixture {
    root: PathBuf,
    gt: SceneGt,
    /// Progress of the radiance-field training.
    rgb_events: Vec<Event>,
}

impl Fixture {
    fn p(&self, rel: &str) -> PathBuf {
        self.root.join(rel)
    }
}

/// A fast radiance-field schedule for 96 px views.
const RGB_CONFIG: &str = r#"{"max_steps": 300, "batch_rays": 2048, "coarse_points": 32768,
    "coarse_steps": 100, "fine_points": [400000], "fine_at": [0.0], "log_every": 100}"#;

fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        // A `static` is never dropped, so a `TempDir` here would leak its folder.
        let root = clipgrasp_query::testing::fresh_fixture_dir(
            &PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("stages-fixture"),
        )
        .expect("fixture folder");
        let cfg = SynthConfig {
            seed: 3,
            objects: 3,
            views: 30,
            size: 96,
            classes: Some(vec!["can".into(), "mug".into()]),
            samples_per_pixel: 1,
            ..SynthConfig::default()
        };
        let scene = root.join("scene");
        let rec = Recorder::new();
        let s = clipgrasp_pipeline::scene::synth_scene(&cfg, &scene, false, &rec).expect("synth");
        assert_eq!(s.train_views + s.test_views, 30);
        // One advance per rendered view.
        let advances = rec
            .events()
            .iter()
            .filter(|e| **e == Event::Advance(1))
            .count();
        assert_eq!(advances, 30);
        clipgrasp_query::testing::write_bag_of_words_clip(&root.join("bow"), 64, 7)
            .expect("bow clip");
        std::fs::write(root.join("rgb.json"), RGB_CONFIG).expect("config");
        let rec = Recorder::new();
        let rgb = RgbOptions {
            data: Some(scene.join("transforms_train.json")),
            out: root.join("run"),
            budget: Budget {
                config: Some(root.join("rgb.json")),
                max_steps: Some(250),
                ..Budget::default()
            },
            ..RgbOptions::default()
        };
        let done = train_rgb(&rgb, &rec).expect("train rgb");
        assert_eq!((done.steps, done.resumed_from), (250, None));
        assert!(done.field.is_file() && done.mse.is_finite());
        // Continued to the config's full schedule.
        let more = RgbOptions {
            data: None,
            budget: Budget {
                max_steps: Some(300),
                resume: true,
                ..Budget::default()
            },
            ..rgb
        };
        let done = train_rgb(&more, &Silent).expect("resume rgb");
        assert_eq!((done.steps, done.resumed_from), (300, Some(250)));
        let enc = EncodeOptions {
            data: None,
            scene: Some(scene.clone()),
            model: root.join("bow").display().to_string(),
            mode: EncodeMode::Oracle,
            window: WindowParams {
                stride: 4,
                ..WindowParams::default()
            },
            dense: DenseParams::default(),
            regions: Default::default(),
            proposer: Default::default(),
            out: root.join("features"),
        };
        let e = encode(&enc, &Silent).expect("encode");
        assert_eq!(e.frames, 30);
        train_feature(
            &FeatureOptions {
                features: root.join("features"),
                out: root.join("run"),
                budget: Budget {
                    max_steps: Some(200),
                    ..Budget::default()
                },
                ..FeatureOptions::default()
            },
            &Silent,
        )
        .expect("train feature");
        Fixture {
            gt: read_scene(&scene).expect("scene.json"),
            root,
            rgb_events: rec.events(),
        }
    })
}

#[test]
fn training_reports_progress_and_writes_its_config() {
    let f = fixture();
    let ev = &f.rgb_events;
    assert!(ev
        .iter()
        .any(|e| matches!(e, Event::Log(l) if l.starts_with("loaded "))));
    assert!(ev
        .iter()
        .any(|e| matches!(e, Event::Begin { task, total: 1000, .. } if task == "radiance field")));
    // A status line every log_every (100) steps and at the end: steps 100 and 200, 250.
    let status: Vec<&String> = ev
        .iter()
        .filter_map(|e| match e {
            Event::Status(s) => Some(s),
            _ => None,
        })
        .collect();
    assert_eq!(status.len(), 3, "{status:?}");
    assert!(status[0].starts_with("step 100 ") && status[2].starts_with("step 250 "));
    // Positions never go back, and the task ends.
    let pos: Vec<u64> = ev
        .iter()
        .filter_map(|e| match e {
            Event::Position(p) => Some(*p),
            _ => None,
        })
        .collect();
    assert!(pos.windows(2).all(|w| w[0] <= w[1]) && pos.last() == Some(&1000));
    assert_eq!(ev.last(), Some(&Event::End));
    // The resolved config and the log are next to the field.
    let run = clipgrasp_field::read_run_config(&f.p("run")).expect("rgb_config.json");
    assert_eq!(run.rgb.batch_rays, 2048);
    let log = std::fs::read_to_string(f.p("run/train_log.jsonl")).expect("log");
    assert_eq!(log.lines().count(), 4, "{log}");
    // The feature index is typed and names every frame.
    let index = FeatureIndex::read(&f.p("features")).expect("index.json");
    assert_eq!((index.mode.as_str(), index.frames.len()), ("oracle", 30));
    assert!(clipgrasp_field::read_feature_config(&f.p("run")).is_ok());
}

#[test]
fn training_stages_refuse_what_would_overwrite_or_mismatch() {
    let f = fixture();
    let again = RgbOptions {
        data: Some(f.p("scene/transforms_train.json")),
        out: f.p("run"),
        ..RgbOptions::default()
    };
    let e = train_rgb(&again, &Silent).expect_err("a run exists");
    assert!(matches!(e, PipelineError::Exists { .. }), "{e}");
    assert!(e.to_string().contains("pass --resume"), "{e}");
    let e = train_feature(
        &FeatureOptions {
            features: f.p("features"),
            out: f.p("run"),
            ..FeatureOptions::default()
        },
        &Silent,
    )
    .expect_err("a feature field exists");
    assert!(matches!(e, PipelineError::Exists { .. }), "{e}");
    // Features that are not an encoder's folder: the error says what the folder should be.
    let e = train_feature(
        &FeatureOptions {
            features: f.p("scene"),
            out: f.p("run2"),
            rgb: Some(f.p("run")),
            ..FeatureOptions::default()
        },
        &Silent,
    )
    .expect_err("no index.json");
    assert!(e.to_string().contains("clipgrasp encode"), "{e}");
    assert!(!f.p("run2").exists(), "nothing created for bad input");
}

/// The object query grounds on its object (oracle features), the plan built from that
/// grounding without a file round trip grasps inside the object's box, and the plan file
/// reads back equal and scores the same. The radiance field is read once for all of it.
#[test]
fn grounding_then_grasp_inside_the_target() {
    let f = fixture();
    let can =
        f.gt.objects
            .iter()
            .find(|o| o.class == "can")
            .expect("a can");
    let text = format!("a {} can", can.colour);
    let loads = clipgrasp_field::rgb_loads();
    let service = Service::open(&ServiceOptions {
        run: Some(f.p("run")),
        calib: Some(f.p("scene/scene.json")),
        ..ServiceOptions::default()
    })
    .expect("service");
    let a = service
        .answer(&Query::new(&text), &Silent)
        .expect("an answer");
    assert_eq!(
        clipgrasp_field::rgb_loads() - loads,
        1,
        "one read of the radiance field for text -> grounding -> grasp"
    );
    let g = a.grounding.as_ref().expect("a grounding");
    let best = g.best.as_ref().expect("best point").point;
    assert!(
        can.obb
            .contains(clipgrasp_core::glam::Vec3::from_array(best), 0.01),
        "{text}: best point {best:?} off {:?}",
        can.obb
    );
    assert!(a.file.target_points.is_some_and(|n| n > 0));
    let cfg = PickConfig::default();
    let file = &a.file;
    let check = clipgrasp_eval::score_plan(&f.gt, can, None, file, &cfg.hand, &cfg.grasp.arm)
        .expect("score");
    assert!(check.inside && check.reachable, "{check:?}");
    let path = f.p("grasp.json");
    file.write(&path).expect("write");
    let back = PickPlanFile::load(&path).expect("read back");
    let again = clipgrasp_eval::score_plan(&f.gt, can, None, &back, &cfg.hand, &cfg.grasp.arm)
        .expect("score");
    assert_eq!(again, check);
    // The file-level scorer of the ground-truth tools agrees.
    let via_file =
        clipgrasp_pipeline::gt::score(&f.p("scene"), can.id, None, &path, None).expect("gt score");
    assert_eq!(via_file, check);
}

/// The service loads the run once and answers text, JSON and bad messages, with one summary
/// line.
#[test]
fn the_service_answers_queries_from_the_feature_field() {
    let f = fixture();
    let service = Service::open_run(&f.p("run"), None).expect("service");
    let mug =
        f.gt.objects
            .iter()
            .find(|o| o.class == "mug")
            .expect("a mug");
    let text = format!("a {} mug", mug.colour);
    let ask = |m: &str| service.parse(m).and_then(|q| service.answer(&q, &Silent));
    let a = ask(&text).expect("answer");
    assert!(
        a.summary
            .starts_with(&format!("ok: {text:?} -> cluster at (")),
        "{}",
        a.summary
    );
    assert!(a.summary.contains("in panda_link0, width"), "{}", a.summary);
    assert!(a.target.starts_with("cluster at"));
    let json = format!(r#"{{"query": "{text}"}}"#);
    assert!(ask(&json).is_ok());
    let e = ask("{\"query\": 3}").err().expect("bad JSON").to_string();
    assert!(e.contains("query JSON is invalid"), "{e}");
}

#[test]
fn ground_truth_grounding_is_typed_and_named() {
    let f = fixture();
    let can = f.gt.objects.iter().find(|o| o.class == "can").expect("can");
    let out = f.p("gt_grounding.json");
    let g = clipgrasp_pipeline::gt::grounding(
        &f.p("scene"),
        can.id,
        None,
        &clipgrasp_eval::GtGroundingParams::default(),
        &out,
    )
    .expect("gt grounding");
    assert_eq!((g.score, g.opacity), (None, None));
    assert_eq!(g.ground_truth.as_ref().map(|s| s.object), Some(can.id));
    let back = clipgrasp_query::Grounding::load(&out).expect("reads back");
    assert_eq!(back, g);
    // Every point lies in the object's true box.
    assert!(g.points.iter().all(|p| can
        .obb
        .contains(clipgrasp_core::glam::Vec3::new(p[0], p[1], p[2]), 0.005)));
    let e = clipgrasp_pipeline::gt::grounding(
        &f.p("scene"),
        99,
        None,
        &Default::default(),
        &f.p("x.json"),
    )
    .expect_err("no object 99");
    assert!(e.to_string().contains("no object 99"), "{e}");
    let parts = clipgrasp_pipeline::gt::grounding(
        &f.p("scene"),
        can.id,
        Some("spout"),
        &Default::default(),
        &f.p("x.json"),
    )
    .expect_err("no spout");
    assert!(parts.to_string().contains("parts:"), "{parts}");
    assert!(!Path::new(&f.p("x.json")).exists());
}

/// Feature levels end to end: multi-scale windows and graph-segmentation regions are written
/// as levels (regions as a table plus index maps), a feature field is trained on the window
/// levels, queries choose a level or are forced to one, a level the run lacks is refused
/// before anything is written, and an object-conditioned query scores only inside its object.
#[test]
fn feature_levels_and_object_conditioned_queries() {
    let f = fixture();
    let enc = |mode, window: WindowParams, out: &str| EncodeOptions {
        data: Some(f.p("scene/transforms.json")),
        scene: None,
        model: f.p("bow").display().to_string(),
        mode,
        window,
        dense: DenseParams::default(),
        regions: clipgrasp_encoder::RegionParams {
            stride: 8,
            ..Default::default()
        },
        proposer: Default::default(),
        out: f.p(out),
    };
    let windows = WindowParams {
        scales: vec![16, 32],
        stride: 8,
        ..WindowParams::default()
    };
    encode(&enc(EncodeMode::Window, windows, "feat_levels"), &Silent).expect("window levels");
    let index = FeatureIndex::read(&f.p("feat_levels")).expect("index");
    let names: Vec<&str> = index.levels.iter().map(|l| l.name.as_str()).collect();
    assert_eq!(names, ["window-16", "window-32"]);
    let file = f.p("feat_levels").join(&index.frames[0].features);
    let levels = clipgrasp_encoder::load_feature_levels(&file).expect("levels");
    assert_eq!(levels.levels.len(), 2);
    assert_eq!((levels.levels[0].h, levels.levels[0].w), (12, 12));

    encode(
        &enc(EncodeMode::Regions, WindowParams::default(), "feat_regions"),
        &Silent,
    )
    .expect("regions");
    let index = FeatureIndex::read(&f.p("feat_regions")).expect("index");
    assert_eq!(index.level_count(), 3);
    let file = f.p("feat_regions").join(&index.frames[0].features);
    let st = std::fs::read(&file).expect("file");
    let st = safetensors::SafeTensors::deserialize(&st).expect("safetensors");
    let rows = st.tensor("table").expect("a feature table").shape()[0];
    assert_eq!(st.tensor("index").expect("index maps").shape(), [3, 12, 12]);
    assert!(rows < 3 * 144, "each region is encoded once: {rows} rows");

    train_feature(
        &FeatureOptions {
            features: f.p("feat_levels"),
            rgb: Some(f.p("run")),
            out: f.p("run_levels"),
            budget: Budget {
                max_steps: Some(40),
                ..Budget::default()
            },
            ..FeatureOptions::default()
        },
        &Silent,
    )
    .expect("feature field with levels");
    let engine = QueryEngine::open(&f.p("run_levels"), None).expect("engine");
    assert_eq!(engine.run.level_count(), 2);
    assert_eq!(engine.run.level_name(1), "window-32");
    let ground = |level, within: Option<&str>| {
        let mut req = clipgrasp_query::GroundRequest::new("a mug");
        req.level = level;
        req.within = within.map(str::to_string);
        engine.ground(&req)
    };
    let chosen = ground(None, None).expect("ground").level.expect("a level");
    assert!(!chosen.forced && chosen.max_relevancy.iter().all(Option::is_some));
    let best = chosen
        .max_relevancy
        .iter()
        .map(|m| m.unwrap_or(f32::NAN))
        .collect::<Vec<_>>();
    assert_eq!(Some(chosen.index), clipgrasp_query::choose_level(&best));
    let forced = ground(Some(1), None)
        .expect("ground")
        .level
        .expect("a level");
    assert!(forced.forced && forced.index == 1 && forced.max_relevancy[0].is_none());
    let e = ground(Some(5), None).expect_err("no level 5");
    assert!(
        e.to_string().contains("level 5") && e.to_string().contains("2 level"),
        "{e}"
    );
    // The CLI's query stage refuses it before creating its output folder.
    let e = clipgrasp_pipeline::query_stage::query(
        &clipgrasp_pipeline::query_stage::QueryOptions {
            run: f.p("run_levels"),
            query: Query {
                level: Some(5),
                score: Some(clipgrasp_query::Score::Lerf),
                ..Query::new("a mug")
            },
            views: clipgrasp_pipeline::query_stage::Views::None,
            transforms: None,
            downscale: 1,
            model: None,
            out: f.p("query_level5"),
        },
        &Silent,
    )
    .expect_err("no level 5");
    assert!(e.to_string().contains("level 5"), "{e}");
    assert!(!f.p("query_level5").exists());

    // Object-conditioned (oracle features, one level): every kept point lies in the box of
    // the object's grounding, and the best point on the mug.
    let engine = QueryEngine::open(&f.p("run"), None).expect("engine");
    let mug =
        f.gt.objects
            .iter()
            .find(|o| o.class == "mug")
            .expect("a mug");
    let mut req = clipgrasp_query::GroundRequest::new("the handle of a mug");
    req.within = Some(format!("a {} mug", mug.colour));
    let g = engine.ground(&req).expect("ground within");
    let w = g.within.as_ref().expect("within");
    let obb = w.obb.as_ref().expect("the object's box");
    assert!(g
        .points
        .iter()
        .all(|p| obb.contains([p[0], p[1], p[2]], clipgrasp_query::WITHIN_MARGIN)));
    let best = g.best.as_ref().expect("best").point;
    assert!(
        mug.obb
            .contains(clipgrasp_core::glam::Vec3::from_array(best), 0.01),
        "best {best:?} off the mug"
    );
    assert!(g.level.is_none(), "a one-level run names no level");

    // A difference is scored on its minus text's object the same way (a part lies on its
    // object), under either score, and says which.
    for score in [clipgrasp_query::Score::Raw, clipgrasp_query::Score::Lerf] {
        let mut diff = clipgrasp_query::GroundRequest::new("the handle of a mug");
        diff.minus = Some(format!("a {} mug", mug.colour));
        diff.score = Some(score);
        let g = engine.ground(&diff).expect("ground difference");
        let w = g.within.as_ref().expect("the minus text's object");
        assert_eq!(Some(&w.text), diff.minus.as_ref());
        let obb = w.obb.as_ref().expect("the object's box");
        assert!(
            g.points
                .iter()
                .all(|p| obb.contains([p[0], p[1], p[2]], clipgrasp_query::WITHIN_MARGIN)),
            "{score}: a point off the minus text's object"
        );
    }
}

#[test]
fn the_table_is_left_out_of_groundings() {
    use clipgrasp_field::{Opacity, SurfaceCloud};
    use clipgrasp_query::GroundRequest;
    let f = fixture();
    let engine = QueryEngine::open(&f.p("run"), None).expect("engine");
    let cloud = engine.surface_cloud(Opacity::Product);
    let req = GroundRequest::new("a mug");
    let q = engine.embed("a mug", None, &[]).expect("embed");
    let mug = engine.ground(&req).expect("ground");
    let best = mug.best.as_ref().expect("best").point;
    let i = cloud
        .points
        .iter()
        .position(|p| *p == best)
        .expect("the best point is a cloud point");
    let mug_feature = &cloud.features[i * cloud.dim..(i + 1) * cloud.dim];
    // The failure the plane is for: a table whose points carry the mug's feature (a window
    // crop beside the mug shows the mug). 50 x 50 points over the cloud's extent at the
    // table's height, first in the cloud (so that ties go to them).
    let (lo, hi) = cloud.points.iter().fold(
        ([f32::INFINITY; 2], [f32::NEG_INFINITY; 2]),
        |(lo, hi), p| {
            (
                [lo[0].min(p[0]), lo[1].min(p[1])],
                [hi[0].max(p[0]), hi[1].max(p[1])],
            )
        },
    );
    let z = f.gt.table_height;
    let mut tabled = SurfaceCloud {
        dim: cloud.dim,
        points: (0..2500)
            .map(|k| {
                let (a, b) = ((k % 50) as f32 / 49.0, (k / 50) as f32 / 49.0);
                [lo[0] + a * (hi[0] - lo[0]), lo[1] + b * (hi[1] - lo[1]), z]
            })
            .collect(),
        features: mug_feature.repeat(2500),
        counts: vec![1; 2500],
    };
    tabled.points.extend_from_slice(&cloud.points);
    tabled.features.extend_from_slice(&cloud.features);
    tabled.counts.extend_from_slice(&cloud.counts);

    let plane = engine
        .support_plane(Opacity::Product, &tabled)
        .expect("the table is found");
    assert!(plane.normal[2] > 0.99, "{plane:?}");
    assert!(plane.height([0.05, -0.03, z]).abs() < 0.005, "{plane:?}");
    let ground = |req: &GroundRequest| {
        let t = std::time::Instant::now();
        let scored = engine.score_cloud(req, &q, &tabled).expect("score");
        engine.ground_scored(req, scored, &tabled, 0.0, t)
    };
    // Kept, the table ties with the mug and wins.
    let mut keep = req.clone();
    keep.params.keep_support = true;
    let g = ground(&keep);
    assert!(g.support.is_none());
    let on = g.best.as_ref().expect("best").point;
    assert!(
        plane.height(on).abs() < 1e-3,
        "best {on:?} should be on the table"
    );
    // Left out (the default): the mug's point, and no kept point under the clearance.
    let g = ground(&req);
    let s = g.support.as_ref().expect("the plane is reported");
    assert!(s.dropped >= 2500 && s.clearance > 0.0, "{s:?}");
    assert_eq!(g.best.as_ref().expect("best").point, best);
    assert!(g
        .points
        .iter()
        .all(|p| s.plane.height([p[0], p[1], p[2]]) >= s.clearance));
    // The same for an object-conditioned query: the object does not grow onto the table.
    let mut within = GroundRequest::new("the handle of a mug");
    within.within = Some("a mug".into());
    let qh = engine
        .embed(&within.text, None, &[])
        .expect("embed the part");
    let t = std::time::Instant::now();
    let scored = engine.score_cloud(&within, &qh, &tabled).expect("score");
    let g = engine.ground_scored(&within, scored, &tabled, 0.0, t);
    let b = g.best.as_ref().expect("best").point;
    assert!(plane.height(b) >= g.support.as_ref().expect("plane").clearance);
    // A `within` object with nothing above the table: the table alone (its points carrying
    // the mug's feature), so the object's box holds no point the plane keeps. The part is
    // refused with the object's text, not scored everywhere.
    let table_only = SurfaceCloud {
        dim: cloud.dim,
        points: tabled.points[..2500].to_vec(),
        features: tabled.features[..2500 * cloud.dim].to_vec(),
        counts: vec![1; 2500],
    };
    assert!(engine
        .support_plane(Opacity::Product, &table_only)
        .is_some());
    let e = engine
        .score_cloud(&within, &qh, &table_only)
        .expect_err("a within object on the table alone grounds nothing");
    assert!(
        matches!(&e, clipgrasp_query::QueryError::WithinNothing { text, .. } if text == "a mug"),
        "{e}"
    );
    assert!(e.to_string().contains("grounds nothing"), "{e}");
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(from).expect("read_dir") {
        let e = e.expect("entry");
        let name = e.file_name();
        // Another test's atomic write in flight.
        if name.to_string_lossy().starts_with('.') {
            continue;
        }
        let (src, dst) = (e.path(), to.join(&name));
        if e.file_type().expect("type").is_dir() {
            copy_tree(&src, &dst);
        } else {
            std::fs::copy(&src, &dst).expect("copy");
        }
    }
}

/// The score a query gets without naming one is the text model's: LERF for a model folder
/// without `query_defaults.json` (the bag-of-words CLIP here), the file's otherwise, and
/// what a request names wins; a bad file is refused with its path.
#[test]
fn the_default_score_is_the_models() {
    let f = fixture();
    let req = clipgrasp_query::GroundRequest::new("a mug");
    let engine = QueryEngine::open(&f.p("run"), None).expect("engine");
    assert_eq!(engine.defaults.score, clipgrasp_query::Score::Lerf);
    let lerf = engine.ground(&req).expect("ground");
    assert_eq!(lerf.score, Some(clipgrasp_query::Score::Lerf));
    // The same weights, in a folder that names the raw cosine.
    let raw_dir = f.p("bow_raw");
    copy_tree(&f.p("bow"), &raw_dir);
    std::fs::write(
        raw_dir.join(clipgrasp_query::QUERY_DEFAULTS_FILE),
        r#"{"score": "raw"}"#,
    )
    .expect("write");
    let model = raw_dir.display().to_string();
    let engine = QueryEngine::open(&f.p("run"), Some(&model)).expect("engine");
    let raw = engine.ground(&req).expect("ground");
    assert_eq!(raw.score, Some(clipgrasp_query::Score::Raw));
    // A raw cosine is at most 1; LERF's score of the same best point differs.
    let (r, l) = (
        raw.best.as_ref().expect("best").relevancy,
        lerf.best.as_ref().expect("best").relevancy,
    );
    assert!(r <= 1.0 + 1e-5 && (r - l).abs() > 1e-4, "raw {r}, lerf {l}");
    let mut named = req.clone();
    named.score = Some(clipgrasp_query::Score::Lerf);
    let again = engine.ground(&named).expect("ground");
    assert_eq!(again.score, Some(clipgrasp_query::Score::Lerf));
    assert_eq!(again.best, lerf.best);
    // A file that names no known score.
    let bad_dir = f.p("bow_bad");
    copy_tree(&f.p("bow"), &bad_dir);
    std::fs::write(
        bad_dir.join(clipgrasp_query::QUERY_DEFAULTS_FILE),
        r#"{"score": "cosine"}"#,
    )
    .expect("write");
    let e = QueryEngine::open(&f.p("run"), Some(&bad_dir.display().to_string()))
        .err()
        .expect("a bad query_defaults.json");
    let msg = e.to_string();
    assert!(
        msg.contains("bow_bad") && msg.contains(clipgrasp_query::QUERY_DEFAULTS_FILE),
        "{msg}"
    );
}

/// A whole output folder moved elsewhere: its run configs store the paths beside the run
/// relative to it, so the copy reads its own scene, features, model and radiance field (not
/// the original's), answers a query as the original does, and its feature cache still hits
/// (the cache is keyed by the weights' content, not by the model folder's path).
#[test]
fn a_moved_output_folder_reads_its_own_files_and_hits_its_cache() {
    let f = fixture();
    let raw = |p: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(f.p(p)).expect("read")).expect("json")
    };
    let rgb = raw("run/rgb_config.json");
    assert_eq!(rgb["data"], "../scene/transforms_train.json");
    let feat = raw("run/feature_config.json");
    assert_eq!(
        (&feat["rgb_run"], &feat["features"], &feat["model"]),
        (
            &serde_json::json!("."),
            &serde_json::json!("../features"),
            &serde_json::json!("../bow")
        )
    );

    let tmp = PathBuf::from(env!("CARGO_TARGET_TMPDIR"));
    let src = clipgrasp_query::testing::fresh_fixture_dir(&tmp.join("moved-src")).expect("src");
    for d in ["scene", "bow", "run", "features"] {
        copy_tree(&f.p(d), &src.join(d));
    }
    // Window features encoded in the first place...
    let enc = |root: &Path| EncodeOptions {
        data: Some(root.join("scene/transforms.json")),
        scene: None,
        model: root.join("bow").display().to_string(),
        mode: EncodeMode::Window,
        window: WindowParams {
            scales: vec![16],
            stride: 8,
            ..WindowParams::default()
        },
        dense: DenseParams::default(),
        regions: Default::default(),
        proposer: Default::default(),
        out: root.join("features_w"),
    };
    let first = encode(&enc(&src), &Silent).expect("encode");
    assert_eq!((first.frames, first.encoded), (30, 30));
    // ...then the whole folder moved (the first place emptied).
    let moved = clipgrasp_query::testing::fresh_fixture_dir(&tmp.join("moved-dst")).expect("dst");
    copy_tree(&src, &moved);
    std::fs::remove_dir_all(&src).expect("empty the first place");
    let again = encode(&enc(&moved), &Silent).expect("encode the moved folder");
    assert_eq!((again.frames, again.encoded), (30, 0), "the cache hits");
    // The same weights with another normalisation of the crops are other features: a copy
    // of the model folder with its own preprocessor_config.json encodes every view again.
    copy_tree(&moved.join("bow"), &moved.join("bow_pre"));
    std::fs::write(
        moved.join("bow_pre/preprocessor_config.json"),
        r#"{"image_mean": [0.5, 0.5, 0.5], "image_std": [0.5, 0.5, 0.5]}"#,
    )
    .expect("write preprocessor_config.json");
    let pre = EncodeOptions {
        model: moved.join("bow_pre").display().to_string(),
        ..enc(&moved)
    };
    let other = encode(&pre, &Silent).expect("encode with other preprocessing");
    assert_eq!(
        (other.frames, other.encoded),
        (30, 30),
        "not the first maps"
    );
    std::fs::remove_dir_all(moved.join("bow_pre")).expect("remove the copy");

    let cfg = clipgrasp_field::read_feature_config(&moved.join("run")).expect("config");
    let moved_run = std::path::absolute(moved.join("run")).expect("absolute");
    assert_eq!(cfg.rgb_run, moved_run);
    assert!(cfg.data.starts_with(&moved) && cfg.features.starts_with(&moved));
    assert_eq!(cfg.model, moved.join("bow").display().to_string());
    let rgb = clipgrasp_field::read_run_config(&moved.join("run")).expect("rgb config");
    assert_eq!(rgb.data, moved.join("scene/transforms_train.json"));

    let req = clipgrasp_query::GroundRequest::new("a mug");
    let here = QueryEngine::open(&f.p("run"), None)
        .expect("engine")
        .ground(&req)
        .expect("ground");
    let there = QueryEngine::open(&moved.join("run"), None)
        .expect("engine on the moved folder")
        .ground(&req)
        .expect("ground on the moved folder");
    let point = |g: &clipgrasp_query::Grounding| g.best.as_ref().expect("best").point;
    assert_eq!(point(&here), point(&there));
    std::fs::remove_dir_all(&moved).expect("cleanup");
}
