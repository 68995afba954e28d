//! The registry of a server's episodes and training batches, with the
//! credentials that open them and the limits that protect the server.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, MutexGuard};

use super::credentials::{new_token, tokens_equal, Principal, SeatIdentity};
use super::hosted::{EpisodeOptions, HostedEpisode};
use super::training::TrainingBatch;
use super::{BatchId, EpisodeId, HostError};
use crate::world::episode::Episode;
use crate::world::EpisodeConfig;

/// Limits on what one server holds.
#[derive(Clone, Debug, PartialEq)]
pub struct Limits {
    /// Episodes at once (default 512).
    pub max_episodes: usize,
    /// Training batches at once (default 16).
    pub max_batches: usize,
    /// Episodes in one batch (default 1024).
    pub max_batch_episodes: usize,
    /// Largest gRPC message (bytes, default 64 MiB).
    pub max_message_bytes: usize,
    /// Bad credentials from one address within 10 s before it is refused
    /// for 10 s (default 20).
    pub max_bad_credentials: u32,
    /// A seat stream sent an observation and silent this long is closed
    /// with DEADLINE_EXCEEDED (default 30 s).
    pub seat_idle_timeout: std::time::Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_episodes: 512,
            max_batches: 16,
            max_batch_episodes: 1024,
            max_message_bytes: 64 << 20,
            max_bad_credentials: 20,
            seat_idle_timeout: std::time::Duration::from_secs(30),
        }
    }
}

/// The operator's, the trainer's and the viewer's tokens.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerTokens {
    /// Opens the control plane.
    pub operator: String,
    /// Opens the training plane.
    pub trainer: String,
    /// Watches only: lists, gets and watches episodes and training batches
    /// (gRPC and the web viewer), never creates, commands, closes or trains.
    pub viewer: String,
}

impl ServerTokens {
    /// Fresh random tokens for all three.
    pub fn generate() -> Self {
        Self {
            operator: new_token(),
            trainer: new_token(),
            viewer: new_token(),
        }
    }
}

#[derive(Default)]
struct Inner {
    episodes: HashMap<EpisodeId, Arc<HostedEpisode>>,
    seats: HashMap<String, SeatIdentity>,
    batches: HashMap<BatchId, Arc<tokio::sync::Mutex<TrainingBatch>>>,
    next_episode: u64,
    next_batch: u64,
}

/// A created episode: its id, one token per robot seat and the replay path
/// when recording.
#[derive(Clone, Debug, PartialEq)]
pub struct CreatedEpisode {
    /// The id.
    pub id: EpisodeId,
    /// Seat tokens, robot by robot.
    pub seats: Vec<(crate::world::RobotId, String)>,
    /// Where the replay is written.
    pub replay: Option<PathBuf>,
}

/// Everything one server hosts.
pub struct Host {
    tokens: ServerTokens,
    limits: Limits,
    record_dir: Option<PathBuf>,
    real: Option<RealWorld>,
    inner: Mutex<Inner>,
}

/// The real world episodes are created in, instead of the simulation.
#[derive(Clone)]
pub struct RealWorld {
    /// The zenoh link to robots and mocap.
    pub link: Arc<crate::mocap::link::MocapLink>,
    /// The real-world configuration.
    pub config: Arc<crate::mocap::config::RealConfig>,
}

impl Host {
    /// A host with these credentials and limits; replays go to `record_dir`.
    pub fn new(tokens: ServerTokens, limits: Limits, record_dir: Option<PathBuf>) -> Self {
        Self {
            tokens,
            limits,
            record_dir,
            real: None,
            inner: Mutex::new(Inner::default()),
        }
    }

    /// The same host, creating its episodes in the real world: the map from
    /// the real config, the start and every pose from motion capture, the
    /// commands out to the robots. A create request's team size must match
    /// the config's robots; its scenario and seed are not used.
    pub fn with_real_world(mut self, real: RealWorld) -> Self {
        self.real = Some(real);
        self
    }

    /// The real world, when episodes are created in it.
    pub fn real_world(&self) -> Option<&RealWorld> {
        self.real.as_ref()
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The limits in force.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Who a bearer token belongs to.
    pub fn authenticate(&self, token: &str) -> Result<Principal, HostError> {
        if tokens_equal(token, &self.tokens.operator) {
            return Ok(Principal::Operator);
        }
        if tokens_equal(token, &self.tokens.trainer) {
            return Ok(Principal::Trainer);
        }
        if tokens_equal(token, &self.tokens.viewer) {
            return Ok(Principal::Viewer);
        }
        self.lock()
            .seats
            .get(token)
            .map(|s| Principal::Seat(*s))
            .ok_or_else(|| HostError::Unauthenticated("unknown or expired credential".into()))
    }

    /// Creates and starts an episode: simulated, or in the real world when
    /// this host has one.
    pub fn create_episode(
        &self,
        config: EpisodeConfig,
        mut options: EpisodeOptions,
        record: bool,
    ) -> Result<CreatedEpisode, HostError> {
        let episode = match &self.real {
            None => Episode::new(config).map_err(super::episode_refused)?,
            Some(real) => {
                let n = real.config.robots.len();
                if config.robots != n {
                    return Err(HostError::InvalidArgument {
                        field: "robots".into(),
                        problem: format!("{} asked, but this server's real world has {n} robots", config.robots),
                    });
                }
                options.watchdog = options
                    .watchdog
                    .min(std::time::Duration::from_secs_f32(real.config.limits.watchdog_s));
                crate::mocap::world::episode(Arc::clone(&real.link), Arc::clone(&real.config))
                    .map_err(|e| HostError::FailedPrecondition(e.to_string()))?
            }
        };
        self.host_episode(episode, options, record)
    }

    /// Hosts and starts an episode built by the caller, over any
    /// [`World`](crate::world::backend::World) (see
    /// [`Episode::with_world`]): it gets an id, seat tokens, the clock,
    /// recording and the watch stream like any other. The episode limit
    /// applies.
    pub fn host_episode(
        &self,
        episode: Episode,
        mut options: EpisodeOptions,
        record: bool,
    ) -> Result<CreatedEpisode, HostError> {
        let id = {
            let mut inner = self.lock();
            if inner.episodes.len() >= self.limits.max_episodes {
                return Err(HostError::ResourceExhausted(format!(
                    "this server already hosts {} episodes (limit {})",
                    inner.episodes.len(),
                    self.limits.max_episodes
                )));
            }
            inner.next_episode += 1;
            EpisodeId(inner.next_episode)
        };
        if record {
            let dir = self.record_dir.clone().unwrap_or_else(|| PathBuf::from("replays"));
            options.record = Some(dir.join(format!("{id}.jsonl")));
        }
        let replay = options.record.clone();
        let hosted = HostedEpisode::from_episode(id, episode, options)?;
        let seats = hosted.seat_tokens();
        {
            let mut inner = self.lock();
            for (robot, token) in &seats {
                inner.seats.insert(
                    token.clone(),
                    SeatIdentity {
                        episode: id,
                        robot: *robot,
                    },
                );
            }
            inner.episodes.insert(id, Arc::clone(&hosted));
        }
        hosted.start();
        Ok(CreatedEpisode { id, seats, replay })
    }

    /// The episode `id`.
    pub fn episode(&self, id: EpisodeId) -> Result<Arc<HostedEpisode>, HostError> {
        self.lock()
            .episodes
            .get(&id)
            .cloned()
            .ok_or_else(|| HostError::NotFound(format!("episode_id: {id} not found")))
    }

    /// Every episode, by id.
    pub fn episodes(&self) -> Vec<Arc<HostedEpisode>> {
        let mut v: Vec<_> = self.lock().episodes.values().cloned().collect();
        v.sort_by_key(|e| e.id);
        v
    }

    /// Registers a seat token for a robot added to `episode`.
    pub fn add_seat(&self, episode: EpisodeId, robot: crate::world::RobotId, token: String) {
        self.lock().seats.insert(token, SeatIdentity { episode, robot });
    }

    /// Revokes the seat token of `robot`, removed from `episode`: it then
    /// answers UNAUTHENTICATED, like a closed episode's.
    pub fn remove_seat(&self, episode: EpisodeId, robot: crate::world::RobotId) {
        self.lock()
            .seats
            .retain(|_, s| !(s.episode == episode && s.robot == robot));
    }

    /// Ends and forgets an episode; its seat tokens stop working.
    pub fn close_episode(&self, id: EpisodeId) -> Result<Arc<HostedEpisode>, HostError> {
        let mut inner = self.lock();
        let hosted = inner
            .episodes
            .remove(&id)
            .ok_or_else(|| HostError::NotFound(format!("episode_id: {id} not found")))?;
        inner.seats.retain(|_, s| s.episode != id);
        drop(inner);
        hosted.close();
        Ok(hosted)
    }

    /// Ends every episode (server shutdown).
    pub fn close_all(&self) {
        for e in self.episodes() {
            e.close();
        }
    }

    /// Creates a training batch.
    pub fn create_batch(&self, batch: TrainingBatch) -> Result<BatchId, HostError> {
        let mut inner = self.lock();
        if inner.batches.len() >= self.limits.max_batches {
            return Err(HostError::ResourceExhausted(format!(
                "this server already holds {} training batches (limit {})",
                inner.batches.len(),
                self.limits.max_batches
            )));
        }
        inner.next_batch += 1;
        let id = BatchId(inner.next_batch);
        inner.batches.insert(id, Arc::new(tokio::sync::Mutex::new(batch)));
        Ok(id)
    }

    /// The batch `id`.
    pub fn batch(&self, id: BatchId) -> Result<Arc<tokio::sync::Mutex<TrainingBatch>>, HostError> {
        self.lock()
            .batches
            .get(&id)
            .cloned()
            .ok_or_else(|| HostError::NotFound(format!("batch_id: {id} not found")))
    }

    /// Every training batch, in id order.
    pub fn batches(&self) -> Vec<(BatchId, Arc<tokio::sync::Mutex<TrainingBatch>>)> {
        let mut v: Vec<_> = self.lock().batches.iter().map(|(id, b)| (*id, Arc::clone(b))).collect();
        v.sort_by_key(|(id, _)| id.0);
        v
    }

    /// Frees a batch.
    pub fn close_batch(&self, id: BatchId) -> Result<(), HostError> {
        self.lock()
            .batches
            .remove(&id)
            .map(|_| ())
            .ok_or_else(|| HostError::NotFound(format!("batch_id: {id} not found")))
    }
}
