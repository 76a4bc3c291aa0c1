//! The fuzz targets: one per parser of a user file. Each reads the files of an input folder
//! through the real public function (and the cheap calls its callers make next on the result)
//! and returns the error as text; a panic or a hang is the only failure.

use std::path::Path;

use crate::input::Input;
use crate::seeds;
use crate::stage::{FirstCheck, Format};

/// A fuzz target.
#[derive(Clone, Copy, Debug)]
pub struct Target {
    /// Name on the command line (`--target`).
    pub name: &'static str,
    /// What it parses.
    pub about: &'static str,
    /// Writes what it needs under the folder given and returns valid inputs.
    pub seeds: fn(&Path) -> Result<Vec<Input>, String>,
    /// Parses the input written in the folder given.
    pub run: fn(&Path) -> Result<(), String>,
    /// Its parser's first check (the runner counts the mutated inputs that got past it).
    pub first_check: FirstCheck,
}

/// The first check of a parser of one JSON file: the file read, its JSON syntax.
const fn json(files: &'static [&'static str]) -> FirstCheck {
    FirstCheck {
        files,
        formats: &[Format::Json],
        messages: &[],
    }
}

fn text(dir: &Path, name: &str) -> Result<String, String> {
    std::fs::read(dir.join(name))
        .map(|b| String::from_utf8_lossy(&b).into_owned())
        .map_err(|e| format!("{name}: {e}"))
}

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

fn transforms(dir: &Path) -> Result<(), String> {
    let ds = clipgrasp_data::load_transforms(&dir.join("transforms.json")).map_err(s)?;
    let _ = ds.default_aabb();
    ds.load_images_rgba(1).map_err(s)?;
    ds.load_images([1.0, 1.0, 1.0], 2).map_err(s)?;
    Ok(())
}

fn image(dir: &Path) -> Result<(), String> {
    let p = ["image.png", "image.jpg"]
        .iter()
        .map(|n| dir.join(n))
        .find(|p| p.is_file())
        .ok_or("no image file")?;
    let full = clipgrasp_data::load_rgba(&p, 1).map_err(s)?;
    let _ = clipgrasp_data::load_rgba(&p, 3);
    let rgb = clipgrasp_data::load_rgb(&p, [0.5, 0.5, 0.5], 1).map_err(s)?;
    if (rgb.width, rgb.height) != (full.width, full.height)
        || rgb.pixels.len() != (rgb.width * rgb.height) as usize
    {
        panic!(
            "load_rgb and load_rgba disagree on the size of {}",
            p.display()
        );
    }
    Ok(())
}

fn colmap(dir: &Path) -> Result<(), String> {
    let (model, _) = clipgrasp_data::ColmapModel::read(dir).map_err(s)?;
    for c in &model.cameras {
        let _ = c.intrinsics();
    }
    for im in &model.images {
        let _ = im.world_from_camera_gl();
    }
    Ok(())
}

fn clip_config(dir: &Path) -> Result<(), String> {
    let p = dir.join("config.json");
    clipgrasp_encoder::ClipConfig::from_json_str(&text(dir, "config.json")?, &p).map_err(s)?;
    Ok(())
}

fn clip_folder(dir: &Path) -> Result<(), String> {
    let clip = clipgrasp_encoder::Clip::from_dir(dir, "fuzz").map_err(s)?;
    let _ = clip.unknown_words("a red mug");
    clip.embed_text("a red mug").map_err(s)?;
    Ok(())
}

fn feature_index(dir: &Path) -> Result<(), String> {
    let index = clipgrasp_encoder::FeatureIndex::read(dir).map_err(s)?;
    let _ = (index.level_count(), index.by_sha());
    Ok(())
}

fn feature_file(dir: &Path) -> Result<(), String> {
    let p = dir.join("features.safetensors");
    let levels = clipgrasp_encoder::load_feature_levels(&p).map_err(s)?;
    for m in &levels.levels {
        if m.data.len() != m.h * m.w * m.dim {
            panic!(
                "{}: a {}x{}x{} map of {} values was accepted",
                p.display(),
                m.h,
                m.w,
                m.dim,
                m.data.len()
            );
        }
    }
    clipgrasp_encoder::load_feature_map(&p).map_err(s)?;
    Ok(())
}

fn rgb_checkpoint(dir: &Path) -> Result<(), String> {
    let rgb = clipgrasp_field::open_rgb(dir).map_err(s)?;
    // What `render` and the viewer do next: a tiny view of the box.
    let b = rgb.config.scene_aabb;
    let c = (b.min + b.max) * 0.5;
    let eye = c + glam::Vec3::new(0.0, -2.0, 0.5) * (b.max - b.min).max_element().max(1e-3);
    let pose = glam::Mat4::look_at_rh(eye, c, glam::Vec3::Z).inverse();
    let cam = clipgrasp_core::Camera::from_fov_x(4, 3, 0.8, pose);
    let _ = rgb.render(&cam);
    Ok(())
}

fn feature_checkpoint(dir: &Path) -> Result<(), String> {
    clipgrasp_field::load_feature_field(&dir.join("feature.safetensors")).map_err(s)?;
    clipgrasp_field::open_feature(dir).map_err(s)?;
    Ok(())
}

fn grounding(dir: &Path) -> Result<(), String> {
    let g = clipgrasp_query::Grounding::load(&dir.join("grounding.json")).map_err(s)?;
    let _ = g.target_points(0.01).count();
    Ok(())
}

fn calibration(dir: &Path) -> Result<(), String> {
    let (c, _) =
        clipgrasp_grasp::Calibration::load_with_table(&dir.join("calibration.json")).map_err(s)?;
    let _ = c.base_from_nerf().to_matrix();
    Ok(())
}

fn eval_queries(dir: &Path) -> Result<(), String> {
    clipgrasp_eval::read_queries(&dir.join("queries.json")).map_err(s)?;
    Ok(())
}

fn ros_query(dir: &Path) -> Result<(), String> {
    let q = clipgrasp_pipeline::query::Query::parse(&text(dir, "query.json")?, &[]).map_err(s)?;
    let _ = q.request();
    Ok(())
}

fn grasp_plan(dir: &Path) -> Result<(), String> {
    let plan = clipgrasp_grasp::PickPlanFile::load(&dir.join("grasp.json")).map_err(s)?;
    let _ = (plan.chosen_grasp(), plan.duration());
    Ok(())
}

fn hand_eye(dir: &Path) -> Result<(), String> {
    let h = clipgrasp_grasp::HandEye::load(&dir.join("hand_eye.json")).map_err(s)?;
    let _ = h.base_from_camera(&clipgrasp_grasp::panda::Q_READY);
    Ok(())
}

fn hand_eye_pairs(dir: &Path) -> Result<(), String> {
    clipgrasp_grasp::load_pairs(&dir.join("pairs.json")).map_err(s)?;
    Ok(())
}

fn geometry(dir: &Path) -> Result<(), String> {
    let a = clipgrasp_pipeline::planner::analytic_geometry(&dir.join("geometry.json"));
    let b = clipgrasp_pipeline::planner::pick_config(Some(&dir.join("pick.json")));
    a.map_err(s)?;
    b.map_err(s)?;
    Ok(())
}

/// Every target, in a fixed order.
pub fn targets() -> Vec<Target> {
    vec![
        Target {
            name: "transforms",
            about: "transforms.json (Blender, nerfstudio) and the images it names: load_transforms, load_images",
            seeds: seeds::transforms,
            run: transforms,
            first_check: json(&["transforms.json"]),
        },
        Target {
            name: "image",
            about: "PNG/JPEG decoding: load_rgba, load_rgb",
            seeds: seeds::images,
            run: image,
            first_check: FirstCheck {
                files: &["image.png", "image.jpg"],
                formats: &[Format::ImageHeader],
                messages: &["no image file"],
            },
        },
        Target {
            name: "colmap",
            about: "COLMAP models (cameras/images/points3D, .txt and .bin): ColmapModel::read",
            seeds: seeds::colmap,
            run: colmap,
            first_check: FirstCheck {
                // The model's files found and read (text as UTF-8), and the binary files'
                // record counts within their length.
                files: &["cameras.", "images.", "points3D."],
                formats: &[],
                messages: &[
                    "holds no COLMAP model",
                    "is not a folder",
                    "truncated or not a COLMAP file",
                ],
            },
        },
        Target {
            name: "clip_config",
            about: "CLIP config.json: ClipConfig::from_json_str",
            seeds: seeds::clip_config,
            run: clip_config,
            first_check: json(&["config.json"]),
        },
        Target {
            name: "clip_folder",
            about: "a CLIP folder (config, safetensors weights, tokenizer, preprocessor, training words): Clip::from_dir",
            seeds: seeds::clip_folder,
            run: clip_folder,
            first_check: FirstCheck {
                files: &[
                    "config.json",
                    "vocab.json",
                    "merges.txt",
                    "tokenizer.json",
                    "preprocessor_config.json",
                    "training_words.json",
                    "model.safetensors",
                ],
                formats: &[Format::Json, Format::Safetensors],
                messages: &["no model.safetensors or pytorch_model.bin", "no config.json"],
            },
        },
        Target {
            name: "feature_index",
            about: "the feature folder's index.json: FeatureIndex::read",
            seeds: seeds::feature_index,
            run: feature_index,
            first_check: json(&["index.json"]),
        },
        Target {
            name: "feature_file",
            about: "feature files (maps, levels, region tables): load_feature_levels",
            seeds: seeds::feature_file,
            run: feature_file,
            first_check: FirstCheck {
                files: &["features.safetensors"],
                formats: &[Format::Safetensors],
                messages: &[],
            },
        },
        Target {
            name: "rgb_checkpoint",
            about: "a run folder's rgb_config.json + rgb.safetensors: open_rgb, then a 4x3 render",
            seeds: seeds::rgb_folder,
            run: rgb_checkpoint,
            first_check: FirstCheck {
                files: &["rgb_config.json", "rgb.safetensors"],
                formats: &[Format::Json, Format::Safetensors],
                messages: &["not a clipgrasp run folder", "no trained radiance field yet"],
            },
        },
        Target {
            name: "feature_checkpoint",
            about: "feature.safetensors + feature_config.json: load_feature_field, open_feature",
            seeds: seeds::run_folder,
            run: feature_checkpoint,
            first_check: FirstCheck {
                files: &[
                    "rgb_config.json",
                    "rgb.safetensors",
                    "feature_config.json",
                    "feature.safetensors",
                ],
                formats: &[Format::Json, Format::Safetensors],
                messages: &[
                    "not a clipgrasp run folder",
                    "no trained radiance field yet",
                    "no feature field yet",
                ],
            },
        },
        Target {
            name: "grounding",
            about: "grounding.json: Grounding::load",
            seeds: seeds::grounding,
            run: grounding,
            first_check: json(&["grounding.json"]),
        },
        Target {
            name: "calibration",
            about: "calibration.json / scene.json: Calibration::load_with_table",
            seeds: seeds::calibration,
            run: calibration,
            first_check: json(&["calibration.json"]),
        },
        Target {
            name: "eval_queries",
            about: "the queries file of `eval grounding`: read_queries",
            seeds: seeds::eval_queries,
            run: eval_queries,
            first_check: json(&["queries.json"]),
        },
        Target {
            name: "ros_query",
            about: "the ROS node's and the viewer's query message: Query::parse",
            seeds: seeds::ros_query,
            run: ros_query,
            first_check: json(&["query.json"]),
        },
        Target {
            name: "grasp_plan",
            about: "grasp.json: PickPlanFile::load",
            seeds: seeds::grasp_plan,
            run: grasp_plan,
            first_check: json(&["grasp.json"]),
        },
        Target {
            name: "hand_eye",
            about: "hand_eye.json: HandEye::load",
            seeds: seeds::hand_eye,
            run: hand_eye,
            first_check: json(&["hand_eye.json"]),
        },
        Target {
            name: "hand_eye_pairs",
            about: "the hand-eye pairs file: load_pairs",
            seeds: seeds::hand_eye_pairs,
            run: hand_eye_pairs,
            first_check: json(&["pairs.json"]),
        },
        Target {
            name: "geometry",
            about: "grasp --geometry and --config files: analytic_geometry, pick_config",
            seeds: seeds::geometry,
            run: geometry,
            first_check: json(&["geometry.json", "pick.json"]),
        },
    ]
}
