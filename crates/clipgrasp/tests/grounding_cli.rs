//! End-to-end grounding on a small generated scene with oracle features from the hand-built
//! bag-of-words CLIP (`clipgrasp_query::testing`): synth -> train rgb -> encode --mode oracle
//! -> train feature -> eval grounding / query; and the bad inputs of the feature stage (a
//! query before the feature field exists, empty text, a run from another scene, features or a
//! text model of the wrong dimension), each one line on stderr and exit code 2.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

fn bin(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
        .args(args)
        .output()
        .expect("run clipgrasp")
}

fn ok(args: &[&str]) -> Output {
    let o = bin(args);
    assert!(
        o.status.success(),
        "{args:?} failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

fn bad(args: &[&str], needle: &str) {
    let o = bin(args);
    let e = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
    assert!(e.contains(needle), "{args:?}: expected {needle:?} in {e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "{args:?}: {e}");
    assert!(!e.contains("panicked"), "{e}");
}

struct Fixture {
    root: PathBuf,
}

impl Fixture {
    fn p(&self, rel: &str) -> String {
        self.root.join(rel).display().to_string()
    }
}

/// One scene, radiance field, oracle features and feature field for every test of this file.
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| {
        // A `static` is never dropped, so a `TempDir` here would leak its folder.
        let root = clipgrasp_query::testing::fresh_fixture_dir(
            &PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join("grounding_cli-fixture"),
        )
        .expect("fixture folder");
        let f = Fixture { root };
        clipgrasp_query::testing::write_bag_of_words_clip(&f.root.join("bow"), 64, 7)
            .expect("bow clip");
        ok(&[
            "synth",
            "--seed",
            "5",
            "--out",
            &f.p("scene"),
            "--views",
            "30",
            "--size",
            "128",
            "--objects",
            "4",
        ]);
        ok(&[
            "train",
            "rgb",
            "--data",
            &f.p("scene/transforms_train.json"),
            "--out",
            &f.p("run"),
            "--max-steps",
            "350",
        ]);
        ok(&[
            "encode",
            "--mode",
            "oracle",
            "--scene",
            &f.p("scene"),
            "--model",
            &f.p("bow"),
            "--stride",
            "4",
            "--out",
            &f.p("features"),
        ]);
        ok(&[
            "train",
            "feature",
            "--features",
            &f.p("features"),
            "--out",
            &f.p("run"),
            "--max-steps",
            "200",
        ]);
        f
    })
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).expect("read")).expect("json")
}

#[test]
fn oracle_features_ground_objects_and_parts() {
    let f = fixture();
    let out = f.p("eval.json");
    ok(&[
        "eval",
        "grounding",
        "--run",
        &f.p("run"),
        "--scene",
        &f.p("scene"),
        "--out",
        &out,
    ]);
    let r = json(Path::new(&out));
    assert!(Path::new(&f.p("eval.md")).is_file());
    let modes = r["modes"].as_array().expect("modes");
    assert_eq!(modes.len(), 3);
    let product = &modes[0];
    assert_eq!(product["opacity"], "product");
    let class = product["loc_3d"]["class"].as_f64().expect("class");
    let colour = product["loc_3d"]["colour_class"]
        .as_f64()
        .expect("colour+class");
    let loc2d = product["loc_2d"]["all"].as_f64().expect("2d");
    // Measured on this fixture: class 1.0, colour + class 0.75, 2D 1.0.
    assert!(class >= 0.66, "3D class localisation {class}");
    assert!(colour >= 0.5, "3D colour+class localisation {colour}");
    assert!(loc2d >= 0.75, "2D localisation {loc2d}");
    for m in modes {
        assert!(m["miou"].as_f64().is_some() && m["surface_points"].as_u64() > Some(100));
    }

    // A colour + class query through `clipgrasp query`: the best cluster is on the object.
    let scene = json(&f.root.join("scene/scene.json"));
    let obj = &scene["objects"][0];
    let text = format!(
        "a {} {}",
        obj["colour"].as_str().expect("colour"),
        obj["noun"].as_str().expect("noun")
    );
    let qdir = f.p("query");
    ok(&[
        "query",
        "--run",
        &f.p("run"),
        &text,
        "--views",
        "0",
        "--out",
        &qdir,
    ]);
    let g = json(&f.root.join("query/grounding.json"));
    assert_eq!(g["frame"], "world");
    assert_eq!(g["opacity"], "product");
    let c = &g["clusters"][0]["centroid"];
    let centre = &obj["obb"]["center"];
    let half = &obj["obb"]["half_extents"];
    for k in 0..3 {
        let d = (c[k].as_f64().expect("c") - centre[k].as_f64().expect("o")).abs();
        assert!(
            d <= half[k].as_f64().expect("h") + 0.03,
            "{text}: axis {k} off by {d}: {g}"
        );
    }
    for file in ["points.ply", "query.json"] {
        assert!(f.root.join("query").join(file).is_file(), "missing {file}");
    }
    let heatmaps = std::fs::read_dir(f.root.join("query"))
        .expect("query dir")
        .filter(|e| {
            e.as_ref()
                .is_ok_and(|e| e.file_name().to_string_lossy().starts_with("heatmap_"))
        })
        .count();
    assert_eq!(heatmaps, 1, "--views 0 draws one heatmap");
    // Part query by difference.
    ok(&[
        "query",
        "--run",
        &f.p("run"),
        "the wings of a toy airplane",
        "--minus",
        "a toy airplane",
        "--views",
        "none",
        "--out",
        &f.p("query_part"),
    ]);
    assert!(json(&f.root.join("query_part/grounding.json"))["minus"] == "a toy airplane");
}

#[test]
fn bad_inputs_exit_2_with_one_line() {
    let f = fixture();
    let rgb_only = f.p("rgb_only");
    ok(&[
        "train",
        "rgb",
        "--data",
        &f.p("scene/transforms_train.json"),
        "--out",
        &rgb_only,
        "--max-steps",
        "5",
    ]);
    bad(
        &["query", "--run", &rgb_only, "a mug", "--out", &f.p("q_bad")],
        "no feature field",
    );
    bad(
        &["query", "--run", &f.p("run"), "  ", "--out", &f.p("q_bad")],
        "empty query text",
    );
    bad(
        &[
            "query",
            "--run",
            &f.p("run"),
            "a mug",
            "--minus",
            "",
            "--out",
            &f.p("q_bad"),
        ],
        "empty --minus",
    );
    // A text model of another dimension than the features.
    let tiny = concat!(env!("CARGO_MANIFEST_DIR"), "/../encoder/fixtures/tiny-clip");
    bad(
        &[
            "query",
            "--run",
            &f.p("run"),
            "a mug",
            "--model",
            tiny,
            "--out",
            &f.p("q_bad"),
        ],
        "24 dims",
    );
    // A level the run does not have (its feature field has one): refused before anything in
    // --out is written, so an earlier grounding there stays as it was.
    let keep = f.p("q_keep");
    ok(&[
        "query",
        "--run",
        &f.p("run"),
        "a mug",
        "--views",
        "none",
        "--out",
        &keep,
    ]);
    let before = std::fs::read(f.root.join("q_keep/grounding.json")).expect("grounding");
    bad(
        &[
            "query",
            "--run",
            &f.p("run"),
            "a bottle",
            "--level",
            "7",
            "--views",
            "none",
            "--out",
            &keep,
        ],
        "level 7 requested",
    );
    let after = std::fs::read(f.root.join("q_keep/grounding.json")).expect("grounding");
    assert_eq!(
        before, after,
        "a refused query rewrote the earlier grounding"
    );
    // Features of another dimension when resuming.
    ok(&[
        "encode",
        "--mode",
        "oracle",
        "--scene",
        &f.p("scene"),
        "--model",
        tiny,
        "--stride",
        "16",
        "--out",
        &f.p("features24"),
    ]);
    bad(
        &[
            "train",
            "feature",
            "--features",
            &f.p("features24"),
            "--out",
            &f.p("run"),
            "--resume",
        ],
        "dimension 24",
    );
    // A second feature field into the same run is refused without --resume.
    bad(
        &[
            "train",
            "feature",
            "--features",
            &f.p("features"),
            "--out",
            &f.p("run"),
        ],
        "already holds a feature field",
    );
    // A run evaluated against another scene.
    ok(&[
        "synth",
        "--seed",
        "6",
        "--out",
        &f.p("scene6"),
        "--views",
        "4",
        "--size",
        "32",
        "--objects",
        "2",
    ]);
    bad(
        &[
            "eval",
            "grounding",
            "--run",
            &f.p("run"),
            "--scene",
            &f.p("scene6"),
        ],
        "not trained on the scene",
    );
    // Features of another scene for this run's radiance field.
    ok(&[
        "encode",
        "--mode",
        "oracle",
        "--scene",
        &f.p("scene6"),
        "--model",
        &f.p("bow"),
        "--out",
        &f.p("features6"),
    ]);
    bad(
        &[
            "train",
            "feature",
            "--features",
            &f.p("features6"),
            "--out",
            &f.p("run2"),
            "--rgb",
            &f.p("run"),
        ],
        "no feature map for frame",
    );
    bad(
        &[
            "encode",
            "--mode",
            "oracle",
            "--scene",
            &f.p("nope"),
            "--model",
            &f.p("bow"),
            "--out",
            &f.p("f_bad"),
        ],
        "nope",
    );
    // The earlier outputs are intact.
    assert!(Path::new(&f.p("run/feature.safetensors")).is_file());
}
