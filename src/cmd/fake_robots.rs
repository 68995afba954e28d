//! `towline fake-robots`: the robots and the motion capture of a real-world
//! config, played by the simulation over zenoh.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::Result;
use clap::Args;
use towline_server::mocap::config::{RealConfig, ZenohConfig};

/// Arguments of `towline fake-robots`.
#[derive(Args, Debug)]
pub struct FakeRobotsArgs {
    /// The real-world configuration the server uses.
    #[arg(long)]
    pub config: PathBuf,
    /// Pose latency (ms), overriding the config's `fake.latency_ms`.
    #[arg(long)]
    pub latency_ms: Option<f32>,
    /// Position noise (m, std), overriding `fake.noise_m`.
    #[arg(long)]
    pub noise: Option<f32>,
    /// Mocap rate (Hz), overriding `fake.mocap_rate_hz`.
    #[arg(long)]
    pub rate: Option<f32>,
    /// Zenoh endpoints to connect to (default: the server's listen endpoints).
    #[arg(long, value_delimiter = ',')]
    pub connect: Vec<String>,
}

/// Runs until Ctrl-C / SIGTERM, then prints the counters.
pub fn run(args: FakeRobotsArgs) -> Result<()> {
    let mut config = RealConfig::load(&args.config)?;
    if let Some(v) = args.latency_ms {
        config.fake.latency_ms = v;
    }
    if let Some(v) = args.noise {
        config.fake.noise_m = v;
    }
    if let Some(v) = args.rate {
        config.fake.mocap_rate_hz = v;
    }
    if !args.connect.is_empty() {
        config.fake.zenoh = Some(ZenohConfig {
            connect: args.connect.clone(),
            ..ZenohConfig::default()
        });
    }
    // Re-check the overrides like the file.
    let config = RealConfig::parse(&serde_json::to_string(&config)?, &args.config.display().to_string())?;
    println!(
        "fake robots: {} robots and the load of {} over zenoh, poses at {} Hz (+{} ms, noise {} m)",
        config.robots.len(),
        config.scenario,
        config.fake.mocap_rate_hz,
        config.fake.latency_ms,
        config.fake.noise_m
    );
    let rt = tokio::runtime::Runtime::new()?;
    let stats = rt
        .block_on(towline_server::mocap::fake::run(
            Arc::new(config),
            towline_server::serve_cli::shutdown_signal(),
        ))
        .map_err(|e| anyhow::anyhow!(e))?;
    println!(
        "fake robots stopped: {} commands ({} undecodable), {} poses published",
        stats.commands, stats.bad_commands, stats.poses
    );
    Ok(())
}
