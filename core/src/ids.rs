//! Typed identifiers for things inside one episode.

use serde::{Deserialize, Serialize};

/// A robot of one episode. Ids are handed out in creation order starting at 0 and
/// are never reused within an episode, so an id of a removed robot stays invalid
/// instead of silently naming another robot.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
pub struct RobotId(pub u32);

impl std::fmt::Display for RobotId {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "robot {}", self.0)
    }
}
