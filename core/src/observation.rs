//! The observation layout every policy reads: a vector state and three ego-centric occupancy
//! grids (load, obstacles and walls, teammates), the same size for any team.
//!
//! # Vector state ([`VECTOR_DIM`] = 10 values)
//!
//! | index | value |
//! |---|---|
//! | 0, 1 | own position − local goal (m) |
//! | 2, 3 | sin, cos of own yaw |
//! | 4, 5 | load position − local goal (m) |
//! | 6, 7 | sin, cos of the load's yaw |
//! | 8, 9 | own cable's attachment point − local goal (m) |
//!
//! Frame: world-aligned axes with the origin at the local goal. Why: the task
//! is the same wherever the arena (or the motion-capture frame of a real room)
//! puts its origin, so positions are relative to the one point the policy
//! chases; values stay within a few metres, which keeps inputs well scaled;
//! axes stay world-aligned (with the yaws as sin/cos) because the grids already
//! give the ego-rotated view and the network can rotate with the yaws.
//!
//! # Grids ([`GRID_CHANNELS`] × [`GRID_SIZE`] × [`GRID_SIZE`] cells of
//! [`GRID_RESOLUTION`] m = 3.42 m square)
//!
//! Ego-centric: the robot's centre is the centre cell (row 28, column 28) and
//! its heading points up: row 0 is 1.68 m ahead, column 0 is 1.68 m to its left.
//! Cell (r, c) covers the robot-frame point
//! `forward = (28 − r)·0.06 m, left = (28 − c)·0.06 m` and is 1 when that point
//! lies inside a shape. The robot itself is never drawn.

use serde::{Deserialize, Serialize};

use crate::ids::RobotId;

/// Cells along each side of an ego grid.
pub const GRID_SIZE: usize = 57;
/// Cell size (m).
pub const GRID_RESOLUTION: f32 = 0.06;
/// Grid channels: load, obstacles (with walls), teammates.
pub const GRID_CHANNELS: usize = 3;
/// Cells in one channel.
pub const GRID_CELLS: usize = GRID_SIZE * GRID_SIZE;
/// Length of the vector state.
pub const VECTOR_DIM: usize = 10;
/// The name of each vector-state value, in order (module docs).
pub const VECTOR_FIELDS: [&str; VECTOR_DIM] = [
    "own_x_minus_local_goal_m",
    "own_y_minus_local_goal_m",
    "sin_own_yaw",
    "cos_own_yaw",
    "load_x_minus_local_goal_m",
    "load_y_minus_local_goal_m",
    "sin_load_yaw",
    "cos_load_yaw",
    "attachment_x_minus_local_goal_m",
    "attachment_y_minus_local_goal_m",
];
/// What each grid channel shows, in order.
pub const GRID_CHANNEL_NAMES: [&str; GRID_CHANNELS] = ["load", "obstacles_and_walls", "teammates"];
/// Grid channel indices.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Channel {
    /// The load.
    Load = 0,
    /// Obstacles and walls.
    Obstacles = 1,
    /// Other robots.
    Teammates = 2,
}

/// One robot's observation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// Whose observation this is.
    pub robot: RobotId,
    /// The vector state (layout in the module docs).
    pub vector: [f32; VECTOR_DIM],
    /// Occupancy, `[channel][row][column]`, 0 or 1.
    pub grids: Vec<u8>,
}

impl Observation {
    /// An empty observation for `robot`.
    pub fn new(robot: RobotId) -> Self {
        Self {
            robot,
            vector: [0.0; VECTOR_DIM],
            grids: vec![0; GRID_CHANNELS * GRID_CELLS],
        }
    }

    /// One channel as rows of [`GRID_SIZE`] cells.
    pub fn channel(&self, c: Channel) -> &[u8] {
        let k = c as usize * GRID_CELLS;
        &self.grids[k..k + GRID_CELLS]
    }

    /// Whether cell (row, col) of channel `c` is occupied.
    pub fn cell(&self, c: Channel, row: usize, col: usize) -> bool {
        self.channel(c)[row * GRID_SIZE + col] != 0
    }
}
