//! `towline render`: a scenario's start state as a picture.

use std::path::PathBuf;

use anyhow::Result;
use clap::Args;
use towline_server::world::Episode;

use crate::picture;

/// Arguments of `towline render`.
#[derive(Args, Debug)]
pub struct RenderArgs {
    #[command(flatten)]
    pub episode: super::EpisodeArgs,
    /// Draw a recorded episode from its replay file instead (overlaid
    /// snapshots, later ones fainter).
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Output file, .svg or .png.
    #[arg(long, default_value = "out/scene.svg")]
    pub out: PathBuf,
}

/// Renders the start state: walls, obstacles, load, robots, cables (taut dark,
/// slack grey), the A* path, the local goal and the goal.
pub fn run(args: RenderArgs) -> Result<()> {
    if let Some(path) = &args.replay {
        let rec = towline_server::host::replay::read(path)?;
        let episode = Episode::new(rec.header.config.clone())?;
        let mut frames = vec![rec.header.start.clone()];
        frames.extend(rec.ticks.iter().map(|t| t.state.clone()));
        let sim = &episode.config().sim;
        picture::write_trajectory(&args.out, episode.map(), &frames, sim)?;
        println!("{}", args.out.display());
        return Ok(());
    }
    let config = args.episode.config()?;
    let sim = config.sim.clone();
    let episode = Episode::new(config)?;
    picture::write_trajectory(&args.out, episode.map(), &[episode.snapshot()], &sim)?;
    println!("{}", args.out.display());
    Ok(())
}
