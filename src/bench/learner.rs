//! `towline bench learner`: the learner's throughput on the update shapes
//! of the curriculum (the shipped recipe's envs, rollout length, epochs and
//! minibatches at a team size), on one and more threads: agent-sample-epochs
//! per second (each agent-step of a rollout counts once per PPO epoch:
//! forward, backward and Adam for the actor and the critic), and the whole
//! training cycle's agent-steps per second (collection included, embedded
//! server, no overlap).

use serde::Serialize;

use towline_trainer::config::PpoConfig;

use towline_trainer::error::TrainError;

use towline_trainer::mappo::Trainer;

use super::median;

/// One shape on one thread count.
#[derive(Clone, Debug, Serialize)]
pub struct LearnerRow {
    /// Robots per episode.
    pub robots: usize,
    /// Episodes of the batch.
    pub envs: usize,
    /// Steps per rollout.
    pub rollout_steps: usize,
    /// PPO epochs per update.
    pub epochs: usize,
    /// Learner threads.
    pub threads: usize,
    /// Updates measured.
    pub updates: usize,
    /// Median learning time of an update (s).
    pub learn_s: f64,
    /// Median collection time of an update (s).
    pub collect_s: f64,
    /// Agent-sample-epochs per second of learning.
    pub agent_sample_epochs_per_s: f64,
    /// Agent-steps per second of the whole cycle.
    pub cycle_agent_steps_per_s: f64,
}

/// Measures `updates` updates of `base` at each team size of `robots` on
/// each thread count of `threads`; `progress(done, total)` after each.
pub fn run(
    base: &PpoConfig,
    robots: &[usize],
    threads: &[usize],
    updates: usize,
    mut progress: impl FnMut(usize, usize),
) -> Result<Vec<LearnerRow>, TrainError> {
    let mut rows = Vec::new();
    let total = robots.len() * threads.len() * updates;
    let mut done = 0;
    for &n in robots {
        for &t in threads {
            let config = PpoConfig {
                robots: n,
                learner_threads: t,
                overlap: false,
                ..base.clone()
            };
            let mut trainer = Trainer::new(config.clone(), &[])?;
            let (mut learn, mut collect, mut cycle) = (Vec::new(), Vec::new(), Vec::new());
            for _ in 0..updates {
                let t0 = std::time::Instant::now();
                let log = trainer.iterate()?;
                cycle.push(t0.elapsed().as_secs_f64());
                learn.push(f64::from(log.learn_seconds));
                collect.push(f64::from(log.env_seconds));
                done += 1;
                progress(done, total);
            }
            let samples = (config.envs * n * config.rollout_steps) as f64;
            let learn_s = median(learn);
            rows.push(LearnerRow {
                robots: n,
                envs: config.envs,
                rollout_steps: config.rollout_steps,
                epochs: config.ppo_epochs,
                threads: t,
                updates,
                learn_s,
                collect_s: median(collect),
                agent_sample_epochs_per_s: samples * config.ppo_epochs as f64 / learn_s,
                cycle_agent_steps_per_s: samples / median(cycle),
            });
        }
    }
    Ok(rows)
}
