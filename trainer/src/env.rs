//! The trainer's view of its environments: batches of episodes on the
//! training planes of one or more towline servers, over gRPC (an embedded
//! server on loopback when none is given).
//!
//! The episodes are split evenly over the servers and stepped on all of
//! them at once. When a server stops answering, [`BatchEnv::recover`] waits
//! a grace period for it (a restarted server is back within it), drops the
//! servers still gone when others remain, spreads the episodes over the
//! live ones and starts them afresh; the trainer discards the rollout in
//! flight, so no transition straddles the fault.

use std::sync::Arc;

use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use towline_proto::auth::Bearer;
use towline_proto::v1 as pb;
use towline_proto::v1::training_client::TrainingClient;
use towline_server::grpc;
use towline_server::grpc::{convert, grid_runs};
use towline_server::host::registry::{Host, Limits, ServerTokens};
use towline_server::world::observe::{GRID_CELLS, GRID_CHANNELS, VECTOR_DIM};
use towline_server::world::params::{ForceLimit, RandomizationParams};

type Client = TrainingClient<InterceptedService<Channel, Bearer>>;

/// An environment failure.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    /// The server answered with an error.
    #[error("training plane: {0}")]
    Status(#[from] tonic::Status),
    /// Could not connect.
    #[error("connecting to {url}: {source}")]
    Connect {
        /// The URL.
        url: String,
        /// Why.
        source: tonic::transport::Error,
    },
    /// A server stopped answering (connection lost, restarted, or its
    /// batch is gone): [`BatchEnv::recover`] can go on without it.
    #[error("lost {url}: {status}")]
    Lost {
        /// The server.
        url: String,
        /// What the call got.
        status: tonic::Status,
    },
    /// No server came back within the patience.
    #[error("no training server answered for {0:.0} s")]
    Gone(f32),
    /// Something local.
    #[error("{0}")]
    Other(String),
}

/// A training server to use: URL and trainer token.
#[derive(Clone, Debug, PartialEq)]
pub struct ServerSpec {
    /// e.g. `http://127.0.0.1:50051`.
    pub url: String,
    /// Its trainer token.
    pub token: String,
    /// Seconds it gets to come back after it stops answering before the
    /// trainer goes on without it (when other servers remain).
    pub grace_s: f32,
}

/// The decoded state of every episode after a reset or step.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// Actor inputs: vectors `[E·n, 10]`, row-major.
    pub vectors: Vec<f32>,
    /// Actor inputs: grids `[E·n, 3·57·57]`, 0/1.
    pub grids: Vec<u8>,
    /// Critic inputs: `[E, n·10 + privileged]`.
    pub global_vectors: Vec<f32>,
    /// Team reward per episode `[E]`.
    pub rewards: Vec<f32>,
    /// Ended by goal or collision `[E]`.
    pub terminated: Vec<bool>,
    /// Ended by timeout `[E]`.
    pub truncated: Vec<bool>,
    /// Ended by the load reaching the goal `[E]` (also `terminated`): the
    /// control steps that were left to the episode's T_max.
    pub goals: Vec<Option<u64>>,
    /// Success of the episodes that ended this step.
    pub finished: Vec<pb::Metrics>,
}

/// One server's share of the episodes.
struct Shard {
    spec: ServerSpec,
    client: Client,
    batch_id: Option<String>,
    envs: usize,
}

/// The rules every episode of a batch is created with, beyond its
/// randomization.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct EpisodeRules {
    /// Safety buffer between robots (m): closer is a robot–robot collision
    /// (`SimParams::min_robot_gap`).
    pub min_robot_gap: f32,
    /// How the robots' force limit applies (`SimParams::force_limit`).
    pub force_limit: ForceLimit,
}

/// Batches of training episodes on one or more servers, seen as one.
pub struct BatchEnv {
    rt: tokio::runtime::Runtime,
    shards: Vec<Shard>,
    scenario: String,
    /// Domain randomization of every batch created.
    randomization: pb::Randomization,
    /// The rules of every batch created.
    rules: EpisodeRules,
    /// Episodes.
    pub envs: usize,
    /// Robots per episode.
    pub robots: usize,
    /// Seed base of the next batches (fresh seeds after every recovery).
    next_seed: u64,
    /// How long a lost server gets to come back before it is dropped.
    pub grace: std::time::Duration,
    /// How long to wait when every server is lost.
    pub patience: std::time::Duration,
    /// Recoveries so far.
    pub recoveries: usize,
    _server: Option<EmbeddedServer>,
}

struct EmbeddedServer {
    stop: Option<tokio::sync::oneshot::Sender<()>>,
}

impl Drop for EmbeddedServer {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

/// Whether a failed call means the server (or its batch) is gone, rather
/// than a bad request.
fn lost(status: &tonic::Status) -> bool {
    use tonic::Code;
    matches!(
        status.code(),
        Code::Unavailable | Code::Cancelled | Code::Unknown | Code::NotFound | Code::DeadlineExceeded | Code::Internal
    )
}

/// `total` episodes split over `parts` servers, the first ones one more.
fn split(total: usize, parts: usize) -> Vec<usize> {
    (0..parts)
        .map(|k| total / parts + usize::from(k < total % parts))
        .collect()
}

impl BatchEnv {
    /// Connects to `servers` (an embedded loopback server when empty) and
    /// creates the batches: `envs` episodes of `robots` robots, seeds from
    /// `seed_base`, drawn from `randomization`, under `rules`.
    pub fn new(
        servers: &[ServerSpec],
        scenario: &str,
        robots: usize,
        envs: usize,
        seed_base: u64,
        randomization: &RandomizationParams,
        rules: EpisodeRules,
    ) -> Result<Self, EnvError> {
        let rt = tokio::runtime::Runtime::new().map_err(|e| EnvError::Other(e.to_string()))?;
        let (specs, embedded) = if servers.is_empty() {
            let tokens = ServerTokens::generate();
            let host = Arc::new(Host::new(tokens.clone(), Limits::default(), None));
            let (listener, addr) = rt
                .block_on(grpc::bind(
                    "127.0.0.1:0".parse().map_err(|e| EnvError::Other(format!("{e}")))?,
                ))
                .map_err(|e| EnvError::Other(e.to_string()))?;
            let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
            rt.spawn(grpc::serve(host, listener, None, async {
                let _ = stopped.await;
            }));
            let spec = ServerSpec {
                url: format!("http://{addr}"),
                token: tokens.trainer,
                grace_s: 10.0,
            };
            (vec![spec], Some(EmbeddedServer { stop: Some(stop) }))
        } else {
            (servers.to_vec(), None)
        };
        let grace = specs.iter().map(|s| s.grace_s).fold(0.0f32, f32::max);
        let mut shards = Vec::new();
        for spec in specs {
            let channel = rt
                .block_on(
                    grpc::bulk_endpoint(spec.url.clone())
                        .map_err(|e| EnvError::Other(e.to_string()))?
                        .connect_timeout(std::time::Duration::from_secs(2))
                        .timeout(std::time::Duration::from_secs(120))
                        .connect(),
                )
                .map_err(|source| EnvError::Connect {
                    url: spec.url.clone(),
                    source,
                })?;
            let auth =
                Bearer::new(&spec.token).map_err(|e| EnvError::Other(format!("{}: trainer token: {e}", spec.url)))?;
            let client = TrainingClient::with_interceptor(channel, auth)
                .max_decoding_message_size(256 << 20)
                .max_encoding_message_size(256 << 20);
            shards.push(Shard {
                spec,
                client,
                batch_id: None,
                envs: 0,
            });
        }
        let mut env = Self {
            rt,
            shards,
            scenario: scenario.to_string(),
            randomization: convert::randomization_to_pb(randomization),
            rules,
            envs,
            robots,
            next_seed: seed_base,
            grace: std::time::Duration::try_from_secs_f32(grace).unwrap_or(std::time::Duration::from_secs(10)),
            patience: std::time::Duration::from_secs(600),
            recoveries: 0,
            _server: embedded,
        };
        env.create_batches()?;
        Ok(env)
    }

    /// The servers in use.
    pub fn servers(&self) -> Vec<String> {
        self.shards.iter().map(|s| s.spec.url.clone()).collect()
    }

    /// Creates every shard's batch, the episodes split evenly.
    fn create_batches(&mut self) -> Result<(), EnvError> {
        let sizes = split(self.envs, self.shards.len());
        let (scenario, robots) = (self.scenario.clone(), self.robots as u32);
        let mut base = self.next_seed;
        for (shard, n) in self.shards.iter_mut().zip(sizes) {
            shard.envs = n;
            shard.batch_id = None;
            if n == 0 {
                continue;
            }
            let req = pb::CreateBatchRequest {
                scenario: Some(pb::create_batch_request::Scenario::ScenarioName(scenario.clone())),
                robots,
                episodes: n as u32,
                seed_base: base,
                randomization: Some(self.randomization),
                min_robot_gap: Some(self.rules.min_robot_gap),
                force_limit: convert::force_limit_to_pb(self.rules.force_limit).into(),
                ..Default::default()
            };
            base += n as u64;
            let created = self
                .rt
                .block_on(shard.client.create_batch(req))
                .map_err(|status| classify(&shard.spec.url, status))?
                .into_inner();
            shard.batch_id = Some(created.batch_id);
        }
        self.next_seed = base;
        Ok(())
    }

    /// Resets every episode to the given seeds (one per episode, in order).
    pub fn reset(&mut self, seeds: Vec<u64>) -> Result<Batch, EnvError> {
        let mut rest = seeds.as_slice();
        let calls: Vec<_> = self
            .shards
            .iter()
            .filter(|s| s.envs > 0)
            .map(|s| {
                let (mine, others) = rest.split_at(s.envs.min(rest.len()));
                rest = others;
                let req = pb::ResetBatchRequest {
                    batch_id: s.batch_id.clone().unwrap_or_default(),
                    seeds: mine.to_vec(),
                };
                let (mut client, url) = (s.client.clone(), s.spec.url.clone());
                async move { (url, client.reset_batch(req).await) }
            })
            .collect();
        self.gather(calls)
    }

    /// Steps with actions `[E·n]` (robot-frame twists, within the limits).
    pub fn step(&mut self, actions: Vec<pb::Twist>) -> Result<Batch, EnvError> {
        let mut rest = actions.as_slice();
        let n = self.robots;
        let calls: Vec<_> = self
            .shards
            .iter()
            .filter(|s| s.envs > 0)
            .map(|s| {
                let (mine, others) = rest.split_at((s.envs * n).min(rest.len()));
                rest = others;
                let req = pb::StepBatchRequest {
                    batch_id: s.batch_id.clone().unwrap_or_default(),
                    actions: mine.to_vec(),
                };
                let (mut client, url) = (s.client.clone(), s.spec.url.clone());
                async move { (url, client.step_batch(req).await) }
            })
            .collect();
        self.gather(calls)
    }

    /// Runs the shards' calls at once (as tasks) and joins their states in order.
    fn gather<F>(&self, calls: Vec<F>) -> Result<Batch, EnvError>
    where
        F: std::future::Future<Output = (String, Result<tonic::Response<pb::BatchState>, tonic::Status>)>
            + Send
            + 'static,
    {
        let tasks: Vec<_> = calls.into_iter().map(|c| self.rt.spawn(c)).collect();
        let mut batch = Batch::default();
        for task in tasks {
            let (url, r) = self
                .rt
                .block_on(task)
                .map_err(|e| EnvError::Other(format!("a training call failed: {e}")))?;
            let state = r.map_err(|status| classify(&url, status))?.into_inner();
            batch.append(decode(state, self.robots)?);
        }
        Ok(batch)
    }

    /// After a [`EnvError::Lost`]: waits up to the grace period for every
    /// server to answer, drops those that do not while others do (waiting
    /// up to the patience when none does), creates fresh batches with the
    /// same number of episodes on the live servers, and returns their
    /// first state. Episodes restart from new seeds.
    pub fn recover(&mut self) -> Result<Batch, EnvError> {
        self.recoveries += 1;
        let started = std::time::Instant::now();
        loop {
            let alive: Vec<bool> = self
                .shards
                .iter()
                .map(|s| {
                    let mut health = s.client.clone();
                    let probe = pb::CloseBatchRequest {
                        batch_id: s.batch_id.clone().unwrap_or_else(|| "batch-0".into()),
                    };
                    // Any answer from the server itself (even NOT_FOUND for a
                    // batch a restarted server never had) means it is up.
                    match self.rt.block_on(async {
                        tokio::time::timeout(std::time::Duration::from_secs(2), health.close_batch(probe)).await
                    }) {
                        Ok(Ok(_)) => true,
                        Ok(Err(status)) => !matches!(
                            status.code(),
                            tonic::Code::Unavailable | tonic::Code::Cancelled | tonic::Code::Unknown
                        ),
                        Err(_) => false,
                    }
                })
                .collect();
            let waited = started.elapsed();
            let all = alive.iter().all(|&a| a);
            let some = alive.iter().any(|&a| a);
            if all || (some && waited >= self.grace) {
                let mut k = 0;
                self.shards.retain(|s| {
                    let keep = alive[k];
                    if !keep {
                        eprintln!("towline train: {} is gone; going on without it", s.spec.url);
                    }
                    k += 1;
                    keep
                });
                match self.create_batches() {
                    Ok(()) => {}
                    Err(EnvError::Lost { .. }) => continue,
                    Err(e) => return Err(e),
                }
                let seeds: Vec<u64> = (0..self.envs as u64).map(|i| self.next_seed + i).collect();
                self.next_seed += self.envs as u64;
                return match self.reset(seeds) {
                    Err(EnvError::Lost { .. }) => continue,
                    other => other,
                };
            }
            if !some && waited >= self.patience {
                return Err(EnvError::Gone(waited.as_secs_f32()));
            }
            std::thread::sleep(std::time::Duration::from_millis(250));
        }
    }
}

/// A failed call as an error: [`EnvError::Lost`] when the server is gone.
fn classify(url: &str, status: tonic::Status) -> EnvError {
    if lost(&status) {
        EnvError::Lost {
            url: url.to_string(),
            status,
        }
    } else {
        EnvError::Status(status)
    }
}

impl Batch {
    /// Appends another shard's episodes after these.
    fn append(&mut self, other: Batch) {
        self.vectors.extend(other.vectors);
        self.grids.extend(other.grids);
        self.global_vectors.extend(other.global_vectors);
        self.rewards.extend(other.rewards);
        self.terminated.extend(other.terminated);
        self.truncated.extend(other.truncated);
        self.goals.extend(other.goals);
        self.finished.extend(other.finished);
    }
}

fn decode(state: pb::BatchState, robots: usize) -> Result<Batch, EnvError> {
    let e = state.episodes as usize;
    if state.robots as usize != robots {
        return Err(EnvError::Other(format!(
            "batch state: {} robots per episode, expected {robots}",
            state.robots
        )));
    }
    let p = state.privileged_dim as usize;
    for (field, len, want) in [
        ("vectors", state.vectors.len(), e * robots * VECTOR_DIM),
        ("grid_run_counts", state.grid_run_counts.len(), e * robots),
        ("privileged", state.privileged.len(), e * p),
        ("rewards", state.rewards.len(), e),
        ("terminated", state.terminated.len(), e),
        ("truncated", state.truncated.len(), e),
    ] {
        if len != want {
            return Err(EnvError::Other(format!(
                "batch state.{field}: {len} values, expected {want} for {e} episodes of {robots} robots"
            )));
        }
    }
    let row = robots * VECTOR_DIM;
    let mut global_vectors = Vec::with_capacity(e * (row + p));
    for k in 0..e {
        global_vectors.extend_from_slice(&state.vectors[k * row..(k + 1) * row]);
        global_vectors.extend_from_slice(&state.privileged[k * p..(k + 1) * p]);
    }
    let mut grids = Vec::with_capacity(e * robots * GRID_CHANNELS * GRID_CELLS);
    grid_runs::decode_into(&state.grid_runs, &state.grid_run_counts, &mut grids)
        .map_err(|e| EnvError::Other(format!("batch state.{e}")))?;
    let mut b = Batch {
        vectors: state.vectors,
        grids,
        global_vectors,
        rewards: state.rewards,
        terminated: state.terminated,
        truncated: state.truncated,
        goals: vec![None; e],
        finished: Vec::with_capacity(state.ended.len()),
    };
    for ended in &state.ended {
        let k = ended.episode as usize;
        if k >= e {
            return Err(EnvError::Other(format!(
                "batch state.ended: episode {k} of a batch of {e}"
            )));
        }
        if ended.end.is_some_and(|end| end.cause() == pb::EndCause::Goal) {
            b.goals[k] = Some(ended.steps_left);
        }
        if let Some(m) = ended.final_metrics {
            b.finished.push(m);
        }
    }
    Ok(b)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A well-formed state of `e` episodes of `n` robots: vector values
    /// numbered, every grid cell of robot r of episode k set iff the cell
    /// index is divisible by k + r + 2.
    fn state(e: usize, n: usize) -> pb::BatchState {
        let p = 4 + 5 * n;
        let mut runs = Vec::new();
        let mut counts = Vec::new();
        for k in 0..e {
            for r in 0..n {
                let cells: Vec<u8> = (0..GRID_CHANNELS * GRID_CELLS)
                    .map(|c| u8::from(c % (k + r + 2) == 0))
                    .collect();
                counts.push(grid_runs::encode_into(&cells, &mut runs));
            }
        }
        pb::BatchState {
            episodes: e as u32,
            robots: n as u32,
            vectors: (0..e * n * VECTOR_DIM).map(|v| v as f32).collect(),
            grid_runs: runs.into(),
            grid_run_counts: counts,
            privileged_dim: p as u32,
            privileged: (0..e * p).map(|v| -(v as f32)).collect(),
            rewards: vec![0.5; e],
            terminated: vec![true, false].into_iter().cycle().take(e).collect(),
            truncated: vec![false; e],
            seeds: (0..e as u64).collect(),
            ticks: vec![0; e],
            ended: vec![pb::EndedEpisode {
                episode: 0,
                end: Some(pb::EpisodeEnd {
                    cause: pb::EndCause::Goal as i32,
                    ..Default::default()
                }),
                final_metrics: Some(pb::Metrics {
                    success: true,
                    ..Default::default()
                }),
                steps_left: 37,
                ..Default::default()
            }],
        }
    }

    #[test]
    fn a_batch_state_decodes_into_actor_and_critic_inputs() {
        let (e, n) = (3, 2);
        let b = decode(state(e, n), n).expect("decodes");
        assert_eq!(b.vectors.len(), e * n * VECTOR_DIM);
        assert_eq!(b.grids.len(), e * n * GRID_CHANNELS * GRID_CELLS);
        // Robot 1 of episode 2: cells divisible by 5.
        let block = &b.grids[(2 * n + 1) * GRID_CHANNELS * GRID_CELLS..][..GRID_CHANNELS * GRID_CELLS];
        assert_eq!(block[..11], [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]);
        // The critic's row of episode 1: its robots' vectors, then its privileged values.
        let p = 4 + 5 * n;
        let row = &b.global_vectors[(n * VECTOR_DIM + p)..][..n * VECTOR_DIM + p];
        assert_eq!(row[0], (n * VECTOR_DIM) as f32);
        assert_eq!(row[n * VECTOR_DIM], -(p as f32));
        assert_eq!(b.goals, vec![Some(37), None, None]);
        assert_eq!(b.terminated, vec![true, false, true]);
        assert_eq!(b.finished.len(), 1);
    }

    fn error(r: Result<Batch, EnvError>) -> String {
        match r {
            Ok(_) => panic!("a malformed state decoded"),
            Err(e) => e.to_string(),
        }
    }

    #[test]
    fn a_malformed_batch_state_names_its_field() {
        let mut s = state(3, 2);
        s.grid_run_counts.pop();
        let err = error(decode(s, 2));
        assert!(err.contains("state.grid_run_counts: 5 values, expected 6"), "{err}");
        let mut s = state(3, 2);
        s.grid_runs = s.grid_runs.slice(1..);
        let err = error(decode(s, 2));
        assert!(err.contains("state.grid_runs: "), "{err}");
        let mut s = state(3, 2);
        s.ended[0].episode = 3;
        let err = error(decode(s, 2));
        assert!(err.contains("state.ended: episode 3 of a batch of 3"), "{err}");
        let err = error(decode(state(3, 2), 4));
        assert!(err.contains("2 robots per episode, expected 4"), "{err}");
    }

    #[test]
    fn the_batches_draw_from_the_configured_randomization() {
        use towline_server::world::params::Range;
        let randomization = RandomizationParams {
            load_mass: Range::fixed(4.5),
            friction: Range::fixed(0.6),
            feasible_force_margin: 0.0,
            ..RandomizationParams::default()
        };
        let (e, n) = (3, 2);
        let mut env =
            BatchEnv::new(&[], "random", n, e, 5, &randomization, EpisodeRules::default()).expect("embedded server");
        let b = env.reset(vec![5, 6, 7]).expect("reset");
        // Each critic row: the robots' vectors, then [μ, load mass, ...].
        let row = b.global_vectors.len() / e;
        for k in 0..e {
            let privileged = &b.global_vectors[k * row + n * VECTOR_DIM..];
            assert_eq!(privileged[..2], [0.6, 4.5], "episode {k}");
        }
        // With the default margin the same mass range is capped for 2 robots
        // (2 · 10 N / (1.2 · 0.6 · 9.81) = 2.83 kg).
        let capped = RandomizationParams {
            feasible_force_margin: 1.2,
            ..randomization
        };
        let mut env = BatchEnv::new(&[], "random", n, e, 5, &capped, EpisodeRules::default()).expect("embedded server");
        let b = env.reset(vec![5, 6, 7]).expect("reset");
        let mass = b.global_vectors[n * VECTOR_DIM + 1];
        assert!((mass - 2.832).abs() < 0.01, "{mass}");
    }

    /// `envs` random-map episodes of `robots` robots on an embedded server,
    /// seeds from `seed_base`, default randomization, under `rules`.
    fn embedded_batch(robots: usize, envs: usize, seed_base: u64, rules: EpisodeRules) -> BatchEnv {
        BatchEnv::new(
            &[],
            "random",
            robots,
            envs,
            seed_base,
            &RandomizationParams::default(),
            rules,
        )
        .expect("embedded server")
    }

    #[test]
    fn a_safety_buffer_ends_teams_sooner() {
        // The same 8 four-robot episodes, every robot circling (full speed
        // forward, turning), for 60 steps: robots bump into one another, and
        // with a 0.5 m buffer they "collide" before they touch.
        let ended_within = |gap: f32| {
            let rules = EpisodeRules {
                min_robot_gap: gap,
                ..EpisodeRules::default()
            };
            let mut env = embedded_batch(4, 8, 11, rules);
            env.reset((11..19).collect()).expect("reset");
            let circle = pb::Twist {
                forward: 0.6,
                lateral: 0.0,
                yaw_rate: 0.8,
            };
            (0..60)
                .map(|_| env.step(vec![circle; 32]).expect("step").finished.len())
                .sum::<usize>()
        };
        let (touching, buffered) = (ended_within(0.0), ended_within(0.5));
        assert!(
            buffered > touching,
            "episodes ended: {buffered} with the buffer, {touching} without"
        );
    }

    #[test]
    fn the_force_limit_reaches_the_batch_physics() {
        // The same 4 lone-robot episodes, every robot stepping forward and
        // sideways at full command for 3 s, under each force limit: the norm
        // limit spends force on the sideways step that the per-axis limit
        // does not, so the robots end up elsewhere; the same limit twice
        // gives the same positions.
        let positions = |force_limit: ForceLimit| {
            let rules = EpisodeRules {
                force_limit,
                ..EpisodeRules::default()
            };
            let mut env = embedded_batch(1, 4, 21, rules);
            env.reset((21..25).collect()).expect("reset");
            let diagonal = pb::Twist {
                forward: 0.6,
                lateral: 0.3,
                yaw_rate: 0.0,
            };
            let mut last = Vec::new();
            for _ in 0..30 {
                last = env.step(vec![diagonal; 4]).expect("step").vectors;
            }
            last
        };
        let (body, again, norm) = (
            positions(ForceLimit::BodyAxes),
            positions(ForceLimit::BodyAxes),
            positions(ForceLimit::Norm),
        );
        assert_eq!(body, again);
        let apart = body.iter().zip(&norm).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
        assert!(apart > 0.05, "the observations differ by at most {apart}");
    }
}
