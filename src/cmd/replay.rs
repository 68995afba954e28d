//! `towline replay FILE`: re-run a recorded episode and check it reproduces.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;

/// Arguments of `towline replay`.
#[derive(Args, Debug)]
pub struct ReplayArgs {
    /// The replay file (JSON lines) a recorded episode wrote.
    pub file: PathBuf,
}

/// Verifies the replay; fails naming the first tick that differs.
pub fn run(args: ReplayArgs) -> Result<()> {
    let ticks = towline_server::host::replay::verify(&args.file)?;
    println!("{}: {ticks} ticks reproduced exactly", args.file.display());
    Ok(())
}
