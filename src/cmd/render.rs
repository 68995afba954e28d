//! `towline render`: a scenario's start state as a picture.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use towline_server::world::SimEpisode;

use crate::picture;

/// Arguments of `towline render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub episode: super::EpisodeArgs,
    /// Output file, .svg or .png.
    #[arg(long, default_value = "out/scene.svg")]
    pub out: PathBuf,
}

/// Renders the start state: walls, obstacles, load, robots, cables (taut dark,
/// slack grey), the A* path, the local goal and the goal.
pub fn run(args: RenderArgs) -> Result<()> {
    let config = args.episode.config()?;
    let sim = config.sim.clone();
    let episode = SimEpisode::new(config)?;
    picture::write_trajectory(&args.out, episode.map(), &[episode.snapshot()], &sim)?;
    println!("{}", args.out.display());
    Ok(())
}
