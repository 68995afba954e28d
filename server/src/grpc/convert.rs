//! Conversions between the wire (`towline.v1`) and the server's domain; the
//! seat plane's (observations and commands) live in
//! [`towline_core::seat_plane`], re-exported here.

use tonic::Status;
use towline_proto::v1 as pb;

use crate::host::hosted::{ClockMode, EpisodeInfo, Frame, HostEnd};
use crate::world::episode::EndCause;
use crate::world::geometry::{Pose2, Vec2};
use crate::world::metrics::EpisodeMetrics;
use crate::world::params::{ForceLimit, RandomizationParams, Range};
use crate::world::scenario::Scenario;
use towline_core::contact::BodyRef;

pub use towline_core::seat_plane::{observation, observation_from, twist, twist_from};

fn pose(p: &Pose2) -> pb::Pose2 {
    pb::Pose2 {
        x: p.x,
        y: p.y,
        yaw: p.yaw,
    }
}

fn vec2(v: Vec2) -> pb::Vec2 {
    pb::Vec2 { x: v.x, y: v.y }
}

fn body(b: BodyRef) -> pb::BodyRef {
    use pb::body_ref::Kind;
    let (kind, index) = match b {
        BodyRef::Robot(r) => (Kind::Robot, r.0),
        BodyRef::Load => (Kind::Load, 0),
        BodyRef::Obstacle(i) => (Kind::Obstacle, i),
        BodyRef::Wall(i) => (Kind::Wall, i),
    };
    pb::BodyRef {
        kind: kind as i32,
        index,
    }
}

/// An end on the wire.
pub fn end(e: &HostEnd) -> pb::EpisodeEnd {
    use pb::EndCause as C;
    let (cause, pair) = match e {
        HostEnd::Episode(EndCause::Goal) => (C::Goal, None),
        HostEnd::Episode(EndCause::Timeout) => (C::Timeout, None),
        HostEnd::Episode(EndCause::Collision { contact }) => (C::Collision, Some(*contact)),
        HostEnd::Episode(EndCause::Aborted) => (C::Aborted, None),
        HostEnd::Episode(EndCause::MocapLost) => (C::MocapLost, None),
        HostEnd::Closed => (C::Closed, None),
        HostEnd::RobotRemoved => (C::RobotRemoved, None),
        HostEnd::Failed(_) => (C::Failed, None),
    };
    pb::EpisodeEnd {
        cause: cause as i32,
        body_a: pair.map(|c| body(c.a)),
        body_b: pair.map(|c| body(c.b)),
    }
}

/// An episode end cause on the wire, for the training plane.
pub fn end_cause(e: &EndCause) -> pb::EpisodeEnd {
    end(&HostEnd::Episode(*e))
}

/// Metrics on the wire.
pub fn metrics(m: &EpisodeMetrics) -> pb::Metrics {
    pb::Metrics {
        success: m.success,
        duration: m.duration,
        steps: m.steps,
        avg_load_speed: m.avg_load_speed,
        heading_cosine: m.heading_cosine,
    }
}

/// A clock mode on the wire.
pub fn clock(c: ClockMode) -> pb::ClockMode {
    match c {
        ClockMode::Lockstep => pb::ClockMode::Lockstep,
        ClockMode::RealTime => pb::ClockMode::RealTime,
    }
}

/// Episode info on the wire.
pub fn info(i: &EpisodeInfo) -> pb::EpisodeInfo {
    pb::EpisodeInfo {
        episode_id: i.id.to_string(),
        scenario: i.scenario.clone(),
        clock: clock(i.clock) as i32,
        tick: i.tick,
        time: i.time,
        robot_ids: i.robots.iter().map(|r| r.0).collect(),
        connected: i.connected.iter().map(|r| r.0).collect(),
        end: i.end.as_ref().map(end),
        metrics: Some(metrics(&i.metrics)),
    }
}

/// A watch frame on the wire.
pub fn frame(f: &Frame) -> pb::WatchFrame {
    pb::WatchFrame {
        tick: f.tick,
        time: f.state.time,
        load: Some(pose(&f.state.load)),
        robots: f
            .state
            .robots
            .iter()
            .map(|r| pb::RobotFrame {
                robot_id: r.id.0,
                pose: Some(pose(&r.pose)),
                attachment: Some(vec2(r.attachment)),
                taut: r.taut,
                command: Some(twist(
                    &f.commands
                        .iter()
                        .find(|c| c.robot == r.id)
                        .map(|c| c.twist)
                        .unwrap_or_default(),
                )),
                connected: f.connected.contains(&r.id),
            })
            .collect(),
        local_goal: Some(vec2(f.state.local_goal)),
        reward: f.reward,
        end: f.end.as_ref().map(end),
        metrics: Some(metrics(&f.metrics)),
        events: f.events.iter().filter_map(|e| serde_json::to_string(e).ok()).collect(),
        privileged: f.privileged.clone(),
    }
}

/// The scenario a request names (by name or inline JSON).
pub fn scenario(name: Option<&str>, json: Option<&str>) -> Result<Scenario, Status> {
    match (name, json) {
        (Some(n), _) => Scenario::named(n)
            .map_err(|e| Status::invalid_argument(super::bounded(format!("scenario_name: {}", e.problem)))),
        (None, Some(j)) => {
            Scenario::parse(j, "scenario_json").map_err(|e| Status::invalid_argument(super::bounded(e.to_string())))
        }
        (None, None) => Err(Status::invalid_argument("scenario: set scenario_name or scenario_json")),
    }
}

/// What a create request (an episode's or a batch's) sets of its episodes.
pub struct EpisodeRequest<'a> {
    /// Scenario by name.
    pub name: Option<&'a str>,
    /// Scenario as inline JSON.
    pub json: Option<&'a str>,
    /// Team size (1..=12).
    pub robots: u32,
    /// Episode seed.
    pub seed: u64,
    /// Randomization overrides.
    pub randomization: Option<&'a pb::Randomization>,
    /// Safety buffer between robots (m); unset = 0.
    pub min_robot_gap: Option<f32>,
    /// How the robots' force limit applies (`pb::ForceLimit` as sent).
    pub force_limit: i32,
}

/// `From<&$message>` for [`EpisodeRequest`]: the two create requests carry
/// the same fields (a batch's template has seed 0: each episode gets its own).
macro_rules! episode_request_from {
    ($message:ty, $oneof:ident, $seed:expr) => {
        impl<'a> From<&'a $message> for EpisodeRequest<'a> {
            fn from(r: &'a $message) -> Self {
                use pb::$oneof::Scenario;
                let (name, json) = match &r.scenario {
                    Some(Scenario::ScenarioName(n)) => (Some(n.as_str()), None),
                    Some(Scenario::ScenarioJson(j)) => (None, Some(j.as_str())),
                    None => (None, None),
                };
                Self {
                    name,
                    json,
                    robots: r.robots,
                    seed: $seed(r),
                    randomization: r.randomization.as_ref(),
                    min_robot_gap: r.min_robot_gap,
                    force_limit: r.force_limit,
                }
            }
        }
    };
}

episode_request_from!(
    pb::CreateEpisodeRequest,
    create_episode_request,
    |r: &pb::CreateEpisodeRequest| r.seed
);
episode_request_from!(
    pb::CreateBatchRequest,
    create_batch_request,
    |_: &pb::CreateBatchRequest| 0
);

/// The episode configuration a create request names: scenario by name or
/// inline JSON, team size (1..=12), seed, randomization overrides and the
/// robots' safety buffer and force limit.
pub fn episode_config(r: EpisodeRequest) -> Result<crate::world::EpisodeConfig, Status> {
    let EpisodeRequest {
        name,
        json,
        robots,
        seed,
        randomization,
        min_robot_gap,
        force_limit,
    } = r;
    let scenario = self::scenario(name, json)?;
    let max = crate::world::scenario::MAX_TEAM;
    if robots == 0 || robots > max {
        return Err(Status::invalid_argument(format!(
            "robots: {robots} is outside 1..={max}"
        )));
    }
    let mut config = crate::world::EpisodeConfig::new(scenario, robots as usize, seed);
    config.randomization = self::randomization(randomization)?;
    let gap = min_robot_gap.unwrap_or(0.0);
    crate::world::params::check_min_robot_gap(gap)
        .map_err(|problem| Status::invalid_argument(format!("min_robot_gap: {problem}")))?;
    config.sim.min_robot_gap = gap;
    config.sim.force_limit = self::force_limit(force_limit)?;
    Ok(config)
}

/// A force-limit mode from the wire; unspecified = the default.
pub fn force_limit(value: i32) -> Result<ForceLimit, Status> {
    match pb::ForceLimit::try_from(value) {
        Ok(pb::ForceLimit::Unspecified) => Ok(ForceLimit::default()),
        Ok(pb::ForceLimit::BodyAxes) => Ok(ForceLimit::BodyAxes),
        Ok(pb::ForceLimit::Norm) => Ok(ForceLimit::Norm),
        Ok(pb::ForceLimit::Traction) => Ok(ForceLimit::Traction),
        Err(_) => Err(Status::invalid_argument(format!(
            "force_limit: {value} is not a ForceLimit (0 unspecified, 1 body axes, 2 norm, 3 traction)"
        ))),
    }
}

/// A force-limit mode on the wire.
pub fn force_limit_to_pb(limit: ForceLimit) -> pb::ForceLimit {
    match limit {
        ForceLimit::BodyAxes => pb::ForceLimit::BodyAxes,
        ForceLimit::Norm => pb::ForceLimit::Norm,
        ForceLimit::Traction => pb::ForceLimit::Traction,
    }
}

/// Randomization ranges on the wire (every range set).
pub fn randomization_to_pb(p: &RandomizationParams) -> pb::Randomization {
    let r = |r: Range| Some(pb::Range { lo: r.lo, hi: r.hi });
    pb::Randomization {
        kp_linear: r(p.kp_linear),
        kd_linear: r(p.kd_linear),
        kp_yaw: r(p.kp_yaw),
        kd_yaw: r(p.kd_yaw),
        friction: r(p.friction),
        load_mass: r(p.load_mass),
        cable_length: r(p.cable_length),
        obs_noise: r(p.obs_noise),
        feasible_force_margin: Some(p.feasible_force_margin),
    }
}

/// Randomization overrides applied to the defaults, then validated.
pub fn randomization(r: Option<&pb::Randomization>) -> Result<RandomizationParams, Status> {
    let mut p = RandomizationParams::default();
    if let Some(r) = r {
        let set = |target: &mut Range, v: &Option<pb::Range>| {
            if let Some(v) = v {
                *target = Range::new(v.lo, v.hi);
            }
        };
        set(&mut p.kp_linear, &r.kp_linear);
        set(&mut p.kd_linear, &r.kd_linear);
        set(&mut p.kp_yaw, &r.kp_yaw);
        set(&mut p.kd_yaw, &r.kd_yaw);
        set(&mut p.friction, &r.friction);
        set(&mut p.load_mass, &r.load_mass);
        set(&mut p.cable_length, &r.cable_length);
        set(&mut p.obs_noise, &r.obs_noise);
        if let Some(m) = r.feasible_force_margin {
            p.feasible_force_margin = m;
        }
    }
    p.validate()
        .map_err(|e| Status::invalid_argument(super::bounded(format!("randomization.{e}"))))?;
    Ok(p)
}
