//! Running normalization of value targets (MAPPO's ValueNorm): the critic
//! predicts normalized values; returns are normalized with running
//! statistics for the loss and values denormalized for GAE.

use serde::{Deserialize, Serialize};

/// Running mean and variance with a debiased exponential decay.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ValueNorm {
    beta: f64,
    mean: f64,
    mean_sq: f64,
    debias: f64,
}

impl Default for ValueNorm {
    fn default() -> Self {
        Self {
            beta: 0.99999,
            mean: 0.0,
            mean_sq: 0.0,
            debias: 0.0,
        }
    }
}

impl ValueNorm {
    /// Folds a batch of returns into the statistics.
    pub fn update(&mut self, xs: &[f32]) {
        if xs.is_empty() {
            return;
        }
        let n = xs.len() as f64;
        let m = xs.iter().map(|&x| x as f64).sum::<f64>() / n;
        let sq = xs.iter().map(|&x| (x as f64).powi(2)).sum::<f64>() / n;
        // The reference uses a per-batch weight of (1 − β); with its default
        // β of 0.99999 the statistics follow the data slowly but surely.
        let w = 1.0 - self.beta;
        self.mean = self.mean * (1.0 - w) + m * w;
        self.mean_sq = self.mean_sq * (1.0 - w) + sq * w;
        self.debias = self.debias * (1.0 - w) + w;
    }

    fn stats(&self) -> (f64, f64) {
        let d = self.debias.max(1e-5);
        let mean = self.mean / d;
        let var = (self.mean_sq / d - mean * mean).max(1e-2);
        (mean, var.sqrt())
    }

    /// x → (x − μ) / σ.
    pub fn normalize(&self, x: f32) -> f32 {
        let (m, s) = self.stats();
        ((x as f64 - m) / s) as f32
    }

    /// x → x·σ + μ.
    pub fn denormalize(&self, x: f32) -> f32 {
        let (m, s) = self.stats();
        (x as f64 * s + m) as f32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_tracks_the_data() {
        let mut n = ValueNorm {
            beta: 0.9,
            ..ValueNorm::default()
        };
        for _ in 0..200 {
            n.update(&[2.0, 4.0, 6.0]);
        }
        assert!(n.normalize(4.0).abs() < 1e-3);
        assert!((n.denormalize(n.normalize(5.5)) - 5.5).abs() < 1e-4);
        // std of {2, 4, 6} is 1.633
        assert!((n.normalize(4.0 + 1.633) - 1.0).abs() < 1e-2);
    }
}
