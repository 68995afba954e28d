//! The training plane: batched reset and step of many episodes per call.
//! Stepping runs on a blocking thread so the server's other streams keep
//! their latency.

use std::sync::Arc;

use tonic::{Request, Response, Status};
use towline_proto::v1 as pb;
use towline_proto::v1::training_server::Training;

use super::convert::{self, PACKED_GRID_BYTES};
use super::to_status;
use crate::host::registry::Host;
use crate::host::training::{StepResult, TrainingBatch};
use crate::host::BatchId;
use crate::world::observe::VECTOR_DIM;
use crate::world::{EndCause, Episode};

/// The training service.
pub struct TrainingService {
    host: Arc<Host>,
}

impl TrainingService {
    /// Over `host`.
    pub fn new(host: Arc<Host>) -> Self {
        Self { host }
    }
}

fn batch_id(s: &str) -> Result<BatchId, Status> {
    s.parse().map_err(to_status)
}

/// One episode's rows of a [`pb::BatchState`], built on the worker that
/// stepped it.
struct EpisodeRows {
    vectors: Vec<f32>,
    grids: Vec<u8>,
    privileged: Vec<f32>,
    reward: f32,
    end: Option<EndCause>,
    final_metrics: Option<pb::Metrics>,
    seed: u64,
    tick: u64,
}

fn episode_rows(e: &Episode, seed: u64, r: Option<&StepResult>) -> EpisodeRows {
    let observations = e.observations();
    let mut vectors = Vec::with_capacity(observations.len() * VECTOR_DIM);
    let mut grids = Vec::with_capacity(observations.len() * PACKED_GRID_BYTES);
    for o in observations {
        vectors.extend_from_slice(&o.vector);
        convert::pack_bits_into(&o.grids, &mut grids);
    }
    EpisodeRows {
        vectors,
        grids,
        privileged: e.privileged(),
        reward: r.map_or(0.0, |r| r.reward),
        end: r.and_then(|r| r.end),
        final_metrics: r.and_then(|r| r.final_metrics.as_ref().map(convert::metrics)),
        seed,
        tick: e.metrics().steps,
    }
}

/// The batch's episodes' rows as one [`pb::BatchState`] (concatenated in
/// episode order).
fn batch_state(rows: Vec<EpisodeRows>, robots: usize) -> pb::BatchState {
    let n = rows.len();
    let privileged_dim = rows.first().map_or(0, |r| r.privileged.len());
    let mut grids = Vec::with_capacity(n * robots * PACKED_GRID_BYTES);
    let mut out = pb::BatchState {
        episodes: n as u32,
        robots: robots as u32,
        vectors: Vec::with_capacity(n * robots * VECTOR_DIM),
        privileged_dim: privileged_dim as u32,
        privileged: Vec::with_capacity(n * privileged_dim),
        rewards: Vec::with_capacity(n),
        terminated: Vec::with_capacity(n),
        truncated: Vec::with_capacity(n),
        seeds: Vec::with_capacity(n),
        ticks: Vec::with_capacity(n),
        ..Default::default()
    };
    for (k, r) in rows.into_iter().enumerate() {
        out.vectors.extend_from_slice(&r.vectors);
        grids.extend_from_slice(&r.grids);
        out.privileged.extend_from_slice(&r.privileged);
        out.rewards.push(r.reward);
        out.terminated.push(r.end.is_some_and(|c| c != EndCause::Timeout));
        out.truncated.push(r.end == Some(EndCause::Timeout));
        out.seeds.push(r.seed);
        out.ticks.push(r.tick);
        if let Some(end) = &r.end {
            out.ended.push(pb::EndedEpisode {
                episode: k as u32,
                end: Some(convert::end_cause(end)),
                final_metrics: r.final_metrics,
            });
        }
    }
    out.grids = grids.into();
    out
}

/// Every episode's state after a create or reset, built on the batch's
/// threads.
fn state(batch: &TrainingBatch) -> pb::BatchState {
    batch_state(batch.map(|e, seed| episode_rows(e, seed, None)), batch.robots())
}

#[tonic::async_trait]
impl Training for TrainingService {
    async fn create_batch(
        &self,
        req: Request<pb::CreateBatchRequest>,
    ) -> Result<Response<pb::CreateBatchResponse>, Status> {
        let r = req.into_inner();
        let (name, json) = match &r.scenario {
            Some(pb::create_batch_request::Scenario::ScenarioName(n)) => (Some(n.as_str()), None),
            Some(pb::create_batch_request::Scenario::ScenarioJson(j)) => (None, Some(j.as_str())),
            None => (None, None),
        };
        let template = convert::episode_config(name, json, r.robots, 0, r.randomization.as_ref())?;
        let max = self.host.limits().max_batch_episodes;
        if r.episodes == 0 {
            return Err(Status::invalid_argument("episodes: must be at least 1"));
        }
        if r.episodes as usize > max {
            return Err(Status::resource_exhausted(format!(
                "episodes: {} is above this server's limit of {max}",
                r.episodes
            )));
        }
        // More threads than cores only costs: a request for more gets every core.
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let threads = if r.threads == 0 {
            cores
        } else {
            (r.threads as usize).min(cores)
        };
        let (episodes, seed_base) = (r.episodes as usize, r.seed_base);
        let batch = tokio::task::spawn_blocking(move || TrainingBatch::new(template, episodes, seed_base, threads))
            .await
            .map_err(|e| Status::internal(format!("creating the batch failed: {e}")))?
            .map_err(to_status)?;
        let initial = state(&batch);
        let id = self.host.create_batch(batch).map_err(to_status)?;
        Ok(Response::new(pb::CreateBatchResponse {
            batch_id: id.to_string(),
            state: Some(initial),
        }))
    }

    async fn reset_batch(&self, req: Request<pb::ResetBatchRequest>) -> Result<Response<pb::BatchState>, Status> {
        let r = req.into_inner();
        let batch = self.host.batch(batch_id(&r.batch_id)?).map_err(to_status)?;
        let mut guard = batch.lock_owned().await;
        let out = tokio::task::spawn_blocking(move || -> Result<pb::BatchState, Status> {
            guard.reset(&r.seeds).map_err(to_status)?;
            Ok(state(&guard))
        })
        .await
        .map_err(|e| Status::internal(format!("reset failed: {e}")))??;
        Ok(Response::new(out))
    }

    async fn step_batch(&self, req: Request<pb::StepBatchRequest>) -> Result<Response<pb::BatchState>, Status> {
        let r = req.into_inner();
        let batch = self.host.batch(batch_id(&r.batch_id)?).map_err(to_status)?;
        let actions: Vec<_> = r.actions.iter().map(|a| convert::twist_from(Some(a))).collect();
        let mut guard = batch.lock_owned().await;
        let out = tokio::task::spawn_blocking(move || -> Result<pb::BatchState, Status> {
            // Each episode's rows are built by the worker that stepped it.
            let rows = guard
                .step_map(&actions, |e, seed, r| episode_rows(e, seed, Some(r)))
                .map_err(to_status)?;
            Ok(batch_state(rows, guard.robots()))
        })
        .await
        .map_err(|e| Status::internal(format!("step failed: {e}")))??;
        Ok(Response::new(out))
    }

    async fn close_batch(
        &self,
        req: Request<pb::CloseBatchRequest>,
    ) -> Result<Response<pb::CloseBatchResponse>, Status> {
        self.host
            .close_batch(batch_id(&req.get_ref().batch_id)?)
            .map_err(to_status)?;
        Ok(Response::new(pb::CloseBatchResponse {}))
    }
}
