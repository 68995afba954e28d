//! Runtime events an operator can inject into a running episode: push a robot
//! (the paper's external perturbation, 0.36 m within 1.5 s), add load mass
//! (changing weight, +3.6 kg), remove a robot (changing team size: its cable
//! goes with it) and add a robot.

use serde::{Deserialize, Serialize};

use super::ids::RobotId;
use super::scenario::MAX_TEAM;

/// An event to apply to an episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "event", rename_all = "snake_case")]
pub enum Event {
    /// Displace `robot` by (dx, dy) metres (world frame) over `duration` seconds,
    /// whatever its controller does.
    Push {
        /// Robot to push.
        robot: RobotId,
        /// Displacement along world x (m).
        dx: f32,
        /// Displacement along world y (m).
        dy: f32,
        /// Time over which the displacement is applied (s).
        duration: f32,
    },
    /// Add `kg` to the load (negative removes, down to 50 g).
    AddLoadMass {
        /// Mass to add (kg).
        kg: f32,
    },
    /// Remove `robot` and its cable.
    RemoveRobot {
        /// Robot to remove.
        robot: RobotId,
    },
    /// Add a robot on the load edge with the fewest cables, placed clear of
    /// everything within its cable's reach.
    AddRobot,
}

impl Event {
    /// The paper's perturbation: 0.36 m within 1.5 s in direction `angle` (rad).
    pub fn paper_push(robot: RobotId, angle: f32) -> Self {
        Event::Push {
            robot,
            dx: 0.36 * angle.cos(),
            dy: 0.36 * angle.sin(),
            duration: 1.5,
        }
    }

    /// Checks the event's own fields; the error names the field.
    pub fn validate(&self) -> Result<(), EventError> {
        let bad = |field: &str, problem: String| {
            Err(EventError::InvalidField {
                field: field.into(),
                problem,
            })
        };
        match *self {
            Event::Push { dx, dy, duration, .. } => {
                for (f, v) in [("push.dx", dx), ("push.dy", dy)] {
                    if !v.is_finite() || v.abs() > 2.0 {
                        return bad(f, format!("{v} is not a finite displacement within ±2 m"));
                    }
                }
                if !duration.is_finite() || duration <= 0.0 || duration > 10.0 {
                    return bad("push.duration", format!("{duration} is outside (0, 10] s"));
                }
            }
            Event::AddLoadMass { kg } => {
                if !kg.is_finite() || kg.abs() > 50.0 {
                    return bad("add_load_mass.kg", format!("{kg} is not a finite mass within ±50 kg"));
                }
            }
            Event::RemoveRobot { .. } | Event::AddRobot => {}
        }
        Ok(())
    }
}

/// What applying an event did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum EventOutcome {
    /// Applied; nothing new to report.
    Applied,
    /// A robot was added with this id.
    RobotAdded(RobotId),
}

/// An event could not be applied; the episode is unchanged.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EventError {
    /// A field of the event is out of range.
    #[error("{field}: {problem}")]
    InvalidField {
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// No robot with this id is in the episode (never was, or removed).
    #[error("robot: {0} is not in this episode")]
    UnknownRobot(RobotId),
    /// The team already has the most robots allowed.
    #[error("add_robot: the team already has {MAX_TEAM} robots")]
    TeamFull,
    /// No collision-free spot within cable reach was found.
    #[error("add_robot: no free spot within cable reach of the load")]
    NoRoom,
    /// The episode has ended.
    #[error("episode has ended")]
    Ended,
    /// The world cannot do this (the real world cannot push a robot, add
    /// load mass or conjure a robot).
    #[error("event: {0} is not possible in this world")]
    NotInThisWorld(&'static str),
}
