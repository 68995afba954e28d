//! `towline bench real`: the real path's latency on loopback. A zenoh peer
//! plays the mocap and one robot; a seat client answers over gRPC. Each
//! round the peer moves the robot's published pose a little, and we time
//! mocap pose in → the observation that shows it (at the seat) → the command
//! answering it published on `cmd_vel` (at the peer). Lockstep clock, so a
//! round is never waiting for a wall-clock tick.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use serde::Serialize;
use tokio_stream::StreamExt;
use towline_proto::v1 as pb;

use towline_server::grpc;
use towline_server::host::hosted::{ClockMode, EpisodeOptions};
use towline_server::host::registry::{Host, Limits, RealWorld, ServerTokens};
use towline_server::mocap::config::RealConfig;
use towline_server::mocap::link::{zenoh_config, MocapLink};
use towline_server::mocap::wire;
use towline_server::world::geometry::Pose2;

use super::quantile;

/// The real path's figures (µs).
#[derive(Clone, Debug, Serialize)]
pub struct RealBench {
    /// Rounds measured.
    pub rounds: usize,
    /// Pose published → observation received: p50.
    pub pose_to_observation_p50_us: f64,
    /// … p99.
    pub pose_to_observation_p99_us: f64,
    /// Command sent by the seat → Twist received on zenoh: p50.
    pub command_to_twist_p50_us: f64,
    /// … p99.
    pub command_to_twist_p99_us: f64,
    /// Pose published → Twist received (the whole loop): p50.
    pub pose_to_twist_p50_us: f64,
    /// … p99.
    pub pose_to_twist_p99_us: f64,
}

type Err = Box<dyn std::error::Error + Send + Sync>;

/// Runs `rounds` rounds with `config` (its first robot; zenoh on `port`).
pub fn run(config: RealConfig, rounds: usize, port: u16) -> Result<RealBench, Err> {
    let rt = tokio::runtime::Runtime::new()?;
    rt.block_on(async move {
        let mut config = config;
        config.robots.truncate(1);
        config.zenoh.listen = vec![format!("tcp/127.0.0.1:{port}")];
        config.zenoh.connect.clear();
        let config = Arc::new(config);
        let keys = vec![config.load_pose_key(), config.robot_pose_key(0)];
        let link = MocapLink::open(&config.zenoh, &keys, &config.frame).await?;
        let tokens = ServerTokens::generate();
        let host = Arc::new(
            Host::new(tokens.clone(), Limits::default(), None).with_real_world(RealWorld {
                link,
                config: config.clone(),
            }),
        );
        let (listener, addr) = grpc::bind("127.0.0.1:0".parse()?).await?;
        tokio::spawn(grpc::serve(host.clone(), listener, None, std::future::pending()));

        // The peer: mocap driver and robot.
        let peer = zenoh::open(zenoh_config(&towline_server::mocap::fake::fake_zenoh(&config))?).await?;
        let (_, map, _, _) = towline_server::mocap::world::static_map(&config)?;
        let twists: Arc<Mutex<Vec<(Instant, f32)>>> = Arc::new(Mutex::new(Vec::new()));
        let sink = twists.clone();
        let _sub = peer
            .declare_subscriber(config.cmd_key(0))
            .callback(move |s| {
                if let Ok(t) = wire::decode_twist(&s.payload().to_bytes()) {
                    sink.lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .push((Instant::now(), t.forward));
                }
            })
            .await?;
        let publish = |robot: Pose2| {
            let (peer, config, load) = (peer.clone(), config.clone(), map.load);
            async move {
                peer.put(config.load_pose_key(), wire::encode_pose(load, &config.frame, 0.0))
                    .await?;
                peer.put(config.robot_pose_key(0), wire::encode_pose(robot, &config.frame, 0.0))
                    .await?;
                Ok::<(), zenoh::Error>(())
            }
        };
        let start = map.robots[0];
        // A fresh lockstep episode and its seat stream (the world's time
        // limit ends an episode after some hundred ticks).
        let open_seat = || async {
            let created = loop {
                publish(start).await?;
                let options = EpisodeOptions {
                    clock: ClockMode::Lockstep,
                    ..EpisodeOptions::default()
                };
                let ec = towline_server::world::EpisodeConfig::new(
                    towline_server::world::scenario::Scenario::named("random")?,
                    1,
                    0,
                );
                match tokio::task::block_in_place(|| host.create_episode(ec, options, false)) {
                    Ok(c) => break c,
                    Err(_) => tokio::time::sleep(Duration::from_millis(20)).await,
                }
            };
            let channel = tonic::transport::Endpoint::from_shared(format!("http://{addr}"))?
                .tcp_nodelay(true)
                .connect()
                .await?;
            let token: tonic::metadata::MetadataValue<_> = format!("Bearer {}", created.seats[0].1).parse()?;
            let mut seat = pb::seat_client::SeatClient::with_interceptor(channel, move |mut r: tonic::Request<()>| {
                r.metadata_mut().insert("authorization", token.clone());
                Ok(r)
            });
            let (tx, rx) = tokio::sync::mpsc::channel(4);
            let updates = seat
                .drive(tokio_stream::wrappers::ReceiverStream::new(rx))
                .await?
                .into_inner();
            Ok::<_, Err>((tx, updates))
        };
        let (mut tx, mut updates) = open_seat().await?;
        let (mut to_obs, mut to_cmd, mut total) = (Vec::new(), Vec::new(), Vec::new());
        let mut last_x = f32::NAN;
        'rounds: for round in 0..rounds + 20 {
            // Move the robot 1 mm along x (alternating back), publish, time.
            let shift = if round % 2 == 0 { 0.001 } else { 0.0 };
            let pose = Pose2::new(start.x + shift, start.y, start.yaw);
            let t0 = Instant::now();
            publish(pose).await?;
            // Answer observations (zero) until one shows the new pose.
            let (t1, tick) = loop {
                let u = updates.next().await.ok_or("the seat stream ended")??;
                if let Some(pb::seat_update::Update::End(_)) = &u.update {
                    // Not measured: the new episode starts from the new pose.
                    (tx, updates) = open_seat().await?;
                    last_x = f32::NAN;
                    continue 'rounds;
                }
                if let Some(pb::seat_update::Update::Observation(o)) = u.update {
                    let tick = o.tick;
                    let x = o.vector.first().copied().unwrap_or(f32::NAN);
                    if (x - last_x).abs() > 5e-4 {
                        last_x = x;
                        break (Instant::now(), tick);
                    }
                    last_x = x;
                    tx.send(pb::SeatCommand { tick, twist: None }).await?;
                }
            };
            // Answer it with a command that names this round.
            let forward = 0.01 + (round % 50) as f32 * 0.01;
            let sent = Instant::now();
            tx.send(pb::SeatCommand {
                tick,
                twist: Some(pb::Twist {
                    forward,
                    lateral: 0.0,
                    yaw_rate: 0.0,
                }),
            })
            .await?;
            let t2 = loop {
                let found = twists
                    .lock()
                    .unwrap_or_else(|p| p.into_inner())
                    .iter()
                    .find(|(at, f)| *at >= sent && (*f - forward).abs() < 1e-6)
                    .map(|(at, _)| *at);
                if let Some(at) = found {
                    break at;
                }
                if sent.elapsed() > Duration::from_secs(5) {
                    return Err("no cmd_vel within 5 s".into());
                }
                tokio::time::sleep(Duration::from_micros(50)).await;
            };
            if round >= 20 {
                to_obs.push((t1 - t0).as_secs_f64() * 1e6);
                to_cmd.push((t2 - sent).as_secs_f64() * 1e6);
                total.push((t2 - t0).as_secs_f64() * 1e6);
            }
        }
        Ok(RealBench {
            rounds: total.len(),
            pose_to_observation_p50_us: quantile(&mut to_obs, 0.5),
            pose_to_observation_p99_us: quantile(&mut to_obs, 0.99),
            command_to_twist_p50_us: quantile(&mut to_cmd, 0.5),
            command_to_twist_p99_us: quantile(&mut to_cmd, 0.99),
            pose_to_twist_p50_us: quantile(&mut total, 0.5),
            pose_to_twist_p99_us: quantile(&mut total, 0.99),
        })
    })
}
