//! `towline fake-robots`: a zenoh peer that plays the robots and the motion
//! capture with the simulated physics. It subscribes to every robot's
//! `cmd_vel`, steps the physics in real time (10 ms steps), and publishes
//! every body's PoseStamped at the mocap rate, with the configured latency
//! and noise, so the whole real path runs on one machine.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};

use super::config::{RealConfig, ZenohConfig};
use super::link::zenoh_config;
use super::wire;
use crate::world::geometry::Pose2;
use crate::world::physics::Physics;
use crate::world::RobotId;
use towline_core::twist::Twist;

/// A robot's latest command and when it came.
type LatestCommand = Option<(Twist, Instant)>;

/// Counters of a fake-robots run.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FakeStats {
    /// Commands received.
    pub commands: u64,
    /// Commands that did not decode.
    pub bad_commands: u64,
    /// Poses published.
    pub poses: u64,
}

/// The zenoh settings the fake peer uses: its own, or connect to the
/// server's listen endpoints.
pub fn fake_zenoh(config: &RealConfig) -> ZenohConfig {
    config.fake.zenoh.clone().unwrap_or_else(|| ZenohConfig {
        listen: Vec::new(),
        connect: config.zenoh.listen.clone(),
        multicast_scouting: config.zenoh.multicast_scouting,
    })
}

/// Runs until `stop` resolves.
pub async fn run(config: Arc<RealConfig>, stop: impl std::future::Future<Output = ()>) -> Result<FakeStats, String> {
    let session = zenoh::open(zenoh_config(&fake_zenoh(&config))?)
        .await
        .map_err(|e| format!("opening the zenoh session: {e}"))?;
    let (ec, map, dynamics, load) = super::world::static_map(&config).map_err(|e| e.to_string())?;
    // 10 ms physics steps, one per loop turn.
    let mut sim = ec.sim.clone();
    sim.control_dt = sim.physics_dt();
    sim.substeps = 1;
    let mut physics = Physics::new(&map, &dynamics, load, &sim);
    let n = config.robots.len();
    let latest: Arc<Mutex<Vec<LatestCommand>>> = Arc::new(Mutex::new(vec![None; n]));
    let stats = Arc::new(Mutex::new(FakeStats::default()));
    let mut subscribers = Vec::new();
    for k in 0..n {
        let (latest, stats) = (latest.clone(), stats.clone());
        let sub = session
            .declare_subscriber(config.cmd_key(k))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let mut st = stats.lock().unwrap_or_else(|p| p.into_inner());
                match wire::decode_twist(&bytes) {
                    Ok(t) => {
                        st.commands += 1;
                        latest.lock().unwrap_or_else(|p| p.into_inner())[k] = Some((t, Instant::now()));
                    }
                    Err(_) => st.bad_commands += 1,
                }
            })
            .await
            .map_err(|e| format!("subscribing to {}: {e}", config.cmd_key(k)))?;
        subscribers.push(sub);
    }
    let every = ((1.0 / config.fake.mocap_rate_hz) / sim.control_dt).round().max(1.0) as u64;
    let latency = Duration::from_secs_f32(config.fake.latency_ms / 1e3);
    let noise = Normal::new(0.0f32, config.fake.noise_m.max(0.0)).map_err(|e| e.to_string())?;
    let mut rng = rand_pcg::Pcg64::seed_from_u64(config.seed);
    let watchdog = Duration::from_secs_f32(config.limits.watchdog_s);
    let started = Instant::now();
    let mut ticker = tokio::time::interval(Duration::from_secs_f32(sim.control_dt));
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    tokio::pin!(stop);
    let mut step = 0u64;
    loop {
        tokio::select! {
            _ = &mut stop => break,
            _ = ticker.tick() => {}
        }
        let commands: Vec<(RobotId, Twist)> = {
            let latest = latest.lock().unwrap_or_else(|p| p.into_inner());
            physics
                .robots()
                .iter()
                .filter_map(|r| {
                    let (t, at) = latest.get(r.id.0 as usize).copied().flatten()?;
                    (at.elapsed() <= watchdog).then_some((r.id, t))
                })
                .collect()
        };
        physics.set_commands(&commands);
        // A real robot does not stop at a touch: the server decides what a
        // contact means.
        let _ = physics.step();
        step += 1;
        if !step.is_multiple_of(every) {
            continue;
        }
        let stamp = started.elapsed().as_secs_f64();
        let mut jitter = |p: Pose2| Pose2::new(p.x + noise.sample(&mut rng), p.y + noise.sample(&mut rng), p.yaw);
        let mut out = vec![(config.load_pose_key(), jitter(physics.load_pose()))];
        for (k, r) in physics.robots().iter().enumerate() {
            if let Some(p) = physics.robot_pose(r.id) {
                out.push((config.robot_pose_key(k), jitter(p)));
            }
        }
        for (key, pose) in out {
            let bytes = wire::encode_pose(pose, &config.frame, stamp);
            let s = session.clone();
            stats.lock().unwrap_or_else(|p| p.into_inner()).poses += 1;
            if latency.is_zero() {
                let _ = s.put(key.as_str(), bytes).await;
            } else {
                tokio::spawn(async move {
                    tokio::time::sleep(latency).await;
                    let _ = s.put(key.as_str(), bytes).await;
                });
            }
        }
    }
    drop(subscribers);
    let _ = session.close().await;
    let st = *stats.lock().unwrap_or_else(|p| p.into_inner());
    Ok(st)
}
