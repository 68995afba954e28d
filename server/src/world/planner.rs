//! The load's global planner: A* on an occupancy grid of the map whose
//! obstacles are inflated by the load's footprint, run once at episode start,
//! and the local goal that walks along the resulting path.
//!
//! The search is clearance-aware (a costmap, as in ROS navigation's inflation
//! layer): which maps have a path is decided by the inflated obstacles alone,
//! but a step that passes within [`COMFORT_MARGIN`] of an inflated obstacle
//! costs more, so the path keeps to the middle of free space wherever the map
//! leaves room. A shortest (taut-string) path grazes every corner it turns
//! round with [`INFLATION_MARGIN`] to spare, and a towed load cuts inside its
//! tower's turns, so such paths lead the load into the obstacle corners.

use std::cmp::Ordering;
use std::collections::BinaryHeap;

use serde::{Deserialize, Serialize};

use super::geometry::{point_segment_distance, Rect, Vec2};

/// Planner grid resolution (m).
pub const GRID_RESOLUTION: f32 = 0.1;
/// Clearance added to the load's circumradius when inflating obstacles (m).
pub const INFLATION_MARGIN: f32 = 0.05;

/// Clearance beyond the inflation (m) below which a step costs more.
pub const COMFORT_MARGIN: f32 = 1.3;
/// Extra cost per metre of a step at zero clearance, relative to 1 in the
/// open; it falls off quadratically to 0 at [`COMFORT_MARGIN`].
pub const PROXIMITY_WEIGHT: f32 = 25.0;

/// How far obstacles are inflated for a square load of edge `load_size`: its
/// circumradius (the load may turn) plus [`INFLATION_MARGIN`].
pub fn inflation_for(load_size: f32) -> f32 {
    load_size * std::f32::consts::FRAC_1_SQRT_2 + INFLATION_MARGIN
}

/// An occupancy grid of the arena: a cell is blocked when its centre is
/// within the inflation radius of an obstacle or of the arena boundary; a free
/// cell has a step cost that grows as its centre nears a blocked region.
#[derive(Clone, Debug)]
pub struct OccupancyGrid {
    /// Cell size (m).
    pub resolution: f32,
    /// Cells along x.
    pub nx: usize,
    /// Cells along y.
    pub ny: usize,
    blocked: Vec<bool>,
    /// Each free cell's region of free cells (4-connected, which is what the
    /// search's moves connect: a diagonal step needs both cells beside it
    /// free); [`BLOCKED`] for a blocked cell.
    region: Vec<u32>,
    /// Cost per metre of travel through each cell (1 in the open).
    cost: Vec<f32>,
}

/// The region of a blocked cell.
const BLOCKED: u32 = u32::MAX;

/// Labels the 4-connected regions of the free cells of an `nx`-wide grid.
fn regions(blocked: &[bool], nx: usize) -> Vec<u32> {
    let mut region = vec![BLOCKED; blocked.len()];
    let mut stack = Vec::new();
    let mut next = 0u32;
    for seed in 0..blocked.len() {
        if blocked[seed] || region[seed] != BLOCKED {
            continue;
        }
        region[seed] = next;
        stack.push(seed);
        while let Some(c) = stack.pop() {
            let (i, j) = (c % nx, c / nx);
            let neighbours = [
                (i + 1 < nx).then(|| c + 1),
                (i > 0).then(|| c - 1),
                (c + nx < blocked.len()).then(|| c + nx),
                c.checked_sub(nx).filter(|_| j > 0),
            ];
            for n in neighbours.into_iter().flatten() {
                if !blocked[n] && region[n] == BLOCKED {
                    region[n] = next;
                    stack.push(n);
                }
            }
        }
        next += 1;
    }
    region
}

/// Cost per metre at `clearance` (m) beyond the inflation.
fn cost_at(clearance: f32) -> f32 {
    let shortfall = ((COMFORT_MARGIN - clearance) / COMFORT_MARGIN).clamp(0.0, 1.0);
    1.0 + PROXIMITY_WEIGHT * shortfall * shortfall
}

/// Distance from each cell centre of an `nx` × `ny` grid over the
/// `width` × `height` arena to the nearest boundary or obstacle, exact up to
/// `reach` (further is `reach`).
fn distance_field(
    (width, height): (f32, f32),
    (nx, ny): (usize, usize),
    resolution: f32,
    obstacles: &[Rect],
    reach: f32,
) -> Vec<f32> {
    let centre = |i: usize, j: usize| Vec2::new((i as f32 + 0.5) * resolution, (j as f32 + 0.5) * resolution);
    let mut distance = vec![reach; nx * ny];
    for j in 0..ny {
        for i in 0..nx {
            let c = centre(i, j);
            let d = c.x.min(c.y).min(width - c.x).min(height - c.y);
            distance[j * nx + i] = d.min(reach);
        }
    }
    for o in obstacles {
        let r = o.bounding_radius() + reach;
        let p = o.pose.position();
        let i0 = ((p.x - r) / resolution).floor().max(0.0) as usize;
        let j0 = ((p.y - r) / resolution).floor().max(0.0) as usize;
        let i1 = (((p.x + r) / resolution).ceil().max(0.0) as usize).min(nx);
        let j1 = (((p.y + r) / resolution).ceil().max(0.0) as usize).min(ny);
        let distance_to = o.distance_from();
        for j in j0..j1 {
            for i in i0..i1 {
                let d = &mut distance[j * nx + i];
                *d = d.min(distance_to(centre(i, j)));
            }
        }
    }
    distance
}

impl OccupancyGrid {
    /// Rasterizes `obstacles` inflated by `inflation` into a grid of the
    /// `width` × `height` arena.
    pub fn new(width: f32, height: f32, obstacles: &[Rect], inflation: f32, resolution: f32) -> Self {
        let nx = (width / resolution).ceil().max(1.0) as usize;
        let ny = (height / resolution).ceil().max(1.0) as usize;
        // Exact within reach of the comfort margin (further is all the same).
        let reach = inflation + COMFORT_MARGIN;
        let distance = distance_field((width, height), (nx, ny), resolution, obstacles, reach);
        let blocked: Vec<bool> = distance.iter().map(|&d| d <= inflation).collect();
        let cost = distance.iter().map(|&d| cost_at(d - inflation)).collect();
        let region = regions(&blocked, nx);
        Self {
            resolution,
            nx,
            ny,
            blocked,
            region,
            cost,
        }
    }

    fn cell_of(&self, p: Vec2) -> Option<(usize, usize)> {
        if !(p.x.is_finite() && p.y.is_finite()) || p.x < 0.0 || p.y < 0.0 {
            return None;
        }
        let i = (p.x / self.resolution) as usize;
        let j = (p.y / self.resolution) as usize;
        (i < self.nx && j < self.ny).then_some((i, j))
    }

    fn centre(&self, i: usize, j: usize) -> Vec2 {
        Vec2::new((i as f32 + 0.5) * self.resolution, (j as f32 + 0.5) * self.resolution)
    }

    /// Whether the cell containing `p` is free (false outside the grid).
    pub fn is_free(&self, p: Vec2) -> bool {
        self.cell_of(p).is_some_and(|(i, j)| !self.blocked[j * self.nx + i])
    }

    /// Whether [`Self::plan`] finds a path from `a` to `b`: both cells free
    /// and in one region, read off the labels (no search).
    pub fn connected(&self, a: Vec2, b: Vec2) -> bool {
        match (self.cell_of(a), self.cell_of(b)) {
            (Some((ai, aj)), Some((bi, bj))) => {
                let (ra, rb) = (self.region[aj * self.nx + ai], self.region[bj * self.nx + bi]);
                ra != BLOCKED && ra == rb
            }
            _ => false,
        }
    }

    /// Whether every point of the segment `a`–`b` lies in free cells.
    pub fn segment_free(&self, a: Vec2, b: Vec2) -> bool {
        let n = ((b - a).length() / (0.5 * self.resolution)).ceil().max(1.0) as usize;
        (0..=n).all(|k| self.is_free(a + (b - a) * (k as f32 / n as f32)))
    }

    /// The cost of travelling the segment `a`–`b`: its length weighted by the
    /// cells it passes through, sampled every half cell (midpoint rule).
    /// Infinite when it leaves the free cells.
    pub fn segment_cost(&self, a: Vec2, b: Vec2) -> f32 {
        let length = (b - a).length();
        let n = (length / (0.5 * self.resolution)).ceil().max(1.0) as usize;
        let per_sample = length / n as f32;
        (0..n)
            .map(|k| {
                let p = a + (b - a) * ((k as f32 + 0.5) / n as f32);
                match self.cell_of(p) {
                    Some((i, j)) if !self.blocked[j * self.nx + i] => self.cost[j * self.nx + i] * per_sample,
                    _ => f32::INFINITY,
                }
            })
            .sum()
    }

    /// A* from `start` to `goal` over the cell costs (8-connected, no corner
    /// cutting), then shortened wherever a straight segment costs no more than
    /// the stretch it replaces; the polyline starts at `start` and ends at
    /// `goal`. `None` when either end is blocked or no path exists.
    pub fn plan(&self, start: Vec2, goal: Vec2) -> Option<Path> {
        let (si, sj) = self.cell_of(start)?;
        let (gi, gj) = self.cell_of(goal)?;
        let idx = |i: usize, j: usize| j * self.nx + i;
        if self.blocked[idx(si, sj)] || self.blocked[idx(gi, gj)] {
            return None;
        }
        let h = |i: usize, j: usize| {
            let dx = (i as f32 - gi as f32).abs();
            let dy = (j as f32 - gj as f32).abs();
            dx.max(dy) + (std::f32::consts::SQRT_2 - 1.0) * dx.min(dy)
        };
        let mut g = vec![f32::INFINITY; self.nx * self.ny];
        let mut parent = vec![usize::MAX; self.nx * self.ny];
        let mut open = BinaryHeap::new();
        g[idx(si, sj)] = 0.0;
        open.push(Node {
            f: h(si, sj),
            cell: idx(si, sj),
        });
        let goal_cell = idx(gi, gj);
        while let Some(Node { f, cell }) = open.pop() {
            if cell == goal_cell {
                break;
            }
            let (ci, cj) = (cell % self.nx, cell / self.nx);
            if f > g[cell] + h(ci, cj) + 1e-4 {
                continue; // stale entry
            }
            for (di, dj) in NEIGHBOURS {
                let ni = ci as isize + di;
                let nj = cj as isize + dj;
                if ni < 0 || nj < 0 || ni >= self.nx as isize || nj >= self.ny as isize {
                    continue;
                }
                let (ni, nj) = (ni as usize, nj as usize);
                if self.blocked[idx(ni, nj)] {
                    continue;
                }
                if di != 0 && dj != 0 && (self.blocked[idx(ni, cj)] || self.blocked[idx(ci, nj)]) {
                    continue;
                }
                let step = if di != 0 && dj != 0 {
                    std::f32::consts::SQRT_2
                } else {
                    1.0
                };
                let ng = g[cell] + step * 0.5 * (self.cost[cell] + self.cost[idx(ni, nj)]);
                if ng < g[idx(ni, nj)] {
                    g[idx(ni, nj)] = ng;
                    parent[idx(ni, nj)] = cell;
                    open.push(Node {
                        f: ng + h(ni, nj),
                        cell: idx(ni, nj),
                    });
                }
            }
        }
        if !g[goal_cell].is_finite() {
            return None;
        }
        let mut cells = vec![goal_cell];
        while let Some(&c) = cells.last() {
            if parent[c] == usize::MAX {
                break;
            }
            cells.push(parent[c]);
        }
        cells.reverse();
        let mut raw: Vec<Vec2> = Vec::with_capacity(cells.len() + 2);
        raw.push(start);
        raw.extend(
            cells[1..cells.len().saturating_sub(1)]
                .iter()
                .map(|&c| self.centre(c % self.nx, c / self.nx)),
        );
        raw.push(goal);
        Some(Path::new(self.shortcut(&raw)))
    }

    /// Greedy shortening: from each kept point jump to the farthest later
    /// point whose straight segment is free and costs no more than the raw
    /// stretch between them (so a shortcut never trades clearance for length).
    fn shortcut(&self, raw: &[Vec2]) -> Vec<Vec2> {
        // raw_cost[k]: cost of the raw polyline from raw[0] to raw[k].
        let mut raw_cost = vec![0.0f32; raw.len()];
        for k in 1..raw.len() {
            raw_cost[k] = raw_cost[k - 1] + self.segment_cost(raw[k - 1], raw[k]).min(f32::MAX);
        }
        let mut out = vec![raw[0]];
        let mut i = 0;
        while i + 1 < raw.len() {
            let mut j = raw.len() - 1;
            while j > i + 1
                && !(self.segment_free(raw[i], raw[j])
                    && self.segment_cost(raw[i], raw[j]) <= (raw_cost[j] - raw_cost[i]) * (1.0 + 1e-4))
            {
                j -= 1;
            }
            out.push(raw[j]);
            i = j;
        }
        out
    }
}

const NEIGHBOURS: [(isize, isize); 8] = [(1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (1, -1), (-1, 1), (-1, -1)];

#[derive(PartialEq)]
struct Node {
    f: f32,
    cell: usize,
}
impl Eq for Node {}
impl Ord for Node {
    fn cmp(&self, other: &Self) -> Ordering {
        // Min-heap on f, ties broken by cell index for determinism.
        other.f.total_cmp(&self.f).then_with(|| other.cell.cmp(&self.cell))
    }
}
impl PartialOrd for Node {
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        Some(self.cmp(other))
    }
}

/// A polyline path with cumulative arc lengths.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Path {
    /// Vertices in the world frame (m), from the load's start to the goal.
    pub points: Vec<Vec2>,
    cumulative: Vec<f32>,
}

/// How far back (m) a projection may move along the path from the last one.
const PROJECTION_BACK: f32 = 1.0;
/// How far forward (m) a projection may move along the path in one step.
const PROJECTION_FORWARD: f32 = 2.5;

impl Path {
    /// A path through `points` (at least one).
    pub fn new(points: Vec<Vec2>) -> Self {
        let mut cumulative = Vec::with_capacity(points.len());
        let mut s = 0.0;
        for (k, p) in points.iter().enumerate() {
            if k > 0 {
                s += (*p - points[k - 1]).length();
            }
            cumulative.push(s);
        }
        Self { points, cumulative }
    }

    /// Total arc length (m).
    pub fn length(&self) -> f32 {
        self.cumulative.last().copied().unwrap_or(0.0)
    }

    /// The point at arc length `s`, clamped to the ends.
    pub fn point_at(&self, s: f32) -> Vec2 {
        let s = s.clamp(0.0, self.length());
        for k in 1..self.points.len() {
            if s <= self.cumulative[k] {
                let seg = self.cumulative[k] - self.cumulative[k - 1];
                let t = if seg > 0.0 {
                    (s - self.cumulative[k - 1]) / seg
                } else {
                    0.0
                };
                return self.points[k - 1] + (self.points[k] - self.points[k - 1]) * t;
            }
        }
        self.points[self.points.len() - 1]
    }

    /// Arc length of the closest point of the path to `p`, searched within
    /// [s_prev − 1 m, s_prev + 2.5 m] so that a path that doubles back (a U-turn)
    /// never makes the projection jump to the other leg.
    pub fn project(&self, p: Vec2, s_prev: f32) -> f32 {
        let (lo, hi) = (s_prev - PROJECTION_BACK, s_prev + PROJECTION_FORWARD);
        let mut best = (f32::INFINITY, s_prev.clamp(0.0, self.length()));
        for k in 1..self.points.len() {
            let (s0, s1) = (self.cumulative[k - 1], self.cumulative[k]);
            if s1 < lo || s0 > hi {
                continue;
            }
            let (d, t) = point_segment_distance(p, self.points[k - 1], self.points[k]);
            let s = (s0 + t * (s1 - s0)).clamp(lo.max(0.0), hi);
            if d < best.0 {
                best = (d, s);
            }
        }
        best.1
    }

    /// The local goal for a projection at arc length `s`: the point `lookahead`
    /// metres further along the path, or the final goal when that is nearer.
    pub fn local_goal(&self, s: f32, lookahead: f32) -> Vec2 {
        self.point_at(s + lookahead)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::geometry::Pose2;

    #[test]
    fn astar_finds_path_around_wall_and_none_when_blocked() {
        let wall = Rect::new(Pose2::new(5.0, 5.0, 0.0), 1.0, 8.0);
        let grid = OccupancyGrid::new(10.0, 10.0, &[wall], 0.4, 0.1);
        let path = grid
            .plan(Vec2::new(2.0, 5.0), Vec2::new(8.0, 5.0))
            .expect("path around the wall");
        // Must go around the wall's end (y ≥ 9.0 + 0.4 or ≤ 1.0 − 0.4): longer than 6 m.
        assert!(path.length() > 9.0, "length {}", path.length());
        for w in path.points.windows(2) {
            assert!(grid.segment_free(w[0], w[1]));
        }
        let full = Rect::new(Pose2::new(5.0, 5.0, 0.0), 1.0, 10.0);
        let grid = OccupancyGrid::new(10.0, 10.0, &[full], 0.4, 0.1);
        assert!(grid.plan(Vec2::new(2.0, 5.0), Vec2::new(8.0, 5.0)).is_none());
    }

    #[test]
    fn connected_says_exactly_when_a_path_exists() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        let (mut with_path, mut without) = (0, 0);
        for _ in 0..12 {
            // Crowded maps, so that some pairs are cut off from each other.
            let obstacles: Vec<Rect> = (0..40)
                .map(|_| {
                    Rect::new(
                        Pose2::new(rng.random_range(0.0..10.0), rng.random_range(0.0..10.0), 0.0),
                        0.8,
                        0.8,
                    )
                })
                .collect();
            let grid = OccupancyGrid::new(10.0, 10.0, &obstacles, 0.4, 0.1);
            for _ in 0..100 {
                let mut point = || Vec2::new(rng.random_range(-0.5..10.5), rng.random_range(-0.5..10.5));
                let (a, b) = (point(), point());
                let planned = grid.plan(a, b).is_some();
                assert_eq!(grid.connected(a, b), planned, "{a:?} -> {b:?}");
                if planned {
                    with_path += 1;
                } else if grid.is_free(a) && grid.is_free(b) {
                    without += 1;
                }
            }
        }
        // Both kinds of free pair occur, so the check compares both answers.
        assert!(
            with_path > 50 && without > 25,
            "{with_path} with a path, {without} free without"
        );
    }

    /// Distance from `obstacle` to the nearest point of `path`, sampled every 1 cm.
    fn closest_approach(path: &Path, obstacle: &Rect) -> f32 {
        let n = (path.length() / 0.01) as usize;
        (0..=n)
            .map(|k| obstacle.distance_to_point(path.point_at(k as f32 * 0.01)))
            .fold(f32::INFINITY, f32::min)
    }

    #[test]
    fn path_keeps_comfort_clearance_where_the_map_has_room() {
        // One obstacle in the straight line from start to goal, open space around.
        let block = Rect::new(Pose2::new(5.0, 5.0, 0.0), 1.0, 1.0);
        let inflation = 0.4;
        let grid = OccupancyGrid::new(10.0, 10.0, &[block], inflation, 0.1);
        let (start, goal) = (Vec2::new(2.0, 5.2), Vec2::new(8.0, 5.2));
        let path = grid.plan(start, goal).expect("path round the block");
        let clearance = closest_approach(&path, &block);
        // A taut string would pass at the inflation radius (0.4 m); the
        // costmap keeps at least half the comfort margin in the open ...
        assert!(
            clearance > inflation + 0.5 * COMFORT_MARGIN,
            "closest approach {clearance} m"
        );
        // ... for a detour of at most a quarter: the taut path is ~6.4 m here.
        assert!(path.length() < 8.0, "length {}", path.length());
        for w in path.points.windows(2) {
            assert!(grid.segment_free(w[0], w[1]));
        }
        // Through a doorway narrower than twice the comfort margin (a wall of
        // blocks at x = 5 with a 2 m gap, y 4–6) the path still exists and
        // crosses the middle; a taut string would graze the gap's corners.
        let wall: Vec<Rect> = [0.5, 1.5, 2.5, 3.5, 6.5, 7.5, 8.5, 9.5]
            .iter()
            .map(|&y| Rect::new(Pose2::new(5.0, y, 0.0), 1.0, 1.0))
            .collect();
        let grid = OccupancyGrid::new(10.0, 10.0, &wall, inflation, 0.1);
        let path = grid
            .plan(Vec2::new(2.0, 2.0), Vec2::new(8.0, 8.0))
            .expect("path through the doorway");
        let n = (path.length() / 0.01) as usize;
        let crossing = (0..=n)
            .map(|k| path.point_at(k as f32 * 0.01))
            .find(|p| p.x >= 5.0)
            .expect("path crosses x = 5");
        assert!((crossing.y - 5.0).abs() < 0.15, "doorway crossed at y = {}", crossing.y);
    }

    #[test]
    fn local_goal_is_lookahead_ahead_on_path() {
        let path = Path::new(vec![Vec2::new(1.0, 1.0), Vec2::new(5.0, 1.0), Vec2::new(5.0, 6.0)]);
        let s = path.project(Vec2::new(2.0, 1.3), 0.0);
        assert!((s - 1.0).abs() < 1e-5);
        let lg = path.local_goal(s, 1.8);
        assert!((lg - Vec2::new(3.8, 1.0)).length() < 1e-5);
        // Around the corner: projection at s = 3.5 → local goal at s = 5.3 = (5, 2.3).
        let lg = path.local_goal(3.5, 1.8);
        assert!((lg - Vec2::new(5.0, 2.3)).length() < 1e-5, "{lg:?}");
        // Near the end the final goal is the local goal.
        assert_eq!(path.local_goal(8.5, 1.8), Vec2::new(5.0, 6.0));
    }
}
