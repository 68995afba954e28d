//! `towline-server`: the episode server alone (same as `towline serve`).

use clap::Parser;

/// The towline episode server.
#[derive(Parser, Debug)]
#[command(name = "towline-server", version, about)]
struct Cli {
    #[command(flatten)]
    serve: towline_server::serve_cli::ServeArgs,
}

fn main() -> std::process::ExitCode {
    match towline_server::serve_cli::run(Cli::parse().serve) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("towline-server: error: {e}");
            std::process::ExitCode::from(1)
        }
    }
}
