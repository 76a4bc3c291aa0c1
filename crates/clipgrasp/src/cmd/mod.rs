//! One module per subcommand.

pub mod clip;
pub mod encode;
pub mod eval;
pub mod grasp;
pub mod panda;
pub mod render;
pub mod ros;
pub mod synth;
pub mod train;
pub mod train_clip;
