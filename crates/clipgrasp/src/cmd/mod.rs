//! One module per subcommand.
pub mod grasp;
pub mod panda;
pub mod ros;
