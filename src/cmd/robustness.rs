//! `towline robustness`: how decentralized control degrades when the network
//! misbehaves. Real-time episodes on unseen maps, one agent process per
//! robot, each agent behind its own fault-injecting proxy
//! (`towline-chaos`); success, collision and timeout rates and time to goal
//! against the fault level, as a table, JSON and a picture.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::Args;
use serde::Serialize;
use towline_chaos::{FaultPlan, Proxy};
use towline_server::host::hosted::{ClockMode, EpisodeOptions, HostEnd};
use towline_server::host::registry::Host;
use towline_server::world::scenario::Scenario;
use towline_server::world::{EndCause, EpisodeConfig};
use towline_trainer::eval;

use super::embedded::{run_with_agents, Embedded};
use crate::curves::{self, Panel};

/// Arguments of `towline robustness`.
#[derive(Args, Debug)]
pub struct RobustnessArgs {
    /// Policy every agent runs: `baseline` or an ONNX file.
    #[arg(long, default_value = "baseline")]
    pub policy: String,
    /// Team size.
    #[arg(long, default_value_t = 4)]
    pub robots: usize,
    /// Unseen maps per fault level (seeds from 2^40, never used in training).
    #[arg(long, default_value_t = 20)]
    pub maps: usize,
    /// Scenario name or file.
    #[arg(long, default_value = "random")]
    pub scenario: String,
    /// One-way latency per seat (ms); a list sweeps it.
    #[arg(long, value_delimiter = ',', default_value = "0,50,100,200,400")]
    pub latency: Vec<f64>,
    /// Jitter on top of the latency (ms, uniform); a list sweeps it.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub jitter: Vec<f64>,
    /// Bandwidth per seat and direction (bytes/s, 0 = unlimited); a list sweeps it.
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub bandwidth: Vec<u64>,
    /// Scheduled faults on every seat, seconds after its agent connects:
    /// `stall@5+2`, `blackhole@10+3`, `reset@4`.
    #[arg(long = "fault", value_name = "KIND@FROM[+LENGTH]")]
    pub faults: Vec<String>,
    /// Cap on each episode's length (s); default the world's T_max = 8·d + 20.
    #[arg(long)]
    pub time_limit: Option<f32>,
    /// Episodes run at once.
    #[arg(long, default_value_t = 4)]
    pub parallel: usize,
    /// Folder for robustness.{md,json,png}.
    #[arg(long, default_value = "out/robustness")]
    pub out: PathBuf,
}

/// One fault level's results.
#[derive(Clone, Debug, Serialize)]
pub struct LevelResult {
    /// The swept value (ms or bytes/s).
    pub level: f64,
    /// Episodes run.
    pub episodes: usize,
    /// Fraction that reached the goal.
    pub success_rate: f64,
    /// Fraction that ended in a collision.
    pub collision_rate: f64,
    /// Fraction that timed out.
    pub timeout_rate: f64,
    /// Mean time to goal over the successes (s); NaN when none.
    pub time_to_goal_s: f64,
    /// Its standard deviation (s).
    pub time_to_goal_sd: f64,
}

/// How one episode ended.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Outcome {
    success: bool,
    collision: bool,
    timeout: bool,
    duration: f32,
}

/// The swept axis and its levels, with every level's fault plan.
fn levels(args: &RobustnessArgs) -> Result<(&'static str, Vec<(f64, FaultPlan)>)> {
    let windows = args
        .faults
        .iter()
        .map(|f| FaultPlan::parse_window(f))
        .collect::<Result<Vec<_>, _>>()?;
    let swept = [args.latency.len(), args.jitter.len(), args.bandwidth.len()]
        .iter()
        .filter(|&&n| n > 1)
        .count();
    if swept > 1 {
        bail!("sweep one of --latency, --jitter, --bandwidth at a time (the others take one value)");
    }
    if args.latency.is_empty() || args.jitter.is_empty() || args.bandwidth.is_empty() {
        bail!("--latency, --jitter and --bandwidth need at least one value");
    }
    let plan = |latency_ms: f64, jitter_ms: f64, bandwidth: u64| -> Result<FaultPlan> {
        let p = FaultPlan {
            latency_ms,
            jitter_ms,
            bandwidth_bytes_per_s: bandwidth,
            windows: windows.clone(),
            seed: 0,
        };
        p.validate()?;
        Ok(p)
    };
    let (lat, jit, bw) = (args.latency[0], args.jitter[0], args.bandwidth[0]);
    Ok(if args.jitter.len() > 1 {
        let l = args
            .jitter
            .iter()
            .map(|&j| Ok((j, plan(lat, j, bw)?)))
            .collect::<Result<_>>()?;
        ("jitter (ms)", l)
    } else if args.bandwidth.len() > 1 {
        let l = args
            .bandwidth
            .iter()
            .map(|&b| Ok((b as f64, plan(lat, jit, b)?)))
            .collect::<Result<_>>()?;
        ("bandwidth (bytes/s)", l)
    } else {
        let l = args
            .latency
            .iter()
            .map(|&l| Ok((l, plan(l, jit, bw)?)))
            .collect::<Result<_>>()?;
        ("latency (ms)", l)
    })
}

/// Runs the sweep.
pub fn run(args: RobustnessArgs) -> Result<()> {
    let (axis, levels) = levels(&args)?;
    let scenario = Scenario::resolve(&args.scenario)?;
    if args.maps == 0 || args.parallel == 0 {
        bail!("--maps and --parallel must be at least 1");
    }
    let exe = std::env::current_exe().context("finding this program")?;
    std::fs::create_dir_all(&args.out).with_context(|| format!("creating {}", args.out.display()))?;
    let rt = tokio::runtime::Runtime::new()?;
    let results = rt.block_on(async {
        let server = Embedded::start(None).await?;
        let (host, addr) = (server.host.clone(), server.addr);
        let total = levels.len() * args.maps;
        let bar = indicatif::ProgressBar::new(total as u64).with_style(
            indicatif::ProgressStyle::with_template("{bar:30} {pos}/{len} episodes  {msg}  eta {eta}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        let gate = Arc::new(tokio::sync::Semaphore::new(args.parallel));
        let mut jobs = tokio::task::JoinSet::new();
        for (li, (_, plan)) in levels.iter().enumerate() {
            for k in 0..args.maps {
                let mut config = eval::MapSet::new(&scenario, args.robots).config(k);
                if let Some(t) = args.time_limit {
                    config.sim.timeout_per_metre = 0.0;
                    config.sim.timeout_offset = t;
                }
                let (host, plan, exe, policy, gate) = (
                    host.clone(),
                    plan.clone(),
                    exe.clone(),
                    args.policy.clone(),
                    gate.clone(),
                );
                jobs.spawn(async move {
                    let _permit = gate.acquire_owned().await;
                    (li, run_episode(&host, addr, &exe, &policy, config, plan).await)
                });
            }
        }
        let mut outcomes: Vec<Vec<Outcome>> = vec![Vec::new(); levels.len()];
        while let Some(done) = jobs.join_next().await {
            let (li, outcome) = done.context("an episode task failed")?;
            outcomes[li].push(outcome?);
            bar.inc(1);
            let ok = outcomes.iter().flatten().filter(|o| o.success).count();
            bar.set_message(format!("{ok} reached the goal"));
        }
        bar.finish_and_clear();
        server.stop().await;
        anyhow::Ok(outcomes)
    })?;
    let table: Vec<LevelResult> = levels
        .iter()
        .zip(&results)
        .map(|((level, _), o)| summarize(*level, o))
        .collect();
    report(&args, axis, &table)
}

/// One real-time episode with every seat behind its own proxy.
async fn run_episode(
    host: &Arc<Host>,
    server: SocketAddr,
    exe: &std::path::Path,
    policy: &str,
    config: EpisodeConfig,
    plan: FaultPlan,
) -> Result<Outcome> {
    let options = EpisodeOptions {
        clock: ClockMode::RealTime,
        ..EpisodeOptions::default()
    };
    let h = host.clone();
    let created = tokio::task::spawn_blocking(move || h.create_episode(config, options, false)).await??;
    let mut proxies = Vec::new();
    for (robot, _) in &created.seats {
        let seat_plan = FaultPlan {
            seed: plan.seed ^ u64::from(robot.0),
            ..plan.clone()
        };
        proxies.push(Proxy::start("127.0.0.1:0".parse()?, server.to_string(), seat_plan).await?);
    }
    let urls: Vec<String> = proxies.iter().map(|p| format!("http://{}", p.local_addr())).collect();
    let info = run_with_agents(host, &created, &urls, exe, policy, None, false).await?;
    drop(proxies);
    let cause = match &info.end {
        Some(HostEnd::Episode(c)) => Some(*c),
        _ => None,
    };
    Ok(Outcome {
        success: info.metrics.success,
        collision: matches!(cause, Some(EndCause::Collision { .. })),
        timeout: matches!(cause, Some(EndCause::Timeout)) || cause.is_none(),
        duration: info.metrics.duration,
    })
}

fn summarize(level: f64, o: &[Outcome]) -> LevelResult {
    let n = o.len().max(1) as f64;
    let rate = |f: fn(&Outcome) -> bool| o.iter().filter(|x| f(x)).count() as f64 / n;
    let times: Vec<f64> = o.iter().filter(|x| x.success).map(|x| f64::from(x.duration)).collect();
    let mean = times.iter().sum::<f64>() / times.len() as f64;
    let sd = (times.iter().map(|t| (t - mean).powi(2)).sum::<f64>() / times.len() as f64).sqrt();
    LevelResult {
        level,
        episodes: o.len(),
        success_rate: rate(|x| x.success),
        collision_rate: rate(|x| x.collision),
        timeout_rate: rate(|x| x.timeout),
        time_to_goal_s: mean,
        time_to_goal_sd: sd,
    }
}

/// The table as markdown.
fn markdown(args: &RobustnessArgs, axis: &str, table: &[LevelResult]) -> String {
    let mut s = format!(
        "Robustness of `{}` with {} robots on {} unseen `{}` maps per level{}\n\n| {axis} | episodes | success | collision | timeout | time to goal (s) |\n|---|---|---|---|---|---|\n",
        args.policy,
        args.robots,
        args.maps,
        args.scenario,
        if args.faults.is_empty() {
            String::new()
        } else {
            format!(", faults {}", args.faults.join(" "))
        }
    );
    for r in table {
        s += &format!(
            "| {} | {} | {:.1} % | {:.1} % | {:.1} % | {} |\n",
            r.level,
            r.episodes,
            100.0 * r.success_rate,
            100.0 * r.collision_rate,
            100.0 * r.timeout_rate,
            if r.time_to_goal_s.is_finite() {
                format!("{:.1} ± {:.1}", r.time_to_goal_s, r.time_to_goal_sd)
            } else {
                "–".into()
            }
        );
    }
    s
}

fn report(args: &RobustnessArgs, axis: &str, table: &[LevelResult]) -> Result<()> {
    let md = markdown(args, axis, table);
    print!("{md}");
    crate::files::write_atomic(&args.out.join("robustness.md"), md.as_bytes())?;
    crate::files::write_atomic(
        &args.out.join("robustness.json"),
        serde_json::to_string_pretty(
            &serde_json::json!({ "axis": axis, "policy": args.policy, "robots": args.robots, "levels": table }),
        )?
        .as_bytes(),
    )?;
    let line = |f: fn(&LevelResult) -> f64| table.iter().map(|r| (r.level, f(r))).collect::<Vec<_>>();
    let panels = [
        Panel {
            title: "success and collision rate".into(),
            series: vec![
                ("success".into(), line(|r| r.success_rate)),
                ("collision".into(), line(|r| r.collision_rate)),
                ("timeout".into(), line(|r| r.timeout_rate)),
            ],
        },
        Panel {
            title: "time to goal (s, successes)".into(),
            series: vec![(String::new(), line(|r| r.time_to_goal_s))],
        },
    ];
    let png = args.out.join("robustness.png");
    curves::write_panels(&png, axis, &panels)?;
    println!("\nwritten: {}, robustness.md, robustness.json", png.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Cli {
        #[command(flatten)]
        args: RobustnessArgs,
    }

    fn parse(extra: &[&str]) -> RobustnessArgs {
        Cli::parse_from(std::iter::once("robustness").chain(extra.iter().copied())).args
    }

    #[test]
    fn one_axis_is_swept_and_faults_reach_every_level() {
        let (axis, l) = levels(&parse(&["--fault", "stall@5+2"])).unwrap();
        assert_eq!(axis, "latency (ms)");
        assert_eq!(
            l.iter().map(|(v, _)| *v).collect::<Vec<_>>(),
            vec![0.0, 50.0, 100.0, 200.0, 400.0]
        );
        assert!(l.iter().all(|(_, p)| p.windows.len() == 1));
        let (axis, l) = levels(&parse(&["--latency", "100", "--jitter", "0,10,50"])).unwrap();
        assert_eq!(
            (axis, l.len(), l[2].1.latency_ms, l[2].1.jitter_ms),
            ("jitter (ms)", 3, 100.0, 50.0)
        );
        let e = levels(&parse(&["--jitter", "0,10"])).unwrap_err().to_string();
        assert!(e.contains("sweep one of"), "{e}");
        let e = levels(&parse(&["--latency", "0", "--fault", "melt@1"]))
            .unwrap_err()
            .to_string();
        assert!(e.contains("unknown fault 'melt'"), "{e}");
    }

    #[test]
    fn rates_and_times_summarize_outcomes() {
        let o = |success, collision, duration| Outcome {
            success,
            collision,
            timeout: !success && !collision,
            duration,
        };
        let r = summarize(
            50.0,
            &[
                o(true, false, 10.0),
                o(true, false, 20.0),
                o(false, true, 3.0),
                o(false, false, 40.0),
            ],
        );
        assert_eq!((r.success_rate, r.collision_rate, r.timeout_rate), (0.5, 0.25, 0.25));
        assert_eq!((r.time_to_goal_s, r.time_to_goal_sd), (15.0, 5.0));
    }
}
