//! A training run on disk: its folder holds `config.json` (written first),
//! `progress.csv` (one row per update), TensorBoard event files (the same
//! figures) and the checkpoint. Starting a run in
//! a folder that has a checkpoint resumes it.

use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use crate::mappo::{PpoConfig, TrainError, Trainer, UpdateLog};

/// CSV header of `progress.csv` (the metric names).
pub const CSV_HEADER: &str = "update,agent_steps,charts/success_rate,episodes,charts/episode_length,charts/reward,losses/policy_loss,losses/value_loss,losses/entropy,losses/approx_kl,charts/sps,time/env_s,time/learn_s";

fn row(l: &UpdateLog) -> String {
    format!(
        "{},{},{:.4},{},{:.2},{:.5},{:.5},{:.5},{:.5},{:.6},{:.1},{:.3},{:.3}",
        l.update,
        l.agent_steps,
        l.success_rate,
        l.episodes,
        l.episode_length,
        l.reward,
        l.policy_loss,
        l.value_loss,
        l.entropy,
        l.approx_kl,
        l.sps,
        l.env_seconds,
        l.learn_seconds
    )
}

/// Runs (or resumes) training in `dir` until the config's agent-step budget,
/// `max_updates` more updates, or `stop` is set; checkpoints every
/// `checkpoint_minutes` and at the end. `on_update` sees every update.
pub fn run(
    dir: &Path,
    config: PpoConfig,
    server: Option<(&str, &str)>,
    max_updates: Option<u64>,
    stop: &AtomicBool,
    mut on_update: impl FnMut(&Trainer, &UpdateLog),
) -> Result<Trainer, TrainError> {
    let io = |e: std::io::Error| TrainError::Checkpoint {
        path: dir.display().to_string(),
        problem: e.to_string(),
    };
    std::fs::create_dir_all(dir).map_err(io)?;
    let mut trainer = if dir.join("checkpoint.json").exists() {
        Trainer::resume(dir, server)?
    } else {
        let text = serde_json::to_string_pretty(&config).map_err(|e| TrainError::Config(e.to_string()))?;
        std::fs::write(dir.join("config.json"), text).map_err(io)?;
        Trainer::new(config, server)?
    };
    let csv_path = dir.join("progress.csv");
    let new_file = !csv_path.exists();
    let mut csv = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&csv_path)
        .map_err(io)?;
    if new_file {
        writeln!(csv, "{CSV_HEADER}").map_err(io)?;
    }
    let mut events = crate::tensorboard::EventWriter::create(dir).map_err(io)?;
    let mut last_save = Instant::now();
    let mut done = 0u64;
    while trainer.progress.agent_steps < trainer.config.total_agent_steps
        && max_updates.is_none_or(|m| done < m)
        && !stop.load(Ordering::SeqCst)
    {
        let log = trainer.iterate()?;
        writeln!(csv, "{}", row(&log)).map_err(io)?;
        csv.flush().map_err(io)?;
        let scalars = [
            ("charts/success_rate", log.success_rate),
            ("charts/episode_length", log.episode_length),
            ("charts/reward", log.reward),
            ("charts/sps", log.sps),
            ("losses/policy_loss", log.policy_loss),
            ("losses/value_loss", log.value_loss),
            ("losses/entropy", log.entropy),
            ("losses/approx_kl", log.approx_kl),
            ("curriculum/team_size", trainer.config.robots as f32),
        ];
        events.scalars(log.agent_steps as i64, &scalars).map_err(io)?;
        on_update(&trainer, &log);
        done += 1;
        if last_save.elapsed().as_secs_f64() >= trainer.config.checkpoint_minutes * 60.0 {
            trainer.save(dir)?;
            last_save = Instant::now();
        }
    }
    trainer.save(dir)?;
    Ok(trainer)
}
