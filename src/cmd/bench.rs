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
    /// Seat round trip, real-time capacity and training-plane throughput.
    Service {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Seconds per real-time load step.
        #[arg(long, default_value_t = 5.0)]
        seconds: f32,
        /// Episode counts to try for the real-time capacity, in order.
        #[arg(long, value_delimiter = ',', default_value = "25,50,100,150,200")]
        episodes: Vec<usize>,
    },
    /// A bounded soak: N real-time 4-robot episodes for some minutes.
    Soak {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Episodes kept running at once.
        #[arg(long, default_value_t = 25)]
        episodes: usize,
        /// Minutes to run.
        #[arg(long, default_value_t = 10.0)]
        minutes: f32,
        /// Folder for soak.json and soak.png (resident memory over time).
        #[arg(long, default_value = "out/bench")]
        out: std::path::PathBuf,
    },
    /// The real path on loopback: mocap pose in → observation → command published over zenoh.
    Real {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Real-world config (its first robot is used).
        #[arg(long, default_value = "configs/real-narrow-gap.json")]
        config: std::path::PathBuf,
        /// Rounds to measure.
        #[arg(long, default_value_t = 500)]
        rounds: usize,
    },
    /// ONNX actor inference time against team size 1–12 (the paper's Fig. 11).
    Inference {
        /// The exported actor.
        #[arg(long, default_value = "models/stage4-policy/actor.onnx")]
        policy: std::path::PathBuf,
        /// Repetitions per team size.
        #[arg(long, default_value_t = 200)]
        reps: usize,
        /// Folder for inference.{md,json,png}.
        #[arg(long, default_value = "out/bench")]
        out: std::path::PathBuf,
    },
    /// The web viewer's cost: real-time episodes with and without a watcher
    /// each (one browser's worth: the frame stream and the listing).
    Viewer {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Real-time 4-robot episodes, one watcher each in the watched phases.
        #[arg(long, default_value_t = 50)]
        episodes: usize,
        /// Seconds per phase.
        #[arg(long, default_value_t = 5.0)]
        seconds: f32,
        /// Pairs of phases (unwatched, watched), alternating.
        #[arg(long, default_value_t = 3)]
        rounds: usize,
    },
    /// The learner: agent-sample-epochs/s of PPO updates (actor and critic:
    /// forward, backward, Adam) on the curriculum's update shapes, and the
    /// whole cycle's agent-steps/s.
    Learner {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Hyper-parameters (the shipped recipe by default: its envs, rollout
        /// length, epochs and minibatches).
        #[arg(long, default_value = "training/paper-config.json")]
        config: std::path::PathBuf,
        /// Team sizes (stage 1, stage 4, twelve robots).
        #[arg(long, value_delimiter = ',', default_value = "1,4,12")]
        robots: Vec<usize>,
        /// Learner thread counts.
        #[arg(long, value_delimiter = ',', default_value = "1,2")]
        threads: Vec<usize>,
        /// Updates per shape and thread count (the median is reported).
        #[arg(long, default_value_t = 3)]
        updates: usize,
    },
    /// Planning time per replanning step against team size: the centralized
    /// MPPI planner at each sample budget against the learned actor's
    /// per-robot inference (the paper's Fig. 11 comparison).
    Centralized {
        /// Print JSON instead of a table.
        #[arg(long)]
        json: bool,
        /// Planner config (fields of MppiConfig; defaults otherwise); its
        /// `samples` and `horizon` are replaced by each of --budgets.
        #[arg(long)]
        config: Option<std::path::PathBuf>,
        /// Sample budgets to measure, SAMPLESxHORIZON each, one curve each.
        #[arg(long, value_delimiter = ',', default_value = "16x15,64x15,256x15,16x30")]
        budgets: Vec<crate::bench::planning_time::Budget>,
        /// Team sizes.
        #[arg(long, value_delimiter = ',', default_value = "1,2,4,6,8,12")]
        robots: Vec<usize>,
        /// Replanning steps measured per team size (the median is reported).
        #[arg(long, default_value_t = 10)]
        steps: usize,
        /// Scenario of the episodes (the paper's Fig. 11 and 12 use the U-turn).
        #[arg(long, default_value = "u-turn")]
        scenario: String,
        /// The exported actor whose per-robot inference is the other curve.
        #[arg(long, default_value = "models/stage4-policy/actor.onnx")]
        policy: std::path::PathBuf,
        /// Folder for planning-time.{md,json,png}.
        #[arg(long, default_value = "out/bench")]
        out: std::path::PathBuf,
    },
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
        BenchKind::Service {
            json,
            seconds,
            episodes,
        } => {
            let b = crate::bench::service::run(seconds, &episodes).map_err(|e| anyhow::anyhow!(e))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&b)?);
                return Ok(());
            }
            println!(
                "seat round trip (command sent -> next observation, lockstep, 1 robot): p50 {:.0} µs, p99 {:.0} µs",
                b.seat_rtt_p50_us, b.seat_rtt_p99_us
            );
            println!(
                "\n| real-time 4-robot episodes at 10 Hz | p99 tick lateness ms | max ms | machine p99 ms |\n|---|---|---|---|"
            );
            for r in &b.realtime {
                println!(
                    "| {} | {:.2} | {:.2} | {:.2} |",
                    r.episodes, r.p99_ms, r.max_ms, r.machine_p99_ms
                );
            }
            println!(
                "capacity with p99 lateness < machine p99 + 10 ms: {} episodes",
                b.realtime_capacity
            );
            println!(
                "\ntraining plane, 64 episodes x 4 robots: {:.0} agent-steps/s over gRPC, {:.0} in-process ({:.0} %)",
                b.training_grpc,
                b.training_in_process,
                100.0 * b.training_ratio
            );
            Ok(())
        }
        BenchKind::Soak {
            json,
            episodes,
            minutes,
            out,
        } => {
            let bar = indicatif::ProgressBar::new(1000).with_style(
                indicatif::ProgressStyle::with_template("soak [{bar:30}] {percent} %  eta {eta}")
                    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
            );
            let r = crate::bench::service::soak(episodes, minutes, |f| bar.set_position((f * 1000.0) as u64))
                .map_err(|e| anyhow::anyhow!(e))?;
            bar.finish_and_clear();
            std::fs::create_dir_all(&out)?;
            crate::files::write_atomic(&out.join("soak.json"), serde_json::to_string_pretty(&r)?.as_bytes())?;
            let png = out.join("soak.png");
            let panels = [crate::curves::Panel {
                title: format!("resident memory (MiB), {} real-time episodes", r.episodes),
                series: vec![(
                    "RSS".into(),
                    r.memory.iter().map(|m| (f64::from(m.minute), m.rss_mib)).collect(),
                )],
            }];
            crate::curves::write_panels(&png, "minutes", &panels)?;
            eprintln!("written: {}, soak.json", png.display());
            if json {
                println!("{}", serde_json::to_string_pretty(&r)?);
                return Ok(());
            }
            println!(
                "soak: {} real-time 4-robot episodes at once for {} min ({} episodes in all, {} ticks)",
                r.episodes, r.minutes, r.episodes_run, r.ticks
            );
            println!(
                "tick lateness p99 {:.1} ms, max {:.1} ms, {} ticks over the 100 ms budget (machine p99 {:.1} ms)",
                r.p99_ms, r.max_ms, r.ticks_over_budget, r.machine_p99_ms
            );
            println!(
                "machine: worst stall {:.1} ms, {} of its 1 ms deadlines over the budget; ticks over the budget outside machine stalls: {}",
                r.machine_max_ms, r.machine_deadlines_over_budget, r.ticks_over_budget_outside_machine_stalls
            );
            println!(
                "memory: {:.1} MiB after warm-up, {:.1} MiB half-way, {:.1} MiB at the end; runtime tasks {} before, {} after closing",
                r.rss_start_mib, r.rss_half_mib, r.rss_end_mib, r.tasks_before, r.tasks_after
            );
            Ok(())
        }
        BenchKind::Real { json, config, rounds } => {
            let config = towline_server::mocap::config::RealConfig::load(&config)?;
            let port = std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port();
            let b = crate::bench::mocap::run(config, rounds, port).map_err(|e| anyhow::anyhow!(e))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&b)?);
                return Ok(());
            }
            println!("real path on loopback, {} rounds (lockstep, 1 robot):", b.rounds);
            println!("| stage | p50 µs | p99 µs |\n|---|---|---|");
            println!(
                "| mocap pose published -> observation at the seat | {:.0} | {:.0} |",
                b.pose_to_observation_p50_us, b.pose_to_observation_p99_us
            );
            println!(
                "| command sent -> Twist received on cmd_vel | {:.0} | {:.0} |",
                b.command_to_twist_p50_us, b.command_to_twist_p99_us
            );
            println!(
                "| pose published -> Twist received (whole loop) | {:.0} | {:.0} |",
                b.pose_to_twist_p50_us, b.pose_to_twist_p99_us
            );
            Ok(())
        }
        BenchKind::Inference { policy, reps, out } => {
            let sizes: Vec<usize> = (1..=12).collect();
            let rows = crate::bench::inference::run(&policy, &sizes, reps).map_err(|e| anyhow::anyhow!(e))?;
            let mut md = format!(
                "ONNX Runtime inference of {} (1 thread, median of {reps})\n\n| robots | per robot, batch 1 (µs) | team step, slowest robot (µs) | whole team as one batch (µs) | safety shield, per robot (µs) |\n|---|---|---|---|---|\n",
                policy.display()
            );
            for r in &rows {
                md += &format!(
                    "| {} | {:.0} | {:.0} | {:.0} | {:.1} |\n",
                    r.robots, r.per_robot_us, r.team_step_us, r.batched_us, r.shield_us
                );
            }
            print!("{md}");
            std::fs::create_dir_all(&out)?;
            std::fs::write(out.join("inference.md"), &md)?;
            std::fs::write(out.join("inference.json"), serde_json::to_string_pretty(&rows)?)?;
            let line = |f: fn(&crate::bench::inference::InferenceRow) -> f64| {
                rows.iter().map(|r| (r.robots as f64, f(r))).collect::<Vec<_>>()
            };
            let panels = [crate::curves::Panel {
                title: "inference time (µs)".into(),
                series: vec![
                    ("per robot (decentralized, batch 1)".into(), line(|r| r.per_robot_us)),
                    ("team step (slowest robot)".into(), line(|r| r.team_step_us)),
                    ("whole team, one batch".into(), line(|r| r.batched_us)),
                    ("safety shield, per robot".into(), line(|r| r.shield_us)),
                ],
            }];
            let png = out.join("inference.png");
            crate::curves::write_panels(&png, "robots", &panels)?;
            println!("written: {}, inference.md, inference.json", png.display());
            Ok(())
        }
        BenchKind::Learner {
            json,
            config,
            robots,
            threads,
            updates,
        } => {
            if updates == 0 {
                anyhow::bail!("--updates: must be at least 1");
            }
            // The process settings `towline train` runs the learner with.
            crate::cmd::train::learner_process();
            let text =
                std::fs::read_to_string(&config).map_err(|e| anyhow::anyhow!("--config {}: {e}", config.display()))?;
            let base: towline_trainer::config::PpoConfig =
                serde_json::from_str(&text).map_err(|e| anyhow::anyhow!("--config {}: {e}", config.display()))?;
            let bar = indicatif::ProgressBar::new(robots.len() as u64 * threads.len() as u64 * updates as u64)
                .with_style(
                    indicatif::ProgressStyle::with_template("learner [{bar:30}] {pos}/{len} updates  eta {eta}")
                        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
                );
            let rows = crate::bench::learner::run(&base, &robots, &threads, updates, |done, _| {
                bar.set_position(done as u64)
            })?;
            bar.finish_and_clear();
            if json {
                println!("{}", serde_json::to_string_pretty(&rows)?);
                return Ok(());
            }
            println!("| robots | envs × steps | epochs | threads | learn (s) | agent-sample-epochs/s | collect (s) | cycle agent-steps/s |");
            println!("|---|---|---|---|---|---|---|---|");
            for r in &rows {
                println!(
                    "| {} | {} × {} | {} | {} | {:.2} | {:.0} | {:.2} | {:.0} |",
                    r.robots,
                    r.envs,
                    r.rollout_steps,
                    r.epochs,
                    r.threads,
                    r.learn_s,
                    r.agent_sample_epochs_per_s,
                    r.collect_s,
                    r.cycle_agent_steps_per_s
                );
            }
            Ok(())
        }
        BenchKind::Viewer {
            json,
            episodes,
            seconds,
            rounds,
        } => {
            let b = crate::bench::service::viewer(episodes, seconds, rounds).map_err(|e| anyhow::anyhow!(e))?;
            if json {
                println!("{}", serde_json::to_string_pretty(&b)?);
                return Ok(());
            }
            let cpu = |v: &[f64]| v.iter().map(|c| format!("{c:.1}")).collect::<Vec<_>>().join(", ");
            println!(
                "{} real-time 4-robot episodes at 10 Hz, phases of {} s alternating, {} rounds",
                b.episodes, b.seconds, b.rounds
            );
            println!(
                "| phase | server CPU, % of one core | p99 tick lateness ms | machine p99 ms |
|---|---|---|---|"
            );
            println!(
                "| no watchers | {} | {:.2} | {:.2} |",
                cpu(&b.cpu_unwatched),
                b.p99_unwatched_ms,
                b.machine_p99_unwatched_ms
            );
            println!(
                "| {} watchers | {} | {:.2} | {:.2} |",
                b.watchers,
                cpu(&b.cpu_watched),
                b.p99_watched_ms,
                b.machine_p99_watched_ms
            );
            println!(
                "the viewer's thread, watched: {} % of one core",
                cpu(&b.web_cpu_watched)
            );
            println!(
                "serving the watchers took {:.1} % of the server's CPU (the viewer's thread); \
                 the server's CPU rose {:.1} % in all (medians); each watcher received {:.1} frames/s",
                b.web_cpu_percent, b.added_cpu_percent, b.frames_per_watcher_s
            );
            Ok(())
        }
        BenchKind::Centralized {
            json,
            config,
            budgets,
            robots,
            steps,
            scenario,
            policy,
            out,
        } => {
            let base = crate::cmd::eval::centralized_config(&match &config {
                Some(path) => format!("centralized:{}", path.display()),
                None => "centralized".into(),
            })?
            .unwrap_or_default();
            let b = crate::bench::planning_time::run(&base, &budgets, &robots, steps, &scenario, &policy)?;
            if json {
                println!("{}", serde_json::to_string_pretty(&b)?);
            } else {
                print!("{}", b.markdown());
            }
            b.write(&out)?;
            eprintln!(
                "written: {}, planning-time.md, planning-time.json",
                out.join("planning-time.png").display()
            );
            Ok(())
        }
        BenchKind::World { json, seconds } => {
            let b = crate::bench::world::world(seconds)?;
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
