//! One module per subcommand: its arguments (whose doc comments are the
//! `--help`) and a `run` that calls into the libraries.

pub mod bench;
pub mod centralized_seats;
pub mod chaos;
pub mod compare;
pub mod demo;
pub mod embedded;
pub mod eval;
pub mod fake_robots;
pub mod render;
pub mod replay;
pub mod robustness;
pub mod ship;
pub mod train;

use std::path::PathBuf;
use std::process::{Child, Stdio};
use std::time::Duration;

use anyhow::{Context, Result};
use clap::Args;
use towline_server::world::params::RandomizationParams;
use towline_server::world::scenario::Scenario;
use towline_server::world::EpisodeConfig;

/// The shipped policy's actor in this checkout (`towline ship` wrote it;
/// its card says how it was trained and scored; the path is fixed at build
/// time, so the demo finds it from any directory): what the demo runs by
/// default, behind the safety shield.
pub const SHIPPED_POLICY: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/models/stage4-policy/actor.onnx");

/// What selects one episode: shared by the commands that run or draw one.
#[derive(Args, Debug)]
pub struct EpisodeArgs {
    /// Scenario name (random, l-turn, narrow-gap, u-turn) or a scenario file.
    #[arg(long, default_value = "narrow-gap")]
    pub scenario: String,
    /// Team size.
    #[arg(long, default_value_t = 4)]
    pub robots: usize,
    /// Episode seed (the demo's default shows the shipped policy, and the
    /// baseline, succeeding; see the README for success rates over seeds).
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

/// `--sample` with the baseline controller is a CLI error naming the flag:
/// the baseline is deterministic, there is no Gaussian to draw from.
pub fn check_sample(sample: bool, policy: &str) -> anyhow::Result<()> {
    if sample && policy == "baseline" {
        anyhow::bail!("--sample: the baseline controller is deterministic; --sample is for a learned policy");
    }
    Ok(())
}

/// How an agent draws its commands from the policy's Gaussian
/// (`towline agent --sample-seed` and `--sample-temperature`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Sampling {
    /// The seed of its draws.
    pub seed: u64,
    /// The factor on every std (1: the policy's own distribution).
    pub temperature: f32,
}

/// Spawns `towline agent` (this same binary) for one seat, its token in the
/// environment rather than on the command line; with `sampling` it draws
/// its commands from the policy's Gaussian; with `shield` its commands pass
/// the safety shield; `quiet` drops its stderr.
pub fn spawn_agent(
    exe: &std::path::Path,
    url: &str,
    token: &str,
    policy: &str,
    sampling: Option<Sampling>,
    shield: bool,
    quiet: bool,
) -> Result<Child> {
    let mut command = std::process::Command::new(exe);
    command.args(["agent", "--server", url, "--policy", policy]);
    if let Some(s) = sampling {
        command.args(["--sample-seed", &s.seed.to_string()]);
        command.args(["--sample-temperature", &s.temperature.to_string()]);
    }
    if shield {
        command.arg("--shield");
    }
    command
        .env("TOWLINE_SEAT_TOKEN", token)
        .stdout(Stdio::null())
        .stderr(if quiet { Stdio::null() } else { Stdio::inherit() })
        .spawn()
        .context("spawning an agent process")
}

/// Waits for `child` up to `limit`, then kills it. The exit status, if any.
pub fn wait_child(child: &mut Child, limit: Duration) -> Option<std::process::ExitStatus> {
    let deadline = std::time::Instant::now() + limit;
    loop {
        match child.try_wait() {
            Ok(Some(s)) => return Some(s),
            Ok(None) if std::time::Instant::now() < deadline => std::thread::sleep(Duration::from_millis(20)),
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return None;
            }
        }
    }
}
