//! Maps and start states: walls and obstacles, the load's pose, the goal, the
//! robots' start poses and cable attachment points, drawn per seed from a
//! [`Scenario`] and proved feasible by the planner.
//!
//! Robot placement is constructive, not trial-and-error over the whole team:
//! each robot is put on a ray out of its own attachment point (within cable
//! reach), with a few jittered tries against the obstacles, the load and the
//! robots placed before it, so a 12-robot start takes well under a millisecond.

use rand::Rng;
use serde::{Deserialize, Serialize};

use super::geometry::{rotate, Pose2, Rect, Vec2};
use super::params::SimParams;
use super::planner::{inflation_for, OccupancyGrid, Path, GRID_RESOLUTION};
use super::randomize::WorldRng;
use super::scenario::{ArenaSpec, Scenario};

/// Thickness of the boundary walls, placed outside the arena (m).
pub const WALL_THICKNESS: f32 = 0.5;
/// Clearance (m) kept at the start between a robot and obstacles or walls:
/// enough for the robot to turn on the spot (its half-diagonal is 0.34 m).
const START_CLEARANCE_FIXED: f32 = 0.2;
/// Clearance (m) kept at the start between two robots.
const START_CLEARANCE_ROBOTS: f32 = 0.08;
/// Clearance (m) kept at the start between a robot and the load.
const START_CLEARANCE_LOAD: f32 = 0.08;
/// Tries per robot along its ray before the whole start is redrawn.
const TRIES_PER_ROBOT: usize = 24;
/// Whole-start redraws before giving up.
const MAX_ATTEMPTS: usize = 400;

/// Where one cable meets the load.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Attachment {
    /// Point on the load's edge in the load frame (m).
    pub local: Vec2,
    /// Outward normal of that edge in the load frame (rad): 0, π/2, π or 3π/2.
    pub edge_angle: f32,
}

/// The attachment points of a team of `n`: robot k takes edge k mod 4
/// (angles 0, π/2, π, 3π/2 from the load's heading); with more than four robots
/// the robots sharing an edge are evenly spaced along it.
pub fn attachment_layout(n: usize, load_size: f32) -> Vec<Attachment> {
    let per_edge: Vec<usize> = (0..4).map(|e| (0..n).filter(|k| k % 4 == e).count()).collect();
    (0..n)
        .map(|k| {
            let edge = k % 4;
            let slot = k / 4;
            let m = per_edge[edge];
            let along = ((slot + 1) as f32 / (m + 1) as f32 - 0.5) * load_size;
            let edge_angle = edge as f32 * std::f32::consts::FRAC_PI_2;
            Attachment {
                local: rotate(Vec2::new(0.5 * load_size, along), edge_angle),
                edge_angle,
            }
        })
        .collect()
}

/// The world of one episode at its start.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapInstance {
    /// The arena (walls enclose it).
    pub arena: ArenaSpec,
    /// Obstacles (fixed and drawn).
    pub obstacles: Vec<Rect>,
    /// The four boundary walls.
    pub walls: Vec<Rect>,
    /// Load start pose.
    pub load: Pose2,
    /// Goal for the load centre.
    pub goal: Vec2,
    /// Robot start poses, robot k first.
    pub robots: Vec<Pose2>,
    /// Cable attachment of each robot.
    pub attachments: Vec<Attachment>,
    /// The load's A* path from its start to the goal.
    pub path: Path,
}

impl MapInstance {
    /// Walls and obstacles together: everything fixed.
    pub fn fixed_shapes(&self) -> impl Iterator<Item = &Rect> {
        self.walls.iter().chain(self.obstacles.iter())
    }
}

/// A start state could not be drawn.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum MapError {
    /// More robots were asked for than the scenario has room for.
    #[error("robots: {asked} asked but scenario {scenario} has room for at most {max}")]
    TooManyRobots {
        /// Scenario name.
        scenario: String,
        /// Team size asked for.
        asked: usize,
        /// The scenario's `max_robots`.
        max: u32,
    },
    /// The team size was zero.
    #[error("robots: a team needs at least one robot")]
    NoRobots,
    /// The scenario's fixed load and goal have no path between them.
    #[error("scenario {0}: no collision-free path for the load from its start to the goal")]
    NoPath(String),
    /// Random draws kept failing.
    #[error("scenario {scenario}: no feasible start found for {robots} robots after {attempts} attempts")]
    Infeasible {
        /// Scenario name.
        scenario: String,
        /// Team size.
        robots: usize,
        /// Attempts made.
        attempts: usize,
    },
}

fn walls_of(arena: ArenaSpec) -> Vec<Rect> {
    let (w, h, t) = (arena.width, arena.height, WALL_THICKNESS);
    vec![
        Rect::new(Pose2::new(w * 0.5, -t * 0.5, 0.0), w + 2.0 * t, t),
        Rect::new(Pose2::new(w * 0.5, h + t * 0.5, 0.0), w + 2.0 * t, t),
        Rect::new(Pose2::new(-t * 0.5, h * 0.5, 0.0), t, h),
        Rect::new(Pose2::new(w + t * 0.5, h * 0.5, 0.0), t, h),
    ]
}

/// Draws a feasible start of `scenario` for `cable_lengths.len()` robots.
pub fn generate(
    scenario: &Scenario,
    cable_lengths: &[f32],
    sim: &SimParams,
    rng: &mut WorldRng,
) -> Result<MapInstance, MapError> {
    let n = cable_lengths.len();
    if n == 0 {
        return Err(MapError::NoRobots);
    }
    if n > scenario.max_robots as usize {
        return Err(MapError::TooManyRobots {
            scenario: scenario.name.clone(),
            asked: n,
            max: scenario.max_robots,
        });
    }
    let arena = scenario.arena;
    let walls = walls_of(arena);
    let inflation = inflation_for(sim.load_size);
    let attachments = attachment_layout(n, sim.load_size);
    let random_layout = scenario.random_obstacles > 0;
    let mut obstacles = Vec::new();
    let mut grid = None;
    for attempt in 0..MAX_ATTEMPTS {
        // Obstacles: redrawn every 20 attempts when random, else fixed.
        if grid.is_none() || (random_layout && attempt % 20 == 0) {
            obstacles = scenario.fixed_obstacles();
            let s = scenario.obstacle_size;
            for _ in 0..scenario.random_obstacles {
                let x = rng.random_range(0.5 * s..arena.width - 0.5 * s);
                let y = rng.random_range(0.5 * s..arena.height - 0.5 * s);
                obstacles.push(Rect::new(Pose2::new(x, y, 0.0), s, s));
            }
            grid = Some(OccupancyGrid::new(
                arena.width,
                arena.height,
                &obstacles,
                inflation,
                GRID_RESOLUTION,
            ));
        }
        let Some(grid) = grid.as_ref() else { continue };
        let load = match scenario.load {
            Some(l) => Pose2::new(l.x, l.y, l.yaw),
            None => {
                let m = 1.0;
                let p = Vec2::new(
                    rng.random_range(m..arena.width - m),
                    rng.random_range(m..arena.height - m),
                );
                if !grid.is_free(p) {
                    continue;
                }
                Pose2::new(p.x, p.y, rng.random_range(-std::f32::consts::PI..std::f32::consts::PI))
            }
        };
        let goal = match scenario.goal {
            Some(g) => Vec2::new(g.x, g.y),
            None => {
                let m = 0.6;
                let g = Vec2::new(
                    rng.random_range(m..arena.width - m),
                    rng.random_range(m..arena.height - m),
                );
                if !grid.is_free(g) || (g - load.position()).length() < scenario.min_goal_distance {
                    continue;
                }
                g
            }
        };
        // Whether a path exists is read off the grid's regions, and the
        // search runs once, for the start that is kept: the robots are
        // placed (drawing from `rng`) only where a path exists, as if the
        // search had run first.
        if !grid.connected(load.position(), goal) {
            if scenario.load.is_some() && scenario.goal.is_some() && !random_layout {
                return Err(MapError::NoPath(scenario.name.clone()));
            }
            continue;
        }
        let robots = match &scenario.robots {
            Some(fixed) if fixed.len() >= n => fixed[..n].iter().map(|r| Pose2::new(r.x, r.y, r.yaw)).collect(),
            _ => match place_robots(load, &attachments, cable_lengths, &obstacles, &walls, sim, rng) {
                Some(r) => r,
                None => continue,
            },
        };
        let Some(path) = grid.plan(load.position(), goal) else {
            continue;
        };
        return Ok(MapInstance {
            arena,
            obstacles,
            walls,
            load,
            goal,
            robots,
            attachments,
            path,
        });
    }
    Err(MapError::Infeasible {
        scenario: scenario.name.clone(),
        robots: n,
        attempts: MAX_ATTEMPTS,
    })
}

/// Places each robot on a jittered ray out of its attachment point, within its
/// cable's reach, clear of obstacles, walls, the load and earlier robots.
fn place_robots(
    load: Pose2,
    attachments: &[Attachment],
    cable_lengths: &[f32],
    obstacles: &[Rect],
    walls: &[Rect],
    sim: &SimParams,
    rng: &mut WorldRng,
) -> Option<Vec<Pose2>> {
    let per_edge: Vec<usize> = (0..4)
        .map(|e| (0..attachments.len()).filter(|k| k % 4 == e).count())
        .collect();
    let mut placed: Vec<Rect> = Vec::with_capacity(attachments.len());
    for (k, (a, &cable)) in attachments.iter().zip(cable_lengths).enumerate() {
        // Robots sharing an edge fan out evenly, so that a full team of 12
        // stands at equal angles around the load.
        let m = per_edge[k % 4] as f32;
        let fan = (((k / 4) as f32) - 0.5 * (m - 1.0)) * std::f32::consts::FRAC_PI_2 / m;
        let body = place_robot(load, a, fan, m, cable, obstacles, walls, &placed, sim, rng)?;
        placed.push(body);
    }
    Some(placed.into_iter().map(|r| r.pose).collect())
}

/// Finds a start pose for one robot hooked to `attachment` of a load at
/// `load`: on a ray out of the attachment point, turned by `fan` (rad) from the
/// edge normal and jittered (less when `sharing` robots share the edge), at
/// 55–95 % of `cable` from the point (75–95 % on a shared edge), clear of
/// `obstacles`, `walls`, the load and the bodies in `placed`. Returns the
/// robot's body rectangle.
#[allow(clippy::too_many_arguments)]
pub fn place_robot(
    load: Pose2,
    attachment: &Attachment,
    fan: f32,
    sharing: f32,
    cable: f32,
    obstacles: &[Rect],
    walls: &[Rect],
    placed: &[Rect],
    sim: &SimParams,
    rng: &mut WorldRng,
) -> Option<Rect> {
    let load_rect = Rect::new(load, sim.load_size, sim.load_size).inflated(START_CLEARANCE_LOAD);
    let anchor = load.transform_point(attachment.local);
    let base = load.yaw + attachment.edge_angle + fan;
    let jitter = 0.35 / sharing.max(1.0);
    let min_reach = if sharing > 1.0 { 0.75 } else { 0.55 };
    for _ in 0..TRIES_PER_ROBOT {
        let dir = base + rng.random_range(-jitter..jitter);
        let reach = cable * rng.random_range(min_reach..0.95);
        let p = anchor + Vec2::new(dir.cos(), dir.sin()) * reach;
        let yaw = dir + rng.random_range(-jitter..jitter);
        let body = Rect::new(Pose2::new(p.x, p.y, yaw), sim.robot_length, sim.robot_width);
        let clear = !body.overlaps(&load_rect)
            && !obstacles
                .iter()
                .chain(walls)
                .any(|o| body.inflated(START_CLEARANCE_FIXED).overlaps(o))
            && !placed
                .iter()
                .any(|r| body.inflated(START_CLEARANCE_ROBOTS + sim.min_robot_gap).overlaps(r));
        if clear {
            return Some(body);
        }
    }
    None
}

/// `map` with the load starting at `load` instead: its A* path replanned
/// from there to the goal (the real world's start is measured, not drawn).
pub fn replan(map: &MapInstance, load: Pose2, robots: Vec<Pose2>, sim: &SimParams) -> Result<MapInstance, MapError> {
    let grid = OccupancyGrid::new(
        map.arena.width,
        map.arena.height,
        &map.obstacles,
        inflation_for(sim.load_size),
        GRID_RESOLUTION,
    );
    let path = grid
        .plan(load.position(), map.goal)
        .ok_or_else(|| MapError::NoPath("(measured start)".into()))?;
    Ok(MapInstance {
        load,
        robots,
        path,
        ..map.clone()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn attachment_layout_edges_and_sharing() {
        let four = attachment_layout(4, 0.5);
        let expect = [(0.25, 0.0), (0.0, 0.25), (-0.25, 0.0), (0.0, -0.25)];
        for (a, (x, y)) in four.iter().zip(expect) {
            assert!((a.local - Vec2::new(x, y)).length() < 1e-6, "{a:?}");
        }
        let eight = attachment_layout(8, 0.5);
        // Robots 0 and 4 share the front edge at ±1/6 of its length.
        assert!((eight[0].local - Vec2::new(0.25, -0.5 / 6.0)).length() < 1e-6);
        assert!((eight[4].local - Vec2::new(0.25, 0.5 / 6.0)).length() < 1e-6);
    }

    #[test]
    fn starts_keep_the_safety_buffer_between_robots() {
        use rand::SeedableRng;
        let scenario = Scenario::named("random").expect("built in");
        let sim = SimParams {
            min_robot_gap: 0.3,
            ..SimParams::default()
        };
        for seed in 0..20 {
            let mut rng = WorldRng::seed_from_u64(seed);
            let map = generate(&scenario, &[1.0; 4], &sim, &mut rng).expect("a start");
            let bodies: Vec<Rect> = map
                .robots
                .iter()
                .map(|p| Rect::new(*p, sim.robot_length, sim.robot_width))
                .collect();
            for (i, a) in bodies.iter().enumerate() {
                for b in &bodies[i + 1..] {
                    // Each grown by 0.15 m: apart by at least the 0.3 m buffer.
                    assert!(
                        !a.inflated(0.15).overlaps(&b.inflated(0.15)),
                        "seed {seed}: robots within 0.3 m"
                    );
                }
            }
        }
    }
}
