//! One module per subcommand.
pub mod clip;
pub mod encode;
