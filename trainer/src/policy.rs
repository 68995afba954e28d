//! The trained actor as a decentralized policy (in-process, candle): the
//! checkpoint's weights, one robot's observation in, the Gaussian's mean as
//! the command (or a sample of it, with an [`ActionSampler`]), the GRU state
//! carried along.

use std::collections::HashMap;
use std::path::Path;
use std::sync::Arc;

use candle_core::{DType, Device, Tensor};
use rand::SeedableRng;
use towline_core::policy::{choose_command, ActionDistribution, ActionSampler, Policy, PolicyOutput};
use towline_server::world::observe::{Observation, GRID_CELLS, GRID_CHANNELS, VECTOR_DIM};

use crate::error::TrainError;
use crate::nets::Actor;

/// Every tensor of the checkpoint in `dir` (`checkpoint.safetensors`), by name.
pub fn load_checkpoint_tensors(dir: &Path) -> Result<HashMap<String, Tensor>, TrainError> {
    let path = dir.join("checkpoint.safetensors");
    candle_core::safetensors::load(&path, &Device::Cpu).map_err(|e| TrainError::Checkpoint {
        path: path.display().to_string(),
        problem: e.to_string(),
    })
}

/// The action distribution of the run whose checkpoint is in `dir`
/// (`checkpoint.json`'s `config.action_distribution`; absent: clipped).
fn checkpoint_distribution(dir: &Path) -> Result<ActionDistribution, TrainError> {
    let path = dir.join("checkpoint.json");
    let fail = |problem: String| TrainError::Checkpoint {
        path: path.display().to_string(),
        problem,
    };
    let text = std::fs::read_to_string(&path).map_err(|e| fail(e.to_string()))?;
    let meta: serde_json::Value = serde_json::from_str(&text).map_err(|e| fail(e.to_string()))?;
    match meta.pointer("/config/action_distribution") {
        None => Ok(ActionDistribution::Clipped),
        Some(v) => serde_json::from_value(v.clone()).map_err(|e| fail(format!("config.action_distribution: {e}"))),
    }
}

/// Loads the actor of the checkpoint in `dir` (`checkpoint.safetensors`,
/// its distribution from `checkpoint.json`).
pub fn load_actor(dir: &Path) -> Result<Actor, TrainError> {
    let tensors = load_checkpoint_tensors(dir)?;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(0);
    let mut actor = Actor::new(&mut rng, &Device::Cpu)?;
    actor.distribution = checkpoint_distribution(dir)?;
    actor
        .params
        .restore(&tensors, "param/")
        .map_err(|e| TrainError::Checkpoint {
            path: dir.join("checkpoint.safetensors").display().to_string(),
            problem: e,
        })?;
    Ok(actor)
}

/// One robot's instance of the trained actor.
pub struct ActorPolicy {
    actor: Arc<Actor>,
    sampler: Option<ActionSampler>,
}

impl ActorPolicy {
    /// A policy sharing `actor`'s weights; it samples its commands with
    /// `sampler` when given, else sends the Gaussian's mean.
    pub fn new(actor: Arc<Actor>, sampler: Option<ActionSampler>) -> Self {
        Self { actor, sampler }
    }

    fn forward(&mut self, o: &Observation, hidden: &[f32]) -> candle_core::Result<PolicyOutput> {
        let dev = Device::Cpu;
        let v = Tensor::from_slice(&o.vector, (1, VECTOR_DIM), &dev)?;
        let g = Tensor::from_slice(&o.grids, (1, GRID_CHANNELS * GRID_CELLS), &dev)?;
        let h = if hidden.len() == 128 {
            Tensor::from_slice(hidden, (1, 128), &dev)?
        } else {
            Tensor::zeros((1, 128), DType::F32, &dev)?
        };
        let (mean, std, next) = self.actor.step(&v, &g, &h)?;
        let mean: Vec<f32> = mean.flatten_all()?.to_vec1()?;
        let std: Vec<f32> = std.flatten_all()?.to_vec1()?;
        Ok(PolicyOutput {
            command: choose_command(self.sampler.as_mut(), self.actor.distribution, &mean, &std),
            std: [std[0], std[1], std[2]],
            hidden: next.flatten_all()?.to_vec1()?,
        })
    }
}

impl Policy for ActorPolicy {
    fn initial_hidden(&self) -> Vec<f32> {
        vec![0.0; 128]
    }

    fn act(&mut self, observation: &Observation, hidden: &[f32]) -> PolicyOutput {
        // A tensor error here is a bug in shapes fixed at compile time; stop
        // the robot rather than panic.
        self.forward(observation, hidden).unwrap_or(PolicyOutput {
            command: Default::default(),
            std: [0.0; 3],
            hidden: hidden.to_vec(),
        })
    }
}
