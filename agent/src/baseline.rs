//! The non-learned baseline controller: each robot steers for a slot on an arc
//! ahead of the load (past its cable's length, so its cable stays near taut),
//! robots whose cable is on the load's trailing side follow behind instead,
//! and every robot is repelled from the nearest obstacle, teammate and load
//! cell of its own ego grids. It uses nothing but the robot's observation, so
//! it runs decentralized exactly like a learned policy.

use towline_core::geometry::{rotate, wrap_angle, Vec2};
use towline_core::observation::{Channel, Observation, GRID_RESOLUTION, GRID_SIZE};
use towline_core::twist::Twist;

use towline_core::policy::{Policy, PolicyOutput};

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
    /// out of the attachment edge. Default 3.
    pub travel_weight: f32,
    /// Gain from slot error to velocity (1/s). Default 1.2.
    pub slot_gain: f32,
    /// Top speed of the command (m/s). Default 0.6.
    pub max_speed: f32,
    /// Repulsion radius and gain for obstacles (m, m/s). Default 0.65, 0.8.
    pub obstacle_repulsion: (f32, f32),
    /// Repulsion radius and gain for teammates (m, m/s). Default 0.75, 0.6.
    pub teammate_repulsion: (f32, f32),
    /// Repulsion radius and gain for the load (m, m/s). Default 0.7, 0.8.
    pub load_repulsion: (f32, f32),
    /// Yaw gain (1/s). Default 3.0.
    pub yaw_gain: f32,
    /// Angle round the load (rad) beyond which a robot orbits toward its slot
    /// instead of heading straight for it. Default 0.7.
    pub orbit_threshold: f32,
    /// Distance from the load centre kept while orbiting (m). Default 0.95.
    pub orbit_radius: f32,
    /// Teammate cells in view (about 50 per robot) above which a robot on
    /// the trailing side follows instead of pulling. Default 75.
    pub pulling_team_cells: usize,
}

impl Default for BaselineParams {
    fn default() -> Self {
        Self {
            pull_distance: 1.35,
            follow_distance: 0.75,
            travel_weight: 3.0,
            slot_gain: 1.2,
            max_speed: 0.6,
            obstacle_repulsion: (0.65, 0.8),
            teammate_repulsion: (0.75, 0.6),
            load_repulsion: (0.7, 0.8),
            yaw_gain: 3.0,
            orbit_threshold: 0.7,
            orbit_radius: 0.95,
            pulling_team_cells: 75,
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
        // Trailing-side cables follow, but only when enough teammates are in
        // view to pull: a robot alone always pulls.
        let teammates_seen = o.channel(Channel::Teammates).iter().filter(|&&c| c != 0).count();
        let follower = outward.dot(travel) < -0.35 && teammates_seen >= p.pulling_team_cells;
        let slot = if follower {
            let dir = (outward - travel * 0.5).try_normalize().unwrap_or(-travel);
            attach + dir * p.follow_distance
        } else {
            let dir = (outward + travel * p.travel_weight).try_normalize().unwrap_or(travel);
            attach + dir * p.pull_distance
        };
        // Go around the load, not through it: while the slot is far round the
        // load from the robot, aim for a point a little further round it.
        let rel = own - load;
        let to_slot = slot - load;
        let swing = wrap_angle(to_slot.y.atan2(to_slot.x) - rel.y.atan2(rel.x));
        let target = if swing.abs() > p.orbit_threshold {
            let step = p.orbit_threshold.copysign(swing);
            load + rotate(rel.try_normalize().unwrap_or(travel), step) * p.orbit_radius
        } else {
            slot
        };
        let mut want = (target - own) * p.slot_gain;
        // Near an obstacle, teammate or the load: drop the part of the motion
        // that heads into it (the robot slides along instead) and add a push
        // away that grows as it gets closer. Computed in the ego frame.
        let mut ego_want = rotate(want, -yaw);
        let mut top_speed = p.max_speed;
        for (channel, (radius, gain)) in [
            (Channel::Obstacles, p.obstacle_repulsion),
            (Channel::Teammates, p.teammate_repulsion),
            (Channel::Load, p.load_repulsion),
        ] {
            if let Some(nearest) = nearest_cell(o, channel, radius) {
                let d = nearest.length().max(1e-3);
                let away = -nearest / d;
                let inward = ego_want.dot(away);
                if inward < 0.0 {
                    ego_want -= away * inward;
                }
                ego_want += away * gain * (radius - d) / radius;
                // Slow down near things: full speed from `radius` out, a fifth at 0.3 m.
                top_speed = top_speed.min(p.max_speed * ((d - 0.3) / (radius - 0.3)).clamp(0.2, 1.0));
            }
        }
        want = rotate(ego_want, yaw);
        if want.length() > top_speed {
            want = want.normalize() * top_speed;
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
            command: self.command(observation),
            std: [0.0; 3],
            hidden: Vec::new(),
        }
    }
}
