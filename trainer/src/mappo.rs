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
use std::sync::Arc;
use std::time::Instant;

use candle_core::backprop::GradStore;
use candle_core::{Device, Tensor};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};
use towline_core::policy::{ACTION_HIGH, ACTION_LOW};
use towline_server::world::observe::VECTOR_DIM;

use crate::adam::Adam;
use crate::config::PpoConfig;
use crate::env::{BatchEnv, EpisodeRules, ServerSpec};
use crate::error::TrainError;
use crate::nets::{gaussian_entropy, gaussian_kl, squashed_entropy, Actor, Critic};
use crate::rollout::{
    action_log_prob, ActionDensity, Collector, PerStep, Rollout, RolloutShape, StepEnd, ACTION, ACTOR_H, CRITIC_H, GRID,
};
use crate::value_norm::ValueNorm;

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
    /// losses/actor_steps: the actor's optimizer steps in this update
    /// (epochs × minibatches, fewer after a `target_kl` stop or during
    /// `critic_warmup`).
    pub actor_steps: u32,
    /// losses/distill: β·mean KL(teacher ‖ actor) over earlier stages' actors.
    pub distill_loss: f32,
    /// losses/bound: the action-bound loss (unweighted; 0 while `bound_coef` is 0).
    pub bound_loss: f32,
    /// charts/mean_out_of_bounds: the share of the rollout's action means
    /// (every dimension of every agent-step) at an action limit: outside
    /// it when clipped, squashed to within 1 % of it when squashed.
    pub mean_out_of_bounds: f32,
    /// charts/sps: agent-steps per second of wall time (in a curriculum
    /// stage, of the stage's whole cycle, its rehearsals' updates included).
    pub sps: f32,
    /// Seconds the rollout learned on took to collect (with `overlap`, on
    /// its own thread during the previous update).
    pub env_seconds: f32,
    /// Seconds this update's learning took.
    pub learn_seconds: f32,
}

// --------------------------------------------------------------------- GAE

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
            StepEnd::Goal { steps_left } => (c.goal_value + c.alpha_to_timeout(steps_left), 0.0),
            StepEnd::Terminated => (c.collision_value, 0.0),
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
    /// The episodes (taken out while a rollout runs on its own thread).
    collector: Option<Collector>,
    /// With `overlap`: the networks' snapshot the next rollout is collected with.
    behaviour: Option<(Actor, Critic)>,
    /// With `overlap`: the rollout collected during the last update.
    pending: Option<Rollout>,
    /// Progress.
    pub progress: Progress,
    /// The learner's RNG (minibatch order).
    rng: rand_pcg::Pcg64Mcg,
    /// Frozen actors of earlier curriculum stages (distillation teachers),
    /// shared with the rollout thread.
    teachers: Arc<Vec<Actor>>,
    /// `learner_threads` threads for the parts of each minibatch.
    learner_pool: rayon::ThreadPool,
}

impl Trainer {
    /// A fresh run on `servers` (an embedded server when empty).
    pub fn new(config: PpoConfig, servers: &[ServerSpec]) -> Result<Self, TrainError> {
        config.validate().map_err(TrainError::Config)?;
        let dev = Device::Cpu;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(config.seed);
        let mut actor = Actor::new(&mut rng, &dev)?;
        actor.distribution = config.action_distribution;
        let critic = Critic::new(config.robots, &mut rng, &dev)?;
        // Training episodes draw seeds below the evaluation range.
        let seed_base = (config.seed << 20) % crate::eval::EVAL_SEED_BASE;
        let mut env = BatchEnv::new(
            servers,
            &config.scenario,
            config.robots,
            config.envs,
            seed_base,
            &config.randomization,
            EpisodeRules {
                min_robot_gap: config.min_robot_gap,
                force_limit: config.force_limit,
            },
        )?;
        let seeds = (0..config.envs as u64).map(|i| seed_base + i).collect();
        let batch = env.reset(seeds)?;
        let shape = RolloutShape {
            envs: config.envs,
            robots: config.robots,
            steps: config.rollout_steps,
            critic_vector: critic.body.shape.vector,
            critic_privileged: config.critic_privileged,
            density: ActionDensity::of(&config),
            shield: config.shield,
        };
        let collector = Collector::new(env, batch, shape, rng.random());
        let learner_pool = rayon::ThreadPoolBuilder::new()
            .num_threads(config.learner_threads)
            .thread_name(|i| format!("learner-{i}"))
            .build()
            .map_err(|e| TrainError::Config(format!("learner_threads: {e}")))?;
        Ok(Self {
            learner_pool,
            actor_opt: Adam::new(config.actor_lr),
            critic_opt: Adam::new(config.critic_lr),
            value_norm: ValueNorm::default(),
            collector: Some(collector),
            behaviour: None,
            pending: None,
            teachers: Arc::new(Vec::new()),
            progress: Progress::default(),
            config,
            dev,
            actor,
            critic,
            rng,
        })
    }

    fn agents(&self) -> usize {
        self.config.envs * self.config.robots
    }

    /// Starts this stage's actor from `init` (the previous stage's) and
    /// distils against the frozen `teachers` (every earlier stage's final
    /// actor); the critic stays fresh.
    pub fn set_curriculum(&mut self, init: Option<&Actor>, teachers: Vec<Actor>) -> Result<(), TrainError> {
        let wanted = self.config.action_distribution;
        for (what, actor) in init
            .map(|a| ("the stage's initial actor", a))
            .into_iter()
            .chain(teachers.iter().map(|t| ("a teacher", t)))
        {
            if actor.distribution != wanted {
                return Err(TrainError::Config(format!(
                    "action_distribution: {} is {}, this run {}",
                    what,
                    actor.distribution.name(),
                    wanted.name()
                )));
            }
        }
        if let Some(init) = init {
            self.actor.params.copy_from(&init.params).map_err(TrainError::Config)?;
        }
        self.collector_mut()?.set_teachers(teachers.len());
        self.teachers = Arc::new(teachers);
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

    fn collector_mut(&mut self) -> Result<&mut Collector, TrainError> {
        self.collector.as_mut().ok_or_else(lost_collector)
    }

    /// Servers lost and recovered from so far.
    pub fn recoveries(&self) -> usize {
        self.collector.as_ref().map_or(0, Collector::recoveries)
    }

    // ------------------------------------------------------------------ GAE

    /// Advantages and returns `[T][E]` (denormalized values). A timeout is
    /// bootstrapped with the value of the state it ended in (the episode's
    /// true next state is gone with the auto-reset), a goal with
    /// `goal_value`, a collision with 0.
    fn gae(&self, r: &Rollout) -> Result<(PerStep, PerStep), TrainError> {
        let (t_len, e) = (r.rewards.len(), self.config.envs);
        let last = &r.last_values;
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
    /// order. A `stale` rollout (sampled by the weights before the last
    /// update) is learned with the decoupled objective (see
    /// [`PpoConfig::overlap`]): first the log-probabilities of its actions
    /// under the weights as they are now, the proximal policy.
    fn update(
        &mut self,
        r: &Rollout,
        stale: bool,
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
        let mut ctx = LossContext {
            config: &c,
            dev: &self.dev,
            actor: &self.actor,
            critic: &self.critic,
            value_norm: &self.value_norm,
            rollout: r,
            adv,
            ret,
            adv_mean: mean,
            adv_sd: sd,
            proximal: None,
        };
        let per = chunks.len().div_ceil(c.minibatches);
        let proximal = if stale {
            // Minibatch-sized groups: the forward pass keeps its graph
            // alive, so the memory peak stays the minibatches' own.
            let mut lp: PerStep = r.log_probs.iter().map(|row| vec![0.0; row.len()]).collect();
            for group in chunks.chunks(per) {
                let parts = on_pool(&self.learner_pool, group, c.learner_threads, |part| ctx.log_probs(part))?;
                scatter_log_probs(&mut lp, c.robots, l, group, &parts, c.learner_threads);
            }
            Some(lp)
        } else {
            None
        };
        ctx.proximal = proximal.as_deref();
        let mut totals = PartLoss::default();
        let mut count = 0.0;
        let mut actor_lr = c.actor_lr_at(self.progress.updates);
        for _ in 0..c.ppo_epochs {
            let mut order = chunks.clone();
            order.shuffle(&mut self.rng);
            for group in order.chunks(per) {
                let mut parts = on_pool(&self.learner_pool, group, c.learner_threads, |part| ctx.part(part))?;
                let grads = combine(
                    &mut parts,
                    self.actor.params.vars.iter().chain(&self.critic.params.vars),
                )?;
                let rows: usize = parts.iter().map(|p| p.chunks).sum();
                let share = |p: &PartLoss| p.chunks as f32 / rows as f32;
                let kl: f32 = parts.iter().map(|p| p.kl * share(p)).sum();
                if c.target_kl > 0.0 && f64::from(kl) > 1.5 * c.target_kl {
                    actor_lr = None;
                }
                if let Some(lr) = actor_lr {
                    self.actor_opt.lr = lr;
                    self.actor_opt.step(&self.actor.params.vars, &grads, c.max_grad_norm)?;
                    log.actor_steps += 1;
                }
                self.critic_opt
                    .step(&self.critic.params.vars, &grads, c.max_grad_norm)?;
                for p in &parts {
                    totals.add(p, share(p));
                }
                count += 1.0;
            }
        }
        log.policy_loss = totals.pg / count;
        log.value_loss = totals.value / count;
        log.entropy = totals.entropy / count;
        log.approx_kl = totals.kl / count;
        log.distill_loss = totals.distill / count;
        log.bound_loss = totals.bound / count;
        log.mean_out_of_bounds = r.means_out_of_bounds as f32 / r.means_seen.max(1) as f32;
        Ok(())
    }

    /// One update on one rollout. Without `overlap`: collect, then learn.
    /// With it: learn on the rollout collected during the previous update
    /// (after a start or a resume, one collected now) while the next one is
    /// collected on another thread with a snapshot of the networks from
    /// before this update.
    pub fn iterate(&mut self) -> Result<UpdateLog, TrainError> {
        let mut log = UpdateLog::default();
        let t0 = Instant::now();
        // A pending rollout was sampled by the weights before the last update.
        let (r, stale) = match self.pending.take() {
            Some(r) => (r, true),
            None => {
                let collector = self.collector.as_mut().ok_or_else(lost_collector)?;
                (collector.collect(&self.actor, &self.critic, &self.teachers)?, false)
            }
        };
        if self.config.overlap {
            let behaviour = self.snapshot()?;
            let mut collector = self.collector.take().ok_or_else(lost_collector)?;
            let teachers = Arc::clone(&self.teachers);
            let (next, learned) = std::thread::scope(|s| {
                let rollout = std::thread::Builder::new()
                    .name("rollout".into())
                    .spawn_scoped(s, || collector.collect(&behaviour.0, &behaviour.1, &teachers));
                let learned = self.learn(&r, stale, &mut log);
                let next = match rollout {
                    Ok(handle) => handle
                        .join()
                        .unwrap_or_else(|_| Err(TrainError::Config("the rollout thread panicked".into()))),
                    Err(e) => Err(TrainError::Config(format!("cannot start the rollout thread: {e}"))),
                };
                (next, learned)
            });
            self.collector = Some(collector);
            self.behaviour = Some(behaviour);
            learned?;
            self.pending = Some(next?);
        } else {
            self.learn(&r, stale, &mut log)?;
        }
        self.progress.updates += 1;
        self.progress.agent_steps += (r.rewards.len() * self.agents()) as u64;
        self.progress.episodes += r.finished as u64;
        log.update = self.progress.updates;
        log.agent_steps = self.progress.agent_steps;
        log.episodes = r.finished;
        log.success_rate = if r.finished > 0 {
            r.successes as f32 / r.finished as f32
        } else {
            0.0
        };
        log.episode_length = if r.finished > 0 {
            r.duration_sum / r.finished as f32
        } else {
            0.0
        };
        let steps = (r.rewards.len() * self.config.envs) as f32;
        log.reward = r.rewards.iter().flatten().sum::<f32>() / steps.max(1.0);
        log.env_seconds = r.seconds;
        log.sps = (self.config.rollout_steps * self.agents()) as f32 / t0.elapsed().as_secs_f32();
        Ok(log)
    }

    /// GAE and the PPO epochs on `r` (`stale`: sampled by the weights
    /// before the last update); fills the losses and `learn_seconds`.
    fn learn(&mut self, r: &Rollout, stale: bool, log: &mut UpdateLog) -> Result<(), TrainError> {
        let t = Instant::now();
        let (adv, ret) = self.gae(r)?;
        self.update(r, stale, &adv, &ret, log)?;
        log.learn_seconds = t.elapsed().as_secs_f32();
        Ok(())
    }

    /// Copies of the actor and critic as they are now (reusing the last
    /// snapshot's storage), for a rollout that runs while they learn.
    fn snapshot(&mut self) -> Result<(Actor, Critic), TrainError> {
        let (mut actor, critic) = match self.behaviour.take() {
            Some(b) => b,
            None => {
                // Initial values are overwritten below; the RNG only shapes them.
                let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
                (
                    Actor::new(&mut rng, &self.dev)?,
                    Critic::new(self.config.robots, &mut rng, &self.dev)?,
                )
            }
        };
        actor.params.copy_from(&self.actor.params).map_err(TrainError::Config)?;
        actor.distribution = self.actor.distribution;
        critic
            .params
            .copy_from(&self.critic.params)
            .map_err(TrainError::Config)?;
        Ok((actor, critic))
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

/// The error for a trainer whose episodes are gone (only after a rollout
/// thread could not hand them back).
fn lost_collector() -> TrainError {
    TrainError::Config("the training episodes are gone (a rollout thread failed)".into())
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

/// The networks and numbers a minibatch's loss needs, shared read-only by
/// the threads that compute its parts.
struct LossContext<'a> {
    config: &'a PpoConfig,
    dev: &'a Device,
    actor: &'a Actor,
    critic: &'a Critic,
    value_norm: &'a ValueNorm,
    rollout: &'a Rollout,
    adv: &'a [Vec<f32>],
    ret: &'a [Vec<f32>],
    adv_mean: f32,
    adv_sd: f32,
    /// With a stale rollout: its actions' log-probabilities `[T][A]` under
    /// the weights at the start of this update (the proximal policy).
    proximal: Option<&'a [Vec<f32>]>,
}

/// Upper bound on the importance weight π_prox / π_behaviour of the
/// decoupled objective (a one-update-stale rollout keeps it near 1; the
/// bound keeps a rare far-off sample from dominating a minibatch).
const PROXIMAL_WEIGHT_MAX: f64 = 2.0;

/// `group` in `threads` parts of equal size (the last may be shorter).
fn split(group: &[(usize, usize)], threads: usize) -> std::slice::Chunks<'_, (usize, usize)> {
    group.chunks(group.len().div_ceil(threads))
}

/// Runs `f` on each [`split`] part of `group`, one task per part on `pool`
/// (candle's own parallel loops inside a part share the same threads
/// rather than oversubscribing the cores); results in part order.
fn on_pool<T: Send>(
    pool: &rayon::ThreadPool,
    group: &[(usize, usize)],
    threads: usize,
    f: impl Fn(&[(usize, usize)]) -> Result<T, TrainError> + Sync,
) -> Result<Vec<T>, TrainError> {
    let parts: Vec<&[(usize, usize)]> = split(group, threads).collect();
    let mut results: Vec<Option<Result<T, TrainError>>> = parts.iter().map(|_| None).collect();
    pool.scope(|s| {
        for (slot, part) in results.iter_mut().zip(&parts) {
            let f = &f;
            s.spawn(move |_| *slot = Some(f(part)));
        }
    });
    results
        .into_iter()
        .map(|r| r.unwrap_or_else(|| Err(TrainError::Config("a learner task did not run".into()))))
        .collect()
}

/// Puts log-probabilities computed per [`split`] part of `chunks` (rows
/// step-major within a part) into `out`, in the rollout's `[T][A]` layout.
fn scatter_log_probs(
    out: &mut PerStep,
    robots: usize,
    chunk_len: usize,
    chunks: &[(usize, usize)],
    parts: &[Vec<f32>],
    threads: usize,
) {
    for (group, lp) in split(chunks, threads).zip(parts) {
        let b = group.len();
        for step in 0..chunk_len {
            for (j, &(k, t0)) in group.iter().enumerate() {
                for i in 0..robots {
                    out[t0 + step][k * robots + i] = lp[(step * b + j) * robots + i];
                }
            }
        }
    }
}

/// The rollout's rows for some chunks, step-major (step, chunk, robot),
/// as the networks take them.
struct ChunkRows {
    /// Actor states at each chunk's start `[b·n, 128]`.
    actor_h: Tensor,
    /// Vector observations `[l·b·n, 10]`.
    vectors: Tensor,
    /// Grids `[l·b·n, C·57·57]` (u8).
    grids: Tensor,
    /// Actions taken `[l·b·n, 3]`.
    actions: Tensor,
    /// Per step, 0 where a new episode starts inside a chunk (per agent
    /// `[b·n, 1]` and per episode `[b, 1]`).
    keeps_agent: Vec<Tensor>,
    keeps_episode: Vec<Tensor>,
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
    bound: f32,
}

impl PartLoss {
    /// Adds `weight` times `p`'s loss terms.
    fn add(&mut self, p: &PartLoss, weight: f32) {
        self.pg += weight * p.pg;
        self.value += weight * p.value;
        self.entropy += weight * p.entropy;
        self.kl += weight * p.kl;
        self.distill += weight * p.distill;
        self.bound += weight * p.bound;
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
    /// The rollout's actor-side rows for the chunks `group`.
    fn rows(&self, group: &[(usize, usize)]) -> Result<ChunkRows, TrainError> {
        let (n, l) = (self.config.robots, self.config.chunk_len);
        let (b, r) = (group.len(), self.rollout);
        let mut ah = Vec::with_capacity(b * n * ACTOR_H);
        for &(k, t0) in group {
            ah.extend_from_slice(&r.actor_h[t0][k * n * ACTOR_H..(k + 1) * n * ACTOR_H]);
        }
        let (mut vec_in, mut grid_in, mut act) = (vec![], vec![], vec![]);
        let (mut keeps_agent, mut keeps_episode) = (Vec::with_capacity(l), Vec::with_capacity(l));
        for step in 0..l {
            let (mut keep_a, mut keep_c) = (Vec::with_capacity(b * n), Vec::with_capacity(b));
            for &(k, t0) in group {
                let t = t0 + step;
                vec_in.extend_from_slice(&r.vectors[t][k * n * VECTOR_DIM..(k + 1) * n * VECTOR_DIM]);
                grid_in.extend_from_slice(&r.grids[t][k * n * GRID..(k + 1) * n * GRID]);
                act.extend_from_slice(&r.actions[t][k * n * ACTION..(k + 1) * n * ACTION]);
                // Inside a chunk, a new episode starts from a zero state.
                let keep: f32 = if step > 0 && r.starts[t][k] { 0.0 } else { 1.0 };
                keep_a.extend(std::iter::repeat_n(keep, n));
                keep_c.push(keep);
            }
            keeps_agent.push(Tensor::from_vec(keep_a, (b * n, 1), self.dev)?);
            keeps_episode.push(Tensor::from_vec(keep_c, (b, 1), self.dev)?);
        }
        let rows = l * b * n;
        Ok(ChunkRows {
            actor_h: Tensor::from_vec(ah, (b * n, ACTOR_H), self.dev)?,
            vectors: Tensor::from_vec(vec_in, (rows, VECTOR_DIM), self.dev)?,
            grids: Tensor::from_vec(grid_in, (rows, GRID), self.dev)?,
            actions: Tensor::from_vec(act, (rows, ACTION), self.dev)?,
            keeps_agent,
            keeps_episode,
        })
    }

    /// The log-probabilities of the chunks' actions under the actor as it
    /// is, step-major (step, chunk, robot), without gradients.
    fn log_probs(&self, group: &[(usize, usize)]) -> Result<Vec<f32>, TrainError> {
        let x = self.rows(group)?;
        let (mean, std) = self.actor.sequence(&x.vectors, &x.grids, &x.actor_h, &x.keeps_agent)?;
        Ok(action_log_prob(
            ActionDensity::of(self.config),
            &x.actions,
            &mean.detach(),
            &std.detach(),
        )?
        .to_vec1()?)
    }

    /// The loss of the chunks `group` (each `chunk_len` steps from its
    /// start), and its gradients. Against a stale rollout's proximal
    /// log-probabilities the ratio is π/π_prox, clipped as usual, and each
    /// sample weighs π_prox/π_behaviour (at most [`PROXIMAL_WEIGHT_MAX`]).
    fn part(&self, group: &[(usize, usize)]) -> Result<PartLoss, TrainError> {
        let c = self.config;
        let (n, l) = (c.robots, c.chunk_len);
        let dc = self.critic.body.shape.vector;
        let b = group.len();
        let x = self.rows(group)?;
        // Critic states at each chunk's start [b, 256].
        let mut chh = Vec::with_capacity(b * CRITIC_H);
        for &(k, t0) in group {
            chh.extend_from_slice(&self.rollout.critic_h[t0][k * CRITIC_H..(k + 1) * CRITIC_H]);
        }
        let chh = Tensor::from_vec(chh, (b, CRITIC_H), self.dev)?;
        // Each teacher's (mean, std) rows, as the rollout recorded them.
        let teachers = self.rollout.teacher_out.first().map_or(0, Vec::len);
        let mut teacher_in = vec![(vec![], vec![]); teachers];
        let (mut glob_in, mut old_lp, mut prox_lp) = (vec![], vec![], vec![]);
        let (mut a_k, mut ret_k, mut old_v) = (vec![], vec![], vec![]);
        for step in 0..l {
            for &(k, t0) in group {
                let t = t0 + step;
                for ((means, stds), (tm, ts)) in teacher_in.iter_mut().zip(&self.rollout.teacher_out[t]) {
                    means.extend_from_slice(&tm[k * n * ACTION..(k + 1) * n * ACTION]);
                    stds.extend_from_slice(&ts[k * n * ACTION..(k + 1) * n * ACTION]);
                }
                glob_in.extend_from_slice(&self.rollout.global[t][k * dc..(k + 1) * dc]);
                old_lp.extend_from_slice(&self.rollout.log_probs[t][k * n..(k + 1) * n]);
                if let Some(p) = self.proximal {
                    prox_lp.extend_from_slice(&p[t][k * n..(k + 1) * n]);
                }
                let an = (self.adv[t][k] - self.adv_mean) / self.adv_sd;
                a_k.extend(std::iter::repeat_n(an, n));
                ret_k.push(self.value_norm.normalize(self.ret[t][k]));
                old_v.push(self.rollout.values[t][k]);
            }
        }
        let rows = l * b * n;
        let (mean_t, std_t) = self.actor.sequence(&x.vectors, &x.grids, &x.actor_h, &x.keeps_agent)?;
        let lp = action_log_prob(ActionDensity::of(c), &x.actions, &mean_t, &std_t)?;
        let old_lp = Tensor::from_vec(old_lp, rows, self.dev)?;
        let a_t = Tensor::from_vec(a_k, rows, self.dev)?;
        // The ratio's anchor, and the samples' weights (1 when in turn).
        let (anchor, a_t) = if self.proximal.is_some() {
            let prox = Tensor::from_vec(prox_lp, rows, self.dev)?;
            let weight = (&prox - &old_lp)?.exp()?.clamp(0.0, PROXIMAL_WEIGHT_MAX)?;
            (prox, (a_t * weight)?)
        } else {
            (old_lp, a_t)
        };
        let log_ratio = (&lp - &anchor)?;
        let ratio = log_ratio.exp()?;
        let surr1 = (&ratio * &a_t)?;
        let surr2 = (ratio.clamp(1.0 - c.clip_coef, 1.0 + c.clip_coef)? * &a_t)?;
        let pg = surr1.minimum(&surr2)?.neg()?.mean_all()?;
        let entropy = if c.squashed_entropy {
            squashed_entropy(&x.actions, &mean_t, &std_t, &ACTION_LOW, &ACTION_HIGH)?
        } else {
            gaussian_entropy(&std_t)?
        }
        .mean_all()?;
        let approx_kl = ((&ratio - 1.0)? - &log_ratio)?.mean_all()?;
        // Distillation: KL(teacher ‖ student), teachers frozen.
        let mut distills = Vec::with_capacity(teacher_in.len());
        for (means, stds) in teacher_in {
            let tm = Tensor::from_vec(means, (rows, ACTION), self.dev)?;
            let ts = Tensor::from_vec(stds, (rows, ACTION), self.dev)?;
            distills.push(distillation_kl(c, &tm, &ts, &mean_t, &std_t)?.mean_all()?);
        }
        let gv = Tensor::from_vec(glob_in, (l * b, dc), self.dev)?;
        // The same bytes, a team's robots side by side per row (no copy).
        let gg = x.grids.reshape((l * b, n * GRID))?;
        let value = self.critic.sequence(&gv, &gg, &chh, &x.keeps_episode)?;
        let ret_t = Tensor::from_vec(ret_k, l * b, self.dev)?;
        let old_v = Tensor::from_vec(old_v, l * b, self.dev)?;
        let clipped = (&old_v + (&value - &old_v)?.clamp(-c.clip_coef, c.clip_coef)?)?;
        let l1 = huber(&(&ret_t - &value)?, c.huber_delta)?;
        let l2 = huber(&(&ret_t - &clipped)?, c.huber_delta)?;
        let vloss = l1.maximum(&l2)?.mean_all()?;
        let mut distill = 0.0;
        let mut loss = ((&pg - (&entropy * c.entropy_coef)?)? + (&vloss * c.value_coef)?)?;
        let mut bound = 0.0;
        if c.bound_coef > 0.0 {
            let b = bound_loss(&mean_t)?;
            bound = b.to_scalar::<f32>()?;
            loss = (loss + (b * c.bound_coef)?)?;
        }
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
            bound,
        })
    }
}

/// The action limits as `[1, 3]` rows (low, high).
fn action_limits(dev: &Device) -> candle_core::Result<(Tensor, Tensor)> {
    Ok((
        Tensor::new(&ACTION_LOW, dev)?.unsqueeze(0)?,
        Tensor::new(&ACTION_HIGH, dev)?.unsqueeze(0)?,
    ))
}

/// The action-bound loss of means `[rows, 3]`: the squared distance beyond
/// the limits, summed over dimensions, averaged over rows.
fn bound_loss(mean: &Tensor) -> candle_core::Result<Tensor> {
    let (low, high) = action_limits(mean.device())?;
    let over = mean.broadcast_sub(&high)?.relu()?;
    let under = low.broadcast_sub(mean)?.relu()?;
    (over.sqr()? + under.sqr()?)?.sum(1)?.mean_all()
}

/// Means `[rows, 3]` clipped to the action limits (what the robot does).
fn clip_to_bounds(mean: &Tensor) -> candle_core::Result<Tensor> {
    let (low, high) = action_limits(mean.device())?;
    mean.broadcast_maximum(&low)?.broadcast_minimum(&high)
}

/// KL(teacher ‖ actor) per row: the teacher's means clipped to the action
/// limits when `bound_coef` > 0 or `distill_clipped`, the actor's too with
/// `distill_clipped` (commands rather than raw means).
fn distillation_kl(
    c: &PpoConfig,
    teacher_mean: &Tensor,
    teacher_std: &Tensor,
    mean: &Tensor,
    std: &Tensor,
) -> candle_core::Result<Tensor> {
    let teacher_mean = if c.bound_coef > 0.0 || c.distill_clipped {
        clip_to_bounds(teacher_mean)?
    } else {
        teacher_mean.clone()
    };
    let mean = if c.distill_clipped {
        clip_to_bounds(mean)?
    } else {
        mean.clone()
    };
    gaussian_kl(&teacher_mean, teacher_std, &mean, std)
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
    use towline_core::policy::ActionDistribution;

    fn close(a: f32, b: f32) -> bool {
        (a - b).abs() < 1e-4
    }

    #[test]
    fn gae_bootstraps_a_goal_with_goal_value_a_timeout_with_its_value_and_a_collision_with_collision_value() {
        let c = PpoConfig {
            gamma: 0.5,
            gae_lambda: 1.0,
            goal_value: 60.0,
            collision_value: -8.0,
            ..PpoConfig::default()
        };
        let (rewards, values) = ([1.0, 2.0], [10.0, 20.0]);
        let run = |end| advantages(&rewards, &values, &[StepEnd::Running, end], 99.0, &c);
        // Step 1: reward 2, then 60 (goal), −8 (collision), its own 20 (timeout), 99 (running on).
        for (end, after) in [
            (StepEnd::Goal { steps_left: 5 }, 60.0),
            (StepEnd::Terminated, -8.0),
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
        // With goal_value and collision_value 0 a goal is a plain termination.
        let c0 = PpoConfig {
            goal_value: 0.0,
            collision_value: 0.0,
            ..c.clone()
        };
        let goal = advantages(
            &rewards,
            &values,
            &[StepEnd::Running, StepEnd::Goal { steps_left: 5 }],
            99.0,
            &c0,
        );
        let hit = advantages(&rewards, &values, &[StepEnd::Running, StepEnd::Terminated], 99.0, &c0);
        assert_eq!(goal, hit);
        // An episode that ended does not chain into the next one.
        let (adv, _) = advantages(&rewards, &values, &[StepEnd::Terminated, StepEnd::Running], 99.0, &c);
        assert!(close(adv[0], 1.0 + 0.5 * -8.0 - 10.0));
        assert_eq!(StepEnd::of(Some(4), true, false), StepEnd::Goal { steps_left: 4 });
        assert_eq!(StepEnd::of(None, true, false), StepEnd::Terminated);
        assert_eq!(StepEnd::of(None, false, true), StepEnd::Truncated);
    }

    #[test]
    fn the_paper_objective_bootstraps_a_goal_with_the_alpha_stream_to_the_timeout() {
        let c = PpoConfig {
            gamma: 0.5,
            gae_lambda: 1.0,
            goal_value: 1.0,
            goal_alpha_to_timeout: true,
            ..PpoConfig::default()
        };
        let (rewards, values) = ([1.0, 2.0], [10.0, 20.0]);
        // k steps of α = 0.6 at γ 0.5: 0.6 · (1 − 0.5^k) / 0.5.
        for (k, stream) in [(0, 0.0), (1, 0.6), (3, 1.05), (10_000, 1.2)] {
            let (_, ret) = advantages(
                &rewards,
                &values,
                &[StepEnd::Running, StepEnd::Goal { steps_left: k }],
                99.0,
                &c,
            );
            let want = 2.0 + 0.5 * (1.0 + stream);
            assert!(close(ret[1], want), "k {k}: {} vs {want}", ret[1]);
        }
        // Off, the steps left change nothing.
        let off = PpoConfig {
            goal_alpha_to_timeout: false,
            ..c.clone()
        };
        let (_, ret) = advantages(
            &rewards,
            &values,
            &[StepEnd::Running, StepEnd::Goal { steps_left: 3 }],
            99.0,
            &off,
        );
        assert!(close(ret[1], 2.5), "{}", ret[1]);
    }

    #[test]
    fn clipped_distillation_ignores_means_beyond_the_same_limit_and_keeps_real_differences() {
        let dev = Device::Cpu;
        let std = Tensor::new(&[[0.5f32, 0.5, 0.5], [0.5, 0.5, 0.5]], &dev).unwrap();
        // Row 0: both forward means beyond the limit 1 (the same command);
        // row 1: the teacher turns at the limit, the actor does not turn.
        let teacher = Tensor::new(&[[3.0f32, 0.0, 0.0], [0.5, 0.0, 2.0]], &dev).unwrap();
        let actor = Tensor::new(&[[1.5f32, 0.0, 0.0], [0.5, 0.0, 0.0]], &dev).unwrap();
        let kl = |c: &PpoConfig| -> Vec<f32> {
            distillation_kl(c, &teacher, &std, &actor, &std)
                .unwrap()
                .to_vec1()
                .unwrap()
        };
        let raw = kl(&PpoConfig::default());
        // (3 − 1.5)² / (2 · 0.25) and 2² / (2 · 0.25).
        assert!(close(raw[0], 4.5) && close(raw[1], 8.0), "{raw:?}");
        let commands = kl(&PpoConfig {
            distill_clipped: true,
            ..PpoConfig::default()
        });
        // Row 1's teacher turns at its limit 1: 1² / (2 · 0.25).
        assert!(close(commands[0], 0.0) && close(commands[1], 2.0), "{commands:?}");
    }

    #[test]
    fn a_squashed_run_refuses_the_options_for_samples_beyond_the_limits() {
        let squashed = PpoConfig {
            action_distribution: ActionDistribution::TanhSquashed,
            ..PpoConfig::default()
        };
        assert_eq!(squashed.validate(), Ok(()));
        assert_eq!(ActionDensity::of(&squashed), ActionDensity::Squashed);
        for (field, c) in [
            (
                "clipped_log_prob",
                PpoConfig {
                    clipped_log_prob: true,
                    ..squashed.clone()
                },
            ),
            (
                "distill_clipped",
                PpoConfig {
                    distill_clipped: true,
                    ..squashed.clone()
                },
            ),
            (
                "bound_coef",
                PpoConfig {
                    bound_coef: 0.1,
                    ..squashed.clone()
                },
            ),
        ] {
            let e = c.validate().unwrap_err();
            assert!(e.starts_with(&format!("{field}:")), "{e}");
        }
        let parsed: PpoConfig = serde_json::from_str(r#"{"action_distribution": "tanh_squashed"}"#).unwrap();
        assert_eq!(parsed.action_distribution, ActionDistribution::TanhSquashed);
        // The squashed commands' entropy exists only for squashed commands.
        let squashed_bonus = PpoConfig {
            squashed_entropy: true,
            ..squashed.clone()
        };
        assert_eq!(squashed_bonus.validate(), Ok(()));
        let e = PpoConfig {
            squashed_entropy: true,
            ..PpoConfig::default()
        }
        .validate()
        .unwrap_err();
        assert!(e.starts_with("squashed_entropy:"), "{e}");
    }

    #[test]
    fn the_bound_loss_counts_only_what_lies_beyond_the_action_limits() {
        let dev = Device::Cpu;
        // Inside, on the limits, and beyond them (forward's low limit is −0.5).
        let mean = Tensor::new(
            &[
                [0.5f32, -0.9, 0.0],
                [1.0, -1.0, 1.0],
                [3.0, 0.0, -1.5],
                [-1.5, 2.0, 0.0],
            ],
            &dev,
        )
        .unwrap();
        let loss = bound_loss(&mean).unwrap().to_scalar::<f32>().unwrap();
        // Rows: 0, 0, 2² + 0.5², 1² + 1²; averaged over 4 rows.
        assert!(close(loss, (4.25 + 2.0) / 4.0), "{loss}");
        let clipped: Vec<Vec<f32>> = clip_to_bounds(&mean).unwrap().to_vec2().unwrap();
        assert_eq!(clipped[2], vec![1.0, 0.0, -1.0]);
        assert_eq!(clipped[3], vec![-0.5, 1.0, 0.0]);
        assert_eq!(clipped[0], vec![0.5, -0.9, 0.0]);
        let c = PpoConfig {
            bound_coef: -1.0,
            ..PpoConfig::default()
        };
        assert!(c.validate().unwrap_err().starts_with("bound_coef:"));
    }
}
