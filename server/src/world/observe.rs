//! Building each robot's observation from the true state of the world: the
//! vector state and the three ego grids whose layout
//! [`towline_core::observation`] defines (and this module re-exports).
//!
//! The robot itself is never drawn in its own grids. Shapes are filled by
//! scanlines over their convex outlines (one interval per row), so the cost is
//! the rows a shape spans, not cells × shapes.
//!
//! Observation noise: each observation draws Gaussian offsets (std
//! `obs_noise`) for the observed positions of the load, of each teammate, of
//! each obstacle in view and of the robot itself.

use rand_distr::{Distribution, Normal};

use super::geometry::{rotate, Pose2, Rect, Vec2};
use super::ids::RobotId;
use super::randomize::WorldRng;

pub use towline_core::observation::{
    Channel, Observation, GRID_CELLS, GRID_CHANNELS, GRID_CHANNEL_NAMES, GRID_RESOLUTION, GRID_SIZE, VECTOR_DIM,
    VECTOR_FIELDS,
};

const CENTRE: f32 = (GRID_SIZE / 2) as f32;
/// Distance (m) from the grid centre to its farthest cell corner.
const VIEW_RADIUS: f32 = (CENTRE + 0.5) * GRID_RESOLUTION * std::f32::consts::SQRT_2;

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
