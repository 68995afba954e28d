//! `towline demo`: the whole system on one machine. It starts a server,
//! creates an episode, spawns one agent OS process per robot (this same
//! binary, `towline agent`), watches the episode to its end, applies any
//! scheduled events, and writes the trajectory picture and the replay.

use std::path::PathBuf;
use std::process::Child;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use tonic::transport::Channel;
use towline_core::policy::ActionSampler;
use towline_proto::auth::Bearer;
use towline_proto::v1 as pb;
use towline_proto::v1::control_client::ControlClient;
use towline_server::grpc::convert;
use towline_server::host::replay;
use towline_server::world::params::ForceLimit;
use towline_server::world::{Episode, RobotId};

use crate::bench::quantile;
use crate::picture;

/// Arguments of `towline demo`.
#[derive(Args, Debug)]
pub struct DemoArgs {
    #[command(flatten)]
    pub episode: super::EpisodeArgs,
    /// Policy every agent runs: `baseline` or an exported actor (`.onnx`);
    /// by default the shipped one (this checkout's `models/stage4-policy`).
    /// `centralized[:CONFIG.json]` instead drives every seat from this one
    /// process with the centralized MPPI planner (not decentralized: the
    /// paper's comparison, docs/centralized.md; lockstep, no events).
    #[arg(long, default_value = super::SHIPPED_POLICY)]
    pub policy: String,
    /// Each agent sends a draw from the policy's Gaussian, as the paper
    /// executes its policy, instead of its mean; robot r's draws are seeded
    /// from the episode seed (as `towline eval --sample` seeds them), so a
    /// demo repeats.
    #[arg(long)]
    pub sample: bool,
    /// How the robots' force limit applies (`body-axes`, `norm` or
    /// `traction`, as `towline eval --force-limit`): run a policy under the
    /// physics it trained in (its card's `force_limit`).
    #[arg(long, default_value = "body-axes")]
    pub force_limit: ForceLimit,
    /// Run the agents without the safety shield (by default each runs
    /// behind it, `towline agent --shield`, as the shipped policy is meant
    /// to be deployed).
    #[arg(long)]
    pub no_shield: bool,
    /// Lockstep instead of real time at 10 Hz: as fast as the agents answer.
    #[arg(long)]
    pub fast: bool,
    /// Scheduled events, e.g. `remove:3@15` (remove robot 3 at 15 s),
    /// `mass:3.6@10` (+3.6 kg at 10 s), `push:1@5` (push robot 1 by 0.36 m
    /// along +x within 1.5 s), `push:1:90@5` (the same, toward 90°), `add@20`.
    #[arg(long = "event", value_name = "EVENT@SECONDS")]
    pub events: Vec<String>,
    /// Folder for the pictures and the replay.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// Also write robot 0's three ego grids at the start as a picture.
    #[arg(long)]
    pub grids: bool,
    /// Serve the live web viewer here while the demo runs (a free port
    /// when this one is taken); the demo prints the page's address.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub http: std::net::SocketAddr,
    /// Do not serve the web viewer.
    #[arg(long)]
    pub no_http: bool,
    /// After the episode ends, keep the viewer (and the episode's replay in
    /// it) up until Ctrl-C.
    #[arg(long)]
    pub linger: bool,
}

/// A scheduled event.
#[derive(Clone, Debug, PartialEq)]
struct Scheduled {
    at: f32,
    event: pb::inject_event_request::Event,
    text: String,
}

fn parse_event(s: &str) -> Result<Scheduled> {
    use pb::inject_event_request::Event as E;
    let (what, at) = s
        .rsplit_once('@')
        .with_context(|| format!("--event {s}: expected EVENT@SECONDS"))?;
    let at: f32 = at
        .parse()
        .ok()
        .filter(|t: &f32| t.is_finite() && *t >= 0.0)
        .with_context(|| format!("--event {s}: {at:?} is not a time in seconds"))?;
    let parts: Vec<&str> = what.split(':').collect();
    let num = |k: usize| -> Result<f32> {
        parts
            .get(k)
            .and_then(|v| v.parse::<f32>().ok())
            .filter(|v| v.is_finite())
            .with_context(|| format!("--event {s}: missing or bad number"))
    };
    let event = match parts[0] {
        "remove" => E::RemoveRobot(pb::RemoveRobot {
            robot_id: num(1)? as u32,
        }),
        "mass" => E::AddLoadMass(pb::AddLoadMass { kg: num(1)? }),
        "push" => {
            let angle = if parts.len() > 2 { num(2)?.to_radians() } else { 0.0 };
            E::Push(pb::Push {
                robot_id: num(1)? as u32,
                dx: 0.36 * angle.cos(),
                dy: 0.36 * angle.sin(),
                duration_s: 1.5,
            })
        }
        "add" => E::AddRobot(pb::AddRobot {}),
        other => bail!("--event {s}: unknown event {other:?} (remove, mass, push, add)"),
    };
    Ok(Scheduled {
        at,
        event,
        text: s.to_string(),
    })
}

type Operator = ControlClient<tonic::service::interceptor::InterceptedService<Channel, Bearer>>;

/// Runs the demo.
/// When every agent process has exited, how each did (`robot 0: exit
/// status 1, ...`); `None` while any still runs.
fn all_agents_gone(agents: &mut [(u32, Child)]) -> Option<String> {
    let mut gone = Vec::with_capacity(agents.len());
    for (robot, child) in agents.iter_mut() {
        match child.try_wait() {
            Ok(Some(status)) => gone.push(format!("robot {robot}: {status}")),
            Ok(None) => return None,
            Err(e) => gone.push(format!("robot {robot}: {e}")),
        }
    }
    Some(gone.join(", "))
}

/// Runs the demo episode to its end, prints its outcome and writes its
/// trajectory picture and replay.
pub fn run(args: DemoArgs) -> Result<()> {
    let schedule = args.events.iter().map(|e| parse_event(e)).collect::<Result<Vec<_>>>()?;
    let mut config = args.episode.config()?;
    config.sim.force_limit = args.force_limit;
    let mppi = super::eval::centralized_config(&args.policy)?;
    if mppi.is_some() {
        if args.sample {
            bail!("--sample: the centralized planner has no Gaussian to sample");
        }
        if !args.events.is_empty() {
            bail!("--event: the centralized planner models the episode as created, with no events");
        }
    } else {
        super::check_sample(args.sample, &args.policy)?;
    }
    // The planner mirrors the episode step by step: lockstep only.
    let lockstep = args.fast || mppi.is_some();
    // Robot r's `--sample-seed`, when commands are sampled.
    let (sample, episode_seed) = (args.sample, config.seed);
    let sample_seed = move |robot: u32| {
        sample.then(|| super::Sampling {
            seed: ActionSampler::seed_for(episode_seed, RobotId(robot)),
            temperature: 1.0,
        })
    };
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        // 1. A server on a free loopback port, recording into the output folder.
        let mut server = super::embedded::Embedded::start(Some(args.out.clone())).await?;
        let viewer = if args.no_http {
            None
        } else {
            Some(server.serve_viewer(args.http).await?)
        };
        let tokens = server.tokens.clone();
        let url = format!("http://{}", server.addr);
        let channel = Channel::from_shared(url.clone())?
            .connect()
            .await
            .context("connecting to the demo server")?;
        let mut control: Operator = ControlClient::with_interceptor(
            channel.clone(),
            Bearer::new(&tokens.operator).context("operator token")?,
        );

        // 2. The episode.
        let scenario = if towline_server::world::scenario::NAMED.contains(&args.episode.scenario.as_str()) {
            pb::create_episode_request::Scenario::ScenarioName(args.episode.scenario.clone())
        } else {
            pb::create_episode_request::Scenario::ScenarioJson(std::fs::read_to_string(&args.episode.scenario)?)
        };
        let clock = if lockstep {
            pb::ClockMode::Lockstep
        } else {
            pb::ClockMode::RealTime
        };
        let created = control
            .create_episode(pb::CreateEpisodeRequest {
                scenario: Some(scenario),
                robots: config.robots as u32,
                seed: config.seed,
                clock: clock as i32,
                randomization: Some(convert::randomization_to_pb(&config.randomization)),
                force_limit: convert::force_limit_to_pb(config.sim.force_limit) as i32,
                record: true,
                ..Default::default()
            })
            .await
            .map_err(|status| anyhow::anyhow!("creating the episode: {}", status.message()))?
            .into_inner();
        println!(
            "towline demo: {} on {url}: scenario {}, {} robots, seed {}, {} clock, policy {}{}",
            created.episode_id,
            args.episode.scenario,
            config.robots,
            config.seed,
            if lockstep { "lockstep" } else { "real-time 10 Hz" },
            args.policy,
            match &mppi {
                Some(c) => format!(
                    " ({}; centralized, NOT decentralized: this one process sees the global state and drives every seat)",
                    c.label()
                ),
                None if args.no_shield => String::new(),
                None => " behind the safety shield".into(),
            }
        );
        if args.sample {
            println!("commands sampled from the policy's Gaussian, seeded from the episode seed");
        }
        if let Some(addr) = viewer {
            println!(
                "watch it live: http://{addr}/#token={}&episode={}",
                tokens.viewer, created.episode_id
            );
        }
        if args.grids {
            let local = Episode::new(config.clone())?;
            let path = args.out.join("grids.png");
            picture::write_grids(&path, &local.observations()[0])?;
            println!(
                "ego grids of robot 0 (load | obstacles | teammates): {}",
                path.display()
            );
        }
        let mut watch = control
            .watch(pb::WatchRequest {
                episode_id: created.episode_id.clone(),
            })
            .await?
            .into_inner();

        // 3. One agent process per robot.
        let exe = std::env::current_exe().context("finding this program")?;
        let spawn_seat = |seat: &pb::SeatCredential| -> Result<(u32, Child)> {
            let sample = sample_seed(seat.robot_id);
            let child = super::spawn_agent(&exe, &url, &seat.token, &args.policy, sample, !args.no_shield, false)?;
            Ok((seat.robot_id, child))
        };
        let mut agents: Vec<(u32, Child)> = Vec::new();
        let (mut driver, mut planned) = (None, None);
        if let Some(mppi) = mppi {
            let seats = created.seats.clone();
            let mirror = config.clone();
            driver = Some(tokio::spawn(super::centralized_seats::drive(channel, seats, mirror, mppi)));
            println!("the centralized planner holds all {} seats", created.seats.len());
        } else {
            for seat in &created.seats {
                agents.push(spawn_seat(seat)?);
            }
            println!(
                "spawned {} agent processes: {:?}",
                agents.len(),
                agents.iter().map(|(_, c)| c.id()).collect::<Vec<_>>()
            );
        }

        // 4. Watch to the end, firing scheduled events on time.
        let mut pending = schedule;
        let mut last: Option<pb::WatchFrame> = None;
        loop {
            // `message` is cancel-safe (a poll of the stream, no state of its
            // own): a frame that arrives while the agents are looked at
            // waits in the stream.
            let frame = tokio::select! {
                frame = watch.message() => match frame? {
                    Some(frame) => frame,
                    None => break,
                },
                _ = tokio::time::sleep(Duration::from_millis(250)) => {
                    // With the planner or every agent gone nothing drives a
                    // lockstep episode.
                    if let Some(task) = driver.take_if(|t| t.is_finished()) {
                        match task.await? {
                            Ok(steps) => planned = Some(steps),
                            Err(e) => {
                                server.stop().await;
                                return Err(e.context("the centralized planner stopped"));
                            }
                        }
                    }
                    if driver.is_some() || planned.is_some() {
                        continue; // the planner drives (or drove) it; its end frame follows
                    }
                    if let Some(gone) = all_agents_gone(&mut agents) {
                        server.stop().await;
                        bail!(
                            "every agent process exited before the episode ended ({gone}); their messages are above"
                        );
                    }
                    continue;
                }
            };
            let due: Vec<Scheduled> = pending.iter().filter(|s| s.at <= frame.time).cloned().collect();
            pending.retain(|s| s.at > frame.time);
            for s in due {
                let req = pb::InjectEventRequest {
                    episode_id: created.episode_id.clone(),
                    event: Some(s.event),
                };
                match control.inject_event(req).await {
                    Ok(r) => {
                        println!("t = {:.1} s: {} applied", frame.time, s.text);
                        if let Some(seat) = r.into_inner().added_seat {
                            agents.push(spawn_seat(&seat)?);
                        }
                    }
                    Err(e) => println!("t = {:.1} s: {} refused: {}", frame.time, s.text, e.message()),
                }
            }
            let done = frame.end.is_some();
            last = Some(frame);
            if done {
                break;
            }
        }
        let last = last.context("the watch stream ended before the first frame")?;

        // 5. Agents (or the planner) stop by themselves when the episode ends.
        if let Some(task) = driver {
            planned = Some(task.await??);
        }
        if let Some(steps) = planned {
            println!("the centralized planner planned {steps} steps");
        }
        let mut failed = Vec::new();
        for (robot, mut child) in agents {
            let status = super::wait_child(&mut child, Duration::from_secs(10));
            if !status.is_some_and(|s| s.success()) {
                failed.push((robot, status));
            }
        }
        if let (true, Some(addr)) = (args.linger, viewer) {
            println!(
                "the viewer stays up (the replay: http://{addr}/#token={}&replay={}); Ctrl-C stops it",
                tokens.viewer, created.episode_id
            );
            let _ = tokio::signal::ctrl_c().await;
        }
        // Real time: how late the server's ticks ran behind their schedule.
        let lateness = created
            .episode_id
            .parse()
            .ok()
            .and_then(|id| server.host.episode(id).ok())
            .map(|e| e.lateness_samples())
            .unwrap_or_default();
        server.stop().await;

        // 6. Outcome, metrics and pictures.
        let end = last.end.unwrap_or_default();
        let cause = pb::EndCause::try_from(end.cause)
            .map(|c| c.as_str_name())
            .unwrap_or("?");
        let m = last.metrics.unwrap_or_default();
        println!("outcome: {} ({cause})", if m.success { "success" } else { "failure" });
        if let (Some(a), Some(b)) = (&end.body_a, &end.body_b) {
            println!(
                "collision between {:?} {} and {:?} {}",
                kind(a),
                a.index,
                kind(b),
                b.index
            );
        }
        println!(
            "duration {:.1} s, {} steps, average load speed {:.3} m/s, heading cosine similarity {:.3}",
            m.duration, m.steps, m.avg_load_speed, m.heading_cosine
        );
        if !lateness.is_empty() {
            let mut ms: Vec<f64> = lateness.iter().map(|&l| f64::from(l)).collect();
            let ticks = ms.len();
            let (p50, p99) = (quantile(&mut ms, 0.5), quantile(&mut ms, 0.99));
            println!(
                "tick lateness (real time, {ticks} ticks): p50 {p50:.1} ms, p99 {p99:.1} ms, max {:.1} ms",
                quantile(&mut ms, 1.0)
            );
        }
        if !failed.is_empty() {
            bail!("agents did not exit cleanly: {failed:?}");
        }
        let replay_path = PathBuf::from(&created.replay_path);
        let rec = replay::read(&replay_path)?;
        let local = Episode::new(rec.header.config.clone())?;
        let mut frames = vec![rec.header.start.clone()];
        frames.extend(rec.ticks.iter().map(|t| t.state.clone()));
        for name in ["trajectory.svg", "trajectory.png"] {
            let path = args.out.join(name);
            picture::write_trajectory(&path, local.map(), &frames, &local.config().sim)?;
            println!(
                "trajectory (overlaid snapshots, later ones fainter): {}",
                path.display()
            );
        }
        println!("replay ({} ticks): {}", rec.ticks.len(), replay_path.display());
        Ok(())
    })
}

fn kind(b: &pb::BodyRef) -> pb::body_ref::Kind {
    pb::body_ref::Kind::try_from(b.kind).unwrap_or(pb::body_ref::Kind::Unspecified)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn event_schedule_parses_and_names_bad_input() {
        let e = parse_event("remove:3@15").expect("remove");
        assert_eq!(e.at, 15.0);
        assert_eq!(
            e.event,
            pb::inject_event_request::Event::RemoveRobot(pb::RemoveRobot { robot_id: 3 })
        );
        let e = parse_event("push:1:90@5").expect("push");
        match e.event {
            pb::inject_event_request::Event::Push(p) => assert!(p.dx.abs() < 1e-6 && (p.dy - 0.36).abs() < 1e-6),
            other => panic!("{other:?}"),
        }
        assert!(parse_event("mass:x@1").unwrap_err().to_string().contains("bad number"));
        assert!(parse_event("fly@1").unwrap_err().to_string().contains("unknown event"));
        assert!(parse_event("add").unwrap_err().to_string().contains("EVENT@SECONDS"));
    }
}
