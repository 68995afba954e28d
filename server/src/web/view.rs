//! What the web viewer draws, as JSON: a [`Scene`] (what stays put during
//! an episode) and [`ViewFrame`]s (what moves, one per tick), built from
//! the same map and snapshots that `towline render` draws.

use serde::Serialize;

use crate::host::hosted::{Frame, HostEnd};
use crate::host::replay::Replay;
use crate::world::episode::Snapshot;
use crate::world::geometry::{Pose2, Rect, Vec2};
use crate::world::map::MapInstance;
use crate::world::metrics::{EpisodeMetrics, MetricsAccumulator};
use crate::world::observe::{Observation, GRID_CELLS, GRID_CHANNELS, GRID_RESOLUTION, GRID_SIZE};
use crate::world::params::SimParams;
use crate::world::{EndCause, Episode, EpisodeError};

/// The fixed part of an episode's picture.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Scene {
    /// Arena extent along x (m).
    pub width: f32,
    /// Arena extent along y (m).
    pub height: f32,
    /// Boundary walls and obstacles.
    pub fixed: Vec<Rect>,
    /// The load's goal (m, world).
    pub goal: Vec2,
    /// Success radius around the goal (m).
    pub goal_threshold: f32,
    /// The load's A* path, start to goal.
    pub path: Vec<Vec2>,
    /// The load's side (m).
    pub load_size: f32,
    /// A robot's body length (m).
    pub robot_length: f32,
    /// A robot's body width (m).
    pub robot_width: f32,
}

impl Scene {
    /// The scene of `map` with the bodies' sizes from `sim`.
    pub fn new(map: &MapInstance, sim: &SimParams) -> Self {
        Self {
            width: map.arena.width,
            height: map.arena.height,
            fixed: map.fixed_shapes().copied().collect(),
            goal: map.goal,
            goal_threshold: sim.goal_threshold,
            path: map.path.points.clone(),
            load_size: sim.load_size,
            robot_length: sim.robot_length,
            robot_width: sim.robot_width,
        }
    }
}

/// One robot in a frame.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ViewRobot {
    /// Robot id.
    pub id: u32,
    /// Pose (world).
    pub pose: Pose2,
    /// Its cable's point on the load (world).
    pub attachment: Vec2,
    /// Whether its cable is stretched to its length.
    pub taut: bool,
    /// The command applied this tick: forward, lateral (m/s), yaw rate (rad/s).
    pub command: [f32; 3],
    /// Whether its seat stream is connected (always true in a batch or replay).
    pub connected: bool,
}

/// The moving part of an episode's picture after one tick.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ViewFrame {
    /// Tick (0 = start).
    pub tick: u64,
    /// Episode time (s).
    pub time: f32,
    /// The load's pose.
    pub load: Pose2,
    /// Every robot.
    pub robots: Vec<ViewRobot>,
    /// The local goal the robots steer the load to.
    pub local_goal: Vec2,
    /// Team reward of the tick.
    pub reward: f32,
    /// Why the episode ended (`goal`, `timeout`, `collision: robot-obstacle`,
    /// `closed`, …), on the final frame only.
    pub end: Option<String>,
    /// Metrics so far.
    pub metrics: EpisodeMetrics,
}

/// A world end cause as the viewer prints it.
pub fn end_text(end: &EndCause) -> String {
    match end {
        EndCause::Collision { contact } => format!("collision: {}", contact.kind()),
        other => other.name().to_string(),
    }
}

/// A hosted end as the viewer prints it.
pub fn host_end_text(end: &HostEnd) -> String {
    match end {
        HostEnd::Episode(e) => end_text(e),
        HostEnd::Closed => "closed".into(),
        HostEnd::RobotRemoved => "robot removed".into(),
        HostEnd::Failed(why) => format!("failed: {why}"),
    }
}

impl ViewFrame {
    /// A frame of `state` at `tick`; robots not in `commands` show a zero
    /// command, robots in `connected` (all when `None`) as connected.
    fn of(
        tick: u64,
        state: &Snapshot,
        commands: &[crate::world::Command],
        connected: Option<&[crate::world::RobotId]>,
        reward: f32,
        end: Option<String>,
        metrics: EpisodeMetrics,
    ) -> Self {
        let robots = state
            .robots
            .iter()
            .map(|r| {
                let command = commands
                    .iter()
                    .find(|c| c.robot == r.id)
                    .map_or([0.0; 3], |c| [c.twist.forward, c.twist.lateral, c.twist.yaw_rate]);
                ViewRobot {
                    id: r.id.0,
                    pose: r.pose,
                    attachment: r.attachment,
                    taut: r.taut,
                    command,
                    connected: connected.is_none_or(|c| c.contains(&r.id)),
                }
            })
            .collect();
        Self {
            tick,
            time: state.time,
            load: state.load,
            robots,
            local_goal: state.local_goal,
            reward,
            end,
            metrics,
        }
    }

    /// The frame a hosted episode broadcast.
    pub fn from_frame(f: &Frame) -> Self {
        Self::of(
            f.tick,
            &f.state,
            &f.commands,
            Some(&f.connected),
            f.reward,
            f.end.as_ref().map(host_end_text),
            f.metrics.clone(),
        )
    }

    /// The current state of an episode stepped outside a host (a training
    /// batch's episode).
    pub fn from_episode(e: &Episode) -> Self {
        let metrics = e.metrics();
        Self::of(
            metrics.steps,
            &e.snapshot(),
            &[],
            None,
            0.0,
            e.end().as_ref().map(end_text),
            metrics,
        )
    }
}

/// A robot's three ego grids as the viewer draws them (the paper's Fig. 6).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ViewGrids {
    /// Whose grids.
    pub robot: u32,
    /// Cells per side.
    pub size: usize,
    /// Metres per cell.
    pub resolution: f32,
    /// Channel names, in order.
    pub channels: [&'static str; GRID_CHANNELS],
    /// Per channel, its cells row by row (row 0 ahead, column 0 left) as
    /// `0`/`1` characters.
    pub cells: Vec<String>,
}

impl ViewGrids {
    /// The grids of `o`.
    pub fn new(o: &Observation) -> Self {
        Self {
            robot: o.robot.0,
            size: GRID_SIZE,
            resolution: GRID_RESOLUTION,
            channels: ["load", "obstacles", "teammates"],
            cells: o
                .grids
                .chunks(GRID_CELLS)
                .map(|c| c.iter().map(|&v| if v != 0 { '1' } else { '0' }).collect())
                .collect(),
        }
    }
}

/// A whole recorded episode for the viewer's replay mode.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ViewReplay {
    /// The recorded episode's id.
    pub episode: String,
    /// Its scenario.
    pub scenario: String,
    /// Its scene (the map rebuilt from the header's configuration).
    pub scene: Scene,
    /// The start, then one frame per recorded tick.
    pub frames: Vec<ViewFrame>,
}

impl ViewReplay {
    /// The viewer's form of `replay`: its map rebuilt from the header (the
    /// episode is created, not stepped).
    pub fn new(replay: &Replay) -> Result<Self, EpisodeError> {
        let config = &replay.header.config;
        let episode = Episode::new(config.clone())?;
        let scene = Scene::new(episode.map(), &config.sim);
        let mut frames = vec![ViewFrame::of(
            0,
            &replay.header.start,
            &[],
            None,
            0.0,
            None,
            episode.metrics(),
        )];
        let dt = replay.header.control_dt;
        let mut metrics = MetricsAccumulator::default();
        let mut last = replay.header.start.load.position();
        for t in &replay.ticks {
            let here = t.state.load.position();
            let poses: Vec<Pose2> = t.state.robots.iter().map(|r| r.pose).collect();
            metrics.record(dt, (here - last).length(), &poses);
            last = here;
            // The replay names its end cause only (no bodies): a goal is the
            // one the metrics need.
            let end = (t.end.as_deref() == Some("goal")).then_some(EndCause::Goal);
            frames.push(ViewFrame::of(
                t.tick,
                &t.state,
                &t.commands,
                None,
                t.reward,
                t.end.clone(),
                metrics.metrics(end),
            ));
        }
        Ok(Self {
            episode: replay.header.episode.clone(),
            scenario: config.scenario.name.clone(),
            scene,
            frames,
        })
    }
}
