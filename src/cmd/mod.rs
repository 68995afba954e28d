//! One module per subcommand: its arguments (whose doc comments are the
//! `--help`) and a `run` that calls into the libraries.

pub mod bench;
pub mod demo;
pub mod eval;
pub mod render;
