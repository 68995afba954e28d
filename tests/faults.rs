//! Decentralized control under faults, across processes: agents stalled or
//! cut off from the server (through the `towline-chaos` proxy), against a
//! `towline serve` process.

use towline_chaos::{FaultPlan, Proxy};
use towline_proto::v1 as pb;

use crate::grpc::{self, create};
use crate::util::{assert_exits_ok, spawn_agent, ServerProcess};

fn moving(r: &pb::RobotFrame) -> bool {
    r.command
        .as_ref()
        .is_some_and(|c| c.forward != 0.0 || c.lateral != 0.0 || c.yaw_rate != 0.0)
}

/// A real-time u-turn episode (room to drive for many seconds) for
/// `robots`, watched; agents are started by the caller.
async fn realtime_episode(
    server: &ServerProcess,
    robots: u32,
) -> (
    pb::CreateEpisodeResponse,
    tonic::Streaming<pb::WatchFrame>,
    impl FnMut() -> std::pin::Pin<Box<dyn std::future::Future<Output = ()>>>,
) {
    let mut control = grpc::control(&server.url, Some(&server.operator)).await;
    let created = control
        .create_episode(create("u-turn", robots, 3, pb::ClockMode::RealTime))
        .await
        .expect("create")
        .into_inner();
    let watch = grpc::watch(&mut control, &created.episode_id).await;
    let id = created.episode_id.clone();
    let close = move || {
        let (mut c, id) = (control.clone(), id.clone());
        Box::pin(async move {
            let _ = c.close_episode(pb::CloseEpisodeRequest { episode_id: id }).await;
        }) as std::pin::Pin<Box<dyn std::future::Future<Output = ()>>>
    };
    (created, watch, close)
}

fn signal(child: &std::process::Child, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .expect("kill")
        .success();
    assert!(ok, "kill {sig} failed");
}

#[test]
fn an_agent_stalled_for_two_seconds_stops_its_robot_and_drives_again_after() {
    let server = ServerProcess::start("stalled-agent");
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        // One robot: a stopped teammate in a team is often run into by the
        // load it no longer tows, which would end the episode mid-test.
        let (created, mut watch, mut close) = realtime_episode(&server, 1).await;
        let mut agents: Vec<_> = created
            .seats
            .iter()
            .map(|s| spawn_agent(&server.url, &s.token, &[]))
            .collect();
        let (mut stopped_at, mut resumed_at, mut moving_again) = (None, None, None);
        // The frame time at which robot 0's command first read zero in the stall.
        let mut zeroed_at = None;
        while let Some(f) = watch.message().await.expect("frame") {
            assert!(f.end.is_none(), "the episode ended at {} s: {:?}", f.time, f.end);
            let r0 = f.robots.iter().find(|r| r.robot_id == 0).expect("robot 0");
            if stopped_at.is_none() && f.time >= 1.0 {
                signal(&agents[0], "-STOP");
                stopped_at = Some(f.time);
            }
            if let (Some(t0), None) = (stopped_at, resumed_at) {
                let dt = f.time - t0;
                // The stall starts when the signal lands, which is at or after
                // the frame it was sent on (the watch may lag the episode on a
                // loaded machine); past the 0.3 s watchdog the command is zero
                // and stays zero for as long as the agent is stalled.
                match zeroed_at {
                    None if !moving(r0) => zeroed_at = Some(dt),
                    None => assert!(dt < 1.2, "robot 0 still moves {dt:.1} s into its agent's stall"),
                    Some(z) => assert!(
                        !moving(r0),
                        "robot 0 moves again {dt:.1} s into the stall (zero from {z:.1} s)"
                    ),
                }
                if dt >= 2.2 {
                    signal(&agents[0], "-CONT");
                    resumed_at = Some(f.time);
                }
            }
            if let Some(t1) = resumed_at {
                if moving(r0) && moving_again.is_none() {
                    moving_again = Some(f.time - t1);
                }
                if f.time - t1 > 1.5 {
                    assert!(r0.connected, "the stalled agent lost its seat");
                    break;
                }
            }
        }
        let zeroed = zeroed_at.expect("robot 0's command never read zero in the stall");
        assert!(zeroed < 1.2, "robot 0 stopped only {zeroed:.1} s into the stall");
        let again = moving_again.expect("robot 0 never drove again after the stall");
        assert!(
            again < 1.0,
            "robot 0 drove again only {again} s after its agent resumed"
        );
        close().await;
        for a in &mut agents {
            assert_exits_ok(a, 10.0);
        }
    });
}

#[test]
fn a_seat_whose_connection_is_reset_reconnects_and_drives_again() {
    let server = ServerProcess::start("reset-seat");
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        let (created, mut watch, mut close) = realtime_episode(&server, 2).await;
        let upstream = server.url.trim_start_matches("http://").to_string();
        // Robot 0's agent dials through a proxy that resets its connection
        // 1.5 s after the proxy starts; robot 1's agent dials directly.
        let plan = FaultPlan {
            windows: vec![FaultPlan::parse_window("reset@1.5").expect("window")],
            ..FaultPlan::default()
        };
        let proxy = Proxy::start("127.0.0.1:0".parse().expect("addr"), upstream, plan)
            .await
            .expect("proxy");
        let seat = |r: u32| created.seats.iter().find(|s| s.robot_id == r).expect("seat");
        let mut agents = vec![
            spawn_agent(&format!("http://{}", proxy.local_addr()), &seat(0).token, &[]),
            spawn_agent(&server.url, &seat(1).token, &[]),
        ];
        let mut moving_after_reset = 0;
        while let Some(f) = watch.message().await.expect("frame") {
            assert!(f.end.is_none(), "the episode ended at {} s: {:?}", f.time, f.end);
            if proxy.stats().resets == 0 {
                continue;
            }
            let r0 = f.robots.iter().find(|r| r.robot_id == 0).expect("robot 0");
            if r0.connected && moving(r0) {
                moving_after_reset += 1;
            }
            if moving_after_reset >= 10 {
                break;
            }
            assert!(f.time < 15.0, "robot 0 did not drive again after the reset");
        }
        let stats = proxy.stats();
        assert_eq!(stats.resets, 1, "{stats:?}");
        assert!(stats.connections >= 2, "the agent never reconnected: {stats:?}");
        close().await;
        for a in &mut agents {
            assert_exits_ok(a, 10.0);
        }
    });
}

/// A small, fast PPO config for the training fault tests.
fn tiny_config(dir: &std::path::Path) -> std::path::PathBuf {
    let path = dir.join("tiny.json");
    std::fs::write(
        &path,
        r#"{"envs": 6, "rollout_steps": 10, "chunk_len": 5, "ppo_epochs": 1, "minibatches": 1}"#,
    )
    .expect("config");
    path
}

/// Starts `towline train` on `urls`, for `updates` updates, into `dir/run`.
fn spawn_trainer(dir: &std::path::Path, urls: &[&str], token: &str, updates: u32) -> std::process::Child {
    std::process::Command::new(env!("CARGO_BIN_EXE_towline"))
        .args([
            "train",
            "--robots",
            "1",
            "--server-grace",
            "2",
            "--updates",
            &updates.to_string(),
        ])
        .arg("--config")
        .arg(tiny_config(dir))
        .arg("--out")
        .arg(dir.join("run"))
        .args(["--servers", &urls.join(",")])
        .env("TOWLINE_TRAINER_TOKEN", token)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("start towline train")
}

/// Updates written to the run's progress.csv so far.
fn updates_done(dir: &std::path::Path) -> usize {
    std::fs::read_to_string(dir.join("run/progress.csv"))
        .map(|t| t.lines().count().saturating_sub(1))
        .unwrap_or(0)
}

fn wait_until(what: &str, secs: u64, mut done: impl FnMut() -> bool) {
    let deadline = std::time::Instant::now() + std::time::Duration::from_secs(secs);
    while !done() {
        assert!(std::time::Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// Waits for the trainer to exit 0 and returns its stderr.
fn trainer_finishes(trainer: &mut std::process::Child) -> String {
    use std::io::Read;
    let status = crate::util::wait_for(trainer, 240.0);
    let mut err = String::new();
    if let Some(e) = trainer.stderr.as_mut() {
        let _ = e.read_to_string(&mut err);
    }
    assert!(status.is_some_and(|s| s.success()), "trainer {status:?}: {err}");
    err
}

#[test]
fn a_server_restarted_during_training_is_waited_for_and_training_goes_on() {
    let dir = crate::util::fresh_dir("restart-training");
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port();
    let listen = format!("127.0.0.1:{port}");
    let mut server = ServerProcess::start_on(dir.join("."), "restart-training", &listen, &[]);
    let mut trainer = spawn_trainer(&dir, &[&server.url], &server.trainer, 6);
    wait_until("the first update", 120, || updates_done(&dir) >= 1);
    server.kill();
    std::thread::sleep(std::time::Duration::from_secs(1));
    let _restarted = ServerProcess::start_on(dir.join("."), "restart-training", &listen, &[]);
    let err = trainer_finishes(&mut trainer);
    assert!(err.contains("restarting the rollout's episodes"), "{err}");
    assert_eq!(updates_done(&dir), 6, "every update ran once");
    // The checkpoint is whole: it resumes.
    let meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("run/checkpoint.json")).expect("checkpoint written"))
            .expect("checkpoint json");
    assert_eq!(meta["progress"]["updates"], 6, "{meta}");
}

#[test]
fn one_of_three_servers_killed_during_training_leaves_two() {
    let dir = crate::util::fresh_dir("three-servers");
    let mut servers: Vec<ServerProcess> = (0..3)
        .map(|k| {
            let d = dir.join(format!("server{k}"));
            std::fs::create_dir_all(&d).expect("dir");
            ServerProcess::start_on(d, "three-servers", "127.0.0.1:0", &[])
        })
        .collect();
    let urls: Vec<&str> = servers.iter().map(|s| s.url.as_str()).collect();
    let mut trainer = spawn_trainer(&dir, &urls, &servers[0].trainer, 5);
    wait_until("the first update", 120, || updates_done(&dir) >= 1);
    let gone = servers[1].url.clone();
    servers[1].kill();
    let err = trainer_finishes(&mut trainer);
    assert!(err.contains(&format!("{gone} is gone; going on without it")), "{err}");
    assert_eq!(updates_done(&dir), 5);
    assert!(servers[0].alive() && servers[2].alive());
}
