//! Contacts between bodies of the world: what ends an episode as a collision.

use serde::{Deserialize, Serialize};

use crate::ids::RobotId;

/// A body taking part in a contact. Ordered by kind (robots, load,
/// obstacles, walls), then index.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(tag = "kind", content = "index", rename_all = "snake_case")]
pub enum BodyRef {
    /// A robot.
    Robot(RobotId),
    /// The load.
    Load,
    /// Obstacle number i of the map.
    Obstacle(u32),
    /// Boundary wall number i (bottom, top, left, right).
    Wall(u32),
}

/// Two bodies touching: `a` sorts before `b` (robots, then load, obstacles, walls).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Contact {
    /// First body.
    pub a: BodyRef,
    /// Second body.
    pub b: BodyRef,
}

impl Contact {
    /// What touched what, by kind of body: `robot-robot`, `robot-load`,
    /// `robot-obstacle`, `robot-wall`, `load-obstacle`, `load-wall` (or
    /// `obstacle-obstacle` and the like, which the task never reports).
    pub fn kind(&self) -> String {
        let name = |b: BodyRef| match b {
            BodyRef::Robot(_) => "robot",
            BodyRef::Load => "load",
            BodyRef::Obstacle(_) => "obstacle",
            BodyRef::Wall(_) => "wall",
        };
        format!("{}-{}", name(self.a), name(self.b))
    }

    /// The contact of `x` and `y`, in canonical order.
    pub fn new(x: BodyRef, y: BodyRef) -> Self {
        if x <= y {
            Contact { a: x, b: y }
        } else {
            Contact { a: y, b: x }
        }
    }
}
