//! `progress.csv`: one row per update, the figures of [`UpdateLog`] under
//! CleanRL's metric names.

use std::io::Write;
use std::path::Path;

use crate::mappo::UpdateLog;

/// CSV header of `progress.csv` (the metric names).
pub const CSV_HEADER: &str = "update,agent_steps,charts/success_rate,episodes,charts/episode_length,charts/reward,losses/policy_loss,losses/value_loss,losses/entropy,losses/approx_kl,charts/sps,time/env_s,time/learn_s";

/// `dir/progress.csv` opened for appending, with its header when new.
pub fn open_progress(dir: &Path) -> std::io::Result<std::fs::File> {
    let path = dir.join("progress.csv");
    let new_file = !path.exists();
    let mut csv = std::fs::OpenOptions::new().create(true).append(true).open(&path)?;
    if new_file {
        writeln!(csv, "{CSV_HEADER}")?;
    }
    Ok(csv)
}

/// One `progress.csv` row.
pub fn row(l: &UpdateLog) -> String {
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
