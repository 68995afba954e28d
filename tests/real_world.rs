//! The real-world path across processes: `towline serve --world zenoh`,
//! motion capture and robots over zenoh in ROS 2 wire format, played by
//! `towline fake-robots`, by this test's own zenoh peer, or by an
//! independent Python peer (eclipse-zenoh + pycdr2).

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tonic::Code;
use towline_core::twist::Twist;
use towline_proto::v1 as pb;
use towline_server::mocap::config::RealConfig;
use towline_server::mocap::wire;

use crate::grpc::{self, create, open_seat};
use crate::util::{assert_exits_ok, fresh_dir, spawn_agent, wait_for, ServerProcess};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("free port")
        .port()
}

/// The shipped 4-robot config with `robots` robots, zenoh on `port`, and
/// fake robots without latency or noise.
fn real_config(dir: &Path, robots: usize, port: u16) -> (PathBuf, RealConfig) {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/configs/real-narrow-gap.json"))
        .expect("shipped config");
    let mut c = RealConfig::parse(&text, "real-narrow-gap.json").expect("valid shipped config");
    c.robots.truncate(robots);
    c.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
    c.fake.latency_ms = 0.0;
    c.fake.noise_m = 0.0;
    let path = dir.join("real.json");
    std::fs::write(&path, serde_json::to_string_pretty(&c).expect("json")).expect("write config");
    (path, c)
}

fn real_server(dir: &Path, name: &str, config: &Path) -> ServerProcess {
    let config = config.to_str().expect("utf-8 path");
    ServerProcess::start_in(
        dir.to_path_buf(),
        name,
        &["--world", "zenoh", "--config", config, "--http", "127.0.0.1:0"],
    )
}

/// Creates a real-time episode once every body has been seen (until then
/// the server answers FAILED_PRECONDITION naming the silent key).
async fn create_when_tracked(url: &str, operator: &str, robots: u32) -> pb::CreateEpisodeResponse {
    let mut control = grpc::control(url, Some(operator)).await;
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match control
            .create_episode(create("narrow-gap", robots, 1, pb::ClockMode::RealTime))
            .await
        {
            Ok(r) => return r.into_inner(),
            Err(s) if s.code() == Code::FailedPrecondition && Instant::now() < deadline => {
                assert!(s.message().contains("mocap"), "{}", s.message());
                tokio::time::sleep(Duration::from_millis(100)).await;
            }
            Err(s) => panic!("create: {s}"),
        }
    }
}

#[test]
fn a_mocap_server_fake_robots_and_four_agents_complete_narrow_gap() {
    let dir = fresh_dir("real-world");
    let (config, _) = real_config(&dir, 4, free_port());
    let server = real_server(&dir, "real-world", &config);
    let mut fake = std::process::Command::new(env!("CARGO_BIN_EXE_towline"))
        .args(["fake-robots", "--config"])
        .arg(&config)
        .stdout(std::process::Stdio::null())
        .spawn()
        .expect("fake robots");
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        let created = create_when_tracked(&server.url, &server.operator, 4).await;
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let mut watch = grpc::watch(&mut control, &created.episode_id).await;
        let mut agents: Vec<_> = created
            .seats
            .iter()
            .map(|s| spawn_agent(&server.url, &s.token, &[]))
            .collect();
        // The web viewer draws what the server believes of the real world:
        // the mocap poses, frame by frame.
        let (http, viewer, id) = (
            server.http.clone().expect("viewer"),
            server.viewer.clone(),
            created.episode_id.clone(),
        );
        let frames = tokio::task::spawn_blocking(move || crate::util::viewer_frames(&http, &viewer, &id, 5))
            .await
            .expect("viewer frames");
        assert_eq!(frames.len(), 5);
        assert_eq!(frames[4]["robots"].as_array().map(Vec::len), Some(4), "{}", frames[4]);
        let ticks: Vec<u64> = frames.iter().map(|f| f["tick"].as_u64().expect("tick")).collect();
        assert!(ticks.windows(2).all(|w| w[1] > w[0]), "ticks {ticks:?}");
        let last = grpc::final_frame(&mut watch).await;
        let end = last.end.expect("an end");
        assert_eq!(
            pb::EndCause::try_from(end.cause),
            Ok(pb::EndCause::Goal),
            "the team should tow the load through the gap: {end:?} at {} s",
            last.time
        );
        for a in &mut agents {
            assert_exits_ok(a, 10.0);
        }
    });
    let _ = fake.kill();
    let _ = fake.wait();
}

/// The test's own mocap driver and robot listener on zenoh.
struct Peer {
    session: zenoh::Session,
    publishing: Arc<AtomicBool>,
    twists: Arc<Mutex<Vec<(Instant, Twist)>>>,
    _sub: zenoh::pubsub::Subscriber<()>,
}

impl Peer {
    /// Publishes the config's start poses at 100 Hz and records robot 0's commands.
    async fn start(config: &RealConfig) -> Peer {
        let mut z = towline_server::mocap::fake::fake_zenoh(config);
        z.listen.clear();
        let session = zenoh::open(towline_server::mocap::link::zenoh_config(&z).expect("config"))
            .await
            .expect("zenoh session");
        let (_, map, _, _) = towline_server::mocap::world::static_map(config).expect("map");
        let poses = vec![
            (config.load_pose_key(), map.load),
            (config.robot_pose_key(0), map.robots[0]),
        ];
        let publishing = Arc::new(AtomicBool::new(true));
        let (flag, s, frame) = (publishing.clone(), session.clone(), config.frame.clone());
        tokio::spawn(async move {
            loop {
                if flag.load(Ordering::Relaxed) {
                    for (key, pose) in &poses {
                        let _ = s.put(key.as_str(), wire::encode_pose(*pose, &frame, 0.0)).await;
                    }
                }
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
        });
        let twists = Arc::new(Mutex::new(Vec::new()));
        let sink = twists.clone();
        let sub = session
            .declare_subscriber(config.cmd_key(0))
            .callback(move |sample| {
                if let Ok(t) = wire::decode_twist(&sample.payload().to_bytes()) {
                    sink.lock().expect("twists").push((Instant::now(), t));
                }
            })
            .await
            .expect("subscribe");
        Peer {
            session,
            publishing,
            twists,
            _sub: sub,
        }
    }

    /// Commands received after `since`.
    fn since(&self, since: Instant) -> Vec<Twist> {
        self.twists
            .lock()
            .expect("twists")
            .iter()
            .filter(|(t, _)| *t >= since)
            .map(|(_, c)| *c)
            .collect()
    }
}

fn zero(t: &Twist) -> bool {
    t.forward == 0.0 && t.lateral == 0.0 && t.yaw_rate == 0.0
}

/// Answers every observation with the current command while `sending`.
fn drive(
    tx: tokio::sync::mpsc::Sender<pb::SeatCommand>,
    mut updates: tonic::Streaming<pb::SeatUpdate>,
    command: pb::Twist,
    sending: Arc<AtomicBool>,
) -> tokio::task::JoinHandle<()> {
    tokio::spawn(async move {
        while let Ok(Some(u)) = updates.message().await {
            if let Some(pb::seat_update::Update::Observation(o)) = u.update {
                if sending.load(Ordering::Relaxed) {
                    let c = pb::SeatCommand {
                        tick: o.tick,
                        twist: Some(command),
                    };
                    if tx.send(c).await.is_err() {
                        break;
                    }
                }
            }
        }
    })
}

#[test]
fn the_real_path_clips_commands_zeroes_stale_robots_and_stops_on_mocap_loss_and_operator_stop() {
    let dir = fresh_dir("real-safety");
    let (path, config) = real_config(&dir, 1, free_port());
    let server = real_server(&dir, "real-safety", &path);
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        let peer = Peer::start(&config).await;
        let created = create_when_tracked(&server.url, &server.operator, 1).await;
        let (tx, updates) = open_seat(&server.url, &created.seats[0].token, None)
            .await
            .expect("seat");
        let sending = Arc::new(AtomicBool::new(true));
        let too_fast = pb::Twist {
            forward: 5.0,
            lateral: -1.0,
            yaw_rate: 3.0,
        };
        let driver = drive(tx, updates, too_fast, sending.clone());
        // 1. Out-of-range commands reach the robot clipped to the limits.
        tokio::time::sleep(Duration::from_millis(800)).await;
        let clipped = peer.since(Instant::now() - Duration::from_millis(400));
        assert!(!clipped.is_empty(), "no cmd_vel published");
        let last = clipped.last().copied().expect("a command");
        assert_eq!(
            (last.forward, last.lateral, last.yaw_rate),
            (0.6, -0.3, 1.0),
            "{last:?}"
        );
        // 2. A stale agent (silent past the 0.3 s watchdog): zero commands.
        sending.store(false, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_millis(500)).await;
        let mark = Instant::now();
        tokio::time::sleep(Duration::from_millis(400)).await;
        let stale = peer.since(mark);
        assert!(!stale.is_empty() && stale.iter().all(zero), "{stale:?}");
        // 3. Mocap silent past its 0.5 s timeout: the episode ends
        //    mocap_lost and the robot gets a zero command.
        sending.store(true, Ordering::Relaxed);
        tokio::time::sleep(Duration::from_millis(300)).await;
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let mut watch = grpc::watch(&mut control, &created.episode_id).await;
        peer.publishing.store(false, Ordering::Relaxed);
        let silenced = Instant::now();
        let end = loop {
            let f = watch
                .message()
                .await
                .expect("frame")
                .expect("a frame before the stream ends");
            if let Some(e) = f.end {
                break e;
            }
            assert!(silenced.elapsed() < Duration::from_secs(3), "mocap loss not noticed");
        };
        assert_eq!(
            pb::EndCause::try_from(end.cause),
            Ok(pb::EndCause::MocapLost),
            "{end:?}"
        );
        let waited = silenced.elapsed();
        assert!(waited >= Duration::from_millis(450), "ended after {waited:?}");
        tokio::time::sleep(Duration::from_millis(200)).await;
        let after = peer.since(silenced + Duration::from_millis(400));
        assert!(after.last().is_some_and(zero), "the robot was not stopped: {after:?}");
        driver.abort();

        // 4. An operator stop (CloseEpisode) zeroes every robot at once.
        peer.publishing.store(true, Ordering::Relaxed);
        let created = create_when_tracked(&server.url, &server.operator, 1).await;
        let (tx, updates) = open_seat(&server.url, &created.seats[0].token, None)
            .await
            .expect("seat");
        let gentle = pb::Twist {
            forward: 0.2,
            lateral: 0.0,
            yaw_rate: 0.0,
        };
        let driver = drive(tx, updates, gentle, Arc::new(AtomicBool::new(true)));
        tokio::time::sleep(Duration::from_millis(600)).await;
        let moving = peer.since(Instant::now() - Duration::from_millis(300));
        assert!(moving.iter().any(|t| t.forward == 0.2), "{moving:?}");
        let stop = Instant::now();
        control
            .close_episode(pb::CloseEpisodeRequest {
                episode_id: created.episode_id.clone(),
            })
            .await
            .expect("close");
        tokio::time::sleep(Duration::from_millis(300)).await;
        let stopped = peer.since(stop);
        assert!(stopped.last().is_some_and(zero), "{stopped:?}");
        // Nothing but zeros after the stop reached the robot.
        let later = peer.since(stop + Duration::from_millis(100));
        assert!(later.iter().all(zero), "{later:?}");
        driver.abort();
        let _ = peer.session.close().await;
    });
}

#[test]
fn an_independent_python_ros2_peer_drives_the_real_path() {
    let dir = fresh_dir("real-python");
    let port = free_port();
    let (path, config) = real_config(&dir, 1, port);
    let server = real_server(&dir, "real-python", &path);
    let (_, map, _, _) = towline_server::mocap::world::static_map(&config).expect("map");
    let pose_arg = |key: String, p: towline_server::world::geometry::Pose2| format!("{key}={},{},{}", p.x, p.y, p.yaw);
    let mut python = std::process::Command::new(super::pyenv::python_with(&["eclipse-zenoh==1.10.2", "pycdr2"]))
        .arg(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/interop/zenoh_ros2_peer.py"))
        .args(["--connect", &format!("tcp/127.0.0.1:{port}")])
        .args(["--pose", &pose_arg(config.load_pose_key(), map.load)])
        .args(["--pose", &pose_arg(config.robot_pose_key(0), map.robots[0])])
        .args(["--cmd-key", &config.cmd_key(0), "--expect", "0.25,0.1,-0.5"])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("python with eclipse-zenoh and pycdr2");
    tokio::runtime::Runtime::new().expect("runtime").block_on(async {
        let created = create_when_tracked(&server.url, &server.operator, 1).await;
        // The server decoded pycdr2's PoseStamped: the robot is where Python put it.
        let mut control = grpc::control(&server.url, Some(&server.operator)).await;
        let mut watch = grpc::watch(&mut control, &created.episode_id).await;
        let first = watch.message().await.expect("frame").expect("a frame");
        let r = first.robots[0].pose.expect("pose");
        let want = map.robots[0];
        assert!(
            (r.x - want.x).abs() < 1e-4 && (r.y - want.y).abs() < 1e-4 && (r.yaw - want.yaw).abs() < 1e-4,
            "{r:?} vs {want:?}"
        );
        let (tx, updates) = open_seat(&server.url, &created.seats[0].token, None)
            .await
            .expect("seat");
        let command = pb::Twist {
            forward: 0.25,
            lateral: 0.1,
            yaw_rate: -0.5,
        };
        let driver = drive(tx, updates, command, Arc::new(AtomicBool::new(true)));
        let status = tokio::task::spawn_blocking(move || {
            let status = wait_for(&mut python, 40.0);
            let mut out = String::new();
            let mut err = String::new();
            use std::io::Read;
            if let Some(o) = python.stdout.as_mut() {
                let _ = o.read_to_string(&mut out);
            }
            if let Some(e) = python.stderr.as_mut() {
                let _ = e.read_to_string(&mut err);
            }
            (status, out, err)
        })
        .await
        .expect("join");
        driver.abort();
        let (status, out, err) = status;
        assert!(
            status.is_some_and(|s| s.success()),
            "python peer {status:?}: {out} {err}"
        );
        assert!(out.starts_with("ok:"), "{out}");
    });
}
