//! Rehearsal: a curriculum stage keeps practising the smaller team sizes.
//!
//! Beside a stage of n robots, `rehearsal_envs` episodes of each rehearsed
//! team (by default every size 1..n on the stage's scenario; in a
//! curriculum, every earlier stage's size on that stage's scenario) run as
//! their own MAPPO trainers (their own episodes, critic, value normalizer
//! and optimizer, in `rehearsal-{k}robots/` under the stage's folder, or
//! `rehearsal-{k}robots-{scenario}/` for a scenario other than the
//! stage's). After each update of the stage, each of them takes the shared
//! actor, makes one PPO update on its own rollout, and hands the actor back.
//! Its actor learning rate is the stage's scaled by its share of the
//! samples, so a rehearsal sample weighs about what a stage sample does.
//! With `overlap` their rollouts are collected by weights up to one cycle
//! old, which the decoupled objective already weights for.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::config::PpoConfig;
use crate::env::ServerSpec;
use crate::error::TrainError;
use crate::mappo::{Trainer, UpdateLog};
use crate::nets::Actor;

/// A team a stage rehearses: its size and the scenario of its episodes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RehearsedTeam {
    /// Team size.
    pub robots: usize,
    /// Scenario name or file.
    pub scenario: String,
}

/// One rehearsed team's trainer.
struct Team {
    dir: PathBuf,
    trainer: Trainer,
    csv: File,
}

/// The rehearsal trainers of one stage (none when `rehearsal_envs` is 0
/// or the stage has one robot).
pub struct Rehearsal {
    teams: Vec<Team>,
}

/// The folder of `team`'s rehearsal inside the folder of a stage whose
/// config is `config`.
pub fn rehearsal_dir(stage_dir: &Path, config: &PpoConfig, team: &RehearsedTeam) -> PathBuf {
    let robots = team.robots;
    if team.scenario == config.scenario {
        stage_dir.join(format!("rehearsal-{robots}robots"))
    } else {
        let name = crate::run::folder_name(&team.scenario);
        stage_dir.join(format!("rehearsal-{robots}robots-{name}"))
    }
}

/// The rehearsal config of `team` for a stage's `config`.
fn team_config(config: &PpoConfig, team: &RehearsedTeam) -> PpoConfig {
    let robots = team.robots;
    let share = (config.rehearsal_envs * robots) as f64 / (config.envs * config.robots) as f64;
    PpoConfig {
        robots,
        envs: config.rehearsal_envs,
        actor_lr: config.actor_lr * share,
        seed: config.seed.wrapping_add(7_919 * robots as u64),
        scenario: team.scenario.clone(),
        total_agent_steps: u64::MAX,
        rehearsal_envs: 0,
        distill_coef: 0.0,
        ..config.clone()
    }
}

impl Rehearsal {
    /// Starts (or resumes, from each team's checkpoint in `stage_dir`) the
    /// rehearsal of `rehearsed` beside a stage whose config is `config`
    /// (none when its `rehearsal_envs` is 0).
    pub fn start(
        stage_dir: &Path,
        config: &PpoConfig,
        rehearsed: &[RehearsedTeam],
        servers: &[ServerSpec],
    ) -> Result<Self, TrainError> {
        let rehearsed = if config.rehearsal_envs == 0 { &[][..] } else { rehearsed };
        let mut teams = Vec::with_capacity(rehearsed.len());
        for team in rehearsed {
            let dir = rehearsal_dir(stage_dir, config, team);
            let io = |e: std::io::Error| TrainError::Checkpoint {
                path: dir.display().to_string(),
                problem: e.to_string(),
            };
            std::fs::create_dir_all(&dir).map_err(io)?;
            let trainer = if dir.join("checkpoint.json").exists() {
                Trainer::resume(&dir, servers)?
            } else {
                Trainer::new(team_config(config, team), servers)?
            };
            let csv = crate::progress::open_progress(&dir).map_err(io)?;
            teams.push(Team { dir, trainer, csv });
        }
        Ok(Self { teams })
    }

    /// One PPO update of each rehearsed team size on `actor`, in turn
    /// (each appends its row to its `progress.csv`); their logs.
    pub fn update(&mut self, actor: &Actor) -> Result<Vec<UpdateLog>, TrainError> {
        let mut logs = Vec::with_capacity(self.teams.len());
        for team in &mut self.teams {
            let shared = |e: String| TrainError::Config(format!("rehearsal: {e}"));
            team.trainer.actor.params.copy_from(&actor.params).map_err(shared)?;
            let log = team.trainer.iterate()?;
            actor.params.copy_from(&team.trainer.actor.params).map_err(shared)?;
            writeln!(team.csv, "{}", crate::progress::row(&log))
                .and_then(|()| team.csv.flush())
                .map_err(|e| TrainError::Checkpoint {
                    path: team.dir.join("progress.csv").display().to_string(),
                    problem: e.to_string(),
                })?;
            logs.push(log);
        }
        Ok(logs)
    }

    /// Each rehearsed team's name, in the order of [`Rehearsal::update`]'s
    /// logs: its folder's name after `rehearsal-` (`1robots`, or
    /// `1robots-random` on a scenario other than the stage's), so two teams
    /// of one size never share a name.
    pub fn team_names(&self) -> Vec<String> {
        self.teams
            .iter()
            .map(|t| {
                let folder = t.dir.file_name().unwrap_or_default().to_string_lossy();
                folder.trim_start_matches("rehearsal-").to_string()
            })
            .collect()
    }

    /// Checkpoints every team (atomically, as [`Trainer::save`]).
    pub fn save(&self) -> Result<(), TrainError> {
        for team in &self.teams {
            team.trainer.save(&team.dir)?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_rehearsal_team_gets_the_stage_config_with_its_size_and_its_share_of_the_learning_rate() {
        let stage = PpoConfig {
            robots: 2,
            envs: 64,
            rehearsal_envs: 32,
            actor_lr: 1e-3,
            distill_coef: 1.0,
            ..PpoConfig::default()
        };
        let one = team_config(
            &stage,
            &RehearsedTeam {
                robots: 1,
                scenario: "random".into(),
            },
        );
        assert_eq!((one.robots, one.envs, one.rehearsal_envs), (1, 32, 0));
        // 32 one-robot episodes against 64 two-robot ones: a quarter of the samples.
        assert!((one.actor_lr - 2.5e-4).abs() < 1e-12, "{}", one.actor_lr);
        assert_eq!(one.distill_coef, 0.0);
        assert_eq!(one.critic_lr, stage.critic_lr);
        assert_ne!(one.seed, stage.seed);
        // A team on another scenario than the stage's trains on its own, in
        // a folder that names it.
        let uturn_stage = PpoConfig {
            scenario: "u-turn".into(),
            ..stage
        };
        let random = RehearsedTeam {
            robots: 1,
            scenario: "random".into(),
        };
        assert_eq!(team_config(&uturn_stage, &random).scenario, "random");
        let dir = Path::new("s");
        assert_eq!(
            rehearsal_dir(dir, &uturn_stage, &random),
            dir.join("rehearsal-1robots-random")
        );
        assert_eq!(rehearsal_dir(dir, &one, &random), dir.join("rehearsal-1robots"));
    }
}
