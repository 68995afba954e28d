//! The trainer's view of its environments: one batch of episodes on a
//! towline server's training plane, over gRPC (an embedded server on
//! loopback when no server is given).

use std::sync::Arc;

use tonic::service::interceptor::InterceptedService;
use tonic::transport::Channel;
use towline_proto::v1 as pb;
use towline_proto::v1::training_client::TrainingClient;
use towline_server::grpc::{self, convert};
use towline_server::host::registry::{Host, Limits, ServerTokens};
use towline_server::world::observe::{GRID_CELLS, GRID_CHANNELS, VECTOR_DIM};

type Client = TrainingClient<InterceptedService<Channel, Bearer>>;

/// Adds the trainer's bearer token.
#[derive(Clone)]
pub struct Bearer(tonic::metadata::MetadataValue<tonic::metadata::Ascii>);

impl tonic::service::Interceptor for Bearer {
    fn call(&mut self, mut req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        req.metadata_mut().insert("authorization", self.0.clone());
        Ok(req)
    }
}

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
    /// Something local.
    #[error("{0}")]
    Other(String),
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
    /// Success of the episodes that ended this step.
    pub finished: Vec<pb::Metrics>,
}

/// A batch of training episodes on a server.
pub struct BatchEnv {
    rt: tokio::runtime::Runtime,
    client: Client,
    batch_id: String,
    /// Episodes.
    pub envs: usize,
    /// Robots per episode.
    pub robots: usize,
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

impl BatchEnv {
    /// Connects to `server` (URL and trainer token), or starts an embedded
    /// server on loopback when `None`, and creates the batch.
    pub fn new(
        server: Option<(&str, &str)>,
        scenario: &str,
        robots: usize,
        envs: usize,
        seed_base: u64,
    ) -> Result<Self, EnvError> {
        let rt = tokio::runtime::Runtime::new().map_err(|e| EnvError::Other(e.to_string()))?;
        let (url, token, embedded) = match server {
            Some((u, t)) => (u.to_string(), t.to_string(), None),
            None => {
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
                (
                    format!("http://{addr}"),
                    tokens.trainer,
                    Some(EmbeddedServer { stop: Some(stop) }),
                )
            }
        };
        let channel = rt
            .block_on(
                grpc::bulk_endpoint(url.clone())
                    .map_err(|e| EnvError::Other(e.to_string()))?
                    .connect(),
            )
            .map_err(|source| EnvError::Connect {
                url: url.clone(),
                source,
            })?;
        let auth = Bearer(
            format!("Bearer {token}")
                .parse()
                .map_err(|_| EnvError::Other("bad token".into()))?,
        );
        let mut client = TrainingClient::with_interceptor(channel, auth)
            .max_decoding_message_size(256 << 20)
            .max_encoding_message_size(256 << 20);
        let created = rt
            .block_on(client.create_batch(pb::CreateBatchRequest {
                scenario: Some(pb::create_batch_request::Scenario::ScenarioName(scenario.into())),
                robots: robots as u32,
                episodes: envs as u32,
                seed_base,
                ..Default::default()
            }))?
            .into_inner();
        let _ = created.state;
        Ok(Self {
            rt,
            client,
            batch_id: created.batch_id,
            envs,
            robots,
            _server: embedded,
        })
    }

    /// Resets every episode to the given seeds.
    pub fn reset(&mut self, seeds: Vec<u64>) -> Result<Batch, EnvError> {
        let req = pb::ResetBatchRequest {
            batch_id: self.batch_id.clone(),
            seeds,
        };
        let state = self.rt.block_on(self.client.reset_batch(req))?.into_inner();
        decode(&state, self.robots)
    }

    /// Steps with actions `[E·n]` (robot-frame twists, within the limits).
    pub fn step(&mut self, actions: Vec<pb::Twist>) -> Result<Batch, EnvError> {
        let req = pb::StepBatchRequest {
            batch_id: self.batch_id.clone(),
            actions,
        };
        let state = self.rt.block_on(self.client.step_batch(req))?.into_inner();
        decode(&state, self.robots)
    }
}

fn decode(state: &pb::BatchState, robots: usize) -> Result<Batch, EnvError> {
    let e = state.episodes.len();
    let mut b = Batch {
        vectors: Vec::with_capacity(e * robots * VECTOR_DIM),
        grids: Vec::with_capacity(e * robots * GRID_CHANNELS * GRID_CELLS),
        ..Batch::default()
    };
    for ep in &state.episodes {
        if ep.observations.len() != robots {
            return Err(EnvError::Other(format!(
                "an episode has {} robots, expected {robots}",
                ep.observations.len()
            )));
        }
        let start = b.vectors.len();
        for o in &ep.observations {
            let obs = convert::observation_from(o).map_err(EnvError::Other)?;
            b.vectors.extend_from_slice(&obs.vector);
            b.grids.extend_from_slice(&obs.grids);
        }
        b.global_vectors.extend_from_slice(&b.vectors[start..]);
        b.global_vectors.extend_from_slice(&ep.privileged);
        b.rewards.push(ep.reward);
        b.terminated.push(ep.terminated);
        b.truncated.push(ep.truncated);
        if let Some(m) = ep.final_metrics {
            b.finished.push(m);
        }
    }
    Ok(b)
}
