//! `towline demo`: one episode, end to end, on embedded defaults.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use towline_agent::baseline::Baseline;
use towline_agent::rollout::run_episode;
use towline_server::world::episode::Snapshot;
use towline_server::world::SimEpisode;

use crate::picture;

/// Arguments of `towline demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    #[command(flatten)]
    pub episode: super::EpisodeArgs,
    /// Folder for the pictures.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Also write robot 0's three ego grids at the start as a picture.
    #[arg(long)]
    pub grids: bool,
}

/// Runs the demo.
pub fn run(args: DemoArgs) -> Result<()> {
    let config = args.episode.config()?;
    let sim = config.sim.clone();
    let mut episode = SimEpisode::new(config).context("creating the episode")?;
    println!(
        "towline demo: scenario {}, {} robots, seed {}; baseline controller, in-process",
        args.episode.scenario, args.episode.robots, args.episode.seed
    );
    if args.grids {
        let path = args.out.join("grids.png");
        picture::write_grids(&path, &episode.observations()[0])?;
        println!(
            "ego grids of robot 0 (load | obstacles | teammates): {}",
            path.display()
        );
    }
    let mut frames: Vec<Snapshot> = Vec::new();
    let metrics = run_episode(&mut episode, &|| Box::new(Baseline::default()), |e| {
        frames.push(e.snapshot())
    })?;
    let end = metrics.end.map(|e| format!("{e:?}")).unwrap_or_default();
    println!(
        "outcome: {} ({end})",
        if metrics.success { "success" } else { "failure" }
    );
    println!(
        "duration {:.1} s, {} steps, average load speed {:.3} m/s, heading cosine similarity {:.3}",
        metrics.duration, metrics.steps, metrics.avg_load_speed, metrics.heading_cosine
    );
    let picked = picture::pick_frames(&frames, 8);
    for name in ["trajectory.svg", "trajectory.png"] {
        let path = args.out.join(name);
        picture::write_trajectory(&path, episode.map(), &picked, &sim)?;
        println!(
            "trajectory (overlaid snapshots, later ones fainter): {}",
            path.display()
        );
    }
    Ok(())
}
