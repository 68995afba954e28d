//! Per-robot observations: a vector state and three ego-centric occupancy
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
//! lies inside a shape. The robot itself is never drawn. Shapes are filled by
//! scanlines over their convex outlines (one interval per row), so the cost is
//! the rows a shape spans, not cells × shapes.
//!
//! Observation noise: each observation draws Gaussian offsets (std
//! `obs_noise`) for the observed positions of the load, of each teammate, of
//! each obstacle in view and of the robot itself.

use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::geometry::{rotate, Pose2, Rect, Vec2};
use super::ids::RobotId;
use super::randomize::WorldRng;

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
const CENTRE: f32 = (GRID_SIZE / 2) as f32;
/// Distance (m) from the grid centre to its farthest cell corner.
const VIEW_RADIUS: f32 = (CENTRE + 0.5) * GRID_RESOLUTION * std::f32::consts::SQRT_2;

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

/// What an observer can see of the world at one instant (true state; noise is
/// added while observing).
pub struct Scene<'a> {
    /// Every robot's id, pose and attachment point (world).
    pub robots: &'a [(RobotId, Pose2, Vec2)],
    /// The load's pose.
    pub load: Pose2,
    /// Load edge (m).
    pub load_size: f32,
    /// Robot body (length, width) in m.
    pub robot_size: (f32, f32),
    /// Obstacles and walls.
    pub fixed: &'a [Rect],
    /// The current local goal.
    pub local_goal: Vec2,
}

/// The robot frame of an observer: world → (forward, left).
#[derive(Clone, Copy, Debug)]
pub struct EgoFrame {
    origin: Vec2,
    yaw: f32,
}

impl EgoFrame {
    /// The frame of a robot at `pose`.
    pub fn new(pose: Pose2) -> Self {
        Self {
            origin: pose.position(),
            yaw: pose.yaw,
        }
    }

    /// A world point in this frame: x forward, y left.
    pub fn to_ego(&self, p: Vec2) -> Vec2 {
        rotate(p - self.origin, -self.yaw)
    }
}

/// Fills every cell of `channel` (one [`GRID_CELLS`] slice) whose centre lies
/// inside `rect`.
pub fn rasterize(channel: &mut [u8], frame: &EgoFrame, rect: &Rect) {
    let centre = frame.to_ego(rect.pose.position());
    if centre.length() - rect.bounding_radius() > VIEW_RADIUS {
        return;
    }
    let corners = rect.corners().map(|c| frame.to_ego(c));
    let (fmin, fmax) = corners
        .iter()
        .fold((f32::MAX, f32::MIN), |(lo, hi), c| (lo.min(c.x), hi.max(c.x)));
    // Rows whose centre forward coordinate f_r = (C − r)·res lies in [fmin, fmax].
    let r_lo = ((CENTRE - fmax / GRID_RESOLUTION).ceil()).max(0.0);
    let r_hi = ((CENTRE - fmin / GRID_RESOLUTION).floor()).min((GRID_SIZE - 1) as f32);
    if r_lo > r_hi {
        return;
    }
    for r in r_lo as usize..=r_hi as usize {
        let f = (CENTRE - r as f32) * GRID_RESOLUTION;
        let (mut lmin, mut lmax) = (f32::MAX, f32::MIN);
        for k in 0..4 {
            let (a, b) = (corners[k], corners[(k + 1) % 4]);
            if (a.x <= f && f <= b.x) || (b.x <= f && f <= a.x) {
                let l = if (b.x - a.x).abs() > 1e-9 {
                    a.y + (f - a.x) * (b.y - a.y) / (b.x - a.x)
                } else {
                    lmin = lmin.min(a.y.min(b.y));
                    a.y.max(b.y)
                };
                lmin = lmin.min(l);
                lmax = lmax.max(l);
            }
        }
        if lmin > lmax {
            continue;
        }
        // Columns whose centre left coordinate l_c = (C − c)·res lies in [lmin, lmax].
        let c_lo = (CENTRE - lmax / GRID_RESOLUTION).ceil().max(0.0);
        let c_hi = (CENTRE - lmin / GRID_RESOLUTION).floor().min((GRID_SIZE - 1) as f32);
        if c_lo <= c_hi {
            let row = &mut channel[r * GRID_SIZE..(r + 1) * GRID_SIZE];
            row[c_lo as usize..=c_hi as usize].fill(1);
        }
    }
}

/// Builds robot `me`'s (index into `scene.robots`) observation into `out`,
/// with Gaussian position noise of std `noise` drawn from `rng`.
pub fn observe(scene: &Scene, me: usize, noise: f32, rng: &mut WorldRng, out: &mut Observation) {
    let normal = Normal::new(0.0, noise.max(0.0)).ok();
    let mut jitter = |p: Vec2| match normal {
        Some(n) if noise > 0.0 => p + Vec2::new(n.sample(rng), n.sample(rng)),
        _ => p,
    };
    let (id, pose, _) = scene.robots[me];
    out.robot = id;
    let own = jitter(pose.position());
    let load_pos = jitter(scene.load.position());
    let load = Pose2::new(load_pos.x, load_pos.y, scene.load.yaw);
    let attach_local = rotate(scene.robots[me].2 - scene.load.position(), -scene.load.yaw);
    let attach = load.transform_point(attach_local);
    let g = scene.local_goal;
    out.vector = [
        own.x - g.x,
        own.y - g.y,
        pose.yaw.sin(),
        pose.yaw.cos(),
        load.x - g.x,
        load.y - g.y,
        load.yaw.sin(),
        load.yaw.cos(),
        attach.x - g.x,
        attach.y - g.y,
    ];

    out.grids.fill(0);
    let frame = EgoFrame::new(Pose2::new(own.x, own.y, pose.yaw));
    let (load_ch, rest) = out.grids.split_at_mut(GRID_CELLS);
    let (obst_ch, mate_ch) = rest.split_at_mut(GRID_CELLS);
    rasterize(load_ch, &frame, &Rect::new(load, scene.load_size, scene.load_size));
    for o in scene.fixed {
        // Only obstacles that can be in view get noise drawn (and drawn).
        if (o.pose.position() - own).length() - o.bounding_radius() > VIEW_RADIUS + 0.1 {
            continue;
        }
        let p = jitter(o.pose.position());
        rasterize(
            obst_ch,
            &frame,
            &Rect::new(Pose2::new(p.x, p.y, o.pose.yaw), o.length, o.width),
        );
    }
    let (rl, rw) = scene.robot_size;
    for (k, (_, other, _)) in scene.robots.iter().enumerate() {
        if k == me {
            continue;
        }
        let p = jitter(other.position());
        rasterize(mate_ch, &frame, &Rect::new(Pose2::new(p.x, p.y, other.yaw), rl, rw));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(ch: &[u8]) -> usize {
        ch.iter().filter(|&&v| v != 0).count()
    }

    #[test]
    fn obstacle_at_known_offset_lights_expected_cells_and_rotates() {
        // Robot at the origin facing +x; a 0.3 x 0.3 box centred 1.2 m ahead.
        let frame = EgoFrame::new(Pose2::new(0.0, 0.0, 0.0));
        let mut ch = vec![0u8; GRID_CELLS];
        let box_ahead = Rect::new(Pose2::new(1.2, 0.0, 0.0), 0.3, 0.3);
        rasterize(&mut ch, &frame, &box_ahead);
        // Forward 1.05..1.35 m → rows 28−17.5..28−22.5 → rows 6..=10 (f = 1.32 … 1.08),
        // left −0.15..0.15 → columns 26..=30 (l = 0.12 … −0.12).
        let mut expected = vec![0u8; GRID_CELLS];
        for r in 6..=10 {
            for c in 26..=30 {
                expected[r * GRID_SIZE + c] = 1;
            }
        }
        assert_eq!(ch, expected);
        assert_eq!(count(&ch), 25);

        // The robot turns left by 90°: the same box is now on its right.
        let frame = EgoFrame::new(Pose2::new(0.0, 0.0, std::f32::consts::FRAC_PI_2));
        let mut ch = vec![0u8; GRID_CELLS];
        rasterize(&mut ch, &frame, &box_ahead);
        let mut expected = vec![0u8; GRID_CELLS];
        for r in 26..=30 {
            for c in 46..=50 {
                expected[r * GRID_SIZE + c] = 1;
            }
        }
        assert_eq!(ch, expected);
    }

    #[test]
    fn shape_out_of_view_draws_nothing() {
        let frame = EgoFrame::new(Pose2::new(0.0, 0.0, 0.0));
        let mut ch = vec![0u8; GRID_CELLS];
        rasterize(&mut ch, &frame, &Rect::new(Pose2::new(4.0, 0.0, 0.3), 1.0, 1.0));
        assert_eq!(count(&ch), 0);
    }

    #[test]
    fn teammates_channel_never_shows_the_robot_itself() {
        let robots = [
            (RobotId(0), Pose2::new(5.0, 5.0, 0.3), Vec2::new(5.5, 5.0)),
            (RobotId(1), Pose2::new(6.0, 5.0, 0.0), Vec2::new(5.5, 5.0)),
        ];
        let scene = Scene {
            robots: &robots,
            load: Pose2::new(5.5, 6.5, 0.0),
            load_size: 0.5,
            robot_size: (0.6, 0.3),
            fixed: &[],
            local_goal: Vec2::new(5.5, 8.0),
        };
        let mut rng = crate::world::randomize::rng_for(1, crate::world::randomize::Stream::Noise);
        let mut obs = Observation::new(RobotId(0));
        observe(&scene, 0, 0.0, &mut rng, &mut obs);
        let c = GRID_SIZE / 2;
        assert!(!obs.cell(Channel::Teammates, c, c), "own centre cell is drawn");
        // Robot 1 is 1 m ahead (rotated by −0.3 rad): present, 0.6 x 0.3 → ~50 cells.
        let n = count(obs.channel(Channel::Teammates));
        assert!((40..=60).contains(&n), "{n} teammate cells");
        // Alone, the channel is empty.
        let alone = Scene {
            robots: &robots[..1],
            ..scene
        };
        observe(&alone, 0, 0.0, &mut rng, &mut obs);
        assert_eq!(count(obs.channel(Channel::Teammates)), 0);
        assert_eq!(obs.vector[0], 5.0 - 5.5);
        assert_eq!(obs.vector[1], 5.0 - 8.0);
    }
}
