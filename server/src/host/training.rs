//! Training batches: many independent episodes of one scenario and team size
//! stepped together, with auto-reset to fresh seeds.

use crate::world::batch::BatchSim;
use crate::world::metrics::EpisodeMetrics;
use crate::world::{Command, EndCause, Episode, EpisodeConfig, EpisodeError};
use towline_core::twist::Twist;

use super::HostError;

/// One episode's result of a batched step.
#[derive(Clone, Debug, PartialEq)]
pub struct StepResult {
    /// Team reward.
    pub reward: f32,
    /// Why the episode ended at this step (then it was reset).
    pub end: Option<EndCause>,
    /// The ended episode's metrics.
    pub final_metrics: Option<EpisodeMetrics>,
    /// Control steps from the end to the ended episode's T_max.
    pub steps_left: u64,
}

/// A batch of training episodes.
pub struct TrainingBatch {
    template: EpisodeConfig,
    /// The episodes.
    pub sim: BatchSim,
    /// The seed each episode is running.
    pub seeds: Vec<u64>,
    next_seed: u64,
}

fn invalid(e: EpisodeError) -> HostError {
    super::episode_refused(e)
}

impl TrainingBatch {
    /// `episodes` episodes of `template`, seeds `seed_base + i`.
    pub fn new(template: EpisodeConfig, episodes: usize, seed_base: u64, threads: usize) -> Result<Self, HostError> {
        let seeds: Vec<u64> = (0..episodes as u64).map(|i| seed_base + i).collect();
        let eps = seeds
            .iter()
            .map(|&seed| {
                Episode::new(EpisodeConfig {
                    seed,
                    ..template.clone()
                })
            })
            .collect::<Result<Vec<_>, _>>()
            .map_err(invalid)?;
        Ok(Self {
            template,
            sim: BatchSim::new(eps, threads),
            next_seed: seed_base + episodes as u64,
            seeds,
        })
    }

    /// Robots per episode.
    pub fn robots(&self) -> usize {
        self.template.robots
    }

    /// Resets every episode to `seeds` (one each), on the batch's threads.
    pub fn reset(&mut self, seeds: &[u64]) -> Result<(), HostError> {
        if seeds.len() != self.sim.episodes.len() {
            return Err(HostError::InvalidArgument {
                field: "seeds".into(),
                problem: format!("{} seeds for {} episodes", seeds.len(), self.sim.episodes.len()),
            });
        }
        let template = &self.template;
        let fresh = self.sim.map_mut(|k, e| {
            *e = Episode::new(EpisodeConfig {
                seed: seeds[k],
                ..template.clone()
            })?;
            Ok(())
        });
        fresh
            .into_iter()
            .collect::<Result<(), EpisodeError>>()
            .map_err(invalid)?;
        self.seeds = seeds.to_vec();
        Ok(())
    }

    /// `f(episode i, its seed)` for every episode, on the batch's threads.
    pub fn map<T: Send>(&self, f: impl Fn(&Episode, u64) -> T + Sync) -> Vec<T> {
        let seeds = &self.seeds;
        self.sim.map(|i, e| f(e, seeds[i]))
    }

    /// Steps every episode with `actions` (episodes × robots, episode-major,
    /// robots in observation order); ended episodes are reset to the next
    /// seed (in episode order). Every action is checked first: one bad value rejects the whole
    /// call, naming it, and no episode moves.
    pub fn step(&mut self, actions: &[Twist]) -> Result<Vec<StepResult>, HostError> {
        self.step_map(actions, |_, _, r, _| r.clone())
    }

    /// [`Self::step`], then `encode(episode, seed, result, ended)` for every
    /// episode on the batch's threads, after the ended ones were reset (so
    /// `episode` is the state the caller's next actions answer, and `ended`
    /// the episode that ended at this step, in its last state).
    pub fn step_map<T: Send>(
        &mut self,
        actions: &[Twist],
        encode: impl Fn(&Episode, u64, &StepResult, Option<&Episode>) -> T + Sync,
    ) -> Result<Vec<T>, HostError> {
        let expect = self.sim.episodes.iter().map(|e| e.observations().len()).sum::<usize>();
        if actions.len() != expect {
            return Err(HostError::InvalidArgument {
                field: "actions".into(),
                problem: format!(
                    "{} actions for {expect} robots in {} episodes",
                    actions.len(),
                    self.sim.episodes.len()
                ),
            });
        }
        for (k, a) in actions.iter().enumerate() {
            for (name, v) in [("forward", a.forward), ("lateral", a.lateral), ("yaw_rate", a.yaw_rate)] {
                if !v.is_finite() {
                    return Err(HostError::InvalidArgument {
                        field: format!("actions[{k}].{name}"),
                        problem: format!("{v} is not a finite number"),
                    });
                }
            }
        }
        let mut offset = 0;
        let commands: Vec<Vec<Command>> = self
            .sim
            .episodes
            .iter()
            .map(|e| {
                let c: Vec<Command> = e
                    .observations()
                    .iter()
                    .zip(&actions[offset..])
                    .map(|(o, &twist)| Command { robot: o.robot, twist })
                    .collect();
                offset += c.len();
                c
            })
            .collect();
        let outcomes = self.sim.step(&commands);
        // Seeds for the episodes that ended, in episode order, as if they
        // were reset one after another.
        let mut results = Vec::with_capacity(outcomes.len());
        let mut reseed = vec![None; outcomes.len()];
        for (i, outcome) in outcomes.into_iter().enumerate() {
            let outcome = outcome.map_err(|e| HostError::Internal(format!("episode {i}: {e}")))?;
            if outcome.end.is_some() {
                reseed[i] = Some(self.next_seed);
                self.seeds[i] = self.next_seed;
                self.next_seed += 1;
            }
            results.push(StepResult {
                reward: outcome.reward,
                end: outcome.end,
                final_metrics: None,
                steps_left: 0,
            });
        }
        let (template, seeds) = (&self.template, &self.seeds);
        let encoded = self.sim.map_mut(|i, e| {
            let mut r = results[i].clone();
            let Some(seed) = reseed[i] else {
                return Ok(encode(e, seeds[i], &r, None));
            };
            r.final_metrics = Some(e.metrics());
            r.steps_left = e.steps_left();
            let ended = std::mem::replace(
                e,
                Episode::new(EpisodeConfig {
                    seed,
                    ..template.clone()
                })?,
            );
            Ok(encode(e, seeds[i], &r, Some(&ended)))
        });
        encoded
            .into_iter()
            .collect::<Result<Vec<T>, EpisodeError>>()
            .map_err(invalid)
    }
}
