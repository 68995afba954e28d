//! The non-learned baseline controller: each robot steers for a slot on an arc
//! ahead of the load (past its cable's length, so its cable stays near taut),
//! robots whose cable is on the load's trailing side follow behind instead,
//! and every robot is repelled from the nearest obstacle, teammate and load
//! cell of its own ego grids. It uses nothing but the robot's observation, so
//! it runs decentralized exactly like a learned policy.

use towline_server::world::geometry::{rotate, wrap_angle, Vec2};
use towline_server::world::observe::{Channel, Observation, GRID_RESOLUTION, GRID_SIZE};
use towline_server::world::physics::Twist;

use crate::policy::{Policy, PolicyOutput};

/// Tuning of the baseline controller.
#[derive(Clone, Debug, PartialEq)]
pub struct BaselineParams {
    /// Distance of a puller's slot beyond its attachment point (m); above the
    /// cable length so the cable stays taut. Default 1.35.
    pub pull_distance: f32,
    /// Distance of a follower's slot behind its attachment point (m); below the
    /// cable length so the cable stays slack. Default 0.75.
    pub follow_distance: f32,
    /// How strongly slots lean toward the direction of travel versus straight
    /// out of the attachment edge. Default 1.6.
    pub travel_weight: f32,
    /// Gain from slot error to velocity (1/s). Default 1.2.
    pub slot_gain: f32,
    /// Top speed of the command (m/s). Default 0.6.
    pub max_speed: f32,
    /// Repulsion radius and gain for obstacles (m, m/s). Default 0.9, 0.9.
    pub obstacle_repulsion: (f32, f32),
    /// Repulsion radius and gain for teammates (m, m/s). Default 0.8, 0.7.
    pub teammate_repulsion: (f32, f32),
    /// Repulsion radius and gain for the load (m, m/s). Default 0.75, 0.8.
    pub load_repulsion: (f32, f32),
    /// Yaw gain (1/s). Default 2.0.
    pub yaw_gain: f32,
}

impl Default for BaselineParams {
    fn default() -> Self {
        Self {
            pull_distance: 1.35,
            follow_distance: 0.75,
            travel_weight: 1.6,
            slot_gain: 1.2,
            max_speed: 0.6,
            obstacle_repulsion: (0.9, 0.9),
            teammate_repulsion: (0.8, 0.7),
            load_repulsion: (0.75, 0.8),
            yaw_gain: 2.0,
        }
    }
}

/// The baseline controller (stateless).
#[derive(Clone, Debug, Default)]
pub struct Baseline {
    /// Its tuning.
    pub params: BaselineParams,
}

impl Baseline {
    /// The command for one observation.
    pub fn command(&self, o: &Observation) -> Twist {
        let p = &self.params;
        let v = &o.vector;
        let own = Vec2::new(v[0], v[1]);
        let yaw = v[2].atan2(v[3]);
        let load = Vec2::new(v[4], v[5]);
        let attach = Vec2::new(v[8], v[9]);
        // The local goal is the origin of the vector state's frame.
        let to_goal = -load;
        let travel = if to_goal.length() > 1e-3 {
            to_goal.normalize()
        } else {
            Vec2::new(yaw.cos(), yaw.sin())
        };
        let outward = (attach - load).try_normalize().unwrap_or(travel);
        let slot = if outward.dot(travel) > -0.35 {
            let dir = (outward + travel * p.travel_weight)
                .try_normalize()
                .unwrap_or(travel);
            attach + dir * p.pull_distance
        } else {
            let dir = (outward - travel * 0.5).try_normalize().unwrap_or(-travel);
            attach + dir * p.follow_distance
        };
        let mut want = (slot - own) * p.slot_gain;
        // Repulsion, computed in the ego frame then turned to the world frame.
        let mut push = Vec2::ZERO;
        for (channel, (radius, gain)) in [
            (Channel::Obstacles, p.obstacle_repulsion),
            (Channel::Teammates, p.teammate_repulsion),
            (Channel::Load, p.load_repulsion),
        ] {
            if let Some(nearest) = nearest_cell(o, channel, radius) {
                let d = nearest.length().max(1e-3);
                push -= nearest / d * gain * (radius - d) / radius;
            }
        }
        want += rotate(push, yaw);
        if want.length() > p.max_speed {
            want = want.normalize() * p.max_speed;
        }
        let ego = rotate(want, -yaw);
        let heading_error = if want.length() > 0.05 {
            wrap_angle(want.y.atan2(want.x) - yaw)
        } else {
            0.0
        };
        Twist {
            forward: ego.x * heading_error.cos().max(0.2),
            lateral: ego.y,
            yaw_rate: p.yaw_gain * heading_error,
        }
    }
}

/// The occupied cell of `channel` nearest to the robot centre within
/// `radius`, as a robot-frame offset (forward, left) in metres.
fn nearest_cell(o: &Observation, channel: Channel, radius: f32) -> Option<Vec2> {
    let ch = o.channel(channel);
    let c = (GRID_SIZE / 2) as i32;
    let reach = ((radius / GRID_RESOLUTION).ceil() as i32).min(c);
    let mut best: Option<(f32, Vec2)> = None;
    for dr in -reach..=reach {
        let row = (c + dr) as usize;
        let cells = &ch[row * GRID_SIZE..(row + 1) * GRID_SIZE];
        for dc in -reach..=reach {
            if cells[(c + dc) as usize] == 0 {
                continue;
            }
            let off = Vec2::new(-dr as f32, -dc as f32) * GRID_RESOLUTION;
            let d = off.length();
            if d <= radius && best.is_none_or(|(bd, _)| d < bd) {
                best = Some((d, off));
            }
        }
    }
    best.map(|(_, off)| off)
}

impl Policy for Baseline {
    fn initial_hidden(&self) -> Vec<f32> {
        Vec::new()
    }

    fn act(&mut self, observation: &Observation, _hidden: &[f32]) -> PolicyOutput {
        PolicyOutput {
            mean: self.command(observation),
            std: [0.0; 3],
            hidden: Vec::new(),
        }
    }
}
