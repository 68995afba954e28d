//! One module per subcommand: its arguments (whose doc comments are the
//! `--help`) and a `run` that calls into the libraries.

pub mod bench;
pub mod demo;
pub mod eval;
pub mod render;
pub mod replay;
pub mod train;

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use towline_server::world::params::RandomizationParams;
use towline_server::world::scenario::Scenario;
use towline_server::world::EpisodeConfig;

/// What selects one episode: shared by the commands that run or draw one.
#[derive(Args, Debug)]
pub struct EpisodeArgs {
    /// Scenario name (random, l-turn, narrow-gap, u-turn) or a scenario file.
    #[arg(long, default_value = "narrow-gap")]
    pub scenario: String,
    /// Team size.
    #[arg(long, default_value_t = 4)]
    pub robots: usize,
    /// Episode seed (the demo's default shows the baseline succeeding; see
    /// the README for its success rate over seeds).
    #[arg(long, default_value_t = 8)]
    pub seed: u64,
    /// Domain-randomization ranges as JSON (fields of RandomizationParams in
    /// docs/world.md; unset fields keep their defaults).
    #[arg(long)]
    pub randomization: Option<PathBuf>,
}

impl EpisodeArgs {
    /// The episode configuration these arguments name.
    pub fn config(&self) -> Result<EpisodeConfig> {
        let mut config = EpisodeConfig::new(Scenario::resolve(&self.scenario)?, self.robots, self.seed);
        if let Some(path) = &self.randomization {
            config.randomization = RandomizationParams::load(path)?;
        }
        Ok(config)
    }
}
