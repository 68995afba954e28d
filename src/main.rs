//! `towline`: the multi-call command line. Each subcommand parses its
//! arguments and calls into the crates; the work lives there.
//!
//! Exit codes: 0 success, 1 the command failed (the message says why),
//! 2 bad command-line usage.

use std::process::ExitCode;

use clap::{Parser, Subcommand};

mod bench;
mod cmd;
mod curves;
mod files;
mod picture;

/// Decentralized multi-robot cable towing: simulation, agents and training.
#[derive(Parser, Debug)]
#[command(name = "towline", version, about)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Run one episode end to end: a server, one agent process per robot, pictures and a replay.
    Demo(cmd::demo::DemoArgs),
    /// Serve episodes over gRPC (control, seat and training planes).
    Serve(towline_server::serve_cli::ServeArgs),
    /// Drive one robot seat of a served episode with a policy.
    Agent(towline_agent::agent_cli::AgentArgs),
    /// Re-run a replay file and check it reproduces exactly.
    Replay(cmd::replay::ReplayArgs),
    /// Draw a scenario's start state (or a trajectory) as SVG or PNG.
    Render(cmd::render::RenderArgs),
    /// Train the shared actor with MAPPO (one team size, resumable).
    Train(cmd::train::TrainArgs),
    /// Export a training run's actor as ONNX (deployment form).
    Export(cmd::train::ExportArgs),
    /// Draw a training run's curves (from its progress.csv) as PNG or SVG.
    Curves(cmd::train::CurvesArgs),
    /// Evaluate a policy on unseen random maps (the paper's Table I).
    Eval(cmd::eval::EvalArgs),
    /// Compare two evaluations paired on the same maps: B − A per team size with its 95 % interval.
    Compare(cmd::compare::CompareArgs),
    /// Ship a training run's actor: ONNX file, evaluation table and JSON card.
    Ship(cmd::ship::ShipArgs),
    /// Benchmarks of the hot paths.
    Bench(cmd::bench::BenchArgs),
    /// Success against network faults: real-time episodes, each agent behind its own faulty proxy.
    Robustness(cmd::robustness::RobustnessArgs),
    /// A fault-injecting TCP proxy in front of a server, one listener per seat.
    Chaos(cmd::chaos::ChaosArgs),
    /// Play a real-world config's robots and motion capture with the simulation, over zenoh.
    FakeRobots(cmd::fake_robots::FakeRobotsArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Command::Demo(args) => cmd::demo::run(args),
        Command::Serve(args) => towline_server::serve_cli::run(args).map_err(|e| anyhow::anyhow!(e)),
        Command::Agent(args) => towline_agent::agent_cli::run(args).map_err(|e| anyhow::anyhow!(e)),
        Command::Replay(args) => cmd::replay::run(args),
        Command::Render(args) => cmd::render::run(args),
        Command::Eval(args) => cmd::eval::run(args),
        Command::Compare(args) => cmd::compare::run(args),
        Command::Ship(args) => cmd::ship::run(args),
        Command::Train(args) => cmd::train::run(args),
        Command::Curves(args) => cmd::train::curves(args),
        Command::Export(args) => cmd::train::export(args),
        Command::Bench(args) => cmd::bench::run(args),
        Command::Robustness(args) => cmd::robustness::run(args),
        Command::Chaos(args) => cmd::chaos::run(args),
        Command::FakeRobots(args) => cmd::fake_robots::run(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("towline: error: {e:#}");
            ExitCode::from(1)
        }
    }
}
