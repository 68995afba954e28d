//! Many episodes stepped at once, for trainers: one call steps every episode,
//! split over worker threads when asked (episodes are independent, so the
//! result is the same for any thread count).

use super::episode::{Command, EpisodeError, SimEpisode, StepOutcome};

/// A batch of independent episodes.
pub struct BatchSim {
    /// The episodes, in a fixed order.
    pub episodes: Vec<SimEpisode>,
    threads: usize,
}

impl BatchSim {
    /// A batch stepping on `threads` threads (1 = the calling thread only).
    pub fn new(episodes: Vec<SimEpisode>, threads: usize) -> Self {
        Self {
            episodes,
            threads: threads.max(1),
        }
    }

    /// Worker threads used per step.
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Steps episode i with `commands[i]` for every i. Each result is that
    /// episode's alone: one episode's error never touches another.
    pub fn step(&mut self, commands: &[Vec<Command>]) -> Vec<Result<StepOutcome, EpisodeError>> {
        let n = self.episodes.len();
        let mut results: Vec<Option<Result<StepOutcome, EpisodeError>>> = (0..n).map(|_| None).collect();
        let empty: Vec<Command> = Vec::new();
        let cmd = |i: usize| commands.get(i).unwrap_or(&empty);
        if self.threads == 1 || n < 2 {
            for (i, (e, r)) in self.episodes.iter_mut().zip(results.iter_mut()).enumerate() {
                *r = Some(e.step(cmd(i)));
            }
        } else {
            let chunk = n.div_ceil(self.threads);
            std::thread::scope(|s| {
                for (c, (eps, res)) in self
                    .episodes
                    .chunks_mut(chunk)
                    .zip(results.chunks_mut(chunk))
                    .enumerate()
                {
                    let cmd = &cmd;
                    s.spawn(move || {
                        for (k, (e, r)) in eps.iter_mut().zip(res.iter_mut()).enumerate() {
                            *r = Some(e.step(cmd(c * chunk + k)));
                        }
                    });
                }
            });
        }
        results
            .into_iter()
            .map(|r| r.unwrap_or(Err(EpisodeError::Ended("not stepped"))))
            .collect()
    }
}
