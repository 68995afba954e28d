//! The episode service across processes: a `towline serve` process, agent
//! processes, and gRPC clients in the test, over loopback sockets.

// Ok values of streaming calls are not Debug, so `expect_err` cannot be used.
#![allow(clippy::err_expect)]

use std::time::Duration;

use tonic::Code;
use towline_agent::baseline::Baseline;
use towline_proto::v1 as pb;
use towline_server::grpc::grid_runs;
use towline_server::host::replay;
use towline_server::world::observe::{GRID_CELLS, GRID_CHANNELS};
use towline_server::world::scenario::Scenario;
use towline_server::world::{Episode, EpisodeConfig};
use towline_trainer::decentralized::run_episode;

use crate::grpc::{self, create, open_seat};
use crate::util::{assert_exits_ok, spawn_agent, wait_for, ServerProcess};

fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Runtime::new().expect("runtime")
}

async fn info(url: &str, op: &str, id: &str) -> pb::EpisodeInfo {
    let mut c = grpc::control(url, Some(op)).await;
    c.get_episode(pb::GetEpisodeRequest { episode_id: id.into() })
        .await
        .expect("get")
        .into_inner()
        .episode
        .expect("info")
}

type Control = towline_proto::v1::control_client::ControlClient<
    tonic::service::interceptor::InterceptedService<tonic::transport::Channel, grpc::Bearer>,
>;

/// Creates an episode, watches it, and starts one agent process per seat.
async fn watched_with_agents(
    server: &ServerProcess,
    req: pb::CreateEpisodeRequest,
) -> (
    Control,
    pb::CreateEpisodeResponse,
    tonic::Streaming<pb::WatchFrame>,
    Vec<std::process::Child>,
) {
    let mut control = grpc::control(&server.url, Some(&server.operator)).await;
    let created = control.create_episode(req).await.expect("create").into_inner();
    let watch = grpc::watch(&mut control, &created.episode_id).await;
    let agents = created
        .seats
        .iter()
        .map(|s| spawn_agent(&server.url, &s.token, &[]))
        .collect();
    (control, created, watch, agents)
}

#[test]
fn four_agent_processes_finish_an_episode_and_lockstep_matches_in_process() {
    let server = ServerProcess::start("four-agents");
    rt().block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let mut req = create("narrow-gap", 4, 8, pb::ClockMode::Lockstep);
        req.record = true;
        let created = control.create_episode(req).await.expect("create").into_inner();
        assert_eq!(created.seats.len(), 4);
        assert!(created.seats.iter().all(|s| s.token.len() == 32), "128-bit tokens");
        let mut agents: Vec<_> = created
            .seats
            .iter()
            .map(|s| spawn_agent(&server.url, &s.token, &[]))
            .collect();
        for a in &mut agents {
            let status = wait_for(a, 60.0).expect("agent exits by itself");
            assert!(status.success(), "agent exit {status:?}");
        }
        let i = info(&server.url, &server.operator, &created.episode_id).await;
        let end = i.end.expect("ended");
        assert_ne!(end.cause, pb::EndCause::Unspecified as i32);
        assert!(i.tick > 10, "ran {} ticks", i.tick);

        // The replay written by the server reproduces exactly …
        tokio::time::sleep(Duration::from_millis(300)).await;
        let path = server.dir.join(&created.replay_path);
        let ticks = replay::verify(&path).expect("replay reproduces");
        assert_eq!(ticks as u64, i.tick);
        // … and equals the same episode run in-process with the same policy.
        let rec = replay::read(&path).expect("read replay");
        let config = EpisodeConfig::new(Scenario::named("narrow-gap").expect("scenario"), 4, 8);
        let mut local = Episode::new(config).expect("episode");
        let mut states = Vec::new();
        run_episode(&mut local, &|_| Box::new(Baseline::default()), |e| {
            states.push(e.snapshot())
        })
        .expect("run");
        let served: Vec<_> = std::iter::once(rec.header.start.clone())
            .chain(rec.ticks.iter().map(|t| t.state.clone()))
            .collect();
        assert_eq!(served.len(), states.len(), "same number of ticks");
        assert_eq!(served, states, "lockstep over gRPC must give the in-process trajectory");
    });
}

#[test]
fn seat_credentials_open_their_own_seat_and_nothing_else() {
    let server = ServerProcess::start("seat-auth");
    rt().block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let created = control
            .create_episode(create("random", 2, 1, pb::ClockMode::Lockstep))
            .await
            .expect("create")
            .into_inner();
        let seat0 = &created.seats[0].token;
        // Another robot's observation: refused.
        let err = open_seat(&server.url, seat0, Some("1")).await.err().expect("refused");
        assert_eq!(err.code(), Code::PermissionDenied, "{err}");
        // The watch stream and the rest of the control plane: refused.
        let mut as_seat = grpc::control(&server.url, Some(seat0)).await;
        let err = as_seat
            .watch(pb::WatchRequest {
                episode_id: created.episode_id.clone(),
            })
            .await
            .err()
            .expect("refused");
        assert_eq!(err.code(), Code::PermissionDenied);
        let err = as_seat
            .list_episodes(pb::ListEpisodesRequest {})
            .await
            .err()
            .expect("refused");
        assert_eq!(err.code(), Code::PermissionDenied);
        let mut train = grpc::training(&server.url, Some(seat0)).await;
        let err = train
            .close_batch(pb::CloseBatchRequest {
                batch_id: "batch-1".into(),
            })
            .await
            .err()
            .expect("refused");
        assert_eq!(err.code(), Code::PermissionDenied);
        // The operator token opens no seat; no token or a made-up one: unauthenticated.
        let err = open_seat(&server.url, &server.operator, None)
            .await
            .err()
            .expect("refused");
        assert_eq!(err.code(), Code::PermissionDenied);
        let err = open_seat(&server.url, "00000000000000000000000000000000", None)
            .await
            .err()
            .expect("refused");
        assert_eq!(err.code(), Code::Unauthenticated);
        let mut anonymous = grpc::control(&server.url, None).await;
        assert_eq!(
            anonymous
                .list_episodes(pb::ListEpisodesRequest {})
                .await
                .err()
                .expect("refused")
                .code(),
            Code::Unauthenticated
        );
        // Its own seat opens, with its own observation first; a second connection is refused.
        let (_tx, mut updates) = open_seat(&server.url, seat0, Some("0")).await.expect("own seat");
        let first = updates.message().await.expect("update").expect("some");
        match first.update {
            Some(pb::seat_update::Update::Observation(o)) => {
                assert_eq!(o.robot_id, 0);
                assert_eq!(o.vector.len(), 10);
                assert_eq!(o.grids.len(), 1219, "3 x 57 x 57 cells packed as bits");
            }
            other => panic!("expected an observation, got {other:?}"),
        }
        let err = open_seat(&server.url, seat0, None)
            .await
            .err()
            .expect("second connection");
        assert_eq!(err.code(), Code::AlreadyExists);
        // Unknown episode: NOT_FOUND; malformed id: INVALID_ARGUMENT naming the field.
        let err = control
            .get_episode(pb::GetEpisodeRequest {
                episode_id: "ep-999".into(),
            })
            .await
            .err()
            .expect("nf");
        assert_eq!(err.code(), Code::NotFound);
        let err = control
            .get_episode(pb::GetEpisodeRequest { episode_id: "x".into() })
            .await
            .err()
            .expect("bad");
        assert_eq!(err.code(), Code::InvalidArgument);
        assert!(err.message().starts_with("episode_id:"), "{}", err.message());
        // A closed episode's tokens stop working.
        control
            .close_episode(pb::CloseEpisodeRequest {
                episode_id: created.episode_id.clone(),
            })
            .await
            .expect("close");
        let err = open_seat(&server.url, &created.seats[1].token, None)
            .await
            .err()
            .expect("stale");
        assert_eq!(err.code(), Code::Unauthenticated);
    });
}

#[test]
fn bad_commands_are_rejected_naming_the_field_and_the_episode_goes_on() {
    let server = ServerProcess::start("bad-commands");
    rt().block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let created = control
            .create_episode(create("random", 2, 4, pb::ClockMode::Lockstep))
            .await
            .expect("create")
            .into_inner();
        let (tx, mut updates) = open_seat(&server.url, &created.seats[0].token, None)
            .await
            .expect("seat 0");
        let _ = updates.message().await.expect("first");
        tx.send(pb::SeatCommand {
            tick: 0,
            twist: Some(pb::Twist {
                forward: f32::NAN,
                lateral: 0.0,
                yaw_rate: 0.0,
            }),
        })
        .await
        .expect("send");
        let err = loop {
            match updates.message().await {
                Ok(Some(_)) => continue,
                Ok(None) => panic!("stream ended without a status"),
                Err(e) => break e,
            }
        };
        assert_eq!(err.code(), Code::InvalidArgument);
        assert_eq!(err.message(), "twist.forward: NaN is not a finite number");
        // The episode is untouched and another seat still drives it.
        let i = info(&server.url, &server.operator, &created.episode_id).await;
        assert!(i.end.is_none());
        assert_eq!(i.tick, 0);
        let mut agent = spawn_agent(&server.url, &created.seats[1].token, &[]);
        // Robot 0 reconnects with a good agent: the episode runs to its end.
        let mut agent0 = spawn_agent(&server.url, &created.seats[0].token, &[]);
        assert_exits_ok(&mut agent, 60.0);
        assert_exits_ok(&mut agent0, 60.0);
        let i = info(&server.url, &server.operator, &created.episode_id).await;
        assert!(i.end.is_some() && i.tick > 0);
    });
}

#[test]
fn a_killed_agent_stops_its_robot_within_the_watchdog_and_the_others_go_on() {
    let server = ServerProcess::start("killed-agent");
    rt().block_on(async {
        let (mut control, created, mut watch, mut agents) =
            watched_with_agents(&server, create("random", 3, 21, pb::ClockMode::RealTime)).await;
        // Let it run ~1 s, then SIGKILL robot 2's agent.
        let mut killed_at = None;
        let mut stopped_after = None;
        while let Some(f) = watch.message().await.expect("frame") {
            if f.end.is_some() {
                break;
            }
            if killed_at.is_none() && f.time >= 1.0 {
                agents[2].kill().expect("kill");
                killed_at = Some(f.time);
            }
            if let Some(t0) = killed_at {
                let r2 = f.robots.iter().find(|r| r.robot_id == 2).expect("robot 2");
                let cmd = r2.command.unwrap_or_default();
                if stopped_after.is_none() && cmd.forward == 0.0 && cmd.lateral == 0.0 && cmd.yaw_rate == 0.0 {
                    stopped_after = Some(f.time - t0);
                }
                if f.time > t0 + 1.5 {
                    // The others still drive.
                    let others = f
                        .robots
                        .iter()
                        .filter(|r| r.robot_id != 2)
                        .filter(|r| {
                            r.command
                                .as_ref()
                                .is_some_and(|c| c.forward != 0.0 || c.yaw_rate != 0.0)
                        })
                        .count();
                    assert!(others >= 1, "the other robots stopped too");
                    assert!(!r2.connected);
                    break;
                }
            }
        }
        let stopped = stopped_after.expect("robot 2 got a zero command");
        assert!(
            stopped <= 0.3 + 0.15,
            "robot 2 kept moving {stopped} s after its agent died"
        );
        let i = info(&server.url, &server.operator, &created.episode_id).await;
        assert!(i.end.is_none() || i.tick > 15, "episode went on");
        control
            .close_episode(pb::CloseEpisodeRequest {
                episode_id: created.episode_id.clone(),
            })
            .await
            .expect("close");
        for a in agents.iter_mut().take(2) {
            assert!(wait_for(a, 10.0).expect("exits").success(), "agents exit 0 on close");
        }
    });
}

#[test]
fn removing_a_robot_mid_episode_ends_its_seat_and_the_team_goes_on() {
    let server = ServerProcess::start("remove-robot");
    rt().block_on(async {
        let (mut control, created, mut watch, mut agents) =
            watched_with_agents(&server, create("narrow-gap", 4, 8, pb::ClockMode::Lockstep)).await;
        let mut removed = false;
        let mut last = None;
        while let Some(f) = watch.message().await.expect("frame") {
            if !removed && f.tick >= 20 {
                let event = pb::inject_event_request::Event::RemoveRobot(pb::RemoveRobot { robot_id: 3 });
                control
                    .inject_event(pb::InjectEventRequest {
                        episode_id: created.episode_id.clone(),
                        event: Some(event),
                    })
                    .await
                    .expect("remove");
                removed = true;
            }
            if f.end.is_some() {
                last = Some(f);
                break;
            }
        }
        let last = last.expect("final frame");
        assert_eq!(last.robots.len(), 3);
        assert!(last.robots.iter().all(|r| r.robot_id != 3));
        let out = agents.remove(3).wait_with_output().expect("agent 3");
        assert!(
            out.status.success(),
            "agent 3: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(
            String::from_utf8_lossy(&out.stdout).contains("END_CAUSE_ROBOT_REMOVED"),
            "{}",
            String::from_utf8_lossy(&out.stdout)
        );
        for a in &mut agents {
            assert_exits_ok(a, 30.0);
        }
        assert!(last.tick > 21, "the team went on after the removal");
        // Unknown robot: NOT_FOUND naming the field.
        let event = pb::inject_event_request::Event::RemoveRobot(pb::RemoveRobot { robot_id: 3 });
        let err = control
            .inject_event(pb::InjectEventRequest {
                episode_id: created.episode_id.clone(),
                event: Some(event),
            })
            .await
            .err()
            .expect("gone");
        assert!(matches!(err.code(), Code::NotFound | Code::FailedPrecondition), "{err}");
    });
}

#[test]
fn two_episodes_at_once_do_not_interfere() {
    let server = ServerProcess::start("two-episodes");
    rt().block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let mut ids = Vec::new();
        let mut agents = Vec::new();
        for _ in 0..2 {
            let mut req = create("random", 2, 77, pb::ClockMode::Lockstep);
            req.record = true;
            let c = control.create_episode(req).await.expect("create").into_inner();
            agents.extend(c.seats.iter().map(|s| spawn_agent(&server.url, &s.token, &[])));
            ids.push(c);
        }
        // A third episode gets garbage and is closed midway: the two are unaffected.
        let third = control
            .create_episode(create("random", 1, 5, pb::ClockMode::Lockstep))
            .await
            .expect("create")
            .into_inner();
        if let Ok((tx, _u)) = open_seat(&server.url, &third.seats[0].token, None).await {
            let _ = tx.send(pb::SeatCommand { tick: 99, twist: None }).await;
        }
        control
            .close_episode(pb::CloseEpisodeRequest {
                episode_id: third.episode_id.clone(),
            })
            .await
            .expect("close");
        for a in &mut agents {
            assert_exits_ok(a, 60.0);
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        let a = replay::read(&server.dir.join(&ids[0].replay_path)).expect("a");
        let b = replay::read(&server.dir.join(&ids[1].replay_path)).expect("b");
        assert!(!a.ticks.is_empty());
        assert_eq!(a.ticks.len(), b.ticks.len());
        let states = |r: &replay::Replay| r.ticks.iter().map(|t| t.state.clone()).collect::<Vec<_>>();
        assert_eq!(
            states(&a),
            states(&b),
            "same seed, same policy, concurrently: same trajectory"
        );
    });
}

#[test]
fn training_plane_steps_batches_and_rejects_bad_actions() {
    let server = ServerProcess::start("training");
    rt().block_on(async {
        let mut t = grpc::training(&server.url, Some(&server.trainer)).await;
        let req = pb::CreateBatchRequest {
            scenario: Some(pb::create_batch_request::Scenario::ScenarioName("random".into())),
            robots: 2,
            episodes: 4,
            seed_base: 1000,
            ..Default::default()
        };
        let created = t.create_batch(req).await.expect("batch").into_inner();
        let state = created.state.expect("state");
        assert_eq!((state.episodes, state.robots), (4, 2));
        assert_eq!(state.vectors.len(), 4 * 2 * 10);
        // The grids' runs decode to exactly the cells of the same episode in-process.
        let mut cells = Vec::new();
        grid_runs::decode_into(&state.grid_runs, &state.grid_run_counts, &mut cells).expect("runs decode");
        let robot_cells = GRID_CHANNELS * GRID_CELLS;
        assert_eq!(cells.len(), 4 * 2 * robot_cells);
        let config = EpisodeConfig::new(Scenario::named("random").expect("scenario"), 2, 1001);
        let local = Episode::new(config).expect("episode");
        let want: Vec<u8> = local
            .observations()
            .iter()
            .flat_map(|o| o.grids.iter().copied())
            .collect();
        assert!(want.contains(&1), "the episode sees something");
        assert_eq!(cells[2 * robot_cells..4 * robot_cells], want[..]);
        assert!(
            state.grid_runs.len() < 2 * 1219,
            "{} bytes of runs for 8 robots",
            state.grid_runs.len()
        );
        assert_eq!(state.privileged_dim, 4 + 2 * 5);
        assert_eq!(state.privileged.len(), 4 * (4 + 2 * 5));
        assert_eq!(state.seeds, vec![1000, 1001, 1002, 1003]);
        assert_eq!(state.ticks, vec![0; 4]);
        assert_eq!(state.rewards, vec![0.0; 4]);
        assert!(state.ended.is_empty());
        let go = pb::Twist {
            forward: 0.3,
            lateral: 0.0,
            yaw_rate: 0.1,
        };
        let mut steps = 0;
        for _ in 0..30 {
            let s = t
                .step_batch(pb::StepBatchRequest {
                    batch_id: created.batch_id.clone(),
                    actions: vec![go; 8],
                })
                .await
                .expect("step")
                .into_inner();
            assert_eq!(s.episodes, 4);
            assert_eq!((s.rewards.len(), s.terminated.len(), s.truncated.len()), (4, 4, 4));
            // Every episode advanced one tick, or ended and restarted at 0.
            for k in 0..4 {
                let ended = s.ended.iter().any(|e| e.episode == k as u32);
                assert_eq!(s.ticks[k] == 0, ended, "episode {k}: tick {} ended {ended}", s.ticks[k]);
            }
            for e in &s.ended {
                // Restarted on the batch's next seed, with what the old one ended with.
                assert!(s.seeds[e.episode as usize] >= 1004, "{:?}", s.seeds);
                assert!(e.end.is_some() && e.final_metrics.is_some(), "{e:?}");
            }
            steps += 1;
        }
        assert_eq!(steps, 30);
        let mut bad = vec![go; 8];
        bad[5].yaw_rate = f32::INFINITY;
        let err = t
            .step_batch(pb::StepBatchRequest {
                batch_id: created.batch_id.clone(),
                actions: bad,
            })
            .await
            .err()
            .expect("bad");
        assert_eq!(err.code(), Code::InvalidArgument);
        assert_eq!(err.message(), "actions[5].yaw_rate: inf is not a finite number");
        let err = t
            .step_batch(pb::StepBatchRequest {
                batch_id: created.batch_id.clone(),
                actions: vec![go; 3],
            })
            .await
            .err()
            .expect("short");
        assert!(err.message().starts_with("actions: 3 actions"), "{}", err.message());
        let mut op_as_trainer = grpc::training(&server.url, Some(&server.operator)).await;
        assert_eq!(
            op_as_trainer
                .close_batch(pb::CloseBatchRequest {
                    batch_id: created.batch_id.clone()
                })
                .await
                .err()
                .expect("pd")
                .code(),
            Code::PermissionDenied
        );
        let too_big = pb::CreateBatchRequest {
            robots: 1,
            episodes: 5000,
            scenario: Some(pb::create_batch_request::Scenario::ScenarioName("random".into())),
            ..Default::default()
        };
        assert_eq!(
            t.create_batch(too_big).await.err().expect("limit").code(),
            Code::ResourceExhausted
        );
        let far_apart = pb::CreateBatchRequest {
            robots: 2,
            episodes: 2,
            scenario: Some(pb::create_batch_request::Scenario::ScenarioName("random".into())),
            min_robot_gap: Some(1.5),
            ..Default::default()
        };
        let err = t.create_batch(far_apart).await.err().expect("gap");
        assert_eq!(
            (err.code(), err.message()),
            (Code::InvalidArgument, "min_robot_gap: 1.5 m is not a number in [0, 1)")
        );
        let unknown_limit = pb::CreateBatchRequest {
            robots: 2,
            episodes: 2,
            scenario: Some(pb::create_batch_request::Scenario::ScenarioName("random".into())),
            force_limit: 7,
            ..Default::default()
        };
        let err = t.create_batch(unknown_limit).await.err().expect("force limit");
        assert_eq!(
            (err.code(), err.message()),
            (
                Code::InvalidArgument,
                "force_limit: 7 is not a ForceLimit (0 unspecified, 1 body axes, 2 norm, 3 traction)"
            )
        );
    });
}

#[test]
fn sigterm_ends_streams_with_a_final_frame_and_the_server_exits_0() {
    let server = ServerProcess::start("shutdown");
    let url = server.url.clone();
    let op = server.operator.clone();
    let (final_frame, agent_ok) = rt().block_on(async {
        let mut control = grpc::control(&url, Some(&op)).await;
        let created = control
            .create_episode(create("random", 1, 3, pb::ClockMode::RealTime))
            .await
            .expect("create")
            .into_inner();
        let mut watch = grpc::watch(&mut control, &created.episode_id).await;
        let mut agent = spawn_agent(&url, &created.seats[0].token, &["--no-reconnect"]);
        // Wait for a few ticks, then stop the server.
        loop {
            let f = watch.message().await.expect("frame").expect("some");
            if f.tick >= 5 {
                break;
            }
        }
        let status = server.terminate();
        assert!(status.success(), "server exit {status:?}");
        let mut last = None;
        while let Ok(Some(f)) = watch.message().await {
            last = Some(f);
        }
        let ok = wait_for(&mut agent, 10.0).is_some_and(|s| s.success());
        (last, ok)
    });
    let f = final_frame.expect("a final frame");
    assert_eq!(f.end.expect("end").cause, pb::EndCause::Closed as i32);
    assert!(agent_ok, "the agent exits 0 when the server closes its episode");
}

/// A CA and a server certificate for localhost / 127.0.0.1 signed by it.
fn make_certs(dir: &std::path::Path) {
    let run = |args: &[&str]| {
        let s = std::process::Command::new("openssl")
            .args(args)
            .current_dir(dir)
            .output()
            .expect("openssl");
        assert!(
            s.status.success(),
            "openssl {args:?}: {}",
            String::from_utf8_lossy(&s.stderr)
        );
    };
    run(&[
        "req",
        "-x509",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=towline test CA",
    ]);
    run(&[
        "req",
        "-newkey",
        "rsa:2048",
        "-nodes",
        "-keyout",
        "server.key",
        "-out",
        "server.csr",
        "-subj",
        "/CN=localhost",
    ]);
    std::fs::write(
        dir.join("ext.cnf"),
        "basicConstraints=CA:FALSE\nsubjectAltName=DNS:localhost,IP:127.0.0.1\n",
    )
    .expect("ext");
    run(&[
        "x509",
        "-req",
        "-in",
        "server.csr",
        "-CA",
        "ca.pem",
        "-CAkey",
        "ca.key",
        "-CAcreateserial",
        "-out",
        "server.pem",
        "-days",
        "2",
        "-extfile",
        "ext.cnf",
    ]);
}

#[test]
fn tls_only_server_refuses_plaintext_and_serves_tls_agents() {
    let dir = crate::util::fresh_dir("tls");
    make_certs(&dir);
    let server = ServerProcess::start_in(
        dir.clone(),
        "tls",
        &[
            "--tls-cert",
            "server.pem",
            "--tls-key",
            "server.key",
            "--http",
            "127.0.0.1:0",
        ],
    );
    assert!(server.url.starts_with("https://"));
    // The web viewer serves HTTPS with the same certificate: a client that
    // trusts the CA gets the listing; plain HTTP on its port gets nothing.
    let viewer = server.http.clone().expect("the viewer's address");
    let addr = viewer.strip_prefix("https://").expect("an https viewer").to_string();
    let mut s_client = std::process::Command::new("openssl")
        .args([
            "s_client",
            "-connect",
            &addr,
            "-CAfile",
            "ca.pem",
            "-verify_return_error",
            "-quiet",
        ])
        .current_dir(&dir)
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("openssl s_client");
    {
        use std::io::Write;
        let mut stdin = s_client.stdin.take().expect("stdin");
        write!(
            stdin,
            "GET /api/episodes HTTP/1.1\r\nHost: localhost\r\nAuthorization: Bearer {}\r\nConnection: close\r\n\r\n",
            server.viewer
        )
        .expect("request");
    }
    let reply = s_client.wait_with_output().expect("s_client");
    let reply = String::from_utf8_lossy(&reply.stdout);
    assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
    assert!(reply.contains(r#"{"episodes":[],"batches":[]}"#), "{reply}");
    {
        use std::io::{Read, Write};
        let mut plain = std::net::TcpStream::connect(&addr).expect("connect");
        plain
            .set_read_timeout(Some(std::time::Duration::from_secs(5)))
            .expect("timeout");
        let _ = plain.write_all(b"GET /api/episodes HTTP/1.1\r\nHost: x\r\n\r\n");
        let mut got = Vec::new();
        let _ = plain.read_to_end(&mut got);
        assert!(
            !String::from_utf8_lossy(&got).contains("200 OK"),
            "plain HTTP was served"
        );
    }
    rt().block_on(async {
        // Plaintext to a TLS-only server fails.
        let plain = server.url.replace("https://", "http://");
        let channel = tonic::transport::Channel::from_shared(plain)
            .expect("url")
            .connect()
            .await;
        if let Ok(ch) = channel {
            let mut c = towline_proto::v1::control_client::ControlClient::new(ch);
            assert!(
                c.list_episodes(pb::ListEpisodesRequest {}).await.is_err(),
                "plaintext must not be served"
            );
        }
        // TLS with the CA: works end to end, agent included.
        let ca = std::fs::read(dir.join("ca.pem")).expect("ca");
        let tls = tonic::transport::ClientTlsConfig::new().ca_certificate(tonic::transport::Certificate::from_pem(&ca));
        let ch = tonic::transport::Channel::from_shared(server.url.clone())
            .expect("url")
            .tls_config(tls)
            .expect("tls")
            .connect()
            .await
            .expect("tls connect");
        let auth = crate::grpc::bearer(Some(&server.operator));
        let mut c = towline_proto::v1::control_client::ControlClient::with_interceptor(ch, auth);
        let created = c
            .create_episode(create("random", 1, 2, pb::ClockMode::Lockstep))
            .await
            .expect("create")
            .into_inner();
        let ca_path = dir.join("ca.pem");
        let mut agent = spawn_agent(
            &server.url,
            &created.seats[0].token,
            &["--tls-ca", ca_path.to_str().expect("path")],
        );
        assert_exits_ok(&mut agent, 60.0);
    });
}

#[test]
fn agent_errors_exit_non_zero_with_a_clear_message() {
    // The agent's stderr, once it has exited with status 1.
    let failure = |url: &str, token: &str, extra: &[&str]| -> String {
        let out = spawn_agent(url, token, extra).wait_with_output().expect("agent");
        assert_eq!(out.status.code(), Some(1));
        String::from_utf8_lossy(&out.stderr).into_owned()
    };
    let server = ServerProcess::start("agent-errors");
    let err = failure(&server.url, "0123456789abcdef0123456789abcdef", &[]);
    assert!(
        err.contains("the server refused the seat") && err.contains("unknown or expired credential"),
        "{err}"
    );
    drop(server);
    let err = failure("http://127.0.0.1:9", "x", &["--give-up-after", "0.3"]);
    assert!(err.contains("no connection to http://127.0.0.1:9"), "{err}");
    // The baseline is deterministic: a sample seed for it is a mistake.
    let err = failure("http://127.0.0.1:9", "x", &["--sample-seed", "3"]);
    assert!(err.contains("--sample-seed"), "{err}");
    // A temperature scales sampled draws: without a seed, or at zero, it is a mistake.
    for extra in [
        &["--sample-temperature", "2"][..],
        &["--sample-seed", "3", "--sample-temperature", "0"],
    ] {
        let err = failure("http://127.0.0.1:9", "x", extra);
        assert!(err.contains("--sample-temperature"), "{extra:?}: {err}");
    }
}

#[test]
fn over_limit_episode_creation_is_resource_exhausted() {
    let server = ServerProcess::start_in(crate::util::fresh_dir("limits"), "limits", &["--max-episodes", "2"]);
    rt().block_on(async {
        let mut c = grpc::control(&server.url, Some(&server.operator)).await;
        for _ in 0..2 {
            c.create_episode(create("random", 1, 1, pb::ClockMode::Lockstep))
                .await
                .expect("create");
        }
        let err = c
            .create_episode(create("random", 1, 1, pb::ClockMode::Lockstep))
            .await
            .expect_err("third");
        assert_eq!(err.code(), Code::ResourceExhausted);
        let err = c
            .create_episode(create("random", 13, 1, pb::ClockMode::Lockstep))
            .await
            .expect_err("13 robots");
        assert_eq!(
            (err.code(), err.message()),
            (Code::InvalidArgument, "robots: 13 is outside 1..=12")
        );
        let mut bad = create("random", 1, 1, pb::ClockMode::Lockstep);
        bad.watchdog_s = f32::NAN;
        let err = c.create_episode(bad).await.expect_err("nan");
        assert!(err.message().starts_with("watchdog_s: NaN"), "{}", err.message());
        let mut bad = create("random", 2, 1, pb::ClockMode::Lockstep);
        bad.min_robot_gap = Some(-0.1);
        let err = c.create_episode(bad).await.expect_err("negative gap");
        assert_eq!(
            (err.code(), err.message()),
            (Code::InvalidArgument, "min_robot_gap: -0.1 m is not a number in [0, 1)")
        );
        let mut bad = create("random", 2, 1, pb::ClockMode::Lockstep);
        bad.force_limit = -3;
        let err = c.create_episode(bad).await.expect_err("unknown force limit");
        assert_eq!(
            (err.code(), err.message()),
            (
                Code::InvalidArgument,
                "force_limit: -3 is not a ForceLimit (0 unspecified, 1 body axes, 2 norm, 3 traction)"
            )
        );
        let bad = pb::CreateEpisodeRequest {
            scenario: Some(pb::create_episode_request::Scenario::ScenarioJson(
                "{\"name\": 1}".into(),
            )),
            robots: 1,
            ..Default::default()
        };
        let err = c.create_episode(bad).await.expect_err("bad json");
        assert!(
            err.message().starts_with("scenario_json: name: invalid type"),
            "{}",
            err.message()
        );
    });
}

#[test]
fn an_agent_process_drives_its_robot_with_an_exported_onnx_actor() {
    use rand::SeedableRng;
    let server = ServerProcess::start("onnx-agent");
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
    let actor = towline_trainer::nets::Actor::new(&mut rng, &candle_core::Device::Cpu).expect("actor");
    let model = server.dir.join("actor.onnx");
    towline_trainer::onnx::export_actor(&actor, &model).expect("export");
    rt().block_on(async {
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let created = control
            .create_episode(create("random", 1, 9, pb::ClockMode::Lockstep))
            .await
            .expect("create")
            .into_inner();
        let mut agent = spawn_agent(
            &server.url,
            &created.seats[0].token,
            &["--policy", model.to_str().expect("path")],
        );
        assert_exits_ok(&mut agent, 120.0);
        let i = info(&server.url, &server.operator, &created.episode_id).await;
        assert!(
            i.end.is_some() && i.tick > 0,
            "the ONNX agent drove the episode to its end"
        );
    });
}

#[test]
fn reflection_lists_the_services_in_both_protocol_versions() {
    let server = ServerProcess::start("reflection");
    rt().block_on(async {
        use tonic_reflection::pb::{v1, v1alpha};
        let want = "towline.v1.Control";
        // v1
        let mut client =
            v1::server_reflection_client::ServerReflectionClient::new(crate::grpc::channel(&server.url).await);
        let req = v1::ServerReflectionRequest {
            message_request: Some(v1::server_reflection_request::MessageRequest::ListServices(
                String::new(),
            )),
            ..Default::default()
        };
        let mut replies = client
            .server_reflection_info(tokio_stream::iter([req]))
            .await
            .expect("v1 reflection")
            .into_inner();
        let reply = replies.message().await.expect("reply").expect("one reply");
        let Some(v1::server_reflection_response::MessageResponse::ListServicesResponse(list)) = reply.message_response
        else {
            panic!("v1: not a service list: {reply:?}");
        };
        let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        assert!(names.iter().any(|n| n == want), "v1: {names:?}");
        // v1alpha, as Python's grpcio-reflection asks
        let mut client =
            v1alpha::server_reflection_client::ServerReflectionClient::new(crate::grpc::channel(&server.url).await);
        let req = v1alpha::ServerReflectionRequest {
            message_request: Some(v1alpha::server_reflection_request::MessageRequest::ListServices(
                String::new(),
            )),
            ..Default::default()
        };
        let mut replies = client
            .server_reflection_info(tokio_stream::iter([req]))
            .await
            .expect("v1alpha reflection")
            .into_inner();
        let reply = replies.message().await.expect("reply").expect("one reply");
        let Some(v1alpha::server_reflection_response::MessageResponse::ListServicesResponse(list)) =
            reply.message_response
        else {
            panic!("v1alpha: not a service list: {reply:?}");
        };
        let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
        assert!(names.iter().any(|n| n == want), "v1alpha: {names:?}");
    });
}
