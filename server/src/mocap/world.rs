//! [`MocapWorld`]: the bodies' poses are the latest from motion capture;
//! commands are published to the robots; contacts are computed from the
//! measured poses with the simulation's exact box geometry.

use std::sync::Arc;

use super::config::RealConfig;
use super::link::MocapLink;
use super::wire;
use crate::world::backend::{first_contact, World, WorldFault, WorldRobot};
use crate::world::events::EventError;
use crate::world::geometry::{Pose2, Rect, Vec2};
use crate::world::ids::RobotId;
use crate::world::map::{self, Attachment, MapInstance};
use crate::world::params::SimParams;
use crate::world::physics::TAUT_TOLERANCE;
use crate::world::randomize::{self, LoadDynamics, RobotDynamics, Stream};
use crate::world::scenario::Scenario;
use crate::world::{Episode, EpisodeConfig, EpisodeError};
use towline_core::contact::Contact;
use towline_core::twist::Twist;

/// One real robot.
#[derive(Clone, Copy, Debug)]
struct RealRobot {
    id: RobotId,
    /// Index in the config.
    k: usize,
    attachment: Attachment,
    dynamics: RobotDynamics,
    /// The command it tracks, published again every control period (a
    /// robot's own watchdog stops it when commands stop coming).
    command: Twist,
}

/// The real world of one episode.
pub struct MocapWorld {
    link: Arc<MocapLink>,
    config: Arc<RealConfig>,
    robots: Vec<RealRobot>,
    sim: SimParams,
    obstacles: Vec<Rect>,
    walls: Vec<Rect>,
    last_load: Pose2,
}

/// The episode configuration and static map of `config`: the scenario's
/// arena, obstacles and goal drawn from `seed` as in simulation, with the
/// configured cables and nominal dynamics. The server and the fake robots
/// both start from it.
pub fn static_map(
    config: &RealConfig,
) -> Result<(EpisodeConfig, MapInstance, Vec<RobotDynamics>, LoadDynamics), EpisodeError> {
    let scenario = Scenario::resolve(&config.scenario).map_err(|e| EpisodeError::InvalidConfig {
        field: "scenario".into(),
        problem: e.to_string(),
    })?;
    let mut ec = EpisodeConfig::new(scenario, config.robots.len(), config.seed);
    ec.sim = config.sim();
    ec.randomization = ec.randomization.nominal();
    let mut rng = randomize::rng_for(config.seed, Stream::Dynamics);
    let dynamics: Vec<RobotDynamics> = config
        .robots
        .iter()
        .map(|r| RobotDynamics {
            cable_length: r.cable_length,
            ..RobotDynamics::draw(&mut rng, &ec.randomization)
        })
        .collect();
    let load = LoadDynamics {
        friction: config.friction,
        load_mass: config.load_mass,
        obs_noise: 0.0,
    };
    let cables: Vec<f32> = dynamics.iter().map(|d| d.cable_length).collect();
    let mut map_rng = randomize::rng_for(config.seed, Stream::Map);
    let map = map::generate(&ec.scenario, &cables, &ec.sim, &mut map_rng)?;
    Ok((ec, map, dynamics, load))
}

/// A real-world episode on `link`: the world of [`world`] under the
/// episode's observations, reward, termination, metrics and events.
pub fn episode(link: Arc<MocapLink>, config: Arc<RealConfig>) -> Result<Episode, EpisodeError> {
    let (ec, map, world, load_dynamics) = world(link, config)?;
    Episode::with_world(ec, map, Box::new(world), load_dynamics)
}

/// The real world on `link`: the static map of `config`, the start measured
/// (every robot and the load must have been seen within the mocap timeout),
/// the load's path planned from where it is; with the episode
/// configuration, the map and the load's dynamics an episode needs.
pub fn world(
    link: Arc<MocapLink>,
    config: Arc<RealConfig>,
) -> Result<(EpisodeConfig, MapInstance, MocapWorld, LoadDynamics), EpisodeError> {
    let (ec, map, dynamics, load_dynamics) = static_map(&config)?;
    let timeout = config.limits.mocap_timeout_s;
    let fresh = |key: String| -> Result<Pose2, EpisodeError> {
        match link.pose(&key) {
            Some((p, age)) if age.as_secs_f32() <= timeout => Ok(p),
            Some((_, age)) => Err(EpisodeError::InvalidConfig {
                field: "mocap".into(),
                problem: format!("the last pose on {key} is {:.1} s old", age.as_secs_f32()),
            }),
            None => Err(EpisodeError::InvalidConfig {
                field: "mocap".into(),
                problem: format!("no pose on {key} yet"),
            }),
        }
    };
    let load = fresh(config.load_pose_key())?;
    let robots = (0..config.robots.len())
        .map(|k| fresh(config.robot_pose_key(k)))
        .collect::<Result<Vec<_>, _>>()?;
    let map = map::replan(&map, load, robots, &ec.sim)?;
    let world = MocapWorld {
        robots: map
            .attachments
            .iter()
            .zip(&dynamics)
            .enumerate()
            .map(|(k, (a, d))| RealRobot {
                id: RobotId(k as u32),
                k,
                attachment: *a,
                dynamics: *d,
                command: Twist::default(),
            })
            .collect(),
        sim: ec.sim.clone(),
        obstacles: map.obstacles.clone(),
        walls: map.walls.clone(),
        last_load: load,
        link,
        config,
    };
    Ok((ec, map, world, load_dynamics))
}

impl MocapWorld {
    fn publish(&self, k: usize, twist: Twist) {
        self.link.publish(self.config.cmd_key(k), wire::encode_twist(twist));
    }

    fn pose_of(&self, k: usize) -> Option<Pose2> {
        self.link.pose(&self.config.robot_pose_key(k)).map(|(p, _)| p)
    }

    /// Every tracked body whose pose is older than the timeout, first one.
    fn silent(&self) -> Option<WorldFault> {
        let timeout = self.config.limits.mocap_timeout_s;
        let keys = std::iter::once((self.config.load_body.clone(), self.config.load_pose_key()))
            .chain(
                self.robots
                    .iter()
                    .map(|r| (self.config.robots[r.k].body.clone(), self.config.robot_pose_key(r.k))),
            )
            .chain((0..self.config.obstacle_bodies.len()).map(|k| {
                (
                    self.config.obstacle_bodies[k].body.clone(),
                    self.config.obstacle_pose_key(k),
                )
            }));
        for (body, key) in keys {
            let age = self.link.pose(&key).map_or(f32::INFINITY, |(_, a)| a.as_secs_f32());
            if age > timeout {
                return Some(WorldFault::MocapLost {
                    body,
                    silent_s: age,
                    timeout_s: timeout,
                });
            }
        }
        None
    }
}

impl World for MocapWorld {
    fn robots(&self) -> Vec<WorldRobot> {
        self.robots
            .iter()
            .map(|r| WorldRobot {
                id: r.id,
                attachment: r.attachment,
                dynamics: r.dynamics,
            })
            .collect()
    }

    fn robot_pose(&self, id: RobotId) -> Option<Pose2> {
        let r = self.robots.iter().find(|r| r.id == id)?;
        self.pose_of(r.k)
    }

    fn load_pose(&self) -> Pose2 {
        self.link
            .pose(&self.config.load_pose_key())
            .map_or(self.last_load, |(p, _)| p)
    }

    fn cable_taut(&self, id: RobotId) -> bool {
        let Some(r) = self.robots.iter().find(|r| r.id == id) else {
            return false;
        };
        let Some(p) = self.pose_of(r.k) else { return false };
        let anchor = self.load_pose().transform_point(r.attachment.local);
        (p.position() - anchor).length() >= r.dynamics.cable_length - TAUT_TOLERANCE
    }

    fn set_commands(&mut self, commands: &[(RobotId, Twist)]) {
        for r in &mut self.robots {
            r.command = Twist::for_robot(commands, r.id);
        }
    }

    /// Publishes every robot's command (each control period, so a robot
    /// keeps tracking it until told otherwise), then computes the contacts
    /// of the measured poses.
    fn step(&mut self) -> Result<Option<Contact>, WorldFault> {
        for r in &self.robots {
            self.publish(r.k, r.command);
        }
        if let Some(fault) = self.silent() {
            return Err(fault);
        }
        self.last_load = self.load_pose();
        let (l, w) = (self.sim.robot_length, self.sim.robot_width);
        let robots: Vec<(RobotId, Rect)> = self
            .robots
            .iter()
            .filter_map(|r| Some((r.id, Rect::new(self.pose_of(r.k)?, l, w))))
            .collect();
        let s = self.sim.load_size;
        let load = Rect::new(self.last_load, s, s);
        // The static obstacles, plus the tracked ones where they are now.
        let tracked: Vec<Rect> = self
            .config
            .obstacle_bodies
            .iter()
            .enumerate()
            .filter_map(|(k, o)| {
                let (p, _) = self.link.pose(&self.config.obstacle_pose_key(k))?;
                Some(Rect::new(p, o.size[0], o.size[1]))
            })
            .collect();
        let obstacles: std::borrow::Cow<[Rect]> = if tracked.is_empty() {
            std::borrow::Cow::Borrowed(&self.obstacles)
        } else {
            std::borrow::Cow::Owned([self.obstacles.as_slice(), &tracked].concat())
        };
        Ok(first_contact(
            &robots,
            &load,
            &obstacles,
            &self.walls,
            self.sim.min_robot_gap,
        ))
    }

    fn halt(&mut self) {
        for r in &mut self.robots {
            r.command = Twist::default();
        }
        for k in 0..self.config.robots.len() {
            self.publish(k, Twist::default());
        }
    }

    fn friction(&self) -> f32 {
        self.config.friction
    }

    fn load_mass(&self) -> f32 {
        self.config.load_mass
    }

    fn push(&mut self, _: RobotId, _: Vec2, _: f32) -> Result<(), EventError> {
        Err(EventError::NotInThisWorld("push"))
    }

    fn add_load_mass(&mut self, _: f32) -> Result<(), EventError> {
        Err(EventError::NotInThisWorld("add_load_mass"))
    }

    fn remove_robot(&mut self, id: RobotId) -> Result<(), EventError> {
        let k = self
            .robots
            .iter()
            .position(|r| r.id == id)
            .ok_or(EventError::UnknownRobot(id))?;
        let r = self.robots.remove(k);
        self.publish(r.k, Twist::default());
        Ok(())
    }

    fn add_robot(&mut self, _: Pose2, _: Attachment, _: RobotDynamics) -> Result<RobotId, EventError> {
        Err(EventError::NotInThisWorld("add_robot"))
    }
}
