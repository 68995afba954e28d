//! The training plane: batched reset and step of many episodes per call.
//! Stepping runs on a blocking thread so the server's other streams keep
//! their latency.

use std::sync::Arc;

use tonic::{Request, Response, Status};
use towline_proto::v1 as pb;
use towline_proto::v1::training_server::Training;

use super::{convert, to_status};
use crate::host::registry::Host;
use crate::host::training::{StepResult, TrainingBatch};
use crate::host::BatchId;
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

/// One episode's state on the wire.
fn episode_step(e: &Episode, seed: u64, r: Option<&StepResult>) -> pb::EpisodeStep {
    let end = r.and_then(|r| r.end);
    let tick = e.metrics().steps;
    pb::EpisodeStep {
        observations: e
            .observations()
            .iter()
            .map(|o| convert::observation(o, tick, e.time()))
            .collect(),
        privileged: e.privileged(),
        reward: r.map_or(0.0, |r| r.reward),
        terminated: end.is_some_and(|c| !matches!(c, EndCause::Timeout)),
        truncated: end.is_some_and(|c| matches!(c, EndCause::Timeout)),
        end: end.as_ref().map(convert::end_cause),
        final_metrics: r.and_then(|r| r.final_metrics.as_ref().map(convert::metrics)),
        seed,
    }
}

/// Every episode's state after a create or reset, encoded on the batch's
/// threads.
fn state(batch: &TrainingBatch) -> pb::BatchState {
    pb::BatchState {
        episodes: batch.map(|e, seed| episode_step(e, seed, None)),
    }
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
            // Each episode is encoded by the worker that stepped it.
            let episodes = guard
                .step_map(&actions, |e, seed, r| episode_step(e, seed, Some(r)))
                .map_err(to_status)?;
            Ok(pb::BatchState { episodes })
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
