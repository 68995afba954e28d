//! One hosted episode: the simulated episode, its seats and the clock task
//! that ticks it.
//!
//! * Start: the clock starts once every seat has connected once (or the
//!   episode is closed), so agents that start a little late miss nothing.
//! * Lockstep: after each tick the server publishes every seat's
//!   observation, then waits until every *connected* seat has answered that
//!   tick, or the lockstep deadline passes; late or disconnected seats get a
//!   zero command. A seat that disconnects no longer holds the clock.
//! * Real-time: ticks on the wall clock at the control rate and never waits;
//!   each robot gets its latest command if it is younger than the watchdog,
//!   else zero (the robot stops).
//!
//! A panic inside the episode's step is caught: that episode ends with
//! cause `failed`, and nothing else is touched.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use tokio::sync::{broadcast, watch, Notify};
use tokio::time::Instant;

use super::credentials::new_token;
use super::replay::{Header, Recorder, TickRecord};
use super::{EpisodeId, HostError};
use crate::world::episode::{checked_twist, Snapshot};
use crate::world::events::{Event, EventOutcome};
use crate::world::metrics::EpisodeMetrics;
use crate::world::observe::Observation;
use crate::world::{Command, EndCause, Episode, RobotId};
use towline_core::twist::Twist;

/// How a hosted episode advances.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ClockMode {
    /// Wait for every connected seat (up to a deadline) each tick.
    Lockstep,
    /// Tick on the wall clock; never wait.
    RealTime,
}

/// Hosting options of one episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeOptions {
    /// The clock.
    pub clock: ClockMode,
    /// Wall-clock control period in real-time mode (default 0.1 s). The
    /// simulated step is always the world's control period.
    pub control_period: Duration,
    /// Commands older than this are replaced by zero (default 0.3 s).
    pub watchdog: Duration,
    /// Longest lockstep wait for the seats (default 2 s).
    pub lockstep_deadline: Duration,
    /// Where to write the replay, if anywhere.
    pub record: Option<PathBuf>,
}

impl Default for EpisodeOptions {
    fn default() -> Self {
        Self {
            clock: ClockMode::Lockstep,
            control_period: Duration::from_millis(100),
            watchdog: Duration::from_millis(300),
            lockstep_deadline: Duration::from_secs(2),
            record: None,
        }
    }
}

/// Why a hosted episode (or one seat of it) ended.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HostEnd {
    /// The world ended it (goal, timeout, collision, aborted).
    Episode(EndCause),
    /// Closed by the operator or a shutdown.
    Closed,
    /// This seat's robot was removed (seat streams only).
    RobotRemoved,
    /// An internal error stopped this episode.
    Failed(String),
}

/// What a seat's stream carries.
#[derive(Clone, Debug, PartialEq)]
pub enum SeatUpdate {
    /// The robot's observation for `tick`.
    Observation {
        /// Tick the observation belongs to.
        tick: u64,
        /// Episode time (s).
        time: f32,
        /// The observation.
        observation: Arc<Observation>,
    },
    /// The stream is over. The seat sends `final_observation` (its
    /// robot's observation of the tick that ended the episode) first when
    /// it has not sent it yet, so every seat gets that tick's observation,
    /// then the end, whatever the timing.
    End {
        /// Why.
        end: HostEnd,
        /// `SeatUpdate::Observation` of the final tick, if the end came from
        /// a step.
        final_observation: Option<Box<SeatUpdate>>,
    },
}

/// The global state after one tick.
#[derive(Clone, Debug, PartialEq)]
pub struct Frame {
    /// Tick number (0 = start).
    pub tick: u64,
    /// The state.
    pub state: Snapshot,
    /// Commands applied in the tick.
    pub commands: Vec<Command>,
    /// Robots whose seat was connected.
    pub connected: Vec<RobotId>,
    /// Team reward of the tick.
    pub reward: f32,
    /// Set on the final frame.
    pub end: Option<HostEnd>,
    /// Metrics so far.
    pub metrics: EpisodeMetrics,
    /// Events applied since the previous frame.
    pub events: Vec<Event>,
    /// The critic's privileged values after the tick (`Episode::privileged`).
    pub privileged: Vec<f32>,
}

/// A read-only summary of a hosted episode.
#[derive(Clone, Debug, PartialEq)]
pub struct EpisodeInfo {
    /// Its id.
    pub id: EpisodeId,
    /// Scenario name.
    pub scenario: String,
    /// Its clock.
    pub clock: ClockMode,
    /// Ticks so far.
    pub tick: u64,
    /// Episode time (s).
    pub time: f32,
    /// Robots in the episode.
    pub robots: Vec<RobotId>,
    /// Robots whose seat is connected.
    pub connected: Vec<RobotId>,
    /// Set once ended.
    pub end: Option<HostEnd>,
    /// Metrics so far.
    pub metrics: EpisodeMetrics,
}

struct LastCommand {
    twist: Twist,
    at: Instant,
    tick: u64,
}

struct Seat {
    robot: RobotId,
    token: String,
    connected: bool,
    ever_connected: bool,
    updates: watch::Sender<Option<SeatUpdate>>,
    last: Option<LastCommand>,
}

struct State {
    episode: Episode,
    tick: u64,
    seats: Vec<Seat>,
    end: Option<HostEnd>,
    pending_events: Vec<Event>,
    recorder: Option<Recorder>,
    lateness_ms: Vec<f32>,
    /// Ticks later than one control period: when each ran, and how late (ms).
    late_ticks: Vec<(std::time::Instant, f32)>,
    latest: Option<Arc<Frame>>,
}

/// Ticks after the start whose lateness is not counted (warm-up).
const WARM_UP_TICKS: u64 = 10;
/// Most real-time lateness samples kept per episode.
const LATENESS_SAMPLES: usize = 100_000;

/// One watcher's frames of an episode ([`HostedEpisode::watch`],
/// [`HostedEpisode::watch_paced`]): read straight from the episode's
/// broadcast, no task or queue of its own.
pub struct FrameStream {
    latest: Option<Arc<Frame>>,
    source: FrameSource,
    last_tick: Option<u64>,
    done: bool,
}

/// How a [`FrameStream`] learns of new frames.
enum FrameSource {
    /// Woken by the episode at each tick.
    Woken(tokio_stream::wrappers::BroadcastStream<Arc<Frame>>),
    /// Looks at the broadcast on a clock's ticks and takes what has come.
    Paced {
        rx: broadcast::Receiver<Arc<Frame>>,
        clock: tokio::time::Interval,
    },
}

/// What a [`FrameSource`] gave.
enum Received {
    Frame(Arc<Frame>),
    /// Frames missed by a watcher that fell behind: gone, the next follows.
    Lagged,
    Closed,
}

impl FrameSource {
    fn poll_recv(&mut self, cx: &mut std::task::Context<'_>) -> std::task::Poll<Received> {
        use std::task::Poll;
        match self {
            Self::Woken(rx) => match tokio_stream::Stream::poll_next(std::pin::Pin::new(rx), cx) {
                Poll::Pending => Poll::Pending,
                Poll::Ready(None) => Poll::Ready(Received::Closed),
                Poll::Ready(Some(Err(_))) => Poll::Ready(Received::Lagged),
                Poll::Ready(Some(Ok(f))) => Poll::Ready(Received::Frame(f)),
            },
            Self::Paced { rx, clock } => loop {
                match rx.try_recv() {
                    Ok(f) => return Poll::Ready(Received::Frame(f)),
                    Err(broadcast::error::TryRecvError::Lagged(_)) => return Poll::Ready(Received::Lagged),
                    Err(broadcast::error::TryRecvError::Closed) => return Poll::Ready(Received::Closed),
                    Err(broadcast::error::TryRecvError::Empty) => {
                        std::task::ready!(clock.poll_tick(cx));
                    }
                }
            },
        }
    }
}

impl FrameStream {
    fn emit(&mut self, f: Arc<Frame>) -> std::task::Poll<Option<Arc<Frame>>> {
        self.last_tick = Some(f.tick);
        self.done = f.end.is_some();
        std::task::Poll::Ready(Some(f))
    }
}

impl tokio_stream::Stream for FrameStream {
    type Item = Arc<Frame>;

    fn poll_next(
        self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Arc<Frame>>> {
        use std::task::Poll;
        let this = self.get_mut();
        if this.done {
            return Poll::Ready(None);
        }
        if let Some(f) = this.latest.take() {
            return this.emit(f);
        }
        loop {
            match std::task::ready!(this.source.poll_recv(cx)) {
                Received::Closed => return Poll::Ready(None),
                Received::Lagged => continue,
                Received::Frame(f) => {
                    if this.last_tick.is_some_and(|t| f.tick <= t && f.end.is_none()) {
                        continue;
                    }
                    return this.emit(f);
                }
            }
        }
    }
}

/// The instant every paced watcher's clock counts from, so that the clocks
/// of all watchers with one period tick together.
fn pace_epoch() -> Instant {
    static EPOCH: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
    *EPOCH.get_or_init(Instant::now)
}

/// One hosted episode.
pub struct HostedEpisode {
    /// Its id.
    pub id: EpisodeId,
    /// Its options.
    pub options: EpisodeOptions,
    scenario: String,
    state: Mutex<State>,
    wake: Notify,
    frames: broadcast::Sender<Arc<Frame>>,
}

impl HostedEpisode {
    /// Hosts `episode` (not yet ticking) with a token per robot seat.
    pub fn from_episode(id: EpisodeId, episode: Episode, options: EpisodeOptions) -> Result<Arc<Self>, HostError> {
        let config = episode.config().clone();
        let scenario = config.scenario.name.clone();
        let recorder = match &options.record {
            Some(path) => {
                let header = Header {
                    kind: "header".into(),
                    version: 1,
                    episode: id.to_string(),
                    config,
                    clock: serde_json::to_value(options.clock)
                        .ok()
                        .and_then(|v| v.as_str().map(String::from))
                        .unwrap_or_default(),
                    control_dt: episode.config().sim.control_dt,
                    start: episode.snapshot(),
                };
                Some(Recorder::create(path, &header).map_err(|e| HostError::Internal(e.to_string()))?)
            }
            None => None,
        };
        let seats = episode
            .observations()
            .iter()
            .map(|o| new_seat(o.robot, 0, 0.0, o))
            .collect();
        let (frames, _) = broadcast::channel(64);
        let hosted = Arc::new(Self {
            id,
            options,
            scenario,
            state: Mutex::new(State {
                episode,
                tick: 0,
                seats,
                end: None,
                pending_events: Vec::new(),
                recorder,
                lateness_ms: Vec::new(),
                late_ticks: Vec::new(),
                latest: None,
            }),
            wake: Notify::new(),
            frames,
        });
        {
            let mut s = hosted.lock();
            let frame = Arc::new(hosted.frame(&s, 0.0, Vec::new(), Vec::new()));
            s.latest = Some(frame);
        }
        Ok(hosted)
    }

    fn lock(&self) -> MutexGuard<'_, State> {
        // A poisoned lock means a panic while holding it; the state is still
        // the last consistent one (steps run outside catch_unwind only here).
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Seat tokens, robot by robot.
    pub fn seat_tokens(&self) -> Vec<(RobotId, String)> {
        self.lock().seats.iter().map(|s| (s.robot, s.token.clone())).collect()
    }

    /// Starts the clock task on the current tokio runtime.
    pub fn start(self: &Arc<Self>) -> tokio::task::JoinHandle<()> {
        let me = Arc::clone(self);
        tokio::spawn(async move { me.run_clock().await })
    }

    /// Opens robot `robot`'s seat: the receiver yields its updates, starting
    /// with the current observation.
    pub fn connect(&self, robot: RobotId) -> Result<watch::Receiver<Option<SeatUpdate>>, HostError> {
        let mut s = self.lock();
        if let Some(end) = &s.end {
            return Err(HostError::FailedPrecondition(format!(
                "{}: episode has ended ({end:?})",
                self.id
            )));
        }
        let seat = s
            .seats
            .iter_mut()
            .find(|x| x.robot == robot)
            .ok_or_else(|| HostError::NotFound(format!("{}: {robot} is not in this episode", self.id)))?;
        if seat.connected {
            return Err(HostError::AlreadyConnected(format!(
                "{}: seat of {robot} is already connected",
                self.id
            )));
        }
        seat.connected = true;
        seat.ever_connected = true;
        let rx = seat.updates.subscribe();
        drop(s);
        self.wake.notify_waiters();
        Ok(rx)
    }

    /// Marks robot `robot`'s seat as disconnected: its robot gets zero
    /// commands from now on.
    pub fn disconnect(&self, robot: RobotId) {
        let mut s = self.lock();
        if let Some(seat) = s.seats.iter_mut().find(|x| x.robot == robot) {
            seat.connected = false;
            seat.last = None;
        }
        drop(s);
        self.wake.notify_waiters();
    }

    /// A seat's command answering observation `tick`. Non-finite values are
    /// rejected naming the field; out-of-range values are clipped.
    pub fn command(&self, robot: RobotId, tick: u64, twist: Twist) -> Result<(), HostError> {
        let mut s = self.lock();
        let sim = s.episode.config().sim.clone();
        let twist = checked_twist(twist, &sim, 0).map_err(|e| match e {
            crate::world::EpisodeError::InvalidCommand { field, problem } => HostError::InvalidArgument {
                field: field.replace("commands[0]", "twist"),
                problem,
            },
            other => HostError::Internal(other.to_string()),
        })?;
        let current = s.tick;
        let seat = s
            .seats
            .iter_mut()
            .find(|x| x.robot == robot)
            .ok_or_else(|| HostError::NotFound(format!("{}: {robot} is not in this episode", self.id)))?;
        if tick > current {
            return Err(HostError::InvalidArgument {
                field: "tick".into(),
                problem: format!("{tick} is ahead of the episode's tick {current}"),
            });
        }
        seat.last = Some(LastCommand {
            twist,
            at: Instant::now(),
            tick,
        });
        drop(s);
        self.wake.notify_waiters();
        Ok(())
    }

    /// Applies an event now. For an added robot, returns its seat token.
    pub fn inject(&self, event: Event) -> Result<Option<(RobotId, String)>, HostError> {
        let mut s = self.lock();
        if s.end.is_some() {
            return Err(HostError::FailedPrecondition(format!("{}: episode has ended", self.id)));
        }
        let outcome = s.episode.apply(event).map_err(|e| match e {
            crate::world::events::EventError::UnknownRobot(r) => {
                HostError::NotFound(format!("robot_id: {r} is not in this episode"))
            }
            crate::world::events::EventError::InvalidField { field, problem } => {
                HostError::InvalidArgument { field, problem }
            }
            crate::world::events::EventError::TeamFull => HostError::ResourceExhausted(e.to_string()),
            other => HostError::FailedPrecondition(other.to_string()),
        })?;
        s.pending_events.push(event);
        let (tick, time) = (s.tick, s.episode.time());
        let mut added = None;
        match (event, outcome) {
            (Event::RemoveRobot { robot }, _) => {
                if let Some(k) = s.seats.iter().position(|x| x.robot == robot) {
                    let seat = s.seats.remove(k);
                    seat.updates.send_replace(Some(SeatUpdate::End {
                        end: HostEnd::RobotRemoved,
                        final_observation: None,
                    }));
                }
            }
            (_, EventOutcome::RobotAdded(robot)) => {
                if let Some(o) = s.episode.observations().iter().find(|o| o.robot == robot) {
                    let seat = new_seat(robot, tick, time, o);
                    added = Some((robot, seat.token.clone()));
                    s.seats.push(seat);
                }
            }
            _ => {}
        }
        // Every remaining seat sees the world as it is after the event.
        let State { episode, seats, .. } = &mut *s;
        publish_observations(episode, seats, tick);
        if episode.end().is_some() {
            // Removing the last robot ends the episode at once.
            let end = episode.end().map(HostEnd::Episode);
            s.end = end;
        }
        drop(s);
        self.wake.notify_waiters();
        Ok(added)
    }

    /// Ends the episode with cause `closed` if it is still running.
    pub fn close(&self) {
        let mut s = self.lock();
        if s.end.is_none() {
            s.end = Some(HostEnd::Closed);
        }
        // Every robot stops at once (in the real world: zero commands out).
        s.episode.halt();
        drop(s);
        self.wake.notify_waiters();
    }

    /// The latest frame and a receiver for the following ones.
    pub fn subscribe(&self) -> (Option<Arc<Frame>>, broadcast::Receiver<Arc<Frame>>) {
        let s = self.lock();
        (s.latest.clone(), self.frames.subscribe())
    }

    /// The episode's frames for one watcher: the latest at once, then each
    /// new tick's, ending after the final frame. A watcher that falls behind
    /// skips to the newest frames instead of slowing the episode.
    pub fn watch(&self) -> FrameStream {
        let (latest, rx) = self.subscribe();
        FrameStream {
            latest,
            source: FrameSource::Woken(tokio_stream::wrappers::BroadcastStream::new(rx)),
            last_tick: None,
            done: false,
        }
    }

    /// The same frames as [`watch`](Self::watch), taken at instants `period`
    /// apart instead of each tick as it comes (a frame waits up to
    /// `period`). The instants are the same for every paced watcher of the
    /// process with this period, so their frames, of every episode, go out
    /// together in one burst of writes rather than a wake-up per episode and
    /// tick. Must be called inside a Tokio runtime.
    pub fn watch_paced(&self, period: Duration) -> FrameStream {
        let (latest, rx) = self.subscribe();
        let period = period.max(Duration::from_millis(1));
        // The next multiple of `period` after the shared epoch.
        let epoch = pace_epoch();
        let since = Instant::now().saturating_duration_since(epoch).as_nanos();
        let step = period.as_nanos();
        let start = epoch + Duration::from_nanos(u64::try_from(since / step * step + step).unwrap_or(u64::MAX));
        let mut clock = tokio::time::interval_at(start, period);
        // Skipping a missed instant keeps the clock on the shared multiples.
        clock.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        FrameStream {
            latest,
            source: FrameSource::Paced { rx, clock },
            last_tick: None,
            done: false,
        }
    }

    /// A summary of the episode (cheap: it holds the episode's lock only to
    /// copy a few fields; lateness figures come from [`Self::lateness_samples`]).
    pub fn info(&self) -> EpisodeInfo {
        let s = self.lock();
        EpisodeInfo {
            id: self.id,
            scenario: self.scenario.clone(),
            clock: self.options.clock,
            tick: s.tick,
            time: s.episode.time(),
            robots: s.episode.robot_ids(),
            connected: s.seats.iter().filter(|x| x.connected).map(|x| x.robot).collect(),
            end: s.end.clone(),
            metrics: s.episode.metrics(),
        }
    }

    /// The map as the episode now sees it: arena, walls, obstacles, goal and
    /// the load's planned path (replanned after a push, say).
    pub fn map(&self) -> crate::world::map::MapInstance {
        self.lock().episode.map().clone()
    }

    /// The episode's configuration (its simulation constants among them).
    pub fn config(&self) -> crate::world::EpisodeConfig {
        self.lock().episode.config().clone()
    }

    /// Robot `robot`'s latest own observation (vector and ego grids).
    pub fn observation(&self, robot: RobotId) -> Option<crate::world::observe::Observation> {
        self.lock()
            .episode
            .observations()
            .iter()
            .find(|o| o.robot == robot)
            .cloned()
    }

    /// The episode's time limit T_max (s of simulated time).
    pub fn time_limit(&self) -> f32 {
        self.lock().episode.time_limit()
    }

    /// Real-time ticks later than one control period (a missed tick): when
    /// each ran and how late it was (ms), warm-up excluded.
    pub fn late_ticks(&self) -> Vec<(std::time::Instant, f32)> {
        self.lock().late_ticks.clone()
    }

    /// Every real-time tick lateness sample so far (ms), warm-up excluded.
    pub fn lateness_samples(&self) -> Vec<f32> {
        self.lock().lateness_ms.clone()
    }

    /// Whether the episode has ended.
    pub fn ended(&self) -> bool {
        self.lock().end.is_some()
    }

    fn frame(&self, s: &State, reward: f32, commands: Vec<Command>, events: Vec<Event>) -> Frame {
        Frame {
            tick: s.tick,
            state: s.episode.snapshot(),
            commands,
            connected: s.seats.iter().filter(|x| x.connected).map(|x| x.robot).collect(),
            reward,
            end: s.end.clone(),
            metrics: s.episode.metrics(),
            events,
            privileged: s.episode.privileged(),
        }
    }

    async fn wait_for_start(&self) {
        loop {
            let notified = self.wake.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            {
                let s = self.lock();
                if s.end.is_some() || s.seats.iter().all(|x| x.ever_connected) {
                    return;
                }
            }
            notified.await;
        }
    }

    /// Waits until every connected seat has answered the current tick, the
    /// deadline passes, or the episode is closed.
    async fn wait_for_seats(&self) {
        let deadline = Instant::now() + self.options.lockstep_deadline;
        loop {
            let notified = self.wake.notified();
            tokio::pin!(notified);
            notified.as_mut().enable();
            {
                let s = self.lock();
                let tick = s.tick;
                let answered = s
                    .seats
                    .iter()
                    .filter(|x| x.connected)
                    .all(|x| x.last.as_ref().is_some_and(|c| c.tick == tick));
                if s.end.is_some() || answered {
                    return;
                }
            }
            if tokio::time::timeout_at(deadline, notified).await.is_err() {
                return;
            }
        }
    }

    async fn run_clock(self: Arc<Self>) {
        self.wait_for_start().await;
        let period = self.options.control_period;
        let mut next = Instant::now() + period;
        loop {
            let mut lateness = None;
            match self.options.clock {
                ClockMode::Lockstep => self.wait_for_seats().await,
                ClockMode::RealTime => {
                    tokio::time::sleep_until(next).await;
                    let now = Instant::now();
                    lateness = Some(now.saturating_duration_since(next));
                    // Never try to catch up with a burst of ticks: a late tick
                    // moves the schedule.
                    next = if now > next + period {
                        now + period
                    } else {
                        next + period
                    };
                }
            }
            if self.tick_once(lateness) {
                break;
            }
        }
    }

    /// Advances one tick; true when the episode is over (and finalized).
    fn tick_once(&self, lateness: Option<Duration>) -> bool {
        let mut s = self.lock();
        if s.end.is_none() {
            let now = Instant::now();
            let (clock, watchdog, tick) = (self.options.clock, self.options.watchdog, s.tick);
            let commands: Vec<Command> = s
                .seats
                .iter()
                .filter(|x| x.connected)
                .filter_map(|x| {
                    let c = x.last.as_ref()?;
                    let fresh = match clock {
                        ClockMode::Lockstep => c.tick == tick,
                        ClockMode::RealTime => now.saturating_duration_since(c.at) <= watchdog,
                    };
                    fresh.then_some(Command {
                        robot: x.robot,
                        twist: c.twist,
                    })
                })
                .collect();
            let result = catch_unwind(AssertUnwindSafe(|| s.episode.step(&commands)));
            let reward = match result {
                Ok(Ok(outcome)) => {
                    s.end = outcome.end.map(HostEnd::Episode);
                    if let Some(fault) = s.episode.fault() {
                        // The operator's log names what failed (which body went silent).
                        eprintln!("towline: {}: {fault}; every robot was stopped", self.id);
                    }
                    outcome.reward
                }
                Ok(Err(e)) => {
                    s.end = Some(HostEnd::Failed(e.to_string()));
                    0.0
                }
                Err(_) => {
                    s.end = Some(HostEnd::Failed("the episode's step panicked".into()));
                    0.0
                }
            };
            s.tick += 1;
            if let Some(l) = lateness {
                // The first ticks after start include connection set-up.
                if s.tick > WARM_UP_TICKS && s.lateness_ms.len() < LATENESS_SAMPLES {
                    s.lateness_ms.push(l.as_secs_f32() * 1e3);
                    if l > self.options.control_period {
                        s.late_ticks.push((now.into_std(), l.as_secs_f32() * 1e3));
                    }
                }
            }
            let events = std::mem::take(&mut s.pending_events);
            let frame = Arc::new(self.frame(&s, reward, commands.clone(), events.clone()));
            let end_name = s.episode.end().map(|e| e.name().to_string());
            if let Some(rec) = s.recorder.as_mut() {
                let record = TickRecord {
                    tick: frame.tick,
                    events,
                    commands,
                    reward,
                    state: frame.state.clone(),
                    end: end_name,
                };
                if let Err(e) = rec.tick(&record) {
                    eprintln!("towline: {}: recording stopped: {e}", self.id);
                    s.recorder = None;
                }
            }
            let State { episode, seats, .. } = &mut *s;
            publish_observations(episode, seats, frame.tick);
            s.latest = Some(Arc::clone(&frame));
            let _ = self.frames.send(frame);
        }
        let Some(end) = s.end.clone() else { return false };
        // Final: every seat gets the end, watchers the final frame, the
        // replay its final name.
        for seat in &s.seats {
            let current = seat.updates.borrow().clone();
            let final_observation = match current {
                Some(o @ SeatUpdate::Observation { .. }) => Some(Box::new(o)),
                _ => None,
            };
            seat.updates.send_replace(Some(SeatUpdate::End {
                end: end.clone(),
                final_observation,
            }));
        }
        let last = s.latest.as_ref().map(|f| f.end.is_some()).unwrap_or(false);
        if !last {
            let events = std::mem::take(&mut s.pending_events);
            let frame = Arc::new(self.frame(&s, 0.0, Vec::new(), events));
            s.latest = Some(Arc::clone(&frame));
            let _ = self.frames.send(frame);
        }
        if let Some(rec) = s.recorder.take() {
            if let Err(e) = rec.finish() {
                eprintln!("towline: {}: replay not finished: {e}", self.id);
            }
        }
        true
    }
}

fn new_seat(robot: RobotId, tick: u64, time: f32, o: &Observation) -> Seat {
    let (updates, _) = watch::channel(Some(SeatUpdate::Observation {
        tick,
        time,
        observation: Arc::new(o.clone()),
    }));
    Seat {
        robot,
        token: new_token(),
        connected: false,
        ever_connected: false,
        updates,
        last: None,
    }
}

fn publish_observations(episode: &Episode, seats: &mut [Seat], tick: u64) {
    let time = episode.time();
    for o in episode.observations() {
        if let Some(seat) = seats.iter().find(|x| x.robot == o.robot) {
            seat.updates.send_replace(Some(SeatUpdate::Observation {
                tick,
                time,
                observation: Arc::new(o.clone()),
            }));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::world::scenario::Scenario;
    use crate::world::EpisodeConfig;
    use tokio_stream::StreamExt;

    /// Frames of `stream` and when each arrived, until its final frame.
    async fn frames_until_end(mut stream: FrameStream) -> Vec<(u64, std::time::Instant, bool)> {
        let mut got = Vec::new();
        while let Some(f) = stream.next().await {
            got.push((f.tick, std::time::Instant::now(), f.end.is_some()));
        }
        got
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_paced_watcher_gets_every_frame_in_order_and_the_end_in_bursts() {
        let config = EpisodeConfig::new(Scenario::named("u-turn").unwrap(), 4, 3);
        let episode = Episode::new(config).unwrap();
        let options = EpisodeOptions {
            clock: ClockMode::RealTime,
            control_period: Duration::from_millis(10),
            ..EpisodeOptions::default()
        };
        let e = HostedEpisode::from_episode(EpisodeId(1), episode, options).unwrap();
        let woken = tokio::spawn(frames_until_end(e.watch()));
        let paced = tokio::spawn(frames_until_end(e.watch_paced(Duration::from_millis(40))));
        let ticking = e.start();
        // The clock starts once every seat has connected; none commands.
        let _seats: Vec<_> = e
            .seat_tokens()
            .into_iter()
            .map(|(r, _)| e.connect(r).unwrap())
            .collect();
        tokio::time::sleep(Duration::from_millis(400)).await;
        e.close();
        let (woken, paced) = (woken.await.unwrap(), paced.await.unwrap());
        let _ = ticking.await;
        let ticks = |v: &[(u64, std::time::Instant, bool)]| v.iter().map(|f| f.0).collect::<Vec<_>>();
        // Every tick once, in order, and the final frame last, as the woken
        // watcher sees them.
        assert!(woken.len() >= 20, "{} frames in 400 ms at 100 Hz", woken.len());
        assert_eq!(ticks(&paced), ticks(&woken));
        // (Closing adds the final frame at the last tick.)
        let (last, stepped) = paced.split_last().unwrap();
        assert!(
            ticks(stepped).windows(2).all(|w| w[1] == w[0] + 1),
            "{:?}",
            ticks(&paced)
        );
        assert_eq!(last.0, stepped.last().unwrap().0);
        assert!(paced.last().unwrap().2 && woken.last().unwrap().2);
        // Four ticks per 40 ms instant: the paced frames came in bursts.
        let bursts = 1 + paced
            .windows(2)
            .filter(|w| w[1].1.duration_since(w[0].1) > Duration::from_millis(5))
            .count();
        assert!(bursts * 2 <= paced.len(), "{bursts} bursts for {} frames", paced.len());
    }
}
