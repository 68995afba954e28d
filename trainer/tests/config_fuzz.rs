//! Mutation fuzzing of the trainer's JSON config (`--config PPO.json`):
//! every mutant parses and validates, or fails naming the field — never a
//! panic.

use std::panic::{catch_unwind, AssertUnwindSafe};

use rand::SeedableRng;
use towline_server::fuzzing::mutate;
use towline_server::world::params::parse_json;
use towline_trainer::config::PpoConfig;

#[test]
fn ppo_config_json_never_panics() {
    let seed = serde_json::to_vec_pretty(&PpoConfig::default()).expect("json");
    let mut rng = rand_pcg::Pcg64::seed_from_u64(7);
    let (mut accepted, n) = (0, 20_000);
    for _ in 0..n {
        let input = mutate(&mut rng, &seed);
        let result = catch_unwind(AssertUnwindSafe(|| {
            let text = std::str::from_utf8(&input).map_err(|e| e.to_string())?;
            let c: PpoConfig = parse_json(text, "fuzz").map_err(|e| e.to_string())?;
            c.validate()
        }));
        match result {
            Ok(Ok(())) => accepted += 1,
            Ok(Err(e)) => assert!(!e.trim().is_empty()),
            Err(_) => panic!("panicked on {:?}", String::from_utf8_lossy(&input)),
        }
    }
    println!("PPO config JSON: {n} inputs, {accepted} accepted");
    assert!(accepted > 0 && accepted < n);
}
