//! Mutation fuzzing of every decoder the server owns, on stable Rust: valid
//! seed documents are mutated (bytes flipped, inserted, deleted, spliced,
//! numbers swapped for NaN, 1e309, huge or negative values) and each result
//! must decode or fail with an error naming where — never panic. The same
//! entry points are the `cargo fuzz` targets in `fuzz/` for longer runs.

use std::panic::{catch_unwind, AssertUnwindSafe};

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64;
use towline_server::fuzzing;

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

fn mutate(rng: &mut Pcg64, seed: &[u8]) -> Vec<u8> {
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
                // Swap the number (or word) at a random place for a token.
                let start = (0..=at)
                    .rev()
                    .find(|&k| !v[k].is_ascii_alphanumeric() && v[k] != b'.' && v[k] != b'-')
                    .map_or(0, |k| k + 1);
                let end = (at..v.len())
                    .find(|&k| !v[k].is_ascii_alphanumeric() && v[k] != b'.' && v[k] != b'-')
                    .unwrap_or(v.len());
                let token = TOKENS[rng.random_range(0..TOKENS.len())].as_bytes();
                v.splice(start..end.max(start), token.iter().copied());
            }
        }
    }
    v
}

/// Runs `decode` on `iterations` mutants of each seed; returns (inputs, accepted).
fn fuzz(name: &str, seeds: &[Vec<u8>], iterations: usize, decode: fn(&[u8]) -> Result<(), String>) -> (usize, usize) {
    let mut rng = Pcg64::seed_from_u64(0x5EED);
    let mut accepted = 0;
    for seed in seeds {
        assert_eq!(decode(seed), Ok(()), "{name}: a seed document must decode");
        for _ in 0..iterations {
            let input = mutate(&mut rng, seed);
            match catch_unwind(AssertUnwindSafe(|| decode(&input))) {
                Ok(Ok(())) => accepted += 1,
                Ok(Err(e)) => assert!(!e.trim().is_empty(), "{name}: an empty error"),
                Err(_) => panic!("{name} panicked on {:?}", String::from_utf8_lossy(&input)),
            }
        }
    }
    (seeds.len() * iterations, accepted)
}

fn scenario_seeds() -> Vec<Vec<u8>> {
    ["random", "l-turn", "narrow-gap", "u-turn"]
        .iter()
        .map(|n| std::fs::read(format!("{}/../scenarios/{n}.json", env!("CARGO_MANIFEST_DIR"))).expect("scenario file"))
        .collect()
}

#[test]
fn scenario_json_never_panics() {
    let (n, ok) = fuzz("scenario", &scenario_seeds(), 10_000, fuzzing::scenario);
    println!("scenario JSON: {n} inputs, {ok} accepted");
    assert!(ok > 0 && ok < n, "mutants should both pass and fail ({ok} of {n})");
}

#[test]
fn randomization_json_never_panics() {
    let seed = serde_json::to_vec_pretty(&towline_server::world::params::RandomizationParams::default()).expect("json");
    let (n, ok) = fuzz("randomization", &[seed], 30_000, fuzzing::randomization);
    println!("randomization JSON: {n} inputs, {ok} accepted");
    assert!(ok < n);
}

#[test]
fn replay_files_never_panic() {
    let seed = fuzzing::sample_replay(3).into_bytes();
    let (n, ok) = fuzz("replay", &[seed], 10_000, fuzzing::replay);
    println!("replay files: {n} inputs, {ok} accepted");
    assert!(ok < n);
}
