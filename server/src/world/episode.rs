//! One simulated episode: a map, its physics, the planner's path, reward,
//! termination, metrics, events and every robot's observation.
//!
//! ```
//! use towline_server::world::{Command, EpisodeConfig, Episode, scenario::Scenario};
//! let config = EpisodeConfig::new(Scenario::named("narrow-gap").unwrap(), 4, 7);
//! let mut episode = Episode::new(config).unwrap();
//! assert_eq!(episode.observations().len(), 4);
//! let outcome = episode.step(&[]).unwrap(); // no commands: every robot holds still
//! assert!(outcome.end.is_none());
//! assert!((episode.time() - 0.1).abs() < 1e-6);
//! ```

use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use super::backend::{World, WorldFault};
use super::events::{Event, EventError, EventOutcome};
use super::geometry::{Pose2, Rect, Vec2};
use super::ids::RobotId;
use super::map::{self, Attachment, MapError, MapInstance};
use super::metrics::{EpisodeMetrics, MetricsAccumulator};
use super::observe::{self, Observation, Scene, GRID_CELLS, GRID_CHANNELS, VECTOR_DIM};
use super::params::{RandomizationParams, SimParams};
use super::physics::Physics;
use super::randomize::{self, LoadDynamics, RobotDynamics, Stream, WorldRng};
use super::reward;
pub use super::reward::EndCause;
use super::scenario::{Scenario, MAX_TEAM};
use towline_core::twist::Twist;

/// Everything that determines an episode (with the commands sent to it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeConfig {
    /// The scenario.
    pub scenario: Scenario,
    /// Team size at the start (1..=12, at most the scenario's `max_robots`).
    pub robots: usize,
    /// Seed of every random draw of the episode.
    pub seed: u64,
    /// Fixed simulation constants.
    pub sim: SimParams,
    /// Domain-randomization ranges.
    pub randomization: RandomizationParams,
}

impl EpisodeConfig {
    /// A configuration with default simulation constants and randomization.
    pub fn new(scenario: Scenario, robots: usize, seed: u64) -> Self {
        Self {
            scenario,
            robots,
            seed,
            sim: SimParams::default(),
            randomization: RandomizationParams::default(),
        }
    }
}

/// A velocity command for one robot, in its own frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Command {
    /// The robot.
    pub robot: RobotId,
    /// Desired velocity.
    pub twist: Twist,
}

/// What one control step gave.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepOutcome {
    /// The team reward r = α·r_ex + r_in.
    pub reward: f32,
    /// Why the episode ended at this step, if it did.
    pub end: Option<EndCause>,
    /// Episode time after the step (s).
    pub time: f32,
}

impl StepOutcome {
    /// Ended by goal or collision (a terminal state for the value function).
    pub fn terminated(&self) -> bool {
        matches!(
            self.end,
            Some(EndCause::Goal | EndCause::Collision { .. } | EndCause::Aborted)
        )
    }

    /// Ended by the time limit (bootstrap the value).
    pub fn truncated(&self) -> bool {
        matches!(self.end, Some(EndCause::Timeout))
    }
}

/// An episode could not be created or stepped.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum EpisodeError {
    /// A configuration field is out of range.
    #[error("{field}: {problem}")]
    InvalidConfig {
        /// The field.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// No feasible start state.
    #[error(transparent)]
    Map(#[from] MapError),
    /// A command field is not a finite number.
    #[error("{field}: {problem}")]
    InvalidCommand {
        /// The field, e.g. `commands[2].forward`.
        field: String,
        /// What is wrong.
        problem: String,
    },
    /// A command names a robot that is not in the episode.
    #[error("commands[{index}].robot: {robot} is not in this episode")]
    UnknownRobot {
        /// Index of the command.
        index: usize,
        /// The robot named.
        robot: RobotId,
    },
    /// The episode has already ended.
    #[error("episode has ended ({0})")]
    Ended(&'static str),
}

/// The state of one robot for viewers and recorders.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RobotState {
    /// Its id.
    pub id: RobotId,
    /// Pose (world).
    pub pose: Pose2,
    /// Its cable's attachment point (world).
    pub attachment: Vec2,
    /// Whether its cable is taut.
    pub taut: bool,
}

/// The whole state at one instant, for pictures, viewers and replays.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Snapshot {
    /// Episode time (s).
    pub time: f32,
    /// The load's pose.
    pub load: Pose2,
    /// Every robot.
    pub robots: Vec<RobotState>,
    /// The current local goal.
    pub local_goal: Vec2,
}

/// Checks a command: non-finite values are rejected naming the field; finite
/// values beyond the robot's limits are clipped to them (a real robot's
/// controller saturates the same way).
pub fn checked_twist(t: Twist, sim: &SimParams, index: usize) -> Result<Twist, EpisodeError> {
    for (name, v) in [("forward", t.forward), ("lateral", t.lateral), ("yaw_rate", t.yaw_rate)] {
        if !v.is_finite() {
            return Err(EpisodeError::InvalidCommand {
                field: format!("commands[{index}].{name}"),
                problem: format!("{v} is not a finite number"),
            });
        }
    }
    Ok(Twist {
        forward: t.forward.clamp(-sim.max_backward_speed, sim.max_forward_speed),
        lateral: t.lateral.clamp(-sim.max_lateral_speed, sim.max_lateral_speed),
        yaw_rate: t.yaw_rate.clamp(-sim.max_yaw_rate, sim.max_yaw_rate),
    })
}

/// One simulated episode.
pub struct Episode {
    config: EpisodeConfig,
    map: MapInstance,
    world: Box<dyn World>,
    load_dynamics: LoadDynamics,
    noise_rng: WorldRng,
    event_rng: WorldRng,
    time: f32,
    time_limit: f32,
    path_s: f32,
    local_goal: Vec2,
    metrics: MetricsAccumulator,
    end: Option<EndCause>,
    fault: Option<WorldFault>,
    observations: Vec<Observation>,
    // Workspace only: rebuilt every step, not part of the episode's record.
    scene_robots: Vec<(RobotId, Pose2, Vec2)>,
    fixed: Vec<Rect>,
    stage_times: StageTimes,
}

/// Wall time spent in each stage of [`Episode::step`] so far (for benchmarks).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StageTimes {
    /// Physics substeps.
    pub physics: Duration,
    /// Building every robot's observation.
    pub observe: Duration,
}

/// The simulated world of a config, before it becomes an episode (see
/// [`Episode::simulation`]).
pub struct Simulation {
    /// The map: obstacles, walls, start, goal and the load's path.
    pub map: MapInstance,
    /// The physics, with every body placed.
    pub physics: Physics,
    /// The load's drawn dynamics.
    pub load_dynamics: LoadDynamics,
}

impl Episode {
    /// Draws the episode's start and dynamics from its seed and builds it.
    pub fn new(config: EpisodeConfig) -> Result<Self, EpisodeError> {
        let Simulation {
            map,
            physics,
            load_dynamics,
        } = Self::simulation(&config)?;
        Self::with_world(config, map, Box::new(physics), load_dynamics)
    }

    /// Validates `config` and draws its map, dynamics and physics from its
    /// seed, exactly as [`Episode::new`] does: the parts to wrap when a
    /// custom [`World`] decorates the simulation (sensor faults, say).
    pub fn simulation(config: &EpisodeConfig) -> Result<Simulation, EpisodeError> {
        if config.robots == 0 || config.robots > MAX_TEAM as usize {
            return Err(EpisodeError::InvalidConfig {
                field: "robots".into(),
                problem: format!("{} is outside 1..={MAX_TEAM}", config.robots),
            });
        }
        config
            .randomization
            .validate()
            .map_err(|problem| EpisodeError::InvalidConfig {
                field: "randomization".into(),
                problem,
            })?;
        // A config can come from anywhere (a replay header, a client): the
        // scenario and the physics are checked here too, not only on parse.
        let invalid = |(field, problem): (String, String)| EpisodeError::InvalidConfig { field, problem };
        config
            .scenario
            .validate()
            .map_err(|(f, p)| invalid((format!("scenario.{f}"), p)))?;
        config.sim.validate().map_err(invalid)?;
        if let (Some(load), Some(goal)) = (config.scenario.load, config.scenario.goal) {
            let d = Vec2::new(goal.x - load.x, goal.y - load.y).length();
            if d < config.sim.goal_threshold {
                return Err(invalid((
                    "scenario.goal".into(),
                    format!(
                        "({}, {}) is {d:.2} m from the load's start, within the {} m success radius: the episode would end at once",
                        goal.x, goal.y, config.sim.goal_threshold
                    ),
                )));
            }
        }
        if config.scenario.goal.is_none() && config.scenario.min_goal_distance < config.sim.goal_threshold {
            return Err(invalid((
                "scenario.min_goal_distance".into(),
                format!(
                    "{} m is within the {} m success radius: a goal drawn that close would end the episode at once",
                    config.scenario.min_goal_distance, config.sim.goal_threshold
                ),
            )));
        }
        let mut dyn_rng = randomize::rng_for(config.seed, Stream::Dynamics);
        let robots: Vec<RobotDynamics> = (0..config.robots)
            .map(|_| RobotDynamics::draw(&mut dyn_rng, &config.randomization))
            .collect();
        let load_dynamics = LoadDynamics::draw(
            &mut dyn_rng,
            &config.randomization,
            config.robots,
            config.sim.robot_max_force,
            config.sim.gravity,
        );
        let cables: Vec<f32> = robots.iter().map(|r| r.cable_length).collect();
        let mut map_rng = randomize::rng_for(config.seed, Stream::Map);
        let map = map::generate(&config.scenario, &cables, &config.sim, &mut map_rng)?;
        let physics = Physics::new(&map, &robots, load_dynamics, &config.sim);
        Ok(Simulation {
            map,
            physics,
            load_dynamics,
        })
    }

    /// An episode of `map` whose bodies live in `world` (the real world, or
    /// any other [`World`]): the same observations, reward, termination,
    /// metrics and events as in simulation. The map gives the obstacles,
    /// walls, goal and the load's planned path.
    pub fn with_world(
        config: EpisodeConfig,
        map: MapInstance,
        world: Box<dyn World>,
        load_dynamics: LoadDynamics,
    ) -> Result<Self, EpisodeError> {
        let d = (map.goal - map.load.position()).length();
        let time_limit = config.sim.timeout(d);
        let local_goal = map.path.local_goal(0.0, config.sim.lookahead);
        let fixed = map.fixed_shapes().copied().collect();
        let mut episode = Self {
            noise_rng: randomize::rng_for(config.seed, Stream::Noise),
            event_rng: randomize::rng_for(config.seed, Stream::Events),
            config,
            map,
            world,
            load_dynamics,
            time: 0.0,
            time_limit,
            path_s: 0.0,
            local_goal,
            metrics: MetricsAccumulator::default(),
            end: None,
            fault: None,
            observations: Vec::new(),
            scene_robots: Vec::new(),
            fixed,
            stage_times: StageTimes::default(),
        };
        episode.observe();
        Ok(episode)
    }

    /// Advances one control period with `commands` (robots not named get a
    /// zero command): physics, then reward and termination, metrics, the local
    /// goal and every observation. Invalid commands change nothing.
    pub fn step(&mut self, commands: &[Command]) -> Result<StepOutcome, EpisodeError> {
        if let Some(end) = self.end {
            return Err(EpisodeError::Ended(end.name()));
        }
        // 1. Check and clip commands.
        let mut twists = Vec::with_capacity(commands.len());
        let ids = self.robot_ids();
        for (index, c) in commands.iter().enumerate() {
            if !ids.contains(&c.robot) {
                return Err(EpisodeError::UnknownRobot { index, robot: c.robot });
            }
            twists.push((c.robot, checked_twist(c.twist, &self.config.sim, index)?));
        }
        // 2. Physics for one control period.
        let load_before = self.world.load_pose().position();
        self.world.set_commands(&twists);
        let started = Instant::now();
        let stepped = self.world.step();
        self.stage_times.physics += started.elapsed();
        self.time += self.config.sim.control_dt;
        let contact = match stepped {
            Ok(contact) => contact,
            Err(fault) => {
                // The world cannot be trusted: stop every robot, end here.
                self.world.halt();
                self.fault = Some(fault);
                self.end = Some(EndCause::MocapLost);
                self.observe();
                return Ok(StepOutcome {
                    reward: 0.0,
                    end: self.end,
                    time: self.time,
                });
            }
        };
        let load_after = self.world.load_pose().position();
        // 3. Reward and termination.
        let transition = reward::Transition {
            local_goal: self.local_goal,
            load_before,
            load_after,
            contact,
            elapsed: self.time,
        };
        let (reward, end) = reward::evaluate(&self.config.sim, self.map.goal, self.time_limit, &transition);
        self.end = end;
        if end.is_some() {
            self.world.halt();
        }
        // 4. Metrics.
        let poses: Vec<Pose2> = self.world.robot_poses().into_iter().map(|(_, p)| p).collect();
        self.metrics
            .record(self.config.sim.control_dt, (load_after - load_before).length(), &poses);
        // 5. Local goal along the planned path.
        self.path_s = self.map.path.project(load_after, self.path_s);
        self.local_goal = self.map.path.local_goal(self.path_s, self.config.sim.lookahead);
        // 6. Observations.
        let started = Instant::now();
        self.observe();
        self.stage_times.observe += started.elapsed();
        Ok(StepOutcome {
            reward,
            end,
            time: self.time,
        })
    }

    fn observe(&mut self) {
        let load = self.world.load_pose();
        self.scene_robots.clear();
        for r in self.world.robots() {
            if let Some(pose) = self.world.robot_pose(r.id) {
                self.scene_robots.push((r.id, pose, self.world.attachment_point(&r)));
            }
        }
        let sim = &self.config.sim;
        let scene = Scene {
            robots: &self.scene_robots,
            load,
            load_size: sim.load_size,
            robot_size: (sim.robot_length, sim.robot_width),
            fixed: &self.fixed,
            local_goal: self.local_goal,
        };
        self.observations
            .resize_with(self.scene_robots.len(), || Observation::new(RobotId(0)));
        for (k, out) in self.observations.iter_mut().enumerate() {
            observe::observe(&scene, k, self.load_dynamics.obs_noise, &mut self.noise_rng, out);
        }
    }

    /// An independent copy of the episode (its world, clock, random streams,
    /// metrics and observations) that steps exactly as this one would under
    /// the same commands: the model a planner rolls out on. `None` when the
    /// world cannot be copied (the real world).
    pub fn try_clone(&self) -> Option<Episode> {
        Some(Episode {
            config: self.config.clone(),
            map: self.map.clone(),
            world: self.world.try_clone()?,
            load_dynamics: self.load_dynamics,
            noise_rng: self.noise_rng.clone(),
            event_rng: self.event_rng.clone(),
            time: self.time,
            time_limit: self.time_limit,
            path_s: self.path_s,
            local_goal: self.local_goal,
            metrics: self.metrics.clone(),
            end: self.end,
            fault: self.fault.clone(),
            observations: self.observations.clone(),
            scene_robots: Vec::new(),
            fixed: self.fixed.clone(),
            stage_times: StageTimes::default(),
        })
    }

    /// Applies a runtime event. Errors leave the episode unchanged.
    pub fn apply(&mut self, event: Event) -> Result<EventOutcome, EventError> {
        if self.end.is_some() {
            return Err(EventError::Ended);
        }
        event.validate()?;
        let outcome = match event {
            Event::Push {
                robot,
                dx,
                dy,
                duration,
            } => {
                self.world.push(robot, Vec2::new(dx, dy), duration)?;
                EventOutcome::Applied
            }
            Event::AddLoadMass { kg } => {
                self.world.add_load_mass(kg)?;
                EventOutcome::Applied
            }
            Event::RemoveRobot { robot } => {
                self.world.remove_robot(robot)?;
                if self.world.robots().is_empty() {
                    self.end = Some(EndCause::Aborted);
                    self.world.halt();
                }
                EventOutcome::Applied
            }
            Event::AddRobot => EventOutcome::RobotAdded(self.add_robot()?),
        };
        self.observe();
        Ok(outcome)
    }

    fn add_robot(&mut self) -> Result<RobotId, EventError> {
        if self.world.robots().len() >= MAX_TEAM as usize {
            return Err(EventError::TeamFull);
        }
        let sim = &self.config.sim;
        let attachments: Vec<Attachment> = self.world.robots().iter().map(|r| r.attachment).collect();
        let attachment = free_attachment(&attachments, sim.load_size);
        let dynamics = RobotDynamics::draw(&mut self.event_rng, &self.config.randomization);
        let placed: Vec<Rect> = self
            .world
            .robot_poses()
            .into_iter()
            .map(|(_, p)| Rect::new(p, sim.robot_length, sim.robot_width))
            .collect();
        let body = map::place_robot(
            self.world.load_pose(),
            &attachment,
            0.0,
            1.0,
            dynamics.cable_length,
            &self.map.obstacles,
            &self.map.walls,
            &placed,
            sim,
            &mut self.event_rng,
        )
        .ok_or(EventError::NoRoom)?;
        self.world.add_robot(body.pose, attachment, dynamics)
    }

    /// Every robot's latest observation, in robot-id order.
    pub fn observations(&self) -> &[Observation] {
        &self.observations
    }

    /// The privileged part of the critic's state:
    /// `[friction, load_mass, obs_noise, t / T_max]` then per robot
    /// `[kp_linear, kd_linear, kp_yaw, kd_yaw, cable_length]`.
    pub fn privileged(&self) -> Vec<f32> {
        let mut v = vec![
            self.world.friction(),
            self.world.load_mass(),
            self.load_dynamics.obs_noise,
            self.time / self.time_limit,
        ];
        for r in self.world.robots() {
            let d = r.dynamics;
            v.extend_from_slice(&[d.kp_linear, d.kd_linear, d.kp_yaw, d.kd_yaw, d.cable_length]);
        }
        v
    }

    /// The critic's global state: every robot's vector state then the
    /// privileged values, and every robot's grids stacked on channels.
    pub fn global_state(&self) -> GlobalState {
        let mut vector = Vec::with_capacity(self.observations.len() * VECTOR_DIM + 4 + 5 * self.observations.len());
        let mut grids = Vec::with_capacity(self.observations.len() * GRID_CHANNELS * GRID_CELLS);
        for o in &self.observations {
            vector.extend_from_slice(&o.vector);
            grids.extend_from_slice(&o.grids);
        }
        vector.extend(self.privileged());
        GlobalState { vector, grids }
    }

    /// The current state for viewers and recorders.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            time: self.time,
            load: self.world.load_pose(),
            robots: self
                .world
                .robots()
                .iter()
                .filter_map(|r| {
                    Some(RobotState {
                        id: r.id,
                        pose: self.world.robot_pose(r.id)?,
                        attachment: self.world.attachment_point(r),
                        taut: self.world.cable_taut(r.id),
                    })
                })
                .collect(),
            local_goal: self.local_goal,
        }
    }

    /// Time spent per step stage so far.
    pub fn stage_times(&self) -> StageTimes {
        self.stage_times
    }

    /// The metrics so far (final once the episode has ended).
    pub fn metrics(&self) -> EpisodeMetrics {
        self.metrics.metrics(self.end)
    }

    /// The map, start state and planned path.
    pub fn map(&self) -> &MapInstance {
        &self.map
    }

    /// The configuration.
    pub fn config(&self) -> &EpisodeConfig {
        &self.config
    }

    /// The world (read-only): the physics in simulation.
    pub fn world(&self) -> &dyn World {
        self.world.as_ref()
    }

    /// Episode time (s).
    pub fn time(&self) -> f32 {
        self.time
    }

    /// Whole control steps from now to T_max (0 at or past it).
    pub fn steps_left(&self) -> u64 {
        ((self.time_limit - self.time) / self.config.sim.control_dt)
            .round()
            .max(0.0) as u64
    }

    /// T_max (s).
    pub fn time_limit(&self) -> f32 {
        self.time_limit
    }

    /// The current local goal.
    pub fn local_goal(&self) -> Vec2 {
        self.local_goal
    }

    /// Why the episode ended, if it has.
    pub fn end(&self) -> Option<EndCause> {
        self.end
    }

    /// The world's fault that ended the episode, if one did.
    pub fn fault(&self) -> Option<&WorldFault> {
        self.fault.as_ref()
    }

    /// Stops every robot (operator stop, close): the world is told at once.
    pub fn halt(&mut self) {
        self.world.halt();
    }

    /// Ids of the robots now in the episode.
    pub fn robot_ids(&self) -> Vec<RobotId> {
        self.world.robots().iter().map(|r| r.id).collect()
    }
}

/// The critic's input for one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct GlobalState {
    /// All vector states, then the privileged values.
    pub vector: Vec<f32>,
    /// All grids, `[robot][channel][row][col]` = channels stacked.
    pub grids: Vec<u8>,
}

/// An attachment point for a robot joining a team with `existing` cables: the
/// edge with the fewest cables, at the middle of its widest free stretch.
fn free_attachment(existing: &[Attachment], load_size: f32) -> Attachment {
    let edge_of = |a: &Attachment| ((a.edge_angle / std::f32::consts::FRAC_PI_2).round() as i32).rem_euclid(4) as usize;
    let mut counts = [0usize; 4];
    for a in existing {
        counts[edge_of(a)] += 1;
    }
    let edge = (0..4).min_by_key(|&e| (counts[e], e)).unwrap_or(0);
    let edge_angle = edge as f32 * std::f32::consts::FRAC_PI_2;
    // Positions along the edge (its local y before rotation), with the corners.
    let half = 0.5 * load_size;
    let mut along: Vec<f32> = existing
        .iter()
        .filter(|a| edge_of(a) == edge)
        .map(|a| super::geometry::rotate(a.local, -edge_angle).y)
        .collect();
    along.push(-half);
    along.push(half);
    along.sort_by(f32::total_cmp);
    let (mut best, mut mid) = (f32::MIN, 0.0);
    for w in along.windows(2) {
        if w[1] - w[0] > best {
            best = w[1] - w[0];
            mid = 0.5 * (w[0] + w[1]);
        }
    }
    Attachment {
        local: super::geometry::rotate(Vec2::new(half, mid), edge_angle),
        edge_angle,
    }
}
