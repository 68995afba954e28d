//! Replay files: JSON lines, a header with everything that determines the
//! episode (seed, scenario, parameters, clock), then one line per tick with
//! the events applied before the step, the commands applied, and the
//! resulting state. Written to `NAME.part` and renamed to `NAME` when the
//! episode ends, so a finished replay is never half-written.
//!
//! Re-running the recorded events and commands on a fresh episode of the
//! header's configuration reproduces the recorded states exactly
//! ([`verify`]).

use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::world::episode::Snapshot;
use crate::world::events::Event;
use crate::world::{Command, Episode, EpisodeConfig};

/// The first line of a replay.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Header {
    /// Always "header".
    pub kind: String,
    /// Replay format version (1).
    pub version: u32,
    /// The episode id on the server that recorded it.
    pub episode: String,
    /// Everything that determines the episode.
    pub config: EpisodeConfig,
    /// "lockstep" or "real_time".
    pub clock: String,
    /// Control period (s).
    pub control_dt: f32,
    /// The start state.
    pub start: Snapshot,
}

/// One tick of a replay.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TickRecord {
    /// Tick number after the step (1, 2, ...).
    pub tick: u64,
    /// Events applied before this step, in order.
    pub events: Vec<Event>,
    /// Commands applied in this step (robots not listed got zero).
    pub commands: Vec<Command>,
    /// Team reward of the step.
    pub reward: f32,
    /// The state after the step.
    pub state: Snapshot,
    /// Why the episode ended at this step, if it did (`goal`, `timeout`, …).
    pub end: Option<String>,
}

/// Writes a replay as the episode runs.
pub struct Recorder {
    out: BufWriter<std::fs::File>,
    part: PathBuf,
    path: PathBuf,
}

/// A replay could not be written, read or reproduced.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// File trouble.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// The error.
        source: std::io::Error,
    },
    /// A line is not what it should be.
    #[error("{path}: line {line}: {problem}")]
    Malformed {
        /// The file.
        path: String,
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        problem: String,
    },
    /// Re-running differs from the recording.
    #[error("{path}: tick {tick}: re-running gives a different state")]
    Diverged {
        /// The file.
        path: String,
        /// First tick that differs.
        tick: u64,
    },
}

impl Recorder {
    /// Starts writing `path` (through `path.part`) with its header.
    pub fn create(path: &Path, header: &Header) -> Result<Self, ReplayError> {
        let part = path.with_extension("jsonl.part");
        let io = |source| ReplayError::Io {
            path: part.display().to_string(),
            source,
        };
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let file = std::fs::File::create(&part).map_err(io)?;
        let mut r = Self {
            out: BufWriter::new(file),
            part: part.clone(),
            path: path.to_path_buf(),
        };
        r.line(header)?;
        Ok(r)
    }

    fn line<T: Serialize>(&mut self, value: &T) -> Result<(), ReplayError> {
        let io = |source| ReplayError::Io {
            path: self.part.display().to_string(),
            source,
        };
        let text = serde_json::to_string(value).map_err(|e| io(std::io::Error::other(e)))?;
        writeln!(self.out, "{text}").map_err(io)
    }

    /// Appends one tick, flushed, so that the file so far (`.part`) can be
    /// read while the episode runs (the Python environment's `render()`).
    pub fn tick(&mut self, record: &TickRecord) -> Result<(), ReplayError> {
        self.line(record)?;
        self.out.flush().map_err(|source| ReplayError::Io {
            path: self.part.display().to_string(),
            source,
        })
    }

    /// Flushes and moves the file to its final name.
    pub fn finish(mut self) -> Result<PathBuf, ReplayError> {
        let io = |source| ReplayError::Io {
            path: self.part.display().to_string(),
            source,
        };
        self.out.flush().map_err(io)?;
        std::fs::rename(&self.part, &self.path).map_err(io)?;
        Ok(self.path)
    }
}

/// A whole replay.
#[derive(Clone, Debug, PartialEq)]
pub struct Replay {
    /// The header.
    pub header: Header,
    /// Every tick.
    pub ticks: Vec<TickRecord>,
}

/// Reads a replay file.
pub fn read(path: &Path) -> Result<Replay, ReplayError> {
    let name = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ReplayError::Io {
        path: name.clone(),
        source,
    })?;
    parse(&text, &name)
}

/// Parses replay JSON lines; `name` names the source in errors, which give
/// the line.
pub fn parse(text: &str, name: &str) -> Result<Replay, ReplayError> {
    let mut header = None;
    let mut ticks = Vec::new();
    for (k, line) in text.lines().enumerate() {
        let malformed = |problem: String| ReplayError::Malformed {
            path: name.to_string(),
            line: k + 1,
            problem,
        };
        if k == 0 {
            header =
                Some(serde_json::from_str::<Header>(line).map_err(|e| malformed(format!("not a replay header: {e}")))?);
        } else if !line.trim().is_empty() {
            ticks.push(serde_json::from_str::<TickRecord>(line).map_err(|e| malformed(format!("not a tick: {e}")))?);
        }
    }
    let header = header.ok_or(ReplayError::Malformed {
        path: name.to_string(),
        line: 1,
        problem: "empty file".into(),
    })?;
    Ok(Replay { header, ticks })
}

/// Re-runs a replay's events and commands on a fresh episode and checks that
/// every state equals the recorded one, bit for bit. Returns the ticks checked.
pub fn verify(path: &Path) -> Result<usize, ReplayError> {
    let replay = read(path)?;
    let name = path.display().to_string();
    let mut episode = Episode::new(replay.header.config.clone()).map_err(|e| ReplayError::Malformed {
        path: name.clone(),
        line: 1,
        problem: e.to_string(),
    })?;
    if episode.snapshot() != replay.header.start {
        return Err(ReplayError::Diverged { path: name, tick: 0 });
    }
    for (k, t) in replay.ticks.iter().enumerate() {
        for e in &t.events {
            // Only events that were applied are recorded: each must apply again.
            if episode.apply(*e).is_err() {
                return Err(ReplayError::Diverged {
                    path: name,
                    tick: t.tick,
                });
            }
        }
        let line = k + 2;
        episode.step(&t.commands).map_err(|e| ReplayError::Malformed {
            path: name.clone(),
            line,
            problem: e.to_string(),
        })?;
        if episode.snapshot() != t.state {
            return Err(ReplayError::Diverged {
                path: name,
                tick: t.tick,
            });
        }
    }
    Ok(replay.ticks.len())
}
