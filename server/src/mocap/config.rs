//! The real-world configuration (`real.json`): which seat is which robot,
//! where its poses and commands travel, and the safety limits.

use serde::{Deserialize, Serialize};

use crate::world::params::{parse_json, ConfigError};

/// One robot of the real team.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotConfig {
    /// ROS 2 namespace: commands go to `<namespace>/cmd_vel`.
    pub namespace: String,
    /// Mocap body (rigid-body name) tracking the robot.
    pub body: String,
    /// Pose key; default `vrpn_mocap/<body>/pose`.
    #[serde(default)]
    pub pose_key: Option<String>,
    /// Cable length (m).
    #[serde(default = "default_cable")]
    pub cable_length: f32,
}

fn default_cable() -> f32 {
    1.0
}

/// A tracked obstacle (a box moved by hand, say).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObstacleBody {
    /// Mocap body name.
    pub body: String,
    /// Pose key; default `vrpn_mocap/<body>/pose`.
    #[serde(default)]
    pub pose_key: Option<String>,
    /// Box size (m): length along its x axis, width.
    pub size: [f32; 2],
}

/// Safety limits of the real path.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RealLimits {
    /// Top forward speed (m/s); commands are clipped to it.
    pub max_forward_speed: f32,
    /// Top backward speed (m/s).
    pub max_backward_speed: f32,
    /// Top lateral speed (m/s, either side).
    pub max_lateral_speed: f32,
    /// Top yaw rate (rad/s, either way).
    pub max_yaw_rate: f32,
    /// A robot whose agent's last command is older than this gets zero (s).
    pub watchdog_s: f32,
    /// Mocap silent this long ends the episode `mocap_lost`, every robot
    /// zeroed (s).
    pub mocap_timeout_s: f32,
    /// Safety buffer (m): two tracked robots closer than this end the
    /// episode as a robot–robot collision, every robot zeroed, before they
    /// touch (`SimParams::min_robot_gap`). Default 0: at contact.
    pub min_robot_gap: f32,
}

impl Default for RealLimits {
    fn default() -> Self {
        Self {
            max_forward_speed: 0.6,
            max_backward_speed: 0.3,
            max_lateral_speed: 0.3,
            max_yaw_rate: 1.0,
            watchdog_s: 0.3,
            mocap_timeout_s: 0.5,
            min_robot_gap: 0.0,
        }
    }
}

/// Zenoh session settings.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints (peers or a router) to connect to.
    pub connect: Vec<String>,
    /// Multicast scouting for peers (off: only the endpoints above).
    pub multicast_scouting: bool,
}

/// Settings of `towline fake-robots`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FakeConfig {
    /// Pose publication rate (Hz).
    pub mocap_rate_hz: f32,
    /// Delay added to every published pose (ms).
    pub latency_ms: f32,
    /// Gaussian position noise (m, std) on published poses.
    pub noise_m: f32,
    /// Zenoh settings of the fake peer (default: connect to the server's listen endpoints).
    pub zenoh: Option<ZenohConfig>,
}

impl Default for FakeConfig {
    fn default() -> Self {
        Self {
            mocap_rate_hz: 100.0,
            latency_ms: 0.0,
            noise_m: 0.0,
            zenoh: None,
        }
    }
}

/// The whole file.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RealConfig {
    /// The static map: a scenario name or file (arena, fixed obstacles,
    /// goal); with `seed`, its random parts are drawn as in simulation.
    pub scenario: String,
    /// Seed of the static map's random parts.
    #[serde(default)]
    pub seed: u64,
    /// Frame id of published and accepted poses.
    #[serde(default = "default_frame")]
    pub frame: String,
    /// The robots, seat k = robot k.
    pub robots: Vec<RobotConfig>,
    /// Mocap body of the load.
    pub load_body: String,
    /// Pose key of the load; default `vrpn_mocap/<load_body>/pose`.
    #[serde(default)]
    pub load_pose_key: Option<String>,
    /// Tracked obstacles, on top of the scenario's.
    #[serde(default)]
    pub obstacle_bodies: Vec<ObstacleBody>,
    /// Nominal load mass (kg) and friction, for the critic's privileged values.
    #[serde(default = "default_mass")]
    pub load_mass: f32,
    /// Nominal load–ground friction coefficient.
    #[serde(default = "default_friction")]
    pub friction: f32,
    /// Safety limits.
    #[serde(default)]
    pub limits: RealLimits,
    /// The server's zenoh session.
    #[serde(default)]
    pub zenoh: ZenohConfig,
    /// `towline fake-robots` settings.
    #[serde(default)]
    pub fake: FakeConfig,
}

fn default_frame() -> String {
    "world".into()
}

fn default_mass() -> f32 {
    2.0
}

fn default_friction() -> f32 {
    0.5
}

/// The default pose key of a mocap body (what `vrpn_mocap` publishes,
/// through zenoh-bridge-ros2dds).
pub fn default_pose_key(body: &str) -> String {
    format!("vrpn_mocap/{body}/pose")
}

impl RealConfig {
    /// Reads and checks `path`; errors name file and field.
    pub fn load(path: &std::path::Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            file: path.display().to_string(),
            field: "(file)".into(),
            problem: format!("cannot read: {e}"),
        })?;
        Self::parse(&text, &path.display().to_string())
    }

    /// Parses and checks JSON; `file` names the source in errors.
    pub fn parse(text: &str, file: &str) -> Result<Self, ConfigError> {
        let c: Self = parse_json(text, file)?;
        c.validate().map_err(|(field, problem)| ConfigError {
            file: file.to_string(),
            field,
            problem,
        })?;
        Ok(c)
    }

    fn validate(&self) -> Result<(), (String, String)> {
        let bad = |f: &str, p: String| Err((f.to_string(), p));
        if self.robots.is_empty() || self.robots.len() > crate::world::scenario::MAX_TEAM as usize {
            return bad("robots", format!("{} robots; 1 to 12 expected", self.robots.len()));
        }
        let key_ok = |k: &str| !k.is_empty() && !k.contains(['*', '$', '?', '#']) && !k.starts_with('/');
        for (i, r) in self.robots.iter().enumerate() {
            if !key_ok(&r.namespace) || !key_ok(&r.body) {
                return bad(
                    &format!("robots[{i}]"),
                    "namespace and body must be non-empty zenoh key parts (no leading /, *, $, ?, #)".into(),
                );
            }
            if !(r.cable_length.is_finite() && (0.1..=10.0).contains(&r.cable_length)) {
                return bad(
                    &format!("robots[{i}].cable_length"),
                    format!("{} is not in [0.1, 10] m", r.cable_length),
                );
            }
            if self.robots[..i]
                .iter()
                .any(|o| o.namespace == r.namespace || o.body == r.body)
            {
                return bad(&format!("robots[{i}]"), "namespace and body must be unique".into());
            }
        }
        if !key_ok(&self.load_body) {
            return bad("load_body", "must be a non-empty zenoh key part".into());
        }
        for (i, o) in self.obstacle_bodies.iter().enumerate() {
            if !o.size.iter().all(|s| s.is_finite() && *s > 0.0 && *s < 100.0) {
                return bad(
                    &format!("obstacle_bodies[{i}].size"),
                    format!("{:?} is not a size in (0, 100) m", o.size),
                );
            }
        }
        let l = &self.limits;
        for (name, v) in [
            ("limits.max_forward_speed", l.max_forward_speed),
            ("limits.max_backward_speed", l.max_backward_speed),
            ("limits.max_lateral_speed", l.max_lateral_speed),
            ("limits.max_yaw_rate", l.max_yaw_rate),
            ("limits.watchdog_s", l.watchdog_s),
            ("limits.mocap_timeout_s", l.mocap_timeout_s),
            ("load_mass", self.load_mass),
            ("friction", self.friction),
        ] {
            if !(v.is_finite() && (0.0..1e4).contains(&v)) {
                return bad(name, format!("{v} is not a number in [0, 1e4)"));
            }
        }
        if l.mocap_timeout_s <= 0.0 || l.watchdog_s <= 0.0 {
            return bad("limits", "watchdog_s and mocap_timeout_s must be > 0".into());
        }
        if let Err(problem) = crate::world::params::check_min_robot_gap(l.min_robot_gap) {
            return bad("limits.min_robot_gap", problem);
        }
        let f = &self.fake;
        if !(f.mocap_rate_hz.is_finite() && (1.0..=1000.0).contains(&f.mocap_rate_hz)) {
            return bad(
                "fake.mocap_rate_hz",
                format!("{} is not in [1, 1000] Hz", f.mocap_rate_hz),
            );
        }
        for (name, v) in [("fake.latency_ms", f.latency_ms), ("fake.noise_m", f.noise_m)] {
            if !(v.is_finite() && (0.0..1e4).contains(&v)) {
                return bad(name, format!("{v} is not a number in [0, 1e4)"));
            }
        }
        Ok(())
    }

    /// Robot k's pose key.
    pub fn robot_pose_key(&self, k: usize) -> String {
        let r = &self.robots[k];
        r.pose_key.clone().unwrap_or_else(|| default_pose_key(&r.body))
    }

    /// The load's pose key.
    pub fn load_pose_key(&self) -> String {
        self.load_pose_key
            .clone()
            .unwrap_or_else(|| default_pose_key(&self.load_body))
    }

    /// Obstacle k's pose key.
    pub fn obstacle_pose_key(&self, k: usize) -> String {
        let o = &self.obstacle_bodies[k];
        o.pose_key.clone().unwrap_or_else(|| default_pose_key(&o.body))
    }

    /// Robot k's command key.
    pub fn cmd_key(&self, k: usize) -> String {
        format!("{}/cmd_vel", self.robots[k].namespace)
    }

    /// The simulation constants with the real limits.
    pub fn sim(&self) -> crate::world::params::SimParams {
        let l = &self.limits;
        crate::world::params::SimParams {
            max_forward_speed: l.max_forward_speed,
            max_backward_speed: l.max_backward_speed,
            max_lateral_speed: l.max_lateral_speed,
            max_yaw_rate: l.max_yaw_rate,
            min_robot_gap: l.min_robot_gap,
            ..Default::default()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ONE_ROBOT: &str = r#"{"scenario": "narrow-gap", "robots": [{"namespace": "go1", "body": "go1"}], "load_body": "box", "limits": {"min_robot_gap": GAP}}"#;

    #[test]
    fn the_safety_buffer_reaches_the_world_and_is_checked_by_name() {
        let c = RealConfig::parse(&ONE_ROBOT.replace("GAP", "0.2"), "real.json").expect("valid");
        assert_eq!(c.sim().min_robot_gap, 0.2);
        let err = RealConfig::parse(&ONE_ROBOT.replace("GAP", "-0.1"), "real.json").unwrap_err();
        assert_eq!(
            (err.field.as_str(), err.problem.as_str()),
            ("limits.min_robot_gap", "-0.1 m is not a number in [0, 1)")
        );
    }
}
