//! clipgrasp-pipeline: the stages of clipgrasp as one library, the layer that the command
//! line, the demo, the ROS node and the web viewer all call. Each stage is a function
//! that takes typed options and a [`Progress`] reporter and returns a typed outcome; it owns
//! its loop, its checkpoints and the files it writes (atomically). The stage crates below
//! hold the science; this crate wires them the way nerfstudio's `Pipeline`/`Trainer` do, so a
//! front end only parses its input and presents the result.
//!
//! | stage | function | writes |
//! |---|---|---|
//! | generate a scene | [`scene::synth_scene`] | images, ground-truth maps, `scene.json`, transforms |
//! | import a COLMAP model | [`import::import_colmap_model`] | `transforms*.json`, `calibration.json`, `import.json` |
//! | capture from the wrist camera (transport-free core) | [`capture::Capture`] | images, `transforms.json` (base frame), `calibration.json`, `capture.json` |
//! | encode | [`encode::encode`] | feature maps + `index.json` |
//! | train the radiance field | [`train::train_rgb`] | `rgb_config.json`, `rgb.safetensors`, `train_log.jsonl` |
//! | train the feature field | [`train::train_feature`] | `feature_config.json`, `feature.safetensors` |
//! | read a query (text, minus, within, instruction, JSON) | [`query::Query`] | |
//! | query | [`query_stage::query`] | `grounding.json`, `points.ply`, heatmaps, `query.json` |
//! | grasp | [`grasp::grasp`] | `grasp.json` |
//! | answer queries: one run loaded once, text -> grounding -> grasp | [`service::Service`] | (in memory) |
//! | score against ground truth | [`gt`], [`eval`] | `eval_*.json`, ground-truth files |
//! | render | [`render::render_frames`] | colour, depth, opacity PNGs |
//! | train the compact CLIP | [`train_clip::train_clip`] | model folder, checkpoint, `eval.json` |
//! | the demo | [`demo::run_demo`] | all of the above, `report.html`, `demo.json` |
//! | text-to-grasp benchmark | [`bench::bench_grasp`] | a demo run per seed, `grasp_bench.json`, `grasp_bench.md` |
//! | a plan judged by physics (MuJoCo) | [`simulate::simulate`] | `<plan>_physics.json` |
//!
//! Errors are one [`PipelineError`]; progress is `clipgrasp_core`'s [`Progress`].

pub mod bench;
pub mod bundled;
pub mod capture;
pub mod demo;
pub mod encode;
mod error;
pub mod eval;
pub mod grasp;
pub mod gt;
pub mod import;
mod jsonl;
pub mod panda;
pub mod planner;
pub mod query;
pub mod query_stage;
pub mod render;
pub mod scene;
pub mod service;
pub mod simulate;
pub mod train;
pub mod train_clip;

pub use clipgrasp_core::progress::{Event, Recorder};
pub use clipgrasp_core::{Progress, Silent};
pub use error::{read_config, PipelineError, Result};
