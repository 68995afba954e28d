//! `towline-agent`: one robot's process (same as `towline agent`).

use clap::Parser;

/// One towline agent: drives one robot seat.
#[derive(Parser, Debug)]
#[command(name = "towline-agent", version, about)]
struct Cli {
    #[command(flatten)]
    agent: towline_agent::agent_cli::AgentArgs,
}

fn main() -> std::process::ExitCode {
    match towline_agent::agent_cli::run(Cli::parse().agent) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("towline-agent: error: {e}");
            std::process::ExitCode::from(1)
        }
    }
}
