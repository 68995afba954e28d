//! Byte-level entry points to every decoder the server owns, for fuzzing
//! (`fuzz/` with cargo-fuzz, and the mutation test in `tests/decoders.rs`).
//! Each decodes, then builds what the decoded value configures (an
//! episode), so a value that passes validation but breaks the world is
//! found too. Ok(()) = accepted; Err = the error message users would see.

use crate::host::replay::{self, Header, TickRecord};
use crate::world::params::RandomizationParams;
use crate::world::scenario::Scenario;
use crate::world::{Command, Episode, EpisodeConfig};
use towline_core::twist::Twist;

fn text(data: &[u8]) -> Result<&str, String> {
    std::str::from_utf8(data).map_err(|e| format!("(document): not UTF-8: {e}"))
}

/// Scenario JSON, then a one-robot episode on it.
pub fn scenario(data: &[u8]) -> Result<(), String> {
    let s = Scenario::parse(text(data)?, "fuzz").map_err(|e| e.to_string())?;
    Episode::new(EpisodeConfig::new(s, 1, 0)).map_err(|e| e.to_string())?;
    Ok(())
}

/// Domain-randomization JSON, then a one-robot episode with it.
pub fn randomization(data: &[u8]) -> Result<(), String> {
    let r = RandomizationParams::parse(text(data)?, "fuzz").map_err(|e| e.to_string())?;
    let mut config = EpisodeConfig::new(Scenario::named("random").map_err(|e| e.to_string())?, 1, 0);
    config.randomization = r;
    Episode::new(config).map_err(|e| e.to_string())?;
    Ok(())
}

/// A replay file, then its episode rebuilt from the header and stepped
/// with the first recorded commands.
pub fn replay(data: &[u8]) -> Result<(), String> {
    let r = replay::parse(text(data)?, "fuzz").map_err(|e| e.to_string())?;
    let mut episode = Episode::new(r.header.config).map_err(|e| e.to_string())?;
    for t in r.ticks.iter().take(3) {
        episode.step(&t.commands).map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// A real-world config (`real.json`).
pub fn real_config(data: &[u8]) -> Result<(), String> {
    crate::mocap::config::RealConfig::parse(text(data)?, "fuzz").map_err(|e| e.to_string())?;
    Ok(())
}

/// A CDR geometry_msgs/msg/PoseStamped (mocap in).
pub fn cdr_pose(data: &[u8]) -> Result<(), String> {
    crate::mocap::wire::decode_pose(data).map(|_| ())
}

/// A CDR geometry_msgs/msg/Twist (what the fake robots decode).
pub fn cdr_twist(data: &[u8]) -> Result<(), String> {
    crate::mocap::wire::decode_twist(data).map(|_| ())
}

/// Replacements for a number or value token.
const TOKENS: &[&str] = &[
    "NaN",
    "1e309",
    "-1e309",
    "-1",
    "0",
    "-0.0",
    "1e38",
    "4294967296",
    "18446744073709551616",
    "null",
    "\"\"",
    "[]",
    "{}",
    "true",
    "0.5",
    "12",
    "1000000",
];

/// One mutant of `seed`: 1–3 of bytes flipped, inserted, deleted, spliced
/// or truncated, or a number (word) swapped for NaN, 1e309, huge, negative
/// or a JSON value of another type. For the mutation tests on stable Rust.
pub fn mutate(rng: &mut impl rand::Rng, seed: &[u8]) -> Vec<u8> {
    let mut v = seed.to_vec();
    for _ in 0..rng.random_range(1..4) {
        if v.is_empty() {
            v.push(b'{');
        }
        let at = rng.random_range(0..v.len());
        match rng.random_range(0..7) {
            0 => v[at] ^= 1 << rng.random_range(0..8),
            1 => v.insert(at, rng.random()),
            2 => {
                let end = (at + rng.random_range(1..16)).min(v.len());
                v.drain(at..end);
            }
            3 => {
                let end = (at + rng.random_range(1..64)).min(v.len());
                let piece = v[at..end].to_vec();
                let to = rng.random_range(0..v.len());
                v.splice(to..to, piece);
            }
            4 => v.truncate(at),
            _ => {
                let word = |b: u8| b.is_ascii_alphanumeric() || b == b'.' || b == b'-';
                let start = (0..=at).rev().find(|&k| !word(v[k])).map_or(0, |k| k + 1);
                let end = (at..v.len()).find(|&k| !word(v[k])).unwrap_or(v.len());
                let token = TOKENS[rng.random_range(0..TOKENS.len())].as_bytes();
                v.splice(start..end.max(start), token.iter().copied());
            }
        }
    }
    v
}

/// A valid replay of `ticks` ticks of a two-robot random episode, as text:
/// the seed of the replay fuzzers.
pub fn sample_replay(ticks: usize) -> String {
    let Ok(scenario) = Scenario::named("random") else {
        return String::new();
    };
    let config = EpisodeConfig::new(scenario, 2, 7);
    let Ok(mut episode) = Episode::new(config.clone()) else {
        return String::new();
    };
    let header = Header {
        kind: "header".into(),
        version: 1,
        episode: "ep-1".into(),
        clock: "lockstep".into(),
        control_dt: config.sim.control_dt,
        start: episode.snapshot(),
        config,
    };
    let mut lines = vec![serde_json::to_string(&header).unwrap_or_default()];
    for tick in 0..ticks {
        let commands: Vec<Command> = episode
            .observations()
            .iter()
            .map(|o| Command {
                robot: o.robot,
                twist: Twist {
                    forward: 0.3,
                    lateral: 0.0,
                    yaw_rate: 0.1,
                },
            })
            .collect();
        let Ok(outcome) = episode.step(&commands) else { break };
        let record = TickRecord {
            tick: tick as u64 + 1,
            events: Vec::new(),
            commands,
            reward: outcome.reward,
            state: episode.snapshot(),
            end: outcome.end.map(|e| e.name().to_string()),
        };
        lines.push(serde_json::to_string(&record).unwrap_or_default());
    }
    lines.join("\n") + "\n"
}
