//! One module per subcommand.
pub mod panda;
