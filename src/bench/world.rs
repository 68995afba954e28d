//! `towline bench world`: how fast the simulated world steps.
//!
//! Figures: single-thread control steps/s and agent-steps/s (physics plus
//! every robot's observation) per team size with the split between the two
//! stages, map generation time, and the two-thread batched figure.

use std::time::{Duration, Instant};

use serde::Serialize;

use super::median;

use towline_core::twist::Twist;
use towline_server::world::batch::BatchSim;
use towline_server::world::map;
use towline_server::world::params::SimParams;
use towline_server::world::randomize::{self, RobotDynamics, Stream};
use towline_server::world::scenario::Scenario;
use towline_server::world::{Command, Episode, EpisodeConfig, EpisodeError};

/// Stepping speed for one team size, one thread.
#[derive(Clone, Debug, Serialize)]
pub struct StepRow {
    /// Team size.
    pub robots: usize,
    /// Control steps per second.
    pub control_steps_per_s: f64,
    /// Control steps × robots per second.
    pub agent_steps_per_s: f64,
    /// Physics time per control step (µs).
    pub physics_us: f64,
    /// Observation time per control step, all robots (µs).
    pub observe_us: f64,
}

/// Map generation time for one team size.
#[derive(Clone, Debug, Serialize)]
pub struct MapRow {
    /// Team size.
    pub robots: usize,
    /// Median time per map (ms).
    pub median_ms: f64,
    /// 99th percentile (ms).
    pub p99_ms: f64,
}

/// Batched stepping on one and on two threads.
#[derive(Clone, Debug, Serialize)]
pub struct BatchRow {
    /// Episodes in the batch.
    pub episodes: usize,
    /// Robots per episode.
    pub robots: usize,
    /// Agent-steps/s on one thread.
    pub one_thread: f64,
    /// Agent-steps/s on two threads.
    pub two_threads: f64,
    /// Median over alternating blocks of two_threads / one_thread.
    pub speedup: f64,
}

/// All world benchmark figures.
#[derive(Clone, Debug, Serialize)]
pub struct WorldBench {
    /// Per team size, one thread.
    pub stepping: Vec<StepRow>,
    /// Map generation.
    pub maps: Vec<MapRow>,
    /// Batched, 1 vs 2 threads.
    pub batched: BatchRow,
}

fn random_scenario() -> Result<Scenario, EpisodeError> {
    Scenario::named("random").map_err(|e| EpisodeError::InvalidConfig {
        field: "scenario".into(),
        problem: e.to_string(),
    })
}

/// A deterministic, varied command pattern that keeps robots moving.
fn pattern(robot: u32, t: f32) -> Twist {
    let k = robot as f32;
    Twist {
        forward: 0.35 + 0.25 * (0.9 * t + k).sin(),
        lateral: 0.1 * (1.3 * t + 2.0 * k).sin(),
        yaw_rate: 0.6 * (0.7 * t + k).sin(),
    }
}

fn commands(e: &Episode) -> Vec<Command> {
    e.observations()
        .iter()
        .map(|o| Command {
            robot: o.robot,
            twist: pattern(o.robot.0, e.time()),
        })
        .collect()
}

/// Steps `robots`-robot episodes of the random scenario for about `seconds`
/// of stepping time on this thread, in [`BLOCKS`] blocks; episodes that end
/// are replaced (the replacement is not timed). Rates are the median block's.
pub fn stepping(robots: usize, seconds: f64) -> Result<StepRow, EpisodeError> {
    let scenario = random_scenario()?;
    let mut seed = 0u64;
    let mut episode = Episode::new(EpisodeConfig::new(scenario.clone(), robots, seed))?;
    let mut blocks: Vec<(f64, f64, f64)> = Vec::with_capacity(BLOCKS);
    for _ in 0..BLOCKS {
        let (mut steps, mut busy) = (0u64, Duration::ZERO);
        let (mut physics, mut observe) = (Duration::ZERO, Duration::ZERO);
        let mut base = episode.stage_times();
        while busy.as_secs_f64() < seconds / BLOCKS as f64 {
            let cmds = commands(&episode);
            let t = Instant::now();
            episode.step(&cmds)?;
            busy += t.elapsed();
            steps += 1;
            if episode.end().is_some() {
                physics += episode.stage_times().physics - base.physics;
                observe += episode.stage_times().observe - base.observe;
                seed += 1;
                episode = Episode::new(EpisodeConfig::new(scenario.clone(), robots, seed))?;
                base = episode.stage_times();
            }
        }
        physics += episode.stage_times().physics - base.physics;
        observe += episode.stage_times().observe - base.observe;
        let n = steps as f64;
        blocks.push((
            n / busy.as_secs_f64(),
            physics.as_secs_f64() * 1e6 / n,
            observe.as_secs_f64() * 1e6 / n,
        ));
    }
    blocks.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (sps, physics_us, observe_us) = blocks[BLOCKS / 2];
    Ok(StepRow {
        robots,
        control_steps_per_s: sps,
        agent_steps_per_s: sps * robots as f64,
        physics_us,
        observe_us,
    })
}

/// Timing blocks per stepping figure; the median block is reported.
pub const BLOCKS: usize = 5;

/// Times `count` random-scenario map generations for `robots` robots.
pub fn map_generation(robots: usize, count: usize) -> Result<MapRow, EpisodeError> {
    let scenario = random_scenario()?;
    let sim = SimParams::default();
    let ranges = towline_server::world::params::RandomizationParams::default();
    let mut times = Vec::with_capacity(count);
    for seed in 0..count as u64 {
        let mut dyn_rng = randomize::rng_for(seed, Stream::Dynamics);
        let cables: Vec<f32> = (0..robots)
            .map(|_| RobotDynamics::draw(&mut dyn_rng, &ranges).cable_length)
            .collect();
        let mut rng = randomize::rng_for(seed, Stream::Map);
        let t = Instant::now();
        map::generate(&scenario, &cables, &sim, &mut rng)?;
        times.push(t.elapsed().as_secs_f64() * 1e3);
    }
    times.sort_by(f64::total_cmp);
    Ok(MapRow {
        robots,
        median_ms: times[times.len() / 2],
        p99_ms: times[(times.len() * 99 / 100).min(times.len() - 1)],
    })
}

/// Steps a batch of `episodes` × `robots` for `steps` batch steps on `threads`.
pub fn batched_rate(episodes: usize, robots: usize, steps: usize, threads: usize) -> Result<f64, EpisodeError> {
    let scenario = random_scenario()?;
    let eps = (0..episodes as u64)
        .map(|s| Episode::new(EpisodeConfig::new(scenario.clone(), robots, s)))
        .collect::<Result<Vec<_>, _>>()?;
    let mut batch = BatchSim::new(eps, threads);
    let mut next_seed = episodes as u64;
    let (mut busy, mut agent_steps) = (Duration::ZERO, 0u64);
    for _ in 0..steps {
        let cmds: Vec<Vec<Command>> = batch.episodes.iter().map(commands).collect();
        let t = Instant::now();
        batch.step(&cmds);
        busy += t.elapsed();
        agent_steps += cmds.iter().map(|c| c.len() as u64).sum::<u64>();
        for e in batch.episodes.iter_mut().filter(|e| e.end().is_some()) {
            *e = Episode::new(EpisodeConfig::new(scenario.clone(), robots, next_seed))?;
            next_seed += 1;
        }
    }
    Ok(agent_steps as f64 / busy.as_secs_f64())
}

/// Runs every world benchmark; `seconds` is the stepping time per team size.
pub fn world(seconds: f64) -> Result<WorldBench, EpisodeError> {
    let stepping = [1, 2, 4, 12]
        .iter()
        .map(|&n| self::stepping(n, seconds))
        .collect::<Result<Vec<_>, _>>()?;
    let maps = [1, 2, 4, 12]
        .iter()
        .map(|&n| map_generation(n, 200))
        .collect::<Result<Vec<_>, _>>()?;
    // Alternate one- and two-thread blocks so drift on a noisy machine hits both
    // alike; report the median block of each and the median of the pairs' ratios.
    let steps = ((seconds * 25.0) as usize).max(10);
    let mut pairs = Vec::with_capacity(BLOCKS);
    for _ in 0..BLOCKS {
        pairs.push((batched_rate(64, 4, steps, 1)?, batched_rate(64, 4, steps, 2)?));
    }
    let one = median(pairs.iter().map(|p| p.0).collect());
    let two = median(pairs.iter().map(|p| p.1).collect());
    let speedup = median(pairs.iter().map(|p| p.1 / p.0).collect());
    Ok(WorldBench {
        stepping,
        maps,
        batched: BatchRow {
            episodes: 64,
            robots: 4,
            one_thread: one,
            two_threads: two,
            speedup,
        },
    })
}
