//! The velocity command a robot executes.

use serde::{Deserialize, Serialize};

/// A velocity command in the robot frame, already checked and clipped.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Twist {
    /// Forward speed (m/s), robot x axis.
    pub forward: f32,
    /// Lateral speed (m/s), robot y axis (left positive).
    pub lateral: f32,
    /// Yaw rate (rad/s), counter-clockwise positive.
    pub yaw_rate: f32,
}
