//! The policy interface, shaped for a recurrent network: observation plus
//! hidden state in, action distribution plus next hidden state out.

use towline_server::world::observe::Observation;
use towline_server::world::physics::Twist;

/// A diagonal Gaussian over (forward, lateral, yaw-rate) commands, and the
/// hidden state to carry to the next step.
#[derive(Clone, Debug, PartialEq)]
pub struct PolicyOutput {
    /// Mean command (m/s, m/s, rad/s), robot frame.
    pub mean: Twist,
    /// Standard deviation of each component (0 for deterministic policies).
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
