//! One module per subcommand.

pub mod eval;
pub mod render;
pub mod synth;
pub mod train;
pub mod grasp;
pub mod panda;
pub mod ros;
