//! `towline bench`: the hot paths' figures, as a table or JSON.

use anyhow::Result;
use clap::{Args, Subcommand};

/// Arguments of `towline bench`.
#[derive(Args, Debug)]
pub struct BenchArgs {
    #[command(subcommand)]
    pub which: BenchKind,
}

/// Which benchmark.
#[derive(Subcommand, Debug)]
pub enum BenchKind {
    /// World stepping, observations, map generation and batched stepping.
    World {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Stepping time per team size (s).
        #[arg(long, default_value_t = 2.0)]
        seconds: f64,
    },
}

/// Runs a benchmark.
pub fn run(args: BenchArgs) -> Result<()> {
    match args.which {
        BenchKind::World { json, seconds } => {
            let b = towline_server::bench::world(seconds)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&b)?);
                return Ok(());
            }
            println!("| robots | control steps/s | agent-steps/s | physics µs/step | observations µs/step |");
            println!("|---|---|---|---|---|");
            for r in &b.stepping {
                println!(
                    "| {} | {:.0} | {:.0} | {:.1} | {:.1} |",
                    r.robots, r.control_steps_per_s, r.agent_steps_per_s, r.physics_us, r.observe_us
                );
            }
            println!("\n| robots | map generation median ms | p99 ms |\n|---|---|---|");
            for m in &b.maps {
                println!("| {} | {:.3} | {:.3} |", m.robots, m.median_ms, m.p99_ms);
            }
            let t = &b.batched;
            println!(
                "\nbatched {} episodes x {} robots: 1 thread {:.0} agent-steps/s, 2 threads {:.0} agent-steps/s ({:.2}x)",
                t.episodes, t.robots, t.one_thread, t.two_threads, t.speedup
            );
            Ok(())
        }
    }
}
