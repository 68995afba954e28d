//! The paper's centralized comparison (its Fig. 11 and Sec. VI): one planner
//! that sees the global state and decides the joint command of every robot,
//! by sampling-based model-predictive control (MPPI). Its model is the world
//! itself: every sample is rolled out on a copy of the episode
//! ([`Episode::try_clone`]), the copies stepped in parallel with rayon, so the
//! comparison gives the centralized method its best case (a perfect model).
//!
//! The cost of a rollout is the negated team reward of the paper (the load's
//! progress along the A* path plus α per step at the goal, α kept for every
//! step of the horizon after a goal), a collision is infinitely costly (a
//! later one ranked before an earlier one), and at the horizon each robot
//! pays its distance to a towing slot a cable's length beyond its
//! attachment toward the local goal (without it a robot that starts behind
//! the load sees no reward within the horizon and wanders).
//!
//! Not decentralized: one process decides for the whole team from the
//! global state, which is exactly what the paper's method avoids.

use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use towline_core::policy::{action_to_twist, ACTION_HIGH, ACTION_LOW};
use towline_server::world::metrics::EpisodeMetrics;
use towline_server::world::randomize::WorldRng;
use towline_server::world::{Command, EndCause, Episode, EpisodeError, RobotId};

/// Sample budget and cost shape of the planner (every field has a default,
/// so a JSON config names only what it changes).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MppiConfig {
    /// Control steps each rollout looks ahead (default 15 = 1.5 s).
    pub horizon: usize,
    /// Sampled joint command sequences per iteration (default 64).
    pub samples: usize,
    /// Sampling rounds per replanning step, each around the last one's
    /// weighted mean (default 1).
    pub iterations: usize,
    /// Standard deviation of the sampling noise, in units of the robots'
    /// command limits (default 0.5).
    pub noise_std: f32,
    /// Softmax temperature of the sample weights, relative to the spread of
    /// the non-colliding samples' costs (default 0.3).
    pub temperature: f32,
    /// Cost per metre of each robot's distance to its towing slot at the
    /// horizon (default 0.3).
    pub slot_weight: f32,
    /// Seed of the sampling noise (mixed with the episode's seed).
    pub seed: u64,
}

impl Default for MppiConfig {
    fn default() -> Self {
        Self {
            horizon: 15,
            samples: 64,
            iterations: 1,
            noise_std: 0.5,
            temperature: 0.3,
            slot_weight: 0.3,
            seed: 0,
        }
    }
}

impl MppiConfig {
    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |name: &str, ok: bool| {
            if ok {
                Ok(())
            } else {
                Err(format!("{name}: must be positive"))
            }
        };
        positive("horizon", self.horizon > 0)?;
        positive("samples", self.samples > 0)?;
        positive("iterations", self.iterations > 0)?;
        positive("noise_std", self.noise_std.is_finite() && self.noise_std > 0.0)?;
        positive("temperature", self.temperature.is_finite() && self.temperature > 0.0)?;
        if !(self.slot_weight.is_finite() && self.slot_weight >= 0.0) {
            return Err("slot_weight: must be zero or positive".into());
        }
        Ok(())
    }

    /// Rollout steps per replanning step: samples × iterations × horizon.
    pub fn rollout_steps(&self) -> usize {
        self.samples * self.iterations * self.horizon
    }

    /// A short label of the sample budget, e.g. `MPPI 64 × 1 × 15 steps`.
    pub fn label(&self) -> String {
        format!(
            "MPPI {} samples × {} iteration(s) × {} steps",
            self.samples, self.iterations, self.horizon
        )
    }
}

/// The cost of a rollout that collides after `step` of `horizon` steps:
/// above every cost a rollout without collision can reach, and lower for a
/// later collision.
fn collision_cost(step: usize, horizon: usize) -> f64 {
    1.0e6 + (horizon - step) as f64
}

/// Whether a cost is a collision's.
fn collided(cost: f64) -> bool {
    cost >= 1.0e6
}

/// The planner's state between replanning steps: the nominal joint
/// command sequence (horizon × robots × 3 actions, in units of the limits)
/// and its noise stream.
pub struct Mppi {
    config: MppiConfig,
    robots: Vec<RobotId>,
    nominal: Vec<[f32; 3]>,
    rng: WorldRng,
}

impl Mppi {
    /// A planner for one episode of seed `episode_seed`.
    pub fn new(config: MppiConfig, episode_seed: u64) -> Result<Self, String> {
        config.validate()?;
        let rng = WorldRng::seed_from_u64(config.seed ^ episode_seed.rotate_left(17) ^ 0x6d70_7069);
        Ok(Self {
            config,
            robots: Vec::new(),
            nominal: Vec::new(),
            rng,
        })
    }

    /// The config.
    pub fn config(&self) -> &MppiConfig {
        &self.config
    }

    /// The joint command for the episode's next step: `iterations` rounds of
    /// `samples` rollouts of the horizon on copies of `episode`, weighted by
    /// their costs; the nominal sequence then shifts by one step.
    pub fn plan(&mut self, episode: &Episode) -> Result<Vec<Command>, EpisodeError> {
        let robots = episode.robot_ids();
        let (h, n) = (self.config.horizon, robots.len());
        if robots != self.robots {
            // A new episode, or robots came or went: start from standing still.
            self.robots = robots.clone();
            self.nominal = vec![[0.0; 3]; h * n];
        }
        let noise = Normal::new(0.0, self.config.noise_std).map_err(|e| EpisodeError::InvalidConfig {
            field: "noise_std".into(),
            problem: e.to_string(),
        })?;
        for _ in 0..self.config.iterations {
            // Sample 0 is the nominal sequence itself; the noise is drawn in
            // order before the parallel part, so a seed gives one plan.
            let candidates: Vec<Vec<[f32; 3]>> = (0..self.config.samples)
                .map(|k| {
                    self.nominal
                        .iter()
                        .map(|a| {
                            std::array::from_fn(|d| {
                                let e = if k == 0 { 0.0 } else { noise.sample(&mut self.rng) };
                                (a[d] + e).clamp(ACTION_LOW[d], ACTION_HIGH[d])
                            })
                        })
                        .collect()
                })
                .collect();
            let costs: Vec<f64> = candidates
                .par_iter()
                .map(|u| rollout_cost(episode, &robots, u, &self.config))
                .collect::<Result<_, _>>()?;
            self.nominal = weighted_mean(&candidates, &costs, self.config.temperature);
        }
        let first = &self.nominal[..n];
        let commands = robots
            .iter()
            .zip(first)
            .map(|(&robot, a)| Command {
                robot,
                twist: action_to_twist(a),
            })
            .collect();
        // Warm start: the plan shifted by one step, its last step repeated.
        self.nominal.drain(..n);
        let last = self.nominal[self.nominal.len() - n..].to_vec();
        self.nominal.extend(last);
        Ok(commands)
    }
}

/// The cost-weighted mean of the candidates: weights exp(−(c − c_min) / (T ·
/// spread)) with the spread of the non-colliding costs, so a colliding
/// sample weighs nothing beside one that does not collide.
fn weighted_mean(candidates: &[Vec<[f32; 3]>], costs: &[f64], temperature: f32) -> Vec<[f32; 3]> {
    let min = costs.iter().copied().fold(f64::INFINITY, f64::min);
    let safe: Vec<f64> = costs.iter().copied().filter(|c| !collided(*c)).collect();
    let pool = if safe.is_empty() { costs } else { &safe };
    let max = pool.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let scale = f64::from(temperature) * (max - min).max(1e-9);
    let weights: Vec<f64> = costs.iter().map(|c| (-(c - min) / scale).exp()).collect();
    let total: f64 = weights.iter().sum();
    let mut mean = vec![[0.0f32; 3]; candidates[0].len()];
    for (u, w) in candidates.iter().zip(&weights) {
        let w = (w / total) as f32;
        for (m, a) in mean.iter_mut().zip(u) {
            for d in 0..3 {
                m[d] += w * a[d];
            }
        }
    }
    mean
}

/// The cost of the joint command sequence `u` (horizon × robots) rolled out
/// on a copy of `episode`.
fn rollout_cost(
    episode: &Episode,
    robots: &[RobotId],
    u: &[[f32; 3]],
    config: &MppiConfig,
) -> Result<f64, EpisodeError> {
    let mut copy = episode.try_clone().ok_or_else(|| EpisodeError::InvalidConfig {
        field: "world".into(),
        problem:
            "the centralized planner rolls out on copies of the world, and this world cannot be copied (the real world)"
                .into(),
    })?;
    let alpha = f64::from(copy.config().sim.alpha());
    let (h, n) = (config.horizon, robots.len());
    let mut cost = 0.0;
    for t in 0..h {
        let commands: Vec<Command> = robots
            .iter()
            .zip(&u[t * n..(t + 1) * n])
            .map(|(&robot, a)| Command {
                robot,
                twist: action_to_twist(a),
            })
            .collect();
        let outcome = copy.step(&commands)?;
        cost -= f64::from(outcome.reward);
        match outcome.end {
            None => {}
            Some(EndCause::Goal) => return Ok(cost - alpha * (h - t - 1) as f64),
            Some(EndCause::Collision { .. }) => return Ok(collision_cost(t, h)),
            Some(_) => return Ok(cost),
        }
    }
    Ok(cost + f64::from(config.slot_weight) * slot_distance(&copy))
}

/// Summed distance (m) of every robot to its towing slot: a cable's length
/// beyond its attachment point, on the side of the local goal.
fn slot_distance(episode: &Episode) -> f64 {
    let world = episode.world();
    let load = world.load_pose().position();
    let toward = (episode.local_goal() - load).normalize_or_zero();
    world
        .robots()
        .iter()
        .filter_map(|r| {
            let pose = world.robot_pose(r.id)?;
            let slot = world.attachment_point(r) + toward * r.dynamics.cable_length;
            Some(f64::from((pose.position() - slot).length()))
        })
        .sum()
}

/// Runs `episode` to its end under the planner; its metrics. `on_step` sees
/// the episode after every step.
pub fn run_episode(
    episode: &mut Episode,
    planner: &mut Mppi,
    mut on_step: impl FnMut(&Episode),
) -> Result<EpisodeMetrics, EpisodeError> {
    on_step(episode);
    while episode.end().is_none() {
        let commands = planner.plan(episode)?;
        episode.step(&commands)?;
        on_step(episode);
    }
    Ok(episode.metrics())
}

/// Wall time (s) of each replanning step over the first `steps` steps of
/// an episode of `config` under the planner `mppi` (fewer if it ends
/// first): what the paper's Fig. 11 plots for the centralized method.
pub fn planning_times(
    episode_config: towline_server::world::EpisodeConfig,
    mppi: &MppiConfig,
    steps: usize,
) -> Result<Vec<f64>, EpisodeError> {
    let seed = episode_config.seed;
    let mut episode = Episode::new(episode_config)?;
    let mut planner = Mppi::new(mppi.clone(), seed).map_err(|problem| EpisodeError::InvalidConfig {
        field: "mppi".into(),
        problem,
    })?;
    let mut times = Vec::with_capacity(steps);
    while times.len() < steps && episode.end().is_none() {
        let started = std::time::Instant::now();
        let commands = planner.plan(&episode)?;
        times.push(started.elapsed().as_secs_f64());
        episode.step(&commands)?;
    }
    Ok(times)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_config_out_of_range_is_refused_by_name() {
        let bad = |c: MppiConfig| c.validate().unwrap_err();
        assert!(bad(MppiConfig {
            samples: 0,
            ..MppiConfig::default()
        })
        .starts_with("samples:"));
        assert!(bad(MppiConfig {
            noise_std: f32::NAN,
            ..MppiConfig::default()
        })
        .starts_with("noise_std:"));
        assert!(bad(MppiConfig {
            slot_weight: -1.0,
            ..MppiConfig::default()
        })
        .starts_with("slot_weight:"));
        assert_eq!(MppiConfig::default().validate(), Ok(()));
        assert_eq!(MppiConfig::default().rollout_steps(), 64 * 15);
        let parsed: MppiConfig = serde_json::from_str(r#"{"samples": 16}"#).expect("partial config");
        assert_eq!((parsed.samples, parsed.horizon), (16, 15));
        assert!(serde_json::from_str::<MppiConfig>(r#"{"sample": 16}"#).is_err());
    }

    #[test]
    fn a_colliding_sample_weighs_nothing_beside_a_safe_one() {
        let candidates = vec![vec![[1.0, 0.0, 0.0]], vec![[0.0, 1.0, 0.0]], vec![[0.0, 0.0, 1.0]]];
        // Sample 2 collides; samples 0 and 1 differ by the whole spread.
        let mean = weighted_mean(&candidates, &[-2.0, -1.0, collision_cost(3, 15)], 1.0);
        let e = (-1.0f32).exp();
        assert!((mean[0][0] - 1.0 / (1.0 + e)).abs() < 1e-6, "{mean:?}");
        assert!((mean[0][1] - e / (1.0 + e)).abs() < 1e-6, "{mean:?}");
        assert_eq!(mean[0][2], 0.0);
        // All colliding: the latest collision weighs most.
        let mean = weighted_mean(&candidates[..2], &[collision_cost(10, 15), collision_cost(2, 15)], 0.1);
        assert!(mean[0][0] > 0.99, "{mean:?}");
    }
}
