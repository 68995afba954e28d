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
