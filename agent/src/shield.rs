//! A safety shield between a policy and its robot. Each command is driven
//! ahead for a short horizon (as if tracked at once); when the robot's box
//! would come closer than a margin to something its own occupancy grids show
//! (teammates, obstacles and walls, the load) and closer than it is now, the
//! shield sends instead the nearest command that does not: the command
//! scaled down, without its yaw or lateral part, a slow retreat, or a stop.
//!
//! It reads the robot's own observation only, so it stays decentralized: the
//! same shield runs in an agent process and in in-process evaluation.

use serde::{Deserialize, Serialize};
use towline_core::observation::{Channel, Observation, GRID_CELLS, GRID_RESOLUTION, GRID_SIZE};
use towline_core::twist::Twist;

use towline_core::policy::{Policy, PolicyOutput};

/// How the shield judges a command.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShieldConfig {
    /// Clearance (m) between the robot's box and an occupied cell below
    /// which the shield stops a command from closing in further.
    pub margin: f32,
    /// How far ahead (s) a command is driven to judge it.
    pub horizon: f32,
    /// Whether teammate cells count.
    pub teammates: bool,
    /// Whether obstacle and wall cells count.
    pub obstacles: bool,
    /// Whether load cells count.
    pub load: bool,
}

impl Default for ShieldConfig {
    fn default() -> Self {
        Self {
            margin: 0.12,
            horizon: 0.5,
            teammates: true,
            obstacles: true,
            load: true,
        }
    }
}

/// Robot box half extents (m): forward, lateral.
const HALF: [f32; 2] = [0.3, 0.15];
/// Scales tried, largest first; 0 (stop) is always admissible.
const SCALES: [f32; 5] = [1.0, 0.75, 0.5, 0.25, 0.0];
/// Integration step (s) of the look-ahead.
const LOOK_STEP: f32 = 0.1;

impl ShieldConfig {
    /// `command` as the shield passes it for `observation`: of the
    /// [`candidates`] whose look-ahead keeps the margin (or, inside it, does
    /// not come closer than the robot is now), the one departing least from
    /// `command`. A stop always qualifies, and is what a non-finite command
    /// becomes.
    pub fn filter(&self, observation: &Observation, command: Twist) -> Twist {
        self.filter_grids(&observation.grids, command)
    }

    /// [`ShieldConfig::filter`] on an observation's grids alone
    /// (`[channel][row][column]`, nonzero = occupied), as 0/1 bytes or as
    /// the floats the networks take.
    pub fn filter_grids<T: Copy + Into<f32>>(&self, grids: &[T], command: Twist) -> Twist {
        if ![command.forward, command.lateral, command.yaw_rate]
            .iter()
            .all(|v| v.is_finite())
        {
            return Twist::default();
        }
        let cells = self.nearby_cells(grids);
        if cells.is_empty() {
            return command;
        }
        let now = clearance(&cells, [0.0, 0.0], 0.0);
        let keep = self.margin.min(now) - 1e-4;
        let mut best: Option<(f32, Twist)> = None;
        for candidate in candidates(command, &cells) {
            if self.look_ahead(&cells, candidate) < keep {
                continue;
            }
            let cost = departure(command, candidate);
            if best.is_none_or(|(c, _)| cost < c) {
                best = Some((cost, candidate));
            }
        }
        best.map_or(Twist::default(), |(_, t)| t)
    }

    /// Robot-frame points (forward, left) of the occupied cells of the
    /// channels that count, within reach of the look-ahead.
    fn nearby_cells<T: Copy + Into<f32>>(&self, grids: &[T]) -> Vec<[f32; 2]> {
        let channels = [
            (Channel::Load, self.load),
            (Channel::Obstacles, self.obstacles),
            (Channel::Teammates, self.teammates),
        ];
        // Top speed 0.6 m/s over the horizon, the box's half diagonal and
        // the margin bound what can be reached.
        let reach = 0.6 * self.horizon + HALF[0].hypot(HALF[1]) + self.margin + GRID_RESOLUTION;
        let centre = (GRID_SIZE / 2) as f32;
        let mut cells = Vec::new();
        for (channel, on) in channels {
            if !on {
                continue;
            }
            let Some(grid) = grids.get(channel as usize * GRID_CELLS..(channel as usize + 1) * GRID_CELLS) else {
                continue;
            };
            for (k, &v) in grid.iter().enumerate() {
                if v.into() == 0.0 {
                    continue;
                }
                let (r, c) = ((k / GRID_SIZE) as f32, (k % GRID_SIZE) as f32);
                let p = [(centre - r) * GRID_RESOLUTION, (centre - c) * GRID_RESOLUTION];
                if p[0] * p[0] + p[1] * p[1] <= reach * reach {
                    cells.push(p);
                }
            }
        }
        cells
    }

    /// The least clearance along `command` driven for the horizon.
    fn look_ahead(&self, cells: &[[f32; 2]], command: Twist) -> f32 {
        let (mut pos, mut yaw) = ([0.0f32, 0.0f32], 0.0f32);
        let mut least = f32::INFINITY;
        let steps = (self.horizon / LOOK_STEP).ceil().max(1.0) as usize;
        for _ in 0..steps {
            let (s, c) = yaw.sin_cos();
            pos[0] += (c * command.forward - s * command.lateral) * LOOK_STEP;
            pos[1] += (s * command.forward + c * command.lateral) * LOOK_STEP;
            yaw += command.yaw_rate * LOOK_STEP;
            least = least.min(clearance(cells, pos, yaw));
        }
        least
    }
}

/// Commands the shield may send instead of `command`: it scaled down, with
/// its yaw or lateral part dropped, and backing away from the nearest cell.
fn candidates(command: Twist, cells: &[[f32; 2]]) -> Vec<Twist> {
    let mut out = Vec::with_capacity(SCALES.len() * 3 + 2);
    for s in SCALES {
        let scaled = |f: f32, l: f32, w: f32| Twist {
            forward: f * s,
            lateral: l * s,
            yaw_rate: w * s,
        };
        out.push(scaled(command.forward, command.lateral, command.yaw_rate));
        out.push(scaled(command.forward, command.lateral, 0.0));
        out.push(scaled(command.forward, 0.0, command.yaw_rate));
    }
    if let Some(p) = cells
        .iter()
        .min_by(|a, b| clearance(&[**a], [0.0, 0.0], 0.0).total_cmp(&clearance(&[**b], [0.0, 0.0], 0.0)))
    {
        let norm = p[0].hypot(p[1]).max(1e-3);
        for speed in [0.1, 0.2] {
            out.push(Twist {
                forward: (-p[0] / norm * speed).clamp(-0.3, 0.6),
                lateral: (-p[1] / norm * speed).clamp(-0.3, 0.3),
                yaw_rate: 0.0,
            });
        }
    }
    out
}

/// How far `candidate` departs from `command`, each component in units of
/// the robot's limits (0.6 m/s, 0.3 m/s, 1 rad/s).
fn departure(command: Twist, candidate: Twist) -> f32 {
    ((command.forward - candidate.forward) / 0.6).powi(2)
        + ((command.lateral - candidate.lateral) / 0.3).powi(2)
        + (command.yaw_rate - candidate.yaw_rate).powi(2)
}

/// The least distance from the robot's box at `pos`, `yaw` (robot frame of
/// the observation) to any of `cells` (the least squared distance, then one
/// square root).
fn clearance(cells: &[[f32; 2]], pos: [f32; 2], yaw: f32) -> f32 {
    let (s, c) = yaw.sin_cos();
    cells
        .iter()
        .map(|p| {
            let d = [p[0] - pos[0], p[1] - pos[1]];
            let q = [c * d[0] + s * d[1], -s * d[0] + c * d[1]];
            let dx = (q[0].abs() - HALF[0]).max(0.0);
            let dy = (q[1].abs() - HALF[1]).max(0.0);
            dx * dx + dy * dy
        })
        .fold(f32::INFINITY, f32::min)
        .sqrt()
}

/// A policy whose commands pass through a [`ShieldConfig`].
pub struct Shielded {
    inner: Box<dyn Policy>,
    shield: ShieldConfig,
}

impl Shielded {
    /// `inner` behind `shield`.
    pub fn new(inner: Box<dyn Policy>, shield: ShieldConfig) -> Self {
        Self { inner, shield }
    }
}

impl Policy for Shielded {
    fn initial_hidden(&self) -> Vec<f32> {
        self.inner.initial_hidden()
    }

    fn act(&mut self, observation: &Observation, hidden: &[f32]) -> PolicyOutput {
        let mut out = self.inner.act(observation, hidden);
        out.command = self.shield.filter(observation, out.command);
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use towline_core::ids::RobotId;
    use towline_core::observation::{GRID_CHANNELS, VECTOR_DIM};

    /// An observation whose `channel` shows a 3 × 3-cell block centred on
    /// the robot-frame point `forward`, `left` (m).
    fn seeing(channel: Channel, forward: f32, left: f32) -> Observation {
        let mut grids = vec![0u8; GRID_CHANNELS * GRID_CELLS];
        let centre = (GRID_SIZE / 2) as i32;
        let r = centre - (forward / GRID_RESOLUTION).round() as i32;
        let c = centre - (left / GRID_RESOLUTION).round() as i32;
        for dr in -1..=1 {
            for dc in -1..=1 {
                grids[channel as usize * GRID_CELLS + ((r + dr) * GRID_SIZE as i32 + c + dc) as usize] = 1;
            }
        }
        Observation {
            robot: RobotId(0),
            vector: [0.0; VECTOR_DIM],
            grids,
        }
    }

    fn twist(forward: f32, lateral: f32, yaw_rate: f32) -> Twist {
        Twist {
            forward,
            lateral,
            yaw_rate,
        }
    }

    #[test]
    fn a_command_in_free_space_passes_unchanged() {
        let shield = ShieldConfig::default();
        let empty = Observation {
            robot: RobotId(0),
            vector: [0.0; VECTOR_DIM],
            grids: vec![0; GRID_CHANNELS * GRID_CELLS],
        };
        let command = twist(0.6, -0.2, 0.7);
        assert_eq!(shield.filter(&empty, command), command);
        // A teammate 1.5 m behind is out of the look-ahead's reach.
        assert_eq!(shield.filter(&seeing(Channel::Teammates, -1.5, 0.0), command), command);
        // Whatever the surroundings, a non-finite command becomes a stop.
        assert_eq!(shield.filter(&empty, twist(f32::NAN, 0.0, 0.0)), Twist::default());
        assert_eq!(
            shield.filter(&seeing(Channel::Teammates, 0.66, 0.0), twist(0.2, f32::INFINITY, 0.0)),
            Twist::default()
        );
    }

    #[test]
    fn full_speed_at_a_teammate_ahead_is_slowed_to_keep_the_margin() {
        let shield = ShieldConfig::default();
        // The block's nearest cells are 0.48 m ahead: 0.18 m from the box's
        // front edge. Full speed covers 0.3 m in the 0.5 s look-ahead; even
        // a quarter of it (0.075 m) would leave 0.105 m, under the 0.12 m
        // margin, so the shield stops the robot.
        let out = shield.filter(&seeing(Channel::Teammates, 0.54, 0.0), twist(0.6, 0.0, 0.0));
        assert_eq!(out, twist(0.0, 0.0, 0.0));
        // Farther away (0.3 m of clearance) half the speed leaves 0.15 m and
        // three quarters 0.075 m: 0.3 m/s goes through.
        let out = shield.filter(&seeing(Channel::Teammates, 0.66, 0.0), twist(0.6, 0.0, 0.0));
        assert_eq!(out, twist(0.3, 0.0, 0.0));
        // Driving away from it is not touched.
        let away = twist(-0.3, 0.0, 0.0);
        assert_eq!(shield.filter(&seeing(Channel::Teammates, 0.54, 0.0), away), away);
    }

    #[test]
    fn inside_the_margin_only_commands_that_do_not_close_in_pass() {
        let shield = ShieldConfig::default();
        // 0.06 m from the front edge: already inside the 0.12 m margin.
        let o = seeing(Channel::Obstacles, 0.42, 0.0);
        // Sideways keeps the clearance it has, so it passes as sent.
        let sideways = twist(0.0, 0.3, 0.0);
        assert_eq!(shield.filter(&o, sideways), sideways);
        // Backing away passes as sent.
        let back = twist(-0.2, 0.0, 0.0);
        assert_eq!(shield.filter(&o, back), back);
        // Forward would touch: the nearest admissible command is a stop
        // (backing away departs further from what was asked).
        assert_eq!(shield.filter(&o, twist(0.4, 0.0, 0.0)), twist(0.0, 0.0, 0.0));
        assert_eq!(shield.filter(&o, twist(0.4, 0.3, 0.0)), twist(0.0, 0.0, 0.0));
    }

    #[test]
    fn only_the_channels_switched_on_count() {
        let command = twist(0.6, 0.0, 0.0);
        let o = seeing(Channel::Load, 0.54, 0.0);
        let without_load = ShieldConfig {
            load: false,
            ..ShieldConfig::default()
        };
        assert_eq!(without_load.filter(&o, command), command);
        assert_ne!(ShieldConfig::default().filter(&o, command), command);
    }

    #[test]
    fn a_shielded_policy_sends_the_filtered_command_and_keeps_the_hidden_state() {
        struct Ahead;
        impl Policy for Ahead {
            fn initial_hidden(&self) -> Vec<f32> {
                vec![1.0, 2.0]
            }
            fn act(&mut self, _: &Observation, hidden: &[f32]) -> PolicyOutput {
                PolicyOutput {
                    command: twist(0.6, 0.0, 0.0),
                    std: [0.1; 3],
                    hidden: hidden.iter().map(|h| h + 1.0).collect(),
                }
            }
        }
        let mut shielded = Shielded::new(Box::new(Ahead), ShieldConfig::default());
        assert_eq!(shielded.initial_hidden(), vec![1.0, 2.0]);
        let out = shielded.act(&seeing(Channel::Teammates, 0.66, 0.0), &[1.0, 2.0]);
        assert_eq!(out.command, twist(0.3, 0.0, 0.0));
        assert_eq!(out.hidden, vec![2.0, 3.0]);
        assert_eq!(out.std, [0.1; 3]);
    }
}
