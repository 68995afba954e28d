//! Many episodes stepped at once, for trainers: one call steps every episode,
//! spread over a persistent pool of worker threads when asked (episodes are
//! independent, so the result is the same for any thread count).
//!
//! The pool is rayon's: its threads live as long as the batch, so a step costs
//! no thread spawns, and work stealing evens out episodes of unequal cost (one
//! that ends and regenerates its map takes longer than one that only steps).

use rayon::prelude::*;

use super::episode::{Command, Episode, EpisodeError, StepOutcome};

/// A batch of independent episodes.
pub struct BatchSim {
    /// The episodes, in a fixed order.
    pub episodes: Vec<Episode>,
    pool: Option<rayon::ThreadPool>,
}

impl BatchSim {
    /// A batch stepping on `threads` threads (1 = the calling thread only; a
    /// pool that cannot be started also falls back to the calling thread).
    pub fn new(episodes: Vec<Episode>, threads: usize) -> Self {
        let pool = (threads > 1)
            .then(|| {
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .thread_name(|k| format!("towline-batch-{k}"))
                    .build()
                    .ok()
            })
            .flatten();
        Self { episodes, pool }
    }

    /// Worker threads used per step.
    pub fn threads(&self) -> usize {
        self.pool.as_ref().map_or(1, |p| p.current_num_threads())
    }

    /// `f(i, episode i)` for every episode, on the pool; results in episode order.
    pub fn map_mut<T: Send>(&mut self, f: impl Fn(usize, &mut Episode) -> T + Sync) -> Vec<T> {
        match &self.pool {
            Some(pool) => pool.install(|| self.episodes.par_iter_mut().enumerate().map(|(i, e)| f(i, e)).collect()),
            None => self.episodes.iter_mut().enumerate().map(|(i, e)| f(i, e)).collect(),
        }
    }

    /// `f(i, episode i)` for every episode, read-only, on the pool.
    pub fn map<T: Send>(&self, f: impl Fn(usize, &Episode) -> T + Sync) -> Vec<T> {
        match &self.pool {
            Some(pool) => pool.install(|| self.episodes.par_iter().enumerate().map(|(i, e)| f(i, e)).collect()),
            None => self.episodes.iter().enumerate().map(|(i, e)| f(i, e)).collect(),
        }
    }

    /// Steps episode i with `commands[i]` for every i (missing = no
    /// commands). Each result is that episode's alone: one episode's error
    /// never touches another.
    pub fn step(&mut self, commands: &[Vec<Command>]) -> Vec<Result<StepOutcome, EpisodeError>> {
        self.map_mut(|i, e| e.step(commands.get(i).map_or(&[], Vec::as_slice)))
    }
}
