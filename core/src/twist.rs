//! The velocity command a robot executes.

use serde::{Deserialize, Serialize};

use crate::ids::RobotId;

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

impl Twist {
    /// The command `commands` gives robot `id` (the first, where it gives
    /// several); zero where it gives none, so an unlisted robot stops.
    pub fn for_robot(commands: &[(RobotId, Twist)], id: RobotId) -> Twist {
        commands
            .iter()
            .find(|(r, _)| *r == id)
            .map_or_else(Twist::default, |c| c.1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_robot_gets_its_first_listed_command_and_zero_when_unlisted() {
        let go = |forward| Twist {
            forward,
            ..Twist::default()
        };
        let commands = [(RobotId(2), go(0.4)), (RobotId(0), go(-0.1)), (RobotId(2), go(0.6))];
        assert_eq!(Twist::for_robot(&commands, RobotId(2)).forward, 0.4);
        assert_eq!(Twist::for_robot(&commands, RobotId(0)).forward, -0.1);
        assert_eq!(Twist::for_robot(&commands, RobotId(1)), Twist::default());
    }
}
