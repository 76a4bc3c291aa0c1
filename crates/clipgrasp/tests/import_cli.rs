//! `clipgrasp import colmap`: a hand-written text model imports into a dataset folder with a
//! train/test split; bad models, missing images and a foreign output folder give one line
//! and exit 2, and leave an earlier import as it was.

use std::path::Path;
use std::process::{Command, Output};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_clipgrasp"))
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn assert_bad(o: Output, needle: &str) {
    let e = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    let lines: Vec<&str> = e.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(lines.len(), 1, "one error line: {e}");
    assert!(lines[0].contains(needle), "{needle:?} not in {e}");
    assert!(!e.contains("panicked"), "{e}");
}

/// Four cameras around the origin (COLMAP convention: camera_from_world), one PINHOLE camera.
fn write_model(dir: &Path, camera_line: &str) {
    std::fs::create_dir_all(dir).expect("mkdir");
    std::fs::write(
        dir.join("cameras.txt"),
        format!("# cameras\n{camera_line}\n"),
    )
    .expect("write");
    // Rotations about the y axis by 0, 90, 180, 270 degrees; each camera 4 units from the
    // origin looking at it (t = (0, 0, 4) in the camera frame).
    let s = std::f64::consts::FRAC_1_SQRT_2;
    let quats = [
        [1.0, 0.0, 0.0, 0.0],
        [s, 0.0, s, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [s, 0.0, -s, 0.0],
    ];
    let mut text = String::from("# images\n");
    for (i, q) in quats.iter().enumerate() {
        text.push_str(&format!(
            "{} {} {} {} {} 0 0 4 1 view_{i}.png\n\n",
            i + 1,
            q[0],
            q[1],
            q[2],
            q[3]
        ));
    }
    std::fs::write(dir.join("images.txt"), text).expect("write");
}

fn write_images(dir: &Path) {
    std::fs::create_dir_all(dir).expect("mkdir");
    for i in 0..4 {
        image::RgbImage::from_pixel(32, 24, image::Rgb([40 * i as u8, 90, 30]))
            .save(dir.join(format!("view_{i}.png")))
            .expect("png");
    }
}

fn import(model: &Path, out: &Path, extra: &[&str]) -> Output {
    bin()
        .args(["import", "colmap", "--model"])
        .arg(model)
        .arg("--out")
        .arg(out)
        .args(extra)
        .output()
        .expect("run")
}

#[test]
fn imports_a_text_model_with_a_split() {
    let d = tempfile::tempdir().expect("tmp");
    let project = d.path().join("project");
    write_model(&project.join("sparse/0"), "1 PINHOLE 32 24 30 30 16 12");
    write_images(&project.join("images"));
    let out = d.path().join("data");
    // The image folder is found beside sparse/ (COLMAP's project layout).
    let o = import(&project.join("sparse/0"), &out, &["--test-every", "4"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(stdout.contains("4 images of 4 (Text model"), "{stdout}");
    assert!(stdout.contains("(3 train / 1 test)"), "{stdout}");
    let t: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("transforms.json")).expect("read"))
            .expect("json");
    assert_eq!(t["frames"].as_array().map(Vec::len), Some(4));
    assert_eq!(t["fl_x"], 30.0);
    assert_eq!(t["camera_model"], "PINHOLE");
    // Cameras 4 units from the centre, normalised to the default distance 4: unchanged
    // distance.
    let test: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("transforms_test.json")).expect("read"))
            .expect("json");
    assert_eq!(test["frames"].as_array().map(Vec::len), Some(1));
    let m = &test["frames"][0]["transform_matrix"];
    let origin: Vec<f64> = (0..3).map(|r| m[r][3].as_f64().expect("number")).collect();
    let dist = origin.iter().map(|v| v * v).sum::<f64>().sqrt();
    assert!((dist - 4.0).abs() < 1e-4, "{origin:?}");
    let rec: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("import.json")).expect("read"))
            .expect("json");
    assert_eq!(rec["centre"], "optical_axes");
    // No 3D points: the turn about +Z is left alone, and the record says why.
    assert!(rec["canonical_yaw_deg"].is_null(), "{rec}");
    assert!(
        rec["yaw_note"].as_str().is_some_and(|n| !n.is_empty()),
        "{rec}"
    );
    assert!(out.join("calibration.json").is_file());

    // Importing again into the same folder is allowed (an earlier import).
    let o = import(&project.join("sparse/0"), &out, &[]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn bad_models_and_folders_exit_2_and_keep_earlier_output() {
    let d = tempfile::tempdir().expect("tmp");
    let good = d.path().join("good/sparse/0");
    write_model(&good, "1 PINHOLE 32 24 30 30 16 12");
    write_images(&d.path().join("good/images"));
    let out = d.path().join("data");
    assert!(import(&good, &out, &[]).status.success());
    let before = std::fs::read(out.join("transforms.json")).expect("read");

    let fisheye = d.path().join("fisheye/sparse/0");
    write_model(&fisheye, "1 OPENCV_FISHEYE 32 24 30 30 16 12 0 0 0 0");
    write_images(&d.path().join("fisheye/images"));
    assert_bad(
        import(&fisheye, &out, &[]),
        "camera 1 uses the OPENCV_FISHEYE model",
    );

    let bad_line = d.path().join("badline/sparse/0");
    write_model(&bad_line, "1 PINHOLE 32 24 30 30 16");
    assert_bad(
        import(&bad_line, &out, &[]),
        "the PINHOLE model has 4 parameters, the line has 3",
    );

    let missing = d.path().join("missing/sparse/0");
    write_model(&missing, "1 PINHOLE 32 24 30 30 16 12");
    write_images(&d.path().join("missing/images"));
    std::fs::remove_file(d.path().join("missing/images/view_2.png")).expect("rm");
    assert_bad(import(&missing, &out, &[]), "1 of 4 images");
    assert_bad(
        import(&d.path().join("nowhere"), &out, &[]),
        "is not a folder",
    );

    // A foreign, non-empty output folder is refused.
    let foreign = d.path().join("foreign");
    std::fs::create_dir_all(&foreign).expect("mkdir");
    std::fs::write(foreign.join("notes.txt"), "mine").expect("write");
    assert_bad(import(&good, &foreign, &[]), "holds no earlier import");
    assert_eq!(
        std::fs::read_to_string(foreign.join("notes.txt"))
            .ok()
            .as_deref(),
        Some("mine")
    );

    assert_eq!(
        std::fs::read(out.join("transforms.json")).expect("read"),
        before,
        "the earlier import is untouched"
    );

    // --skip-missing imports the rest and names the skipped image.
    let o = import(&missing, &d.path().join("partial"), &["--skip-missing"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        stdout.contains("3 images of 4")
            && stdout.contains("skipped view_2.png: the image file is missing"),
        "{stdout}"
    );
}
