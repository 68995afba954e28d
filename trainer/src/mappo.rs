//! MAPPO for one team size, top to bottom: config, networks and optimizers,
//! rollout storage, rollout through the training plane, GAE, the recurrent
//! PPO update, logging and checkpoints. As in the reference implementation
//! (marlbenchmark/on-policy): one shared actor over each robot's own
//! observation; a centralized critic over the global state; GAE (γ 0.99,
//! λ 0.95); PPO clip 0.2 with a clipped Huber value loss on normalized
//! values; advantage normalization; entropy bonus; global grad-norm
//! clipping; recurrent minibatches of chunks of 10 steps; Adam.
//!
//! Actions are the Gaussian's samples in units of the robot's limits:
//! forward ×0.6 m/s (clipped to [−0.5, 1] so backward tops at 0.3 m/s),
//! lateral ×0.3 m/s and yaw ×1 rad/s (clipped to [−1, 1]).
//!
//! Tensor shapes in comments: T rollout steps, E episodes, n robots,
//! A = E·n agents.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};
use towline_proto::v1 as pb;
use towline_server::world::observe::{GRID_CELLS, GRID_CHANNELS, VECTOR_DIM};

use crate::adam::Adam;
use crate::env::{Batch, BatchEnv, EnvError, ServerSpec};
use crate::nets::{gaussian_entropy, gaussian_kl, gaussian_log_prob, Actor, Critic};
use crate::value_norm::ValueNorm;

// ------------------------------------------------------------------ config

/// Every hyper-parameter of a run (JSON; unset fields keep these defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PpoConfig {
    /// Seed of network initialisation, sampling and episode seeds. Default 1.
    pub seed: u64,
    /// Scenario trained on. Default "random".
    pub scenario: String,
    /// Team size. Default 1.
    pub robots: usize,
    /// Parallel episodes. Default 16.
    pub envs: usize,
    /// Steps per episode per rollout (T). Default 100.
    pub rollout_steps: usize,
    /// Agent-steps to train for. Default 15,000,000 (the paper's stage 1).
    pub total_agent_steps: u64,
    /// Actor learning rate. Default 5e-4.
    pub actor_lr: f64,
    /// Critic learning rate. Default 5e-4.
    pub critic_lr: f64,
    /// PPO epochs per rollout. Default 5.
    pub ppo_epochs: usize,
    /// Minibatches per epoch. Default 1 (one batch of every chunk: small
    /// batches leave the 2 cores idle between tiny matmuls).
    pub minibatches: usize,
    /// PPO ratio clip (clip_coef). Default 0.2.
    pub clip_coef: f64,
    /// Entropy bonus coefficient. Default 0.01.
    pub entropy_coef: f64,
    /// Value loss coefficient. Default 1.
    pub value_coef: f64,
    /// Huber loss delta of the value loss. Default 10.
    pub huber_delta: f64,
    /// Global gradient-norm clip. Default 10.
    pub max_grad_norm: f64,
    /// Discount γ. Default 0.99.
    pub gamma: f32,
    /// GAE λ. Default 0.95.
    pub gae_lambda: f32,
    /// Value of the state after the load reached the goal, which GAE
    /// bootstraps a goal end with (the return that holding the goal earns).
    /// In the paper reaching the goal does not end an episode: r_ex keeps
    /// paying α (the top speed, 0.6) every step the load stays, until the
    /// timeout, worth up to α/(1−γ) = 60 at γ 0.99 — so success outweighs
    /// speed and a collision forfeits it. Our episodes end at the goal (no
    /// samples spent waiting there), and this adds that value back. Default
    /// 60; 0 values the goal as only its one step's α (sessions 1–4 trained
    /// so: fast, 0.40 m/s, and 40 % success at 1.4 M steps).
    pub goal_value: f32,
    /// Recurrent chunk length. Default 10.
    pub chunk_len: usize,
    /// Minutes between checkpoints. Default 10.
    pub checkpoint_minutes: f64,
    /// Distillation weight β of β/(K)·Σ_j KL(p_j ‖ p) against the K frozen
    /// actors of earlier curriculum stages (ours: the paper gives no value).
    /// Default 1. 0 is the "no distillation" ablation.
    pub distill_coef: f64,
    /// Give the critic the privileged values (randomization, time). Default
    /// true; false is the "critic without privileged state" ablation.
    pub critic_privileged: bool,
    /// Start each curriculum stage's critic fresh (the paper). Default true;
    /// false is the "no critic reset" ablation: stage k's critic starts from
    /// stage k−1's wherever the shapes agree (all but the input layers,
    /// which see the larger team's global state).
    pub critic_reset: bool,
    /// Threads that compute each minibatch's gradient, in as many equal
    /// parts (combined by size: the same gradient up to float summation
    /// order). Default 2, the cores of the project's machine; the result
    /// depends on this number, not on the machine.
    pub learner_threads: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            scenario: "random".into(),
            robots: 1,
            envs: 16,
            rollout_steps: 100,
            total_agent_steps: 15_000_000,
            actor_lr: 5e-4,
            critic_lr: 5e-4,
            ppo_epochs: 5,
            minibatches: 1,
            clip_coef: 0.2,
            entropy_coef: 0.01,
            value_coef: 1.0,
            huber_delta: 10.0,
            max_grad_norm: 10.0,
            gamma: 0.99,
            gae_lambda: 0.95,
            goal_value: 60.0,
            chunk_len: 10,
            checkpoint_minutes: 10.0,
            distill_coef: 1.0,
            critic_privileged: true,
            critic_reset: true,
            learner_threads: 2,
        }
    }
}

impl PpoConfig {
    /// Checks ranges; the error names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.robots == 0 || self.robots > 12 {
            return Err(format!("robots: {} is outside 1..=12", self.robots));
        }
        for (f, v) in [
            ("envs", self.envs),
            ("rollout_steps", self.rollout_steps),
            ("ppo_epochs", self.ppo_epochs),
            ("minibatches", self.minibatches),
            ("chunk_len", self.chunk_len),
            ("learner_threads", self.learner_threads),
        ] {
            if v == 0 {
                return Err(format!("{f}: must be at least 1"));
            }
        }
        if !self.rollout_steps.is_multiple_of(self.chunk_len) {
            return Err(format!(
                "rollout_steps: {} is not a multiple of chunk_len {}",
                self.rollout_steps, self.chunk_len
            ));
        }
        if !self.goal_value.is_finite() || self.goal_value < 0.0 {
            return Err(format!("goal_value: {} is not a finite value ≥ 0", self.goal_value));
        }
        if self.learner_threads > 64 {
            return Err(format!("learner_threads: {} is more than 64", self.learner_threads));
        }
        if self.minibatches > self.envs * (self.rollout_steps / self.chunk_len) {
            return Err(format!(
                "minibatches: {} is more than the rollout's chunks",
                self.minibatches
            ));
        }
        Ok(())
    }
}

/// Training progress, saved in checkpoints.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// Updates done.
    pub updates: u64,
    /// Agent-steps collected.
    pub agent_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
}

/// One update's figures (one CSV row; names as in CleanRL).
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct UpdateLog {
    /// Updates done.
    pub update: u64,
    /// Agent-steps so far.
    pub agent_steps: u64,
    /// charts/success_rate over episodes finished in this rollout.
    pub success_rate: f32,
    /// Episodes finished in this rollout.
    pub episodes: usize,
    /// charts/episode_length (s) of those.
    pub episode_length: f32,
    /// Mean team reward per step.
    pub reward: f32,
    /// losses/policy_loss.
    pub policy_loss: f32,
    /// losses/value_loss.
    pub value_loss: f32,
    /// losses/entropy.
    pub entropy: f32,
    /// losses/approx_kl.
    pub approx_kl: f32,
    /// losses/distill: β·mean KL(teacher ‖ actor) over earlier stages' actors.
    pub distill_loss: f32,
    /// charts/sps: agent-steps per second of wall time.
    pub sps: f32,
    /// Seconds spent stepping environments in this update.
    pub env_seconds: f32,
    /// Seconds spent learning in this update.
    pub learn_seconds: f32,
}

/// A training failure.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The environment failed.
    #[error(transparent)]
    Env(#[from] EnvError),
    /// A tensor operation failed.
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
    /// A bad configuration.
    #[error("config: {0}")]
    Config(String),
    /// Checkpoint trouble.
    #[error("checkpoint {path}: {problem}")]
    Checkpoint {
        /// The file.
        path: String,
        /// What went wrong.
        problem: String,
    },
}

// ------------------------------------------------------------------ storage

/// One value per episode per step, `[T][E]`.
type PerStep = Vec<Vec<f32>>;

/// One rollout, step-major.
struct Rollout {
    vectors: Vec<Vec<f32>>,        // [T][A·10]
    grids: Vec<Vec<u8>>,           // [T][A·C·57·57]
    global: Vec<Vec<f32>>,         // [T][E·Dc]
    actor_h: Vec<Vec<f32>>,        // [T][A·128] (state before the step)
    teacher_h: Vec<Vec<Vec<f32>>>, // [T][K][A·128] frozen actors' states
    critic_h: Vec<Vec<f32>>,       // [T][E·256]
    starts: Vec<Vec<bool>>,        // [T][E]: the step begins a new episode
    actions: Vec<Vec<f32>>,        // [T][A·3]
    log_probs: Vec<Vec<f32>>,      // [T][A]
    values: Vec<Vec<f32>>,         // [T][E] (normalized)
    rewards: Vec<Vec<f32>>,        // [T][E]
    ends: Vec<Vec<StepEnd>>,       // [T][E]
}

impl Rollout {
    fn new() -> Self {
        Self {
            vectors: vec![],
            grids: vec![],
            global: vec![],
            actor_h: vec![],
            teacher_h: vec![],
            critic_h: vec![],
            starts: vec![],
            actions: vec![],
            log_probs: vec![],
            values: vec![],
            rewards: vec![],
            ends: vec![],
        }
    }
}

/// How a rollout step left its episode, for GAE.
#[derive(Clone, Copy, Debug, PartialEq)]
enum StepEnd {
    /// The episode goes on.
    Running,
    /// The load reached the goal: bootstrapped with `goal_value`.
    Goal,
    /// A collision (or an abort): nothing follows.
    Terminated,
    /// The timeout: bootstrapped with the value of the state it ended in.
    Truncated,
}

impl StepEnd {
    fn of(goal: bool, terminated: bool, truncated: bool) -> Self {
        match (goal, terminated, truncated) {
            (true, _, _) => Self::Goal,
            (_, true, _) => Self::Terminated,
            (_, _, true) => Self::Truncated,
            _ => Self::Running,
        }
    }
}

/// GAE over one episode slot's steps: `values` denormalized, `last` the
/// value of the state after the final step → (advantages, returns).
fn advantages(rewards: &[f32], values: &[f32], ends: &[StepEnd], last: f32, c: &PpoConfig) -> (Vec<f32>, Vec<f32>) {
    let (gamma, lambda) = (c.gamma, c.gae_lambda);
    let n = rewards.len();
    let (mut adv, mut ret) = (vec![0.0; n], vec![0.0; n]);
    let mut next_adv = 0.0;
    for t in (0..n).rev() {
        let v = values[t];
        // (value after the step, whether the next step continues this episode)
        let (next_value, chain) = match ends[t] {
            StepEnd::Goal => (c.goal_value, 0.0),
            StepEnd::Terminated => (0.0, 0.0),
            StepEnd::Truncated => (v, 0.0),
            StepEnd::Running => (values.get(t + 1).copied().unwrap_or(last), 1.0),
        };
        let delta = rewards[t] + gamma * next_value - v;
        next_adv = delta + gamma * lambda * chain * next_adv;
        adv[t] = next_adv;
        ret[t] = next_adv + v;
    }
    (adv, ret)
}

// ------------------------------------------------------------------ trainer

/// A MAPPO run for one team size.
pub struct Trainer {
    /// The configuration.
    pub config: PpoConfig,
    dev: Device,
    /// The shared actor.
    pub actor: Actor,
    /// The critic for this team size.
    pub critic: Critic,
    actor_opt: Adam,
    critic_opt: Adam,
    value_norm: ValueNorm,
    env: BatchEnv,
    /// Progress.
    pub progress: Progress,
    rng: rand_pcg::Pcg64Mcg,
    batch: Batch,
    actor_h: Vec<f32>,
    critic_h: Vec<f32>,
    starts: Vec<bool>,
    /// Frozen actors of earlier curriculum stages (distillation teachers).
    teachers: Vec<Actor>,
    teacher_h: Vec<Vec<f32>>,
    /// `learner_threads` threads for the parts of each minibatch.
    learner_pool: rayon::ThreadPool,
}

const ACTOR_H: usize = 128;
const CRITIC_H: usize = 256;
const ACTION: usize = 3;
const GRID: usize = GRID_CHANNELS * GRID_CELLS;

impl Trainer {
    /// A fresh run on `servers` (an embedded server when empty).
    pub fn new(config: PpoConfig, servers: &[ServerSpec]) -> Result<Self, TrainError> {
        config.validate().map_err(TrainError::Config)?;
        let dev = Device::Cpu;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(config.seed);
        let actor = Actor::new(&mut rng, &dev)?;
        let critic = Critic::new(config.robots, &mut rng, &dev)?;
        // Training episodes draw seeds below the evaluation range.
        let seed_base = (config.seed << 20) % crate::eval::EVAL_SEED_BASE;
        let mut env = BatchEnv::new(servers, &config.scenario, config.robots, config.envs, seed_base)?;
        let seeds = (0..config.envs as u64).map(|i| seed_base + i).collect();
        let batch = env.reset(seeds)?;
        let agents = config.envs * config.robots;
        let learner_pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.learner_threads)
            .thread_name(|i| format!("learner-{i}"))
            .build()
            .map_err(|e| TrainError::Config(format!("learner_threads: {e}")))?;
        let mut trainer = Self {
            learner_pool,
            actor_opt: Adam::new(config.actor_lr),
            critic_opt: Adam::new(config.critic_lr),
            value_norm: ValueNorm::default(),
            actor_h: vec![0.0; agents * ACTOR_H],
            critic_h: vec![0.0; config.envs * CRITIC_H],
            starts: vec![true; config.envs],
            teachers: Vec::new(),
            teacher_h: Vec::new(),
            progress: Progress::default(),
            config,
            dev,
            actor,
            critic,
            env,
            rng,
            batch,
        };
        trainer.mask_privileged();
        Ok(trainer)
    }

    fn agents(&self) -> usize {
        self.config.envs * self.config.robots
    }

    /// Starts this stage's actor from `init` (the previous stage's) and
    /// distils against the frozen `teachers` (every earlier stage's final
    /// actor); the critic stays fresh.
    pub fn set_curriculum(&mut self, init: Option<&Actor>, teachers: Vec<Actor>) -> Result<(), TrainError> {
        if let Some(init) = init {
            for ((n1, v1), (n2, v2)) in self.actor.params.vars.iter().zip(&init.params.vars) {
                if n1 != n2 {
                    return Err(TrainError::Config(format!("actor parameter {n1} does not match {n2}")));
                }
                v1.set(v2.as_tensor())?;
            }
        }
        self.teacher_h = vec![vec![0.0; self.agents() * ACTOR_H]; teachers.len()];
        self.teachers = teachers;
        Ok(())
    }

    /// Starts the critic from an earlier stage's (the "no critic reset"
    /// ablation): every parameter of `tensors` (a checkpoint's,
    /// `param/critic{from_robots}.…`) whose shape matches this critic's is
    /// copied; the input layers that see the larger global state stay
    /// fresh. The number of parameters copied.
    pub fn warm_start_critic(
        &mut self,
        tensors: &std::collections::HashMap<String, Tensor>,
        from_robots: usize,
    ) -> Result<usize, TrainError> {
        let (mine, theirs) = (format!("critic{}", self.config.robots), format!("critic{from_robots}"));
        let mut copied = 0;
        for (name, var) in &self.critic.params.vars {
            let key = format!("param/{}", name.replacen(&mine, &theirs, 1));
            if let Some(t) = tensors.get(&key).filter(|t| t.dims() == var.as_tensor().dims()) {
                var.set(t)?;
                copied += 1;
            }
        }
        Ok(copied)
    }

    // -------------------------------------------------------------- rollout

    /// Collects one rollout of T steps. When a server is lost mid-rollout,
    /// the rollout is discarded, the episodes restart on the servers that
    /// remain (see [`BatchEnv::recover`]) and the rollout starts over.
    fn collect(&mut self, log: &mut UpdateLog) -> Result<Rollout, TrainError> {
        loop {
            match self.collect_once(log) {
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

    /// Servers lost and recovered from so far.
    pub fn recoveries(&self) -> usize {
        self.env.recoveries
    }

    /// One attempt at a rollout.
    fn collect_once(&mut self, log: &mut UpdateLog) -> Result<Rollout, TrainError> {
        let (e, n, a) = (self.config.envs, self.config.robots, self.agents());
        let dc = self.critic.body.shape.vector;
        let mut r = Rollout::new();
        let (mut finished, mut successes, mut length) = (0usize, 0usize, 0.0f32);
        for _ in 0..self.config.rollout_steps {
            let v = Tensor::from_slice(&self.batch.vectors, (a, VECTOR_DIM), &self.dev)?;
            let g = Tensor::from_slice(&self.batch.grids, (a, GRID), &self.dev)?;
            let h = Tensor::from_slice(&self.actor_h, (a, ACTOR_H), &self.dev)?;
            let (mean, std, h_next) = self.actor.step(&v, &g, &h)?;
            // The teachers follow the same observations to keep their own states.
            let mut teacher_before = Vec::with_capacity(self.teachers.len());
            for (j, teacher) in self.teachers.iter().enumerate() {
                let th = Tensor::from_slice(&self.teacher_h[j], (a, ACTOR_H), &self.dev)?;
                let (_, _, th_next) = teacher.step(&v, &g, &th)?;
                teacher_before.push(std::mem::replace(
                    &mut self.teacher_h[j],
                    th_next.flatten_all()?.to_vec1()?,
                ));
            }
            let noise: Vec<f32> = (0..a * ACTION).map(|_| self.rng.sample(StandardNormal)).collect();
            let action = (&mean + (&std * Tensor::from_vec(noise, (a, ACTION), &self.dev)?)?)?;
            let log_prob = gaussian_log_prob(&action, &mean, &std)?;
            let gv = Tensor::from_slice(&self.batch.global_vectors, (e, dc), &self.dev)?;
            let gg = Tensor::from_slice(&self.batch.grids, (e, n * GRID), &self.dev)?;
            let ch = Tensor::from_slice(&self.critic_h, (e, CRITIC_H), &self.dev)?;
            let (value, ch_next) = self.critic.step(&gv, &gg, &ch)?;

            let actions: Vec<f32> = action.flatten_all()?.to_vec1()?;
            let twists = actions
                .chunks(ACTION)
                .map(|c| {
                    let t = action_to_twist(c);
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
            r.teacher_h.push(teacher_before);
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
                finished += 1;
                successes += m.success as usize;
                length += m.duration;
            }
            r.rewards.push(self.batch.rewards.clone());
            let b = &self.batch;
            r.ends.push(
                (0..e)
                    .map(|k| StepEnd::of(b.goals[k], b.terminated[k], b.truncated[k]))
                    .collect(),
            );
        }
        self.progress.agent_steps += (r.rewards.len() * a) as u64;
        self.progress.episodes += finished as u64;
        log.episodes = finished;
        log.success_rate = if finished > 0 {
            successes as f32 / finished as f32
        } else {
            0.0
        };
        log.episode_length = if finished > 0 { length / finished as f32 } else { 0.0 };
        let steps = (r.rewards.len() * e) as f32;
        log.reward = r.rewards.iter().flatten().sum::<f32>() / steps.max(1.0);
        Ok(r)
    }

    /// The "critic without privileged state" ablation zeroes those values.
    fn mask_privileged(&mut self) {
        if self.config.critic_privileged {
            return;
        }
        let dc = self.critic.body.shape.vector;
        let own = self.config.robots * VECTOR_DIM;
        for row in self.batch.global_vectors.chunks_mut(dc) {
            row[own..].fill(0.0);
        }
    }

    // ------------------------------------------------------------------ GAE

    /// Advantages and returns `[T][E]` (denormalized values). A timeout is
    /// bootstrapped with the value of the state it ended in (the episode's
    /// true next state is gone with the auto-reset), a goal with
    /// `goal_value`, a collision with 0.
    fn gae(&self, r: &Rollout) -> Result<(PerStep, PerStep), TrainError> {
        let (t_len, e, n) = (r.rewards.len(), self.config.envs, self.config.robots);
        let dc = self.critic.body.shape.vector;
        let gv = Tensor::from_slice(&self.batch.global_vectors, (e, dc), &self.dev)?;
        let gg = Tensor::from_slice(&self.batch.grids, (e, n * GRID), &self.dev)?;
        let ch = Tensor::from_slice(&self.critic_h, (e, CRITIC_H), &self.dev)?;
        let last: Vec<f32> = self.critic.step(&gv, &gg, &ch)?.0.to_vec1()?;
        let dn = |v: f32| self.value_norm.denormalize(v);
        let mut adv = vec![vec![0.0f32; e]; t_len];
        let mut ret = vec![vec![0.0f32; e]; t_len];
        for k in 0..e {
            let rewards: Vec<f32> = (0..t_len).map(|t| r.rewards[t][k]).collect();
            let values: Vec<f32> = (0..t_len).map(|t| dn(r.values[t][k])).collect();
            let ends: Vec<StepEnd> = (0..t_len).map(|t| r.ends[t][k]).collect();
            let (a, g) = advantages(&rewards, &values, &ends, dn(last[k]), &self.config);
            for t in 0..t_len {
                adv[t][k] = a[t];
                ret[t][k] = g[t];
            }
        }
        Ok((adv, ret))
    }

    // --------------------------------------------------------------- update

    /// PPO epochs over the rollout. Each minibatch's gradient is computed in
    /// `learner_threads` parts of equal size on as many threads (candle's
    /// CPU ops are mostly single-threaded), then combined by part size: the
    /// gradient of the whole minibatch's mean loss, up to float summation
    /// order.
    fn update(
        &mut self,
        r: &Rollout,
        adv: &[Vec<f32>],
        ret: &[Vec<f32>],
        log: &mut UpdateLog,
    ) -> Result<(), TrainError> {
        let c = self.config.clone();
        let (e, l) = (c.envs, c.chunk_len);
        self.value_norm
            .update(&ret.iter().flatten().copied().collect::<Vec<_>>());
        // Advantage normalization over the whole rollout.
        let flat: Vec<f32> = adv.iter().flatten().copied().collect();
        let mean = flat.iter().sum::<f32>() / flat.len() as f32;
        let sd = (flat.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / flat.len() as f32).sqrt() + 1e-5;
        let chunks: Vec<(usize, usize)> = (0..e)
            .flat_map(|k| (0..r.rewards.len() / l).map(move |s| (k, s * l)))
            .collect();
        let mut totals = PartLoss::default();
        let mut count = 0.0;
        for _ in 0..c.ppo_epochs {
            let mut order = chunks.clone();
            order.shuffle(&mut self.rng);
            let per = order.len().div_ceil(c.minibatches);
            for group in order.chunks(per) {
                let ctx = LossContext {
                    config: &c,
                    dev: &self.dev,
                    actor: &self.actor,
                    critic: &self.critic,
                    teachers: &self.teachers,
                    value_norm: &self.value_norm,
                    rollout: r,
                    adv,
                    ret,
                    adv_mean: mean,
                    adv_sd: sd,
                };
                let parts: Vec<&[(usize, usize)]> = group.chunks(group.len().div_ceil(c.learner_threads)).collect();
                // One task per part on the learner pool; candle's own
                // parallel loops inside a part share the same threads rather
                // than oversubscribing the cores.
                let mut results: Vec<Option<Result<PartLoss, TrainError>>> = parts.iter().map(|_| None).collect();
                self.learner_pool.scope(|s| {
                    for (slot, part) in results.iter_mut().zip(&parts) {
                        let ctx = &ctx;
                        s.spawn(move |_| *slot = Some(ctx.part(part)));
                    }
                });
                let mut parts: Vec<PartLoss> = results
                    .into_iter()
                    .map(|r| r.unwrap_or_else(|| Err(TrainError::Config("a learner task did not run".into()))))
                    .collect::<Result<_, _>>()?;
                let grads = combine(
                    &mut parts,
                    self.actor.params.vars.iter().chain(&self.critic.params.vars),
                )?;
                self.actor_opt.step(&self.actor.params.vars, &grads, c.max_grad_norm)?;
                self.critic_opt
                    .step(&self.critic.params.vars, &grads, c.max_grad_norm)?;
                let rows: usize = parts.iter().map(|p| p.chunks).sum();
                for p in &parts {
                    totals.add(p, p.chunks as f32 / rows as f32);
                }
                count += 1.0;
            }
        }
        log.policy_loss = totals.pg / count;
        log.value_loss = totals.value / count;
        log.entropy = totals.entropy / count;
        log.approx_kl = totals.kl / count;
        log.distill_loss = totals.distill / count;
        Ok(())
    }

    /// One rollout and one update.
    pub fn iterate(&mut self) -> Result<UpdateLog, TrainError> {
        let mut log = UpdateLog::default();
        let t0 = Instant::now();
        let r = self.collect(&mut log)?;
        let t1 = Instant::now();
        let (adv, ret) = self.gae(&r)?;
        self.update(&r, &adv, &ret, &mut log)?;
        self.progress.updates += 1;
        log.update = self.progress.updates;
        log.agent_steps = self.progress.agent_steps;
        log.env_seconds = (t1 - t0).as_secs_f32();
        log.learn_seconds = t1.elapsed().as_secs_f32();
        log.sps = (self.config.rollout_steps * self.agents()) as f32 / t0.elapsed().as_secs_f32();
        Ok(log)
    }

    // ----------------------------------------------------------- checkpoint

    /// Writes the networks, optimizer moments, normalizer and progress to
    /// `dir/checkpoint.safetensors` and `dir/checkpoint.json`, atomically
    /// (temporary files, then renames, the JSON last).
    pub fn save(&self, dir: &Path) -> Result<PathBuf, TrainError> {
        let fail = |path: &Path, e: String| TrainError::Checkpoint {
            path: path.display().to_string(),
            problem: e,
        };
        std::fs::create_dir_all(dir).map_err(|e| fail(dir, e.to_string()))?;
        let mut tensors = std::collections::HashMap::new();
        for (name, var) in self.actor.params.vars.iter().chain(&self.critic.params.vars) {
            tensors.insert(format!("param/{name}"), var.as_tensor().clone());
        }
        for (prefix, opt) in [("actor_opt", &self.actor_opt), ("critic_opt", &self.critic_opt)] {
            for (k, t) in &opt.m {
                tensors.insert(format!("{prefix}/m/{k}"), t.clone());
            }
            for (k, t) in &opt.v {
                tensors.insert(format!("{prefix}/v/{k}"), t.clone());
            }
        }
        let weights = dir.join("checkpoint.safetensors");
        let tmp = dir.join("checkpoint.safetensors.tmp");
        candle_core::safetensors::save(&tensors, &tmp).map_err(|e| fail(&tmp, e.to_string()))?;
        std::fs::rename(&tmp, &weights).map_err(|e| fail(&weights, e.to_string()))?;
        let meta = CheckpointMeta {
            config: self.config.clone(),
            progress: self.progress.clone(),
            value_norm: self.value_norm.clone(),
            actor_t: self.actor_opt.t,
            critic_t: self.critic_opt.t,
        };
        let json = dir.join("checkpoint.json");
        let tmp = dir.join("checkpoint.json.tmp");
        let text = serde_json::to_string_pretty(&meta).map_err(|e| fail(&json, e.to_string()))?;
        std::fs::write(&tmp, text).map_err(|e| fail(&tmp, e.to_string()))?;
        std::fs::rename(&tmp, &json).map_err(|e| fail(&json, e.to_string()))?;
        Ok(json)
    }

    /// Resumes a run from `dir`'s checkpoint on `server`. Episodes restart
    /// from fresh seeds after the saved progress (the rollout in flight at
    /// save time is not part of a checkpoint).
    pub fn resume(dir: &Path, servers: &[ServerSpec]) -> Result<Self, TrainError> {
        let json = dir.join("checkpoint.json");
        let fail = |e: String| TrainError::Checkpoint {
            path: json.display().to_string(),
            problem: e,
        };
        let meta: CheckpointMeta =
            serde_json::from_str(&std::fs::read_to_string(&json).map_err(|e| fail(e.to_string()))?)
                .map_err(|e| fail(e.to_string()))?;
        let mut config = meta.config.clone();
        // A different seed stream for the resumed episodes and sampling.
        config.seed = meta
            .config
            .seed
            .wrapping_add(meta.progress.updates.wrapping_mul(0x9E37_79B9));
        let mut t = Self::new(config, servers)?;
        t.config.seed = meta.config.seed;
        let weights = dir.join("checkpoint.safetensors");
        let tensors = candle_core::safetensors::load(&weights, &t.dev).map_err(|e| fail(e.to_string()))?;
        t.actor.params.restore(&tensors, "param/").map_err(fail)?;
        t.critic.params.restore(&tensors, "param/").map_err(fail)?;
        for (prefix, opt) in [("actor_opt", &mut t.actor_opt), ("critic_opt", &mut t.critic_opt)] {
            for (k, v) in &tensors {
                if let Some(name) = k.strip_prefix(&format!("{prefix}/m/")) {
                    opt.m.insert(name.to_string(), v.clone());
                } else if let Some(name) = k.strip_prefix(&format!("{prefix}/v/")) {
                    opt.v.insert(name.to_string(), v.clone());
                }
            }
        }
        t.actor_opt.t = meta.actor_t;
        t.critic_opt.t = meta.critic_t;
        t.value_norm = meta.value_norm;
        t.progress = meta.progress;
        Ok(t)
    }
}

/// What `checkpoint.json` holds.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct CheckpointMeta {
    config: PpoConfig,
    progress: Progress,
    value_norm: ValueNorm,
    actor_t: u64,
    critic_t: u64,
}

pub use towline_agent::policy::action_to_twist;

/// The networks and numbers a minibatch's loss needs, shared read-only by
/// the threads that compute its parts.
struct LossContext<'a> {
    config: &'a PpoConfig,
    dev: &'a Device,
    actor: &'a Actor,
    critic: &'a Critic,
    teachers: &'a [Actor],
    value_norm: &'a ValueNorm,
    rollout: &'a Rollout,
    adv: &'a [Vec<f32>],
    ret: &'a [Vec<f32>],
    adv_mean: f32,
    adv_sd: f32,
}

/// One part of a minibatch: its gradients and loss terms (or, summed
/// with weights, a whole update's terms).
#[derive(Default)]
struct PartLoss {
    grads: Option<GradStore>,
    chunks: usize,
    pg: f32,
    value: f32,
    entropy: f32,
    kl: f32,
    distill: f32,
}

impl PartLoss {
    /// Adds `weight` times `p`'s loss terms.
    fn add(&mut self, p: &PartLoss, weight: f32) {
        self.pg += weight * p.pg;
        self.value += weight * p.value;
        self.entropy += weight * p.entropy;
        self.kl += weight * p.kl;
        self.distill += weight * p.distill;
    }
}

/// The parts' gradients of `vars`, weighted by their share of the chunks
/// (taken out of the parts).
fn combine<'a>(
    parts: &mut [PartLoss],
    vars: impl Iterator<Item = &'a (String, candle_core::Var)>,
) -> Result<GradStore, TrainError> {
    let total: usize = parts.iter().map(|p| p.chunks).sum();
    let mut stores: Vec<(f64, GradStore)> = parts
        .iter_mut()
        .filter_map(|p| Some((p.chunks as f64 / total as f64, p.grads.take()?)))
        .collect();
    let Some((_, mut out)) = stores.pop() else {
        return Err(TrainError::Config("an empty minibatch".into()));
    };
    if stores.is_empty() {
        return Ok(out);
    }
    let last_weight = 1.0 - stores.iter().map(|(w, _)| w).sum::<f64>();
    for (_, var) in vars {
        let Some(mut sum) = out.remove(var.as_tensor()).map(|g| g * last_weight).transpose()? else {
            continue;
        };
        for (w, store) in &stores {
            if let Some(g) = store.get(var.as_tensor()) {
                sum = (sum + (g * *w)?)?;
            }
        }
        out.insert(var.as_tensor(), sum);
    }
    Ok(out)
}

impl LossContext<'_> {
    /// The loss of the chunks `group` (each `chunk_len` steps from its
    /// start), and its gradients.
    fn part(&self, group: &[(usize, usize)]) -> Result<PartLoss, TrainError> {
        let c = self.config;
        let (n, l) = (c.robots, c.chunk_len);
        let dc = self.critic.body.shape.vector;
        let b = group.len();
        // Hidden states at each chunk's start: actor [b·n, 128], critic [b, 256].
        let mut ah = Vec::with_capacity(b * n * ACTOR_H);
        let mut chh = Vec::with_capacity(b * CRITIC_H);
        for &(k, t0) in group {
            ah.extend_from_slice(&self.rollout.actor_h[t0][k * n * ACTOR_H..(k + 1) * n * ACTOR_H]);
            chh.extend_from_slice(&self.rollout.critic_h[t0][k * CRITIC_H..(k + 1) * CRITIC_H]);
        }
        let ah = Tensor::from_vec(ah, (b * n, ACTOR_H), self.dev)?;
        let chh = Tensor::from_vec(chh, (b, CRITIC_H), self.dev)?;
        let mut teacher_hs = Vec::with_capacity(self.teachers.len());
        for j in 0..self.teachers.len() {
            let mut th = Vec::with_capacity(b * n * ACTOR_H);
            for &(k, t0) in group {
                th.extend_from_slice(&self.rollout.teacher_h[t0][j][k * n * ACTOR_H..(k + 1) * n * ACTOR_H]);
            }
            teacher_hs.push(Tensor::from_vec(th, (b * n, ACTOR_H), self.dev)?);
        }
        // The chunk's l steps, step-major: the networks run their
        // feed-forward parts once over all l·b rows (Body::sequence).
        let (mut vec_in, mut grid_in, mut glob_in, mut act, mut old_lp) = (vec![], vec![], vec![], vec![], vec![]);
        let (mut a_k, mut ret_k, mut old_v) = (vec![], vec![], vec![]);
        let (mut keeps_a, mut keeps_c) = (Vec::with_capacity(l), Vec::with_capacity(l));
        for step in 0..l {
            let (mut keep_a, mut keep_c) = (Vec::with_capacity(b * n), Vec::with_capacity(b));
            for &(k, t0) in group {
                let t = t0 + step;
                vec_in.extend_from_slice(&self.rollout.vectors[t][k * n * VECTOR_DIM..(k + 1) * n * VECTOR_DIM]);
                grid_in.extend_from_slice(&self.rollout.grids[t][k * n * GRID..(k + 1) * n * GRID]);
                glob_in.extend_from_slice(&self.rollout.global[t][k * dc..(k + 1) * dc]);
                act.extend_from_slice(&self.rollout.actions[t][k * n * ACTION..(k + 1) * n * ACTION]);
                old_lp.extend_from_slice(&self.rollout.log_probs[t][k * n..(k + 1) * n]);
                let an = (self.adv[t][k] - self.adv_mean) / self.adv_sd;
                a_k.extend(std::iter::repeat_n(an, n));
                ret_k.push(self.value_norm.normalize(self.ret[t][k]));
                old_v.push(self.rollout.values[t][k]);
                // Inside a chunk, a new episode starts from a zero state.
                let keep: f32 = if step > 0 && self.rollout.starts[t][k] {
                    0.0
                } else {
                    1.0
                };
                keep_a.extend(std::iter::repeat_n(keep, n));
                keep_c.push(keep);
            }
            keeps_a.push(Tensor::from_vec(keep_a, (b * n, 1), self.dev)?);
            keeps_c.push(Tensor::from_vec(keep_c, (b, 1), self.dev)?);
        }
        let rows = l * b * n;
        let v = Tensor::from_vec(vec_in, (rows, VECTOR_DIM), self.dev)?;
        let g = Tensor::from_slice(&grid_in, (rows, GRID), self.dev)?;
        let (mean_t, std_t) = self.actor.sequence(&v, &g, &ah, &keeps_a)?;
        let act = Tensor::from_vec(act, (rows, ACTION), self.dev)?;
        let lp = gaussian_log_prob(&act, &mean_t, &std_t)?;
        let old_lp = Tensor::from_vec(old_lp, rows, self.dev)?;
        let log_ratio = (&lp - &old_lp)?;
        let ratio = log_ratio.exp()?;
        let a_t = Tensor::from_vec(a_k, rows, self.dev)?;
        let surr1 = (&ratio * &a_t)?;
        let surr2 = (ratio.clamp(1.0 - c.clip_coef, 1.0 + c.clip_coef)? * &a_t)?;
        let pg = surr1.minimum(&surr2)?.neg()?.mean_all()?;
        let entropy = gaussian_entropy(&std_t)?.mean_all()?;
        let approx_kl = ((&ratio - 1.0)? - &log_ratio)?.mean_all()?;
        // Distillation: KL(teacher ‖ student), teachers frozen.
        let mut distills = Vec::new();
        for (teacher, th) in self.teachers.iter().zip(&teacher_hs) {
            let (tm, ts) = teacher.sequence(&v, &g, th, &keeps_a)?;
            distills.push(gaussian_kl(&tm.detach(), &ts.detach(), &mean_t, &std_t)?.mean_all()?);
        }
        let gv = Tensor::from_vec(glob_in, (l * b, dc), self.dev)?;
        let gg = Tensor::from_slice(&grid_in, (l * b, n * GRID), self.dev)?;
        let value = self.critic.sequence(&gv, &gg, &chh, &keeps_c)?;
        let ret_t = Tensor::from_vec(ret_k, l * b, self.dev)?;
        let old_v = Tensor::from_vec(old_v, l * b, self.dev)?;
        let clipped = (&old_v + (&value - &old_v)?.clamp(-c.clip_coef, c.clip_coef)?)?;
        let l1 = huber(&(&ret_t - &value)?, c.huber_delta)?;
        let l2 = huber(&(&ret_t - &clipped)?, c.huber_delta)?;
        let vloss = l1.maximum(&l2)?.mean_all()?;
        let mut distill = 0.0;
        let mut loss = ((&pg - (&entropy * c.entropy_coef)?)? + (&vloss * c.value_coef)?)?;
        if !distills.is_empty() && c.distill_coef > 0.0 {
            // β/(K)·Σ_j KL, averaged over the chunk's steps.
            let d = (Tensor::stack(&distills, 0)?.mean_all()? * c.distill_coef)?;
            distill = d.to_scalar::<f32>()?;
            loss = (loss + d)?;
        }
        let grads = loss.backward()?;
        Ok(PartLoss {
            grads: Some(grads),
            chunks: group.len(),
            pg: pg.to_scalar::<f32>()?,
            value: vloss.to_scalar::<f32>()?,
            entropy: entropy.to_scalar::<f32>()?,
            kl: approx_kl.to_scalar::<f32>()?,
            distill,
        })
    }
}

/// Huber loss, elementwise.
fn huber(e: &Tensor, delta: f64) -> candle_core::Result<Tensor> {
    let a = e.abs()?;
    let quad = (e.sqr()? * 0.5)?;
    let lin = ((&a - 0.5 * delta)? * delta)?;
    a.le(delta)?.where_cond(&quad, &lin)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-4
    }

    #[test]
    fn gae_bootstraps_a_goal_with_goal_value_a_timeout_with_its_value_and_a_collision_with_nothing() {
        let c = PpoConfig {
            gamma: 0.5,
            gae_lambda: 1.0,
            goal_value: 60.0,
            ..PpoConfig::default()
        };
        let (rewards, values) = ([1.0, 2.0], [10.0, 20.0]);
        let run = |end| advantages(&rewards, &values, &[StepEnd::Running, end], 99.0, &c);
        // Step 1: reward 2, then 60 (goal), 0 (collision), its own 20 (timeout), 99 (running on).
        for (end, after) in [
            (StepEnd::Goal, 60.0),
            (StepEnd::Terminated, 0.0),
            (StepEnd::Truncated, 20.0),
            (StepEnd::Running, 99.0),
        ] {
            let (adv, ret) = run(end);
            let ret1 = 2.0 + 0.5 * after;
            assert!(close(ret[1], ret1), "{end:?}: {} vs {ret1}", ret[1]);
            assert!(close(adv[1], ret1 - 20.0), "{end:?}");
            // λ = 1: step 0's return is its reward plus the discounted return after.
            assert!(close(ret[0], 1.0 + 0.5 * ret1), "{end:?}");
        }
        // With goal_value 0 a goal is a plain termination.
        let c0 = PpoConfig {
            goal_value: 0.0,
            ..c.clone()
        };
        let goal = advantages(&rewards, &values, &[StepEnd::Running, StepEnd::Goal], 99.0, &c0);
        let hit = advantages(&rewards, &values, &[StepEnd::Running, StepEnd::Terminated], 99.0, &c0);
        assert_eq!(goal, hit);
        // An episode that ended does not chain into the next one.
        let (adv, _) = advantages(&rewards, &values, &[StepEnd::Terminated, StepEnd::Running], 99.0, &c);
        assert!(close(adv[0], 1.0 - 10.0));
        assert_eq!(StepEnd::of(true, true, false), StepEnd::Goal);
        assert_eq!(StepEnd::of(false, false, true), StepEnd::Truncated);
    }

    #[test]
    fn a_negative_or_infinite_goal_value_is_refused_by_name() {
        for v in [-1.0, f32::INFINITY, f32::NAN] {
            let c = PpoConfig {
                goal_value: v,
                ..PpoConfig::default()
            };
            assert!(c.validate().unwrap_err().starts_with("goal_value:"), "{v}");
        }
    }
}
