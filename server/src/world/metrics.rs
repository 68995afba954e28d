//! Episode metrics as in the paper's Table I: success, cause of end, duration,
//! average load speed and mean pairwise heading cosine similarity.

use serde::{Deserialize, Serialize};

use super::geometry::Pose2;
use super::reward::EndCause;

/// Metrics of one episode (so far, or final once `end` is set).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Whether the load reached the goal.
    pub success: bool,
    /// Why the episode ended; `None` while it runs.
    pub end: Option<EndCause>,
    /// Simulated time (s).
    pub duration: f32,
    /// Control steps taken.
    pub steps: u64,
    /// Distance the load travelled / duration (m/s).
    pub avg_load_speed: f32,
    /// Mean over steps of the mean over robot pairs of cos(θ_i − θ_j); 1 for
    /// a single robot.
    pub heading_cosine: f32,
}

/// Accumulates metrics step by step.
#[derive(Clone, Debug, Default)]
pub struct MetricsAccumulator {
    steps: u64,
    duration: f32,
    load_distance: f32,
    cosine_sum: f64,
}

impl MetricsAccumulator {
    /// Records one control step of `dt` seconds in which the load moved
    /// `load_moved` metres, with the robots' poses after the step.
    pub fn record(&mut self, dt: f32, load_moved: f32, robots: &[Pose2]) {
        self.steps += 1;
        self.duration += dt;
        self.load_distance += load_moved;
        self.cosine_sum += heading_cosine(robots) as f64;
    }

    /// The metrics so far, with `end` as the cause of end.
    pub fn metrics(&self, end: Option<EndCause>) -> EpisodeMetrics {
        EpisodeMetrics {
            success: matches!(end, Some(EndCause::Goal)),
            end,
            duration: self.duration,
            steps: self.steps,
            avg_load_speed: if self.duration > 0.0 {
                self.load_distance / self.duration
            } else {
                0.0
            },
            heading_cosine: if self.steps > 0 {
                (self.cosine_sum / self.steps as f64) as f32
            } else {
                1.0
            },
        }
    }
}

/// Mean over unordered robot pairs of cos(θ_i − θ_j); 1 with fewer than two robots.
pub fn heading_cosine(robots: &[Pose2]) -> f32 {
    let n = robots.len();
    if n < 2 {
        return 1.0;
    }
    let mut sum = 0.0;
    for i in 0..n {
        for j in i + 1..n {
            sum += (robots[i].yaw - robots[j].yaw).cos();
        }
    }
    sum / (n * (n - 1) / 2) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_similarity_of_headings() {
        let same = [Pose2::new(0.0, 0.0, 0.5), Pose2::new(1.0, 0.0, 0.5)];
        assert!((heading_cosine(&same) - 1.0).abs() < 1e-6);
        let opposite = [Pose2::new(0.0, 0.0, 0.0), Pose2::new(1.0, 0.0, std::f32::consts::PI)];
        assert!((heading_cosine(&opposite) + 1.0).abs() < 1e-6);
        let three = [
            Pose2::new(0.0, 0.0, 0.0),
            Pose2::new(0.0, 0.0, std::f32::consts::FRAC_PI_2),
            Pose2::new(0.0, 0.0, 0.0),
        ];
        // pairs: 0, 1, 0 → 1/3
        assert!((heading_cosine(&three) - 1.0 / 3.0).abs() < 1e-6);
        let mut m = MetricsAccumulator::default();
        m.record(0.1, 0.05, &same);
        m.record(0.1, 0.03, &opposite);
        let out = m.metrics(Some(EndCause::Goal));
        assert!(out.success);
        assert!((out.avg_load_speed - 0.4).abs() < 1e-5);
        assert!(out.heading_cosine.abs() < 1e-6);
    }
}
