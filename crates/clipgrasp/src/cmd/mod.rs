//! One module per subcommand: its arguments (clap) and what it prints. The work is done by
//! `clipgrasp_pipeline`.

pub mod bench;
pub mod clip;
pub mod demo;
pub mod encode;
pub mod eval;
pub mod grasp;
pub mod grasp_gt;
pub mod import;
pub mod panda;
pub mod query;
pub mod render;
pub mod serve;
pub mod simulate;
pub mod synth;
pub mod train;
pub mod train_clip;
