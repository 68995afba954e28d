//! `towline render`: a scenario's start state as a picture.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use towline_server::world::scenario::Scenario;
use towline_server::world::{EpisodeConfig, SimEpisode};

use crate::picture;

/// Arguments of `towline render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Scenario name (random, l-turn, narrow-gap, u-turn) or a scenario file.
    #[arg(long, default_value = "random")]
    pub scenario: String,
    /// Team size.
    #[arg(long, default_value_t = 4)]
    pub robots: usize,
    /// Episode seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output file, .svg or .png.
    #[arg(long, default_value = "out/scene.svg")]
    pub out: PathBuf,
}

/// Renders the start state: walls, obstacles, load, robots, cables (taut dark,
/// slack grey), the A* path, the local goal and the goal.
pub fn run(args: RenderArgs) -> Result<()> {
    let scenario = Scenario::resolve(&args.scenario)?;
    let config = EpisodeConfig::new(scenario, args.robots, args.seed);
    let sim = config.sim.clone();
    let episode = SimEpisode::new(config)?;
    picture::write_trajectory(&args.out, episode.map(), &[episode.snapshot()], &sim)?;
    println!("{}", args.out.display());
    Ok(())
}
