//! `towline chaos`: the fault-injecting proxy as a command, for faults
//! between agents started by hand (or on other machines) and a server.

use anyhow::{Context, Result};
use clap::Args;
use towline_chaos::{FaultPlan, Proxy};

/// Arguments of `towline chaos`.
#[derive(Args, Debug)]
pub struct ChaosArgs {
    /// The server to forward to, `host:port`.
    #[arg(long)]
    pub upstream: String,
    /// First listening address; with `--seats N` the next N−1 ports follow
    /// (port 0: each listener picks a free port).
    #[arg(long, default_value = "127.0.0.1:50061")]
    pub listen: std::net::SocketAddr,
    /// Listeners to open, one per seat (point each agent at its own).
    #[arg(long, default_value_t = 1)]
    pub seats: u16,
    /// One-way latency (ms).
    #[arg(long, default_value_t = 0.0)]
    pub latency: f64,
    /// Jitter on top of the latency (ms, uniform, order kept).
    #[arg(long, default_value_t = 0.0)]
    pub jitter: f64,
    /// Bandwidth each direction (bytes/s, 0 = unlimited).
    #[arg(long, default_value_t = 0)]
    pub bandwidth: u64,
    /// Scheduled faults, seconds after the proxy starts: `stall@5+2`,
    /// `blackhole@10+3`, `reset@4`. Repeat for more.
    #[arg(long = "fault", value_name = "KIND@FROM[+LENGTH]")]
    pub faults: Vec<String>,
}

/// Runs the proxies until Ctrl-C, then prints their counters.
pub fn run(args: ChaosArgs) -> Result<()> {
    let windows = args
        .faults
        .iter()
        .map(|f| FaultPlan::parse_window(f))
        .collect::<Result<Vec<_>, _>>()?;
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async {
        let mut proxies = Vec::new();
        for k in 0..args.seats {
            let mut listen = args.listen;
            if listen.port() != 0 {
                listen.set_port(listen.port() + k);
            }
            let plan = FaultPlan {
                latency_ms: args.latency,
                jitter_ms: args.jitter,
                bandwidth_bytes_per_s: args.bandwidth,
                windows: windows.clone(),
                seed: u64::from(k),
            };
            let p = Proxy::start(listen, args.upstream.clone(), plan)
                .await
                .with_context(|| format!("starting the proxy on {listen}"))?;
            println!("seat {k}: http://{} -> {}", p.local_addr(), args.upstream);
            proxies.push(p);
        }
        tokio::signal::ctrl_c().await?;
        for (k, p) in proxies.iter().enumerate() {
            println!("seat {k}: {:?}", p.stats());
        }
        anyhow::Ok(())
    })
}
