//! `towline agent` / `towline-agent`: one robot's process.

use std::time::Duration;

use clap::Args;

use crate::baseline::Baseline;
use crate::seat_client::{run_seat, SeatConfig};
use crate::shield::{ShieldConfig, Shielded};
use towline_core::policy::{ActionSampler, Policy};

/// Arguments of `towline agent`.
#[derive(Args, Debug, Clone)]
pub struct AgentArgs {
    /// Server URL.
    #[arg(long, default_value = "http://127.0.0.1:50051")]
    pub server: String,
    /// The seat credential (from CreateEpisode).
    #[arg(long, env = "TOWLINE_SEAT_TOKEN", hide_env_values = true)]
    pub seat: String,
    /// Policy: `baseline` (the non-learned controller) or an exported actor
    /// `FILE.onnx` (run by ONNX Runtime).
    #[arg(long, default_value = "baseline")]
    pub policy: String,
    /// Do not reconnect when the connection drops.
    #[arg(long)]
    pub no_reconnect: bool,
    /// Give up after this many seconds without a connection.
    #[arg(long, default_value_t = 10.0)]
    pub give_up_after: f32,
    /// PEM certificate authority to trust for an https:// server.
    #[arg(long)]
    pub tls_ca: Option<std::path::PathBuf>,
    /// Draw each command from the ONNX policy's Gaussian, as the paper
    /// executes its policy, with this seed (`towline eval --sample` passes
    /// each robot's); without it the command is the Gaussian's mean.
    #[arg(long)]
    pub sample_seed: Option<u64>,
    /// With `--sample-seed`, every std of the Gaussian times this before
    /// drawing (`towline eval --sample-temperature` passes its own).
    #[arg(long, default_value_t = 1.0)]
    pub sample_temperature: f32,
    /// Pass every command through the safety shield (`shield` module: the
    /// command scaled down or turned aside when it would close in on what
    /// the robot's own grids show), with its default settings.
    #[arg(long)]
    pub shield: bool,
}

/// Runs one agent until its episode ends. Prints how it ended.
pub fn run(args: AgentArgs) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let t = args.sample_temperature;
    if !ActionSampler::is_temperature(t) || (t != 1.0 && args.sample_seed.is_none()) {
        return Err(format!("--sample-temperature: {t} needs --sample-seed and a positive factor on the std").into());
    }
    let sampler = args.sample_seed.map(|s| ActionSampler::new(s).with_temperature(t));
    let mut policy: Box<dyn Policy> = match args.policy.as_str() {
        "baseline" if args.sample_seed.is_some() => {
            return Err("--sample-seed: the baseline controller is deterministic; it takes no seed".into())
        }
        "baseline" => Box::new(Baseline::default()),
        file if file.ends_with(".onnx") => Box::new(
            crate::onnx_policy::OnnxPolicy::load(std::path::Path::new(file))
                .map_err(|e| format!("--policy: {e}"))?
                .sampled(sampler),
        ),
        other => return Err(format!("--policy: unknown policy {other:?}; use baseline or FILE.onnx").into()),
    };
    if args.shield {
        policy = Box::new(Shielded::new(policy, ShieldConfig::default()));
    }
    if !args.give_up_after.is_finite() || args.give_up_after < 0.0 {
        return Err(format!("--give-up-after: {} is not a duration", args.give_up_after).into());
    }
    let tls_ca = match &args.tls_ca {
        Some(p) => Some(std::fs::read(p).map_err(|e| format!("--tls-ca {}: {e}", p.display()))?),
        None => None,
    };
    let config = SeatConfig {
        tls_ca,
        server: args.server,
        token: args.seat,
        reconnect: !args.no_reconnect,
        give_up_after: Duration::from_secs_f32(args.give_up_after),
    };
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    let outcome = rt.block_on(run_seat(&config, policy.as_mut()))?;
    let cause = towline_proto::v1::EndCause::try_from(outcome.end.cause)
        .map(|c| c.as_str_name())
        .unwrap_or("?");
    println!(
        "agent: episode ended ({cause}) after {} commands, {} connection(s)",
        outcome.steps, outcome.connections
    );
    Ok(())
}
