//! The training plane: batched reset and step of many episodes per call.
//! Stepping runs outside the runtime's task queue so the server's other
//! streams keep their latency.

use std::panic::{catch_unwind, AssertUnwindSafe};
use std::sync::Arc;

use tokio::runtime::{Handle, RuntimeFlavor};
use tonic::{Request, Response, Status};
use towline_proto::v1 as pb;
use towline_proto::v1::training_server::Training;

use super::convert;
use super::grid_runs;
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

/// One episode's observations as rows of a [`pb::BatchState`].
#[derive(Default)]
struct ObservationRows {
    vectors: Vec<f32>,
    grid_runs: Vec<u8>,
    grid_run_counts: Vec<u32>,
    privileged: Vec<f32>,
}

impl ObservationRows {
    fn of(e: &Episode) -> Self {
        let observations = e.observations();
        let mut vectors = Vec::with_capacity(observations.len() * VECTOR_DIM);
        let mut runs = Vec::new();
        let mut counts = Vec::with_capacity(observations.len());
        for o in observations {
            vectors.extend_from_slice(&o.vector);
            counts.push(grid_runs::encode_into(&o.grids, &mut runs));
        }
        Self {
            vectors,
            grid_runs: runs,
            grid_run_counts: counts,
            privileged: e.privileged(),
        }
    }
}

/// One episode's rows of a [`pb::BatchState`], built on the worker that
/// stepped it.
struct EpisodeRows {
    rows: ObservationRows,
    /// The last state of the episode that ended at this step.
    ended: Option<ObservationRows>,
    reward: f32,
    end: Option<EndCause>,
    final_metrics: Option<pb::Metrics>,
    steps_left: u64,
    seed: u64,
    tick: u64,
}

fn episode_rows(e: &Episode, seed: u64, r: Option<&StepResult>, ended: Option<&Episode>) -> EpisodeRows {
    EpisodeRows {
        rows: ObservationRows::of(e),
        ended: ended.map(ObservationRows::of),
        reward: r.map_or(0.0, |r| r.reward),
        end: r.and_then(|r| r.end),
        final_metrics: r.and_then(|r| r.final_metrics.as_ref().map(convert::metrics)),
        steps_left: r.map_or(0, |r| r.steps_left),
        seed,
        tick: e.metrics().steps,
    }
}

/// The batch's episodes' rows as one [`pb::BatchState`] (concatenated in
/// episode order).
fn batch_state(rows: Vec<EpisodeRows>, robots: usize) -> pb::BatchState {
    let n = rows.len();
    let privileged_dim = rows.first().map_or(0, |r| r.rows.privileged.len());
    let mut runs = Vec::with_capacity(rows.iter().map(|r| r.rows.grid_runs.len()).sum());
    let mut out = pb::BatchState {
        episodes: n as u32,
        robots: robots as u32,
        vectors: Vec::with_capacity(n * robots * VECTOR_DIM),
        grid_run_counts: Vec::with_capacity(n * robots),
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
        out.vectors.extend_from_slice(&r.rows.vectors);
        runs.extend_from_slice(&r.rows.grid_runs);
        out.grid_run_counts.extend_from_slice(&r.rows.grid_run_counts);
        out.privileged.extend_from_slice(&r.rows.privileged);
        out.rewards.push(r.reward);
        out.terminated.push(r.end.is_some_and(|c| c != EndCause::Timeout));
        out.truncated.push(r.end == Some(EndCause::Timeout));
        out.seeds.push(r.seed);
        out.ticks.push(r.tick);
        if let Some(end) = &r.end {
            let last = r.ended.unwrap_or_default();
            out.ended.push(pb::EndedEpisode {
                episode: k as u32,
                end: Some(convert::end_cause(end)),
                final_metrics: r.final_metrics,
                steps_left: r.steps_left,
                final_vectors: last.vectors,
                final_grid_runs: last.grid_runs.into(),
                final_grid_run_counts: last.grid_run_counts,
                final_privileged: last.privileged,
            });
        }
    }
    out.grid_runs = runs.into();
    out
}

/// Every episode's state after a create or reset, built on the batch's
/// threads.
fn state(batch: &TrainingBatch) -> pb::BatchState {
    batch_state(batch.map(|e, seed| episode_rows(e, seed, None, None)), batch.robots())
}

/// Runs `f`, a batch's reset or step (milliseconds of CPU), so that the
/// runtime's other tasks keep their workers: in place on a multi-thread
/// runtime (this worker hands its queue to another and the call costs no
/// thread hand-off each way: 78 → 83 % of in-process stepping in a
/// seven-run A/B, README "Performance"), on a blocking thread on a
/// current-thread one. A panic in `f` answers INTERNAL and touches nothing
/// else.
async fn off_the_runtime<T: Send + 'static>(
    what: &'static str,
    f: impl FnOnce() -> Result<T, Status> + Send + 'static,
) -> Result<T, Status> {
    let contained = move || {
        catch_unwind(AssertUnwindSafe(f)).unwrap_or_else(|_| {
            Err(Status::internal(format!(
                "{what} failed: the batch's stepping panicked"
            )))
        })
    };
    if Handle::current().runtime_flavor() == RuntimeFlavor::MultiThread {
        tokio::task::block_in_place(contained)
    } else {
        tokio::task::spawn_blocking(contained)
            .await
            .map_err(|e| Status::internal(format!("{what} failed: {e}")))?
    }
}

#[tonic::async_trait]
impl Training for TrainingService {
    async fn create_batch(
        &self,
        req: Request<pb::CreateBatchRequest>,
    ) -> Result<Response<pb::CreateBatchResponse>, Status> {
        let r = req.into_inner();
        let template = convert::episode_config(convert::EpisodeRequest::from(&r))?;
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
        let out = off_the_runtime("reset", move || {
            guard.reset(&r.seeds).map_err(to_status)?;
            Ok(state(&guard))
        })
        .await?;
        Ok(Response::new(out))
    }

    async fn step_batch(&self, req: Request<pb::StepBatchRequest>) -> Result<Response<pb::BatchState>, Status> {
        let r = req.into_inner();
        let batch = self.host.batch(batch_id(&r.batch_id)?).map_err(to_status)?;
        let actions: Vec<_> = r.actions.iter().map(|a| convert::twist_from(Some(a))).collect();
        let mut guard = batch.lock_owned().await;
        let out = off_the_runtime("step", move || {
            // Each episode's rows are built by the worker that stepped it.
            let rows = guard
                .step_map(&actions, |e, seed, r, ended| episode_rows(e, seed, Some(r), ended))
                .map_err(to_status)?;
            Ok(batch_state(rows, guard.robots()))
        })
        .await?;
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn batch_work_runs_on_either_runtime_and_a_panic_answers_internal() {
        let multi = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .build()
            .unwrap();
        let single = tokio::runtime::Builder::new_current_thread().build().unwrap();
        for rt in [&multi, &single] {
            assert_eq!(rt.block_on(off_the_runtime("step", || Ok(7))).unwrap(), 7);
            let err = rt
                .block_on(off_the_runtime("step", || -> Result<(), Status> { panic!("boom") }))
                .unwrap_err();
            assert_eq!(err.code(), tonic::Code::Internal);
            assert!(err.message().starts_with("step failed"), "{}", err.message());
            // The runtime still serves after the panic.
            assert_eq!(rt.block_on(off_the_runtime("reset", || Ok(8))).unwrap(), 8);
        }
    }
}
