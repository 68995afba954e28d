//! Every hyper-parameter of a MAPPO run ([`PpoConfig`]): what each means,
//! its unit and its default, and the checks that name a bad field.

use serde::{Deserialize, Serialize};
use towline_agent::shield::ShieldConfig;
use towline_core::policy::ActionDistribution;
use towline_server::world::params::{check_min_robot_gap, ForceLimit, RandomizationParams, SimParams};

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
    /// Parallel episodes. Default 64 (6,400 samples per update at 100
    /// steps; docs/experiments.md says why).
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
    /// Minibatches per epoch. Default 2 (3,200 samples each at the default
    /// envs; small batches leave the 2 cores idle between tiny matmuls). The
    /// learner's memory grows with a minibatch's agent-samples: ~1.7 GB
    /// peak for one robot at the defaults, so raise it with the team size.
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
    /// Our episodes end at the goal (no samples spent waiting there); in the
    /// paper they do not, and r_ex keeps paying α every step until the
    /// timeout. Default 0: the goal is worth only its one step's α (see
    /// `goal_alpha_to_timeout` for the paper's objective).
    pub goal_value: f32,
    /// The paper's objective: a goal end is also bootstrapped with the α
    /// stream the episode would have paid until its T_max had the load
    /// stayed, α·(1 − γ^k)/(1 − γ) for the k control steps left (α the
    /// robots' top speed, 0.6 m/s; up to 60 at γ 0.99), so a success
    /// outweighs speed and a collision forfeits it. Default false.
    pub goal_alpha_to_timeout: bool,
    /// Value of the state after a collision (or an abort), which GAE
    /// bootstraps such an end with: ≤ 0, a penalty the trainer adds, not the
    /// environment (whose reward stays the paper's, with no collision
    /// term). Without it a collision only forfeits the progress still to
    /// come, which is nothing where the team must first reorient (the
    /// local-goal progress is ≤ 0 while it swings around the load), so
    /// ending there costs nothing. Default 0 (the paper).
    pub collision_value: f32,
    /// Weight of the action-bound loss: the mean squared distance of the
    /// actor's means beyond the action limits (`towline_core::policy::
    /// ACTION_LOW`/`ACTION_HIGH`), summed over dimensions. The robot only
    /// sees actions clipped to the limits, so a mean far outside gives all
    /// its samples one behaviour and the policy gradient nothing to follow:
    /// the stage-1 actor's deterministic commands sat at a limit in 90–100 %
    /// of steps forward and 70–94 % laterally. With it > 0 the
    /// distillation targets are the teachers' means clipped to the limits
    /// (the same behaviour), so the two losses do not pull apart. Default 0
    /// (the reference MAPPO has none).
    pub bound_coef: f64,
    /// Distil commands rather than raw means: the teachers' and the actor's
    /// means are both clipped to the action limits before the KL, so two
    /// means beyond the same limit (the same command) cost nothing and the
    /// distillation pulls only where the robot would act differently. The
    /// stage-1 actor's means lie beyond the limits in most components, so
    /// without it β holds the student to values no robot ever executes.
    /// Default false (the paper's KL on the Gaussians).
    pub distill_clipped: bool,
    /// Recurrent chunk length. Default 10.
    pub chunk_len: usize,
    /// Minutes between checkpoints. Default 10.
    pub checkpoint_minutes: f64,
    /// Distillation weight β of β/(K)·Σ_j KL(p_j ‖ p) against the K frozen
    /// actors of earlier curriculum stages (ours: the paper gives no value).
    /// Default 1. 0 is the "no distillation" ablation.
    pub distill_coef: f64,
    /// Updates at the start of a run (a fresh stage) in which only the
    /// critic learns and the actor is left as it came. A fresh critic's
    /// first advantages are noise: from the stage-2 actor, stage 3's first
    /// update moved the actor by an approx-KL of 1.2–1.6
    /// against 0.03–0.06 once the critic had learned. Default 0 (the paper).
    pub critic_warmup: u64,
    /// Updates after `critic_warmup` over which the actor's learning rate
    /// ramps up linearly, from `actor_lr`/N on the first actor update to
    /// `actor_lr` on the N-th. A stage's actor meets a fresh Adam, whose
    /// first steps move every weight by about the full learning rate
    /// whatever its gradient's size; with `overlap` each such move also
    /// makes the next rollout stale by as much. From the stage-2 actor with
    /// `critic_warmup` 5 and `actor_lr` 1e-3, stage 3's first actor updates
    /// read approx-KL 0.59, 11.6, 84.9. Default 0: none.
    pub actor_lr_warmup: u64,
    /// KL early stop for the actor (Schulman's OpenAI baselines and
    /// Stable-Baselines3's `target_kl`): before each minibatch step the
    /// minibatch's approx-KL from the update's start is measured, and once
    /// it exceeds 1.5 × `target_kl` the actor takes no more steps in this
    /// update (the critic finishes its epochs). Stage 3 with rehearsal
    /// ran away without it: approx-KL per update 0.05, 0.10,
    /// … 0.46 at `actor_lr` 5e-4 while the entropy fell 2.8 → 1.7, and at
    /// 1e-3 up to 10⁴. Default 0: off (the reference MAPPO has none).
    pub target_kl: f64,
    /// Learn from the probabilities of the commands the robots were sent
    /// (Clipped Action Policy Gradient, Fujita & Maeda 2018): a sample
    /// beyond an action limit counts with its tail's whole mass
    /// ([`crate::nets::clipped_gaussian_log_prob`]), in the ratio, the
    /// approx-KL and the rollout's log-probabilities alike. The actor's
    /// means lie beyond a limit in ~75 % of components (stage 3): under the plain density those components' samples, all the
    /// same command, still move the ratio and the gradient. Default false
    /// (the reference MAPPO's plain density).
    pub clipped_log_prob: bool,
    /// Rehearsal (ours, not the paper's): episodes of every smaller team
    /// size stepped beside the stage's, this many of each, each team size
    /// with its own critic and taking a PPO update in turn on the shared
    /// actor, at `actor_lr` scaled by its share of the samples (`run`,
    /// [`crate::rehearsal`]). It keeps what earlier stages learned by
    /// practice where distillation toward their actors would also pull
    /// toward their mistakes (at 2 robots the stage-1 actor ignores its
    /// teammate). Default 0: none.
    pub rehearsal_envs: usize,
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
    /// Collect the next rollout on its own thread while the learner updates
    /// on this one. The next rollout is then collected with a snapshot of
    /// the networks from before the update, so its data is one update
    /// stale, and it is learned with the decoupled PPO objective (Hilton et
    /// al. 2021, "Batch size-invariance for policy optimization"): the
    /// ratio is taken against the proximal policy (the weights at the start
    /// of the update, one forward pass over the rollout) and clipped as
    /// usual, each sample weighted by π_prox/π_behaviour (at most 2).
    /// Clipping against the behaviour policy instead, as plain PPO would,
    /// ran away on the committed stage-1 checkpoint: approx-KL 0.011 at the
    /// first update, 0.019, 0.023, 0.031, 0.046, 0.063, … 0.4 by the 18th
    /// (samples already past the clip give no gradient, so nothing holds
    /// them), against a steady 0.010–0.012 in turn.
    /// Default false: on the project's 2-core machine with the embedded
    /// server the learner keeps both cores busy already (the rollout slows
    /// it about as much as it saves). It pays where the episodes step
    /// elsewhere (`--servers` on other machines) or where there are cores to
    /// spare.
    pub overlap: bool,
    /// Domain-randomization ranges of the training episodes (sent with
    /// each batch's creation; the evaluation always uses the defaults).
    /// Default: the server's defaults (docs/world.md).
    pub randomization: RandomizationParams,
    /// Safety buffer between robots in the training episodes (m, [0, 1)):
    /// two robots closer than this end the episode as a robot–robot
    /// collision (`SimParams::min_robot_gap`), so the policy learns to keep
    /// that margin; the evaluation always uses 0 (contact). Default 0.
    pub min_robot_gap: f32,
    /// How the robots' force limit applies in the training episodes
    /// (`SimParams::force_limit`: `body-axes`, `norm` or `traction`). Default
    /// `body-axes`, the server's default.
    pub force_limit: ForceLimit,
    /// The safety shield the training episodes' commands pass through
    /// (`towline agent --shield`; fields in `towline_agent::shield`), so the
    /// policy learns with the shield it is deployed behind; the sampled
    /// action stays what is learned from, the shield being part of the
    /// environment. Default `null`: no shield.
    pub shield: Option<ShieldConfig>,
    /// How the actor's Gaussian becomes commands
    /// (`towline_core::policy::ActionDistribution`): `clipped`, each
    /// sample clipped to the action limits, or `tanh_squashed`, each sample
    /// squashed into them so that every sample is a command the robot
    /// executes, the log-probability that of the squashed density
    /// ([`crate::nets::squashed_gaussian_log_prob`]) and the distillation
    /// KL that of the Gaussians over the pre-squash values (the squash is a
    /// bijection, so it is the KL of the squashed distributions). The
    /// entropy bonus stays the Gaussian's unless `squashed_entropy`.
    /// Recorded with the actor (its checkpoint's config, its ONNX
    /// metadata); teachers and a stage's initial actor must share it.
    /// Default `clipped`.
    pub action_distribution: ActionDistribution,
    /// The entropy bonus of a `tanh_squashed` actor is the entropy of the
    /// commands it executes ([`crate::nets::squashed_entropy`]) instead of
    /// its Gaussian's: spread in the pre-squash values that the squash
    /// folds into the limits no longer pays, and a mean deep in the
    /// squash's tails loses entropy. `tanh_squashed` only. Default false.
    pub squashed_entropy: bool,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            scenario: "random".into(),
            robots: 1,
            envs: 64,
            rollout_steps: 100,
            total_agent_steps: 15_000_000,
            actor_lr: 5e-4,
            critic_lr: 5e-4,
            ppo_epochs: 5,
            minibatches: 2,
            clip_coef: 0.2,
            entropy_coef: 0.01,
            value_coef: 1.0,
            huber_delta: 10.0,
            max_grad_norm: 10.0,
            gamma: 0.99,
            gae_lambda: 0.95,
            goal_value: 0.0,
            goal_alpha_to_timeout: false,
            collision_value: 0.0,
            bound_coef: 0.0,
            distill_clipped: false,
            rehearsal_envs: 0,
            critic_warmup: 0,
            actor_lr_warmup: 0,
            target_kl: 0.0,
            clipped_log_prob: false,
            squashed_entropy: false,
            chunk_len: 10,
            checkpoint_minutes: 10.0,
            distill_coef: 1.0,
            critic_privileged: true,
            critic_reset: true,
            learner_threads: 2,
            overlap: false,
            randomization: RandomizationParams::default(),
            min_robot_gap: 0.0,
            force_limit: ForceLimit::default(),
            shield: None,
            action_distribution: ActionDistribution::Clipped,
        }
    }
}

impl PpoConfig {
    /// The actor's learning rate in a stage's update number `update` (0
    /// first): none during `critic_warmup`, then `actor_lr` ramped over
    /// `actor_lr_warmup` updates.
    pub fn actor_lr_at(&self, update: u64) -> Option<f64> {
        let k = update.checked_sub(self.critic_warmup)?;
        let ramp = if k < self.actor_lr_warmup {
            (k + 1) as f64 / self.actor_lr_warmup as f64
        } else {
            1.0
        };
        Some(self.actor_lr * ramp)
    }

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
        self.randomization
            .validate()
            .map_err(|e| format!("randomization.{e}"))?;
        check_min_robot_gap(self.min_robot_gap).map_err(|problem| format!("min_robot_gap: {problem}"))?;
        if !self.bound_coef.is_finite() || self.bound_coef < 0.0 {
            return Err(format!("bound_coef: {} is not a finite value ≥ 0", self.bound_coef));
        }
        if self.action_distribution == ActionDistribution::TanhSquashed {
            for (field, set) in [
                ("clipped_log_prob", self.clipped_log_prob),
                ("distill_clipped", self.distill_clipped),
                ("bound_coef", self.bound_coef > 0.0),
            ] {
                if set {
                    return Err(format!(
                        "{field}: treats samples beyond the action limits, which action_distribution tanh_squashed never draws; leave it off"
                    ));
                }
            }
        }
        if self.squashed_entropy && self.action_distribution != ActionDistribution::TanhSquashed {
            return Err(
                "squashed_entropy: the entropy of squashed commands needs action_distribution tanh_squashed".into(),
            );
        }
        if !self.target_kl.is_finite() || self.target_kl < 0.0 {
            return Err(format!("target_kl: {} is not a finite value ≥ 0", self.target_kl));
        }
        if !self.collision_value.is_finite() || self.collision_value > 0.0 {
            return Err(format!(
                "collision_value: {} is not a finite value ≤ 0",
                self.collision_value
            ));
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

impl PpoConfig {
    /// The α stream a goal end forgoes with `steps_left` control steps to
    /// T_max: α·(1 − γ^k)/(1 − γ) with `goal_alpha_to_timeout`, else 0.
    pub fn alpha_to_timeout(&self, steps_left: u64) -> f32 {
        if !self.goal_alpha_to_timeout {
            return 0.0;
        }
        let alpha = SimParams::default().alpha();
        let k = i32::try_from(steps_left).unwrap_or(i32::MAX);
        alpha * (1.0 - self.gamma.powi(k)) / (1.0 - self.gamma)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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

    #[test]
    fn the_actor_learning_rate_waits_out_the_critic_warmup_then_ramps_to_actor_lr() {
        let c = PpoConfig {
            actor_lr: 1e-3,
            critic_warmup: 2,
            actor_lr_warmup: 4,
            ..PpoConfig::default()
        };
        let lrs: Vec<Option<f64>> = (0..8).map(|u| c.actor_lr_at(u)).collect();
        let want = [
            None,
            None,
            Some(2.5e-4),
            Some(5e-4),
            Some(7.5e-4),
            Some(1e-3),
            Some(1e-3),
            Some(1e-3),
        ];
        for (u, (got, want)) in lrs.iter().zip(want).enumerate() {
            match (got, want) {
                (None, None) => {}
                (Some(g), Some(w)) => assert!((g - w).abs() < 1e-15, "update {u}: {g} vs {w}"),
                _ => panic!("update {u}: {got:?} vs {want:?}"),
            }
        }
        // Without either warm-up every update steps the actor at actor_lr.
        let plain = PpoConfig::default();
        assert_eq!(plain.actor_lr_at(0), Some(plain.actor_lr));
    }

    #[test]
    fn a_positive_or_infinite_collision_value_is_refused_by_name() {
        for v in [0.5, f32::NEG_INFINITY, f32::NAN] {
            let c = PpoConfig {
                collision_value: v,
                ..PpoConfig::default()
            };
            assert!(c.validate().unwrap_err().starts_with("collision_value:"), "{v}");
        }
        let penalised = PpoConfig {
            collision_value: -3.0,
            ..PpoConfig::default()
        };
        assert_eq!(penalised.validate(), Ok(()));
    }

    #[test]
    fn a_bad_randomization_range_is_refused_by_name() {
        let mut c = PpoConfig::default();
        c.randomization.load_mass = towline_server::world::params::Range::new(3.0, 1.0);
        let err = c.validate().unwrap_err();
        assert!(err.starts_with("randomization.load_mass"), "{err}");
    }

    #[test]
    fn a_negative_robot_gap_is_refused_by_name() {
        let c = PpoConfig {
            min_robot_gap: -0.2,
            ..PpoConfig::default()
        };
        assert_eq!(
            c.validate().unwrap_err(),
            "min_robot_gap: -0.2 m is not a number in [0, 1)"
        );
    }

    #[test]
    fn the_force_limit_is_read_by_name_and_an_unknown_one_is_refused_by_name() {
        use towline_server::world::params::parse_json;
        let c: PpoConfig = parse_json(r#"{"force_limit": "norm"}"#, "config.json").expect("norm");
        assert_eq!(c.force_limit, ForceLimit::Norm);
        let c: PpoConfig = parse_json("{}", "config.json").expect("empty");
        assert_eq!(c.force_limit, ForceLimit::BodyAxes);
        let e = parse_json::<PpoConfig>(r#"{"force_limit": "sideways"}"#, "config.json").expect_err("unknown");
        assert_eq!(e.field, "force_limit");
        assert!(e.problem.contains("unknown variant `sideways`"), "{}", e.problem);
    }
}
