//! Mutation fuzzing of every decoder the server owns, on stable Rust: valid
//! seed documents are mutated (bytes flipped, inserted, deleted, spliced,
//! numbers swapped for NaN, 1e309, huge or negative values) and each result
//! must decode or fail with an error naming where — never panic. The same
//! entry points are the `cargo fuzz` targets in `fuzz/` for longer runs.
//! (The trainer's PPO config has its own in `trainer/tests/config_fuzz.rs`.)

use std::panic::{catch_unwind, AssertUnwindSafe};

use rand::SeedableRng;
use rand_pcg::Pcg64;
use towline_server::fuzzing;

/// Runs `decode` on `iterations` mutants of each seed; returns (inputs, accepted).
fn fuzz(name: &str, seeds: &[Vec<u8>], iterations: usize, decode: fn(&[u8]) -> Result<(), String>) -> (usize, usize) {
    let mut rng = Pcg64::seed_from_u64(0x5EED);
    let mut accepted = 0;
    for seed in seeds {
        assert_eq!(decode(seed), Ok(()), "{name}: a seed document must decode");
        for _ in 0..iterations {
            let input = fuzzing::mutate(&mut rng, seed);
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

#[test]
fn real_world_config_never_panics() {
    let seed = std::fs::read(format!(
        "{}/../configs/real-narrow-gap.json",
        env!("CARGO_MANIFEST_DIR")
    ))
    .expect("config");
    let (n, ok) = fuzz("real config", &[seed], 20_000, fuzzing::real_config);
    println!("real-world config JSON: {n} inputs, {ok} accepted");
    assert!(ok > 0 && ok < n);
}

#[test]
fn cdr_messages_never_panic() {
    use towline_core::twist::Twist;
    use towline_server::mocap::wire;
    use towline_server::world::geometry::Pose2;
    let pose = wire::encode_pose(Pose2::new(1.0, 2.0, 0.5), "world", 3.25);
    let (n, ok) = fuzz("pose", &[pose], 20_000, fuzzing::cdr_pose);
    println!("CDR PoseStamped: {n} inputs, {ok} accepted");
    let twist = wire::encode_twist(Twist {
        forward: 0.5,
        lateral: 0.1,
        yaw_rate: -0.2,
    });
    let (m, ok2) = fuzz("twist", &[twist], 20_000, fuzzing::cdr_twist);
    println!("CDR Twist: {m} inputs, {ok2} accepted");
    assert!(ok < n && ok2 < m);
}
