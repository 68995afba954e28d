//! Rollouts through the training plane: the episodes and the recurrent
//! states that run across rollouts ([`Collector`]), and what one rollout
//! stores for the update ([`Rollout`]). A collector steps its episodes with
//! whichever actor and critic it is handed, so it can run on its own thread
//! with a snapshot of the networks while the learner updates the originals
//! (see [`crate::config::PpoConfig::overlap`]).

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use towline_agent::shield::ShieldConfig;
use towline_core::policy::{ActionDistribution, ACTION_HIGH, ACTION_LOW};
use towline_proto::v1 as pb;
use towline_server::world::observe::{GRID_CELLS, GRID_CHANNELS, VECTOR_DIM};

use crate::config::PpoConfig;
use crate::env::{Batch, BatchEnv, EnvError};
use crate::error::TrainError;
use crate::nets::{clipped_gaussian_log_prob, gaussian_log_prob, squashed_gaussian_log_prob, Actor, Critic};

/// Actor GRU width.
pub(crate) const ACTOR_H: usize = 128;
/// Critic GRU width.
pub(crate) const CRITIC_H: usize = 256;
/// Action dimensions (forward, lateral, yaw rate).
pub(crate) const ACTION: usize = 3;
/// Bytes of one agent's grids.
pub(crate) const GRID: usize = GRID_CHANNELS * GRID_CELLS;

/// One value per episode per step, `[T][E]`.
pub(crate) type PerStep = Vec<Vec<f32>>;

/// One rollout, step-major (T steps, E episodes, A agents, K teachers).
#[derive(Default)]
pub(crate) struct Rollout {
    pub(crate) vectors: Vec<Vec<f32>>,                      // [T][A·10]
    pub(crate) grids: Vec<Vec<u8>>,                         // [T][A·C·57·57]
    pub(crate) global: Vec<Vec<f32>>,                       // [T][E·Dc]
    pub(crate) actor_h: Vec<Vec<f32>>,                      // [T][A·128] (state before the step)
    pub(crate) teacher_out: Vec<Vec<(Vec<f32>, Vec<f32>)>>, // [T][K] (mean, std) [A·3] each
    pub(crate) critic_h: Vec<Vec<f32>>,                     // [T][E·256]
    pub(crate) starts: Vec<Vec<bool>>,                      // [T][E]: the step begins a new episode
    pub(crate) actions: Vec<Vec<f32>>,                      // [T][A·3]
    pub(crate) log_probs: Vec<Vec<f32>>,                    // [T][A]
    pub(crate) values: Vec<Vec<f32>>,                       // [T][E] (normalized)
    pub(crate) rewards: Vec<Vec<f32>>,                      // [T][E]
    pub(crate) ends: Vec<Vec<StepEnd>>,                     // [T][E]
    /// `[E]` (normalized): the critic's value of the state after the last
    /// step, from the same critic as `values`.
    pub(crate) last_values: Vec<f32>,
    /// Episodes that ended during the rollout.
    pub(crate) finished: usize,
    /// Of those, how many reached the goal.
    pub(crate) successes: usize,
    /// Their summed durations (s).
    pub(crate) duration_sum: f32,
    /// Wall time the collection took (s).
    pub(crate) seconds: f32,
    /// Action-mean components outside the action limits, of all seen.
    pub(crate) means_out_of_bounds: usize,
    pub(crate) means_seen: usize,
}

/// How a rollout step left its episode, for GAE.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum StepEnd {
    /// The episode goes on.
    Running,
    /// The load reached the goal with this many control steps left to its
    /// T_max: bootstrapped with `goal_value` (and, with
    /// `goal_alpha_to_timeout`, the α those steps would pay).
    Goal {
        /// Control steps from the end to T_max.
        steps_left: u64,
    },
    /// A collision (or an abort): nothing follows.
    Terminated,
    /// The timeout: bootstrapped with the value of the state it ended in.
    Truncated,
}

impl StepEnd {
    /// The end of a step from the training plane's flags.
    pub(crate) fn of(goal: Option<u64>, terminated: bool, truncated: bool) -> Self {
        match (goal, terminated, truncated) {
            (Some(steps_left), _, _) => Self::Goal { steps_left },
            (_, true, _) => Self::Terminated,
            (_, _, true) => Self::Truncated,
            _ => Self::Running,
        }
    }
}

/// The sizes and options a collector's rollouts have.
#[derive(Clone, Copy, Debug)]
pub(crate) struct RolloutShape {
    /// Episodes (E).
    pub(crate) envs: usize,
    /// Robots per episode (n).
    pub(crate) robots: usize,
    /// Steps per rollout (T).
    pub(crate) steps: usize,
    /// Width of the critic's vector input (own states + privileged values).
    pub(crate) critic_vector: usize,
    /// Whether the critic sees the privileged values (else they are zeroed).
    pub(crate) critic_privileged: bool,
    /// The density of the sampled actions ([`action_log_prob`]).
    pub(crate) density: ActionDensity,
    /// The safety shield each command passes before it is sent, if any.
    pub(crate) shield: Option<ShieldConfig>,
}

/// The density the log-probabilities of sampled pre-action values are
/// taken under, from the run's `action_distribution` and
/// `clipped_log_prob`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum ActionDensity {
    /// Clipped commands, the plain Gaussian density of the samples.
    Gaussian,
    /// Clipped commands, each with its tail's mass beyond a limit
    /// ([`clipped_gaussian_log_prob`]).
    ClippedTails,
    /// Squashed commands ([`squashed_gaussian_log_prob`]).
    Squashed,
}

impl ActionDensity {
    /// The density of `config`'s run.
    pub(crate) fn of(config: &PpoConfig) -> Self {
        match (config.action_distribution, config.clipped_log_prob) {
            (ActionDistribution::TanhSquashed, _) => Self::Squashed,
            (ActionDistribution::Clipped, true) => Self::ClippedTails,
            (ActionDistribution::Clipped, false) => Self::Gaussian,
        }
    }

    /// How the samples become commands.
    pub(crate) fn distribution(self) -> ActionDistribution {
        match self {
            Self::Squashed => ActionDistribution::TanhSquashed,
            Self::Gaussian | Self::ClippedTails => ActionDistribution::Clipped,
        }
    }

    /// Whether the action mean `m` of dimension `k` sits at a limit: beyond
    /// it when clipped, squashed to within 1 % of the range's edge
    /// (|m| > 2.3) when squashed.
    fn saturated(self, k: usize, m: f32) -> bool {
        match self {
            Self::Squashed => m.abs() > 2.3,
            Self::Gaussian | Self::ClippedTails => !(ACTION_LOW[k]..=ACTION_HIGH[k]).contains(&m),
        }
    }
}

/// Log-probability of pre-action values `x` (rows of [`ACTION`]) under the
/// actor's Gaussian (`mean`, `std`), as `density` takes it.
pub(crate) fn action_log_prob(
    density: ActionDensity,
    x: &Tensor,
    mean: &Tensor,
    std: &Tensor,
) -> candle_core::Result<Tensor> {
    match density {
        ActionDensity::Gaussian => gaussian_log_prob(x, mean, std),
        ActionDensity::ClippedTails => clipped_gaussian_log_prob(x, mean, std, &ACTION_LOW, &ACTION_HIGH),
        ActionDensity::Squashed => squashed_gaussian_log_prob(x, mean, std, &ACTION_LOW, &ACTION_HIGH),
    }
}

/// The training episodes and everything about them that outlives one
/// rollout: the latest observations, the recurrent states of the actor,
/// the critic and the teachers, and the sampling noise's RNG.
pub(crate) struct Collector {
    env: BatchEnv,
    batch: Batch,
    shape: RolloutShape,
    dev: Device,
    rng: rand_pcg::Pcg64Mcg,
    actor_h: Vec<f32>,
    critic_h: Vec<f32>,
    teacher_h: Vec<Vec<f32>>,
    starts: Vec<bool>,
}

impl Collector {
    /// Episodes of `env`, reset to `batch`, collected in rollouts of
    /// `shape`; `seed` seeds the action noise.
    pub(crate) fn new(env: BatchEnv, batch: Batch, shape: RolloutShape, seed: u64) -> Self {
        let (envs, robots) = (shape.envs, shape.robots);
        let mut c = Self {
            env,
            batch,
            shape,
            dev: Device::Cpu,
            rng: rand_pcg::Pcg64Mcg::seed_from_u64(seed),
            actor_h: vec![0.0; envs * robots * ACTOR_H],
            critic_h: vec![0.0; envs * CRITIC_H],
            teacher_h: Vec::new(),
            starts: vec![true; envs],
        };
        c.mask_privileged();
        c
    }

    /// Keeps recurrent states for `teachers` frozen actors from now on.
    pub(crate) fn set_teachers(&mut self, teachers: usize) {
        self.teacher_h = vec![vec![0.0; self.shape.envs * self.shape.robots * ACTOR_H]; teachers];
    }

    /// Servers lost and recovered from so far.
    pub(crate) fn recoveries(&self) -> usize {
        self.env.recoveries
    }

    /// Collects one rollout of T steps with `actor` and `critic`. When a
    /// server is lost mid-rollout, the rollout is discarded, the episodes
    /// restart on the servers that remain (see [`BatchEnv::recover`]) and
    /// the rollout starts over.
    pub(crate) fn collect(
        &mut self,
        actor: &Actor,
        critic: &Critic,
        teachers: &[Actor],
    ) -> Result<Rollout, TrainError> {
        loop {
            match self.collect_once(actor, critic, teachers) {
                Err(TrainError::Env(EnvError::Lost { url, status })) => {
                    eprintln!(
                        "towline train: lost {url} ({}); restarting the rollout's episodes",
                        status.message()
                    );
                    self.batch = self.env.recover()?;
                    self.mask_privileged();
                    self.actor_h.fill(0.0);
                    self.critic_h.fill(0.0);
                    for th in &mut self.teacher_h {
                        th.fill(0.0);
                    }
                    self.starts.fill(true);
                }
                other => return other,
            }
        }
    }

    /// One attempt at a rollout.
    fn collect_once(&mut self, actor: &Actor, critic: &Critic, teachers: &[Actor]) -> Result<Rollout, TrainError> {
        let (e, n) = (self.shape.envs, self.shape.robots);
        let a = e * n;
        let mut r = Rollout::default();
        let t0 = std::time::Instant::now();
        for _ in 0..self.shape.steps {
            let v = Tensor::from_slice(&self.batch.vectors, (a, VECTOR_DIM), &self.dev)?;
            let g = Tensor::from_slice(&self.batch.grids, (a, GRID), &self.dev)?;
            let h = Tensor::from_slice(&self.actor_h, (a, ACTOR_H), &self.dev)?;
            let (mean, std, h_next) = actor.step(&v, &g, &h)?;
            let means: Vec<f32> = mean.flatten_all()?.to_vec1()?;
            r.means_seen += means.len();
            r.means_out_of_bounds += means
                .iter()
                .enumerate()
                .filter(|&(k, &m)| self.shape.density.saturated(k % ACTION, m))
                .count();
            // The teachers follow the same observations to keep their own
            // states; their action distributions are the distillation
            // targets, kept so the update need not run the teachers again.
            let mut teacher_out = Vec::with_capacity(teachers.len());
            for (j, teacher) in teachers.iter().enumerate() {
                let th = Tensor::from_slice(&self.teacher_h[j], (a, ACTOR_H), &self.dev)?;
                let (tm, ts, th_next) = teacher.step(&v, &g, &th)?;
                self.teacher_h[j] = th_next.flatten_all()?.to_vec1()?;
                teacher_out.push((tm.flatten_all()?.to_vec1()?, ts.flatten_all()?.to_vec1()?));
            }
            let noise: Vec<f32> = (0..a * ACTION).map(|_| self.rng.sample(StandardNormal)).collect();
            let action = (&mean + (&std * Tensor::from_vec(noise, (a, ACTION), &self.dev)?)?)?;
            let log_prob = action_log_prob(self.shape.density, &action, &mean, &std)?;
            let (value, ch_next) = self.critic_value(critic)?;

            let actions: Vec<f32> = action.flatten_all()?.to_vec1()?;
            let twists = actions
                .chunks(ACTION)
                .zip(self.batch.grids.chunks(GRID))
                .map(|(c, grids)| {
                    let sent = self.shape.density.distribution().command(c);
                    let t = match &self.shape.shield {
                        Some(shield) => shield.filter_grids(grids, sent),
                        None => sent,
                    };
                    pb::Twist {
                        forward: t.forward,
                        lateral: t.lateral,
                        yaw_rate: t.yaw_rate,
                    }
                })
                .collect();
            r.vectors.push(std::mem::take(&mut self.batch.vectors));
            r.grids.push(std::mem::take(&mut self.batch.grids));
            r.global.push(std::mem::take(&mut self.batch.global_vectors));
            r.actor_h
                .push(std::mem::replace(&mut self.actor_h, h_next.flatten_all()?.to_vec1()?));
            r.critic_h
                .push(std::mem::replace(&mut self.critic_h, ch_next.flatten_all()?.to_vec1()?));
            r.teacher_out.push(teacher_out);
            r.starts.push(self.starts.clone());
            r.actions.push(actions);
            r.log_probs.push(log_prob.to_vec1()?);
            r.values.push(value.to_vec1()?);

            self.batch = self.env.step(twists)?;
            self.mask_privileged();
            for k in 0..e {
                let ended = self.batch.terminated[k] || self.batch.truncated[k];
                self.starts[k] = ended;
                if ended {
                    self.actor_h[k * n * ACTOR_H..(k + 1) * n * ACTOR_H].fill(0.0);
                    for th in &mut self.teacher_h {
                        th[k * n * ACTOR_H..(k + 1) * n * ACTOR_H].fill(0.0);
                    }
                    self.critic_h[k * CRITIC_H..(k + 1) * CRITIC_H].fill(0.0);
                }
            }
            for m in &self.batch.finished {
                r.finished += 1;
                r.successes += m.success as usize;
                r.duration_sum += m.duration;
            }
            r.rewards.push(self.batch.rewards.clone());
            let b = &self.batch;
            r.ends.push(
                (0..e)
                    .map(|k| StepEnd::of(b.goals[k], b.terminated[k], b.truncated[k]))
                    .collect(),
            );
        }
        r.last_values = self.critic_value(critic)?.0.to_vec1()?;
        r.seconds = t0.elapsed().as_secs_f32();
        Ok(r)
    }

    /// The critic's (normalized) values `[E]` of the current global states
    /// and its next recurrent state.
    fn critic_value(&self, critic: &Critic) -> Result<(Tensor, Tensor), TrainError> {
        let (e, n) = (self.shape.envs, self.shape.robots);
        let gv = Tensor::from_slice(&self.batch.global_vectors, (e, self.shape.critic_vector), &self.dev)?;
        let gg = Tensor::from_slice(&self.batch.grids, (e, n * GRID), &self.dev)?;
        let ch = Tensor::from_slice(&self.critic_h, (e, CRITIC_H), &self.dev)?;
        Ok(critic.step(&gv, &gg, &ch)?)
    }

    /// The "critic without privileged state" ablation zeroes those values.
    fn mask_privileged(&mut self) {
        if self.shape.critic_privileged {
            return;
        }
        let own = self.shape.robots * VECTOR_DIM;
        for row in self.batch.global_vectors.chunks_mut(self.shape.critic_vector) {
            row[own..].fill(0.0);
        }
    }
}
