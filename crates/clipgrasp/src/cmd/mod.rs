//! One module per subcommand.

pub mod bundled;
pub mod clip;
pub mod demo;
pub mod encode;
pub mod eval;
pub mod grasp;
pub mod grasp_gt;
pub mod oracle;
pub mod panda;
pub mod query;
pub mod render;
pub mod ros;
pub mod synth;
pub mod train;
pub mod train_clip;
pub mod train_feature;
