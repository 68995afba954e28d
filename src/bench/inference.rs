//! `towline bench inference`: the ONNX actor's inference time against team
//! size (the paper's Fig. 11). Each robot runs its own actor at batch 1 on
//! its own observation — decentralized execution, so a robot's time does not
//! grow with the team; for comparison, one session running the whole team
//! as one batch (what a central controller would do).

use std::path::Path;
use std::time::Instant;

use serde::Serialize;
use towline_server::world::scenario::Scenario;
use towline_server::world::{Episode, EpisodeConfig};

use towline_agent::onnx_policy::OnnxPolicy;
use towline_agent::shield::ShieldConfig;
use towline_core::policy::Policy;

use super::median;

/// One team size's figures.
#[derive(Clone, Debug, Serialize)]
pub struct InferenceRow {
    /// Robots.
    pub robots: usize,
    /// Median time of one robot's decision, batch 1 (µs).
    pub per_robot_us: f64,
    /// Median time of the slowest robot in a team step, each at batch 1 (µs).
    pub team_step_us: f64,
    /// Median time of the whole team as one batch in one session (µs).
    pub batched_us: f64,
    /// Median time of the safety shield judging one robot's command (µs),
    /// on top of its inference.
    pub shield_us: f64,
}

/// Measures team sizes `sizes` with `reps` repetitions each.
pub fn run(model: &Path, sizes: &[usize], reps: usize) -> Result<Vec<InferenceRow>, String> {
    let mut single = OnnxPolicy::load(model)?;
    let mut batched = OnnxPolicy::load(model)?;
    let shield = ShieldConfig::default();
    let mut rows = Vec::new();
    for &n in sizes {
        let scenario = Scenario::named("random").map_err(|e| e.to_string())?;
        let episode = Episode::new(EpisodeConfig::new(scenario, n, 0)).map_err(|e| e.to_string())?;
        let obs = episode.observations();
        let hidden = single.initial_hidden();
        // Warm up.
        for o in obs {
            single.act(o, &hidden);
        }
        let (mut per_robot, mut team, mut shielding) = (Vec::new(), Vec::new(), Vec::new());
        for _ in 0..reps {
            let mut slowest = 0.0f64;
            for o in obs {
                let t = Instant::now();
                let out = single.act(o, &hidden);
                let us = t.elapsed().as_secs_f64() * 1e6;
                per_robot.push(us);
                slowest = slowest.max(us);
                let t = Instant::now();
                std::hint::black_box(shield.filter(o, out.command));
                shielding.push(t.elapsed().as_secs_f64() * 1e6);
            }
            team.push(slowest);
        }
        let vector: Vec<f32> = obs.iter().flat_map(|o| o.vector).collect();
        let grids: Vec<f32> = obs.iter().flat_map(|o| o.grids.iter().map(|&c| f32::from(c))).collect();
        let h = vec![0.0; n * hidden.len()];
        batched.run(&vector, &grids, &h, n)?;
        let mut whole = Vec::new();
        for _ in 0..reps {
            let t = Instant::now();
            batched.run(&vector, &grids, &h, n)?;
            whole.push(t.elapsed().as_secs_f64() * 1e6);
        }
        rows.push(InferenceRow {
            robots: n,
            per_robot_us: median(per_robot),
            team_step_us: median(team),
            batched_us: median(whole),
            shield_us: median(shielding),
        });
    }
    Ok(rows)
}
