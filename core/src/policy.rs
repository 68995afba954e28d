//! The policy interface, shaped for a recurrent network: observation plus
//! hidden state in, command (from an action distribution) plus next hidden
//! state out; and how a learned policy's Gaussian becomes a command.

use rand::SeedableRng;
use rand_distr::{Distribution, StandardNormal};

use crate::ids::RobotId;
use crate::observation::Observation;
use crate::rng::WorldRng;
use crate::twist::Twist;

/// One decision: the command sent (from a diagonal Gaussian over forward,
/// lateral and yaw-rate actions), the Gaussian's spread, and the hidden state
/// to carry to the next step.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyOutput {
    /// The command (m/s, m/s, rad/s), robot frame: the Gaussian's mean, or
    /// a sample of it for a policy built with an [`ActionSampler`].
    pub command: Twist,
    /// Standard deviation of each action component, in units of the
    /// robot's limits (0 for deterministic policies).
    pub std: [f32; 3],
    /// The recurrent state after this step (empty for stateless policies).
    pub hidden: Vec<f32>,
}

/// A decentralized policy: it sees one robot's observation only.
pub trait Policy: Send {
    /// The hidden state at the start of an episode.
    fn initial_hidden(&self) -> Vec<f32>;

    /// One decision.
    fn act(&mut self, observation: &Observation, hidden: &[f32]) -> PolicyOutput;
}

/// A robot that never moves: a zero command every step (a stand-in where
/// a seat must answer but nothing should drive the robot).
pub struct Idle;

impl Policy for Idle {
    fn initial_hidden(&self) -> Vec<f32> {
        Vec::new()
    }

    fn act(&mut self, _: &Observation, _: &[f32]) -> PolicyOutput {
        PolicyOutput {
            command: Twist::default(),
            std: [0.0; 3],
            hidden: Vec::new(),
        }
    }
}

/// The range of each action dimension (forward, lateral, yaw rate) in
/// units of the robot's limits; [`action_to_twist`] clips to it.
pub const ACTION_LOW: [f32; 3] = [-0.5, -1.0, -1.0];
/// See [`ACTION_LOW`].
pub const ACTION_HIGH: [f32; 3] = [1.0, 1.0, 1.0];

/// A learned actor's action (units of the robot's limits) as a velocity
/// command: forward ×0.6 m/s clipped to [−0.5, 1] (so backward tops at
/// 0.3 m/s), lateral ×0.3 m/s and yaw ×1 rad/s clipped to [−1, 1]. The
/// trainer and the agent's ONNX policy share this one mapping.
pub fn action_to_twist(a: &[f32]) -> Twist {
    let clip = |k: usize| a[k].clamp(ACTION_LOW[k], ACTION_HIGH[k]);
    Twist {
        forward: clip(0) * 0.6,
        lateral: clip(1) * 0.3,
        yaw_rate: clip(2),
    }
}

/// How a learned actor's Gaussian over pre-action values `u` becomes an
/// action within [`ACTION_LOW`]..[`ACTION_HIGH`]. A property of a trained
/// actor, recorded with it (the ONNX model's metadata under
/// [`ActionDistribution::METADATA_KEY`], the checkpoint's config).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionDistribution {
    /// The action is `u` clipped to the limits: every sample beyond a
    /// limit executes the same command.
    #[default]
    Clipped,
    /// The action is `low + (high − low)·(tanh(u) + 1)/2` per component:
    /// every sample is a distinct command strictly inside the limits.
    TanhSquashed,
}

impl ActionDistribution {
    /// The ONNX metadata key naming an exported actor's distribution
    /// (absent: [`ActionDistribution::Clipped`]).
    pub const METADATA_KEY: &'static str = "towline.action_distribution";

    /// The name stored under [`Self::METADATA_KEY`] and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Self::Clipped => "clipped",
            Self::TanhSquashed => "tanh_squashed",
        }
    }

    /// The distribution called `name` (see [`Self::name`]).
    pub fn from_name(name: &str) -> Result<Self, String> {
        match name {
            "clipped" => Ok(Self::Clipped),
            "tanh_squashed" => Ok(Self::TanhSquashed),
            other => Err(format!(
                "unknown action distribution {other:?} (clipped or tanh_squashed)"
            )),
        }
    }

    /// The action (units of the robot's limits) of pre-action values `u`.
    pub fn action(self, u: &[f32]) -> [f32; 3] {
        std::array::from_fn(|k| match self {
            Self::Clipped => u[k].clamp(ACTION_LOW[k], ACTION_HIGH[k]),
            Self::TanhSquashed => ACTION_LOW[k] + (ACTION_HIGH[k] - ACTION_LOW[k]) * 0.5 * (u[k].tanh() + 1.0),
        })
    }

    /// The velocity command of pre-action values `u`.
    pub fn command(self, u: &[f32]) -> Twist {
        action_to_twist(&self.action(u))
    }
}

/// Draws a learned policy's commands from its Gaussian, as the paper
/// executes its policy: each pre-action component from N(mean, std²), then
/// the actor's [`ActionDistribution`]. Seeded, so that an evaluation repeats.
/// A temperature other than 1 scales every std (0.5 draws half as wide).
#[derive(Clone, Debug)]
pub struct ActionSampler {
    rng: WorldRng,
    temperature: f32,
}

impl ActionSampler {
    /// A sampler whose draws follow from `seed` alone.
    pub fn new(seed: u64) -> Self {
        Self {
            rng: WorldRng::seed_from_u64(seed),
            temperature: 1.0,
        }
    }

    /// Whether `t` can be a temperature: finite and positive.
    pub fn is_temperature(t: f32) -> bool {
        t.is_finite() && t > 0.0
    }

    /// The same sampler drawing with every std scaled by `temperature`
    /// (1: the policy's own distribution; see [`Self::is_temperature`]).
    pub fn with_temperature(mut self, temperature: f32) -> Self {
        self.temperature = temperature;
        self
    }

    /// The seed of `robot`'s samples in the episode of `episode_seed`: what
    /// in-process evaluation uses and passes to agent processes
    /// (`towline agent --sample-seed`), so that both send the same commands.
    pub fn seed_for(episode_seed: u64, robot: RobotId) -> u64 {
        // SplitMix64 finaliser over the pair: nearby seeds and robots give
        // unrelated streams.
        let mut z = episode_seed ^ (u64::from(robot.0) + 1).wrapping_mul(0x9E37_79B9_7F4A_7C15);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// A sample of N(`mean`, `std`²) per component, as the command of
    /// `distribution`.
    pub fn command(&mut self, distribution: ActionDistribution, mean: &[f32], std: &[f32]) -> Twist {
        let u: [f32; 3] = std::array::from_fn(|k| {
            let e: f32 = StandardNormal.sample(&mut self.rng);
            mean[k] + self.temperature * std[k] * e
        });
        distribution.command(&u)
    }
}

/// The command of a learned policy whose Gaussian is (`mean`, `std`) under
/// `distribution`: a draw of `sampler` when there is one, else the mean's.
pub fn choose_command(
    sampler: Option<&mut ActionSampler>,
    distribution: ActionDistribution,
    mean: &[f32],
    std: &[f32],
) -> Twist {
    match sampler {
        Some(s) => s.command(distribution, mean, std),
        None => distribution.command(mean),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_repeat_per_seed_and_spread_around_the_mean() {
        let (mean, std) = ([0.2f32, 0.0, -0.3], [0.1f32, 0.2, 0.3]);
        let draw = |seed| {
            let mut s = ActionSampler::new(seed);
            (0..2000)
                .map(|_| s.command(ActionDistribution::Clipped, &mean, &std))
                .collect::<Vec<_>>()
        };
        let a = draw(7);
        assert_eq!(a, draw(7), "the same seed gives the same commands");
        assert_ne!(a, draw(8));
        // Forward: 0.6 m/s per unit, mean 0.12 m/s, sd 0.06 m/s.
        let f: Vec<f32> = a.iter().map(|t| t.forward).collect();
        let m = f.iter().sum::<f32>() / f.len() as f32;
        let sd = (f.iter().map(|x| (x - m).powi(2)).sum::<f32>() / f.len() as f32).sqrt();
        assert!((m - 0.12).abs() < 0.005, "mean {m}");
        assert!((sd - 0.06).abs() < 0.005, "sd {sd}");
        // Without a sampler the command is the mean.
        assert_eq!(
            choose_command(None, ActionDistribution::Clipped, &mean, &std),
            action_to_twist(&mean)
        );
    }

    #[test]
    fn a_temperature_scales_each_draw_about_the_mean() {
        let (mean, std) = ([0.2f32, 0.0, -0.3], [0.05f32, 0.1, 0.1]);
        let draws = |t: f32| {
            let mut s = ActionSampler::new(3).with_temperature(t);
            (0..200)
                .map(|_| s.command(ActionDistribution::Clipped, &mean, &std))
                .collect::<Vec<_>>()
        };
        let (one, two) = (draws(1.0), draws(2.0));
        // A new sampler draws at temperature 1.
        let mut plain = ActionSampler::new(3);
        let plain: Vec<_> = (0..200)
            .map(|_| plain.command(ActionDistribution::Clipped, &mean, &std))
            .collect();
        assert_eq!(one, plain);
        // Same normal draws, twice the deviation from the mean command (0.12 m/s forward).
        for (a, b) in one.iter().zip(&two) {
            assert!(
                ((b.forward - 0.12) - 2.0 * (a.forward - 0.12)).abs() < 1e-5,
                "{a:?} {b:?}"
            );
            assert!((b.lateral - 2.0 * a.lateral).abs() < 1e-5, "{a:?} {b:?}");
        }
    }

    #[test]
    fn samples_stay_within_the_limits() {
        let mut s = ActionSampler::new(1);
        for _ in 0..500 {
            let t = s.command(ActionDistribution::Clipped, &[0.9, -0.9, 0.0], &[1.0, 1.0, 1.0]);
            assert!((-0.3..=0.6).contains(&t.forward), "{t:?}");
            assert!((-0.3..=0.3).contains(&t.lateral), "{t:?}");
            assert!((-1.0..=1.0).contains(&t.yaw_rate), "{t:?}");
        }
    }

    #[test]
    fn squashed_samples_are_distinct_commands_strictly_inside_the_limits() {
        let mut s = ActionSampler::new(1);
        let mut forwards = Vec::new();
        for _ in 0..500 {
            let t = s.command(ActionDistribution::TanhSquashed, &[3.0, -3.0, 0.0], &[1.0, 1.0, 1.0]);
            assert!(t.forward > -0.3 && t.forward < 0.6, "{t:?}");
            assert!(t.lateral > -0.3 && t.lateral < 0.3, "{t:?}");
            assert!(t.yaw_rate > -1.0 && t.yaw_rate < 1.0, "{t:?}");
            forwards.push(t.forward);
        }
        forwards.sort_by(f32::total_cmp);
        forwards.dedup();
        assert!(
            forwards.len() > 490,
            "{} distinct forward commands of 500",
            forwards.len()
        );
        // u = 0 is the middle of each range: forward (−0.5 + 1)/2 × 0.6 m/s.
        let mid = ActionDistribution::TanhSquashed.command(&[0.0, 0.0, 0.0]);
        assert!((mid.forward - 0.15).abs() < 1e-6 && mid.lateral.abs() < 1e-6, "{mid:?}");
        for d in [ActionDistribution::Clipped, ActionDistribution::TanhSquashed] {
            assert_eq!(ActionDistribution::from_name(d.name()), Ok(d));
        }
        assert!(ActionDistribution::from_name("beta").unwrap_err().contains("beta"));
    }

    #[test]
    fn robots_of_one_episode_draw_unrelated_streams() {
        let seeds: Vec<u64> = (0..4).map(|r| ActionSampler::seed_for(42, RobotId(r))).collect();
        for i in 0..4 {
            for j in 0..i {
                assert_ne!(seeds[i], seeds[j]);
            }
        }
        assert_ne!(
            ActionSampler::seed_for(42, RobotId(0)),
            ActionSampler::seed_for(43, RobotId(0))
        );
    }
}
