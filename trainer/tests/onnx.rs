//! The exported actor is valid ONNX (onnx.checker) and ONNX Runtime gives
//! the trainer's outputs within 1e-5 on fresh random inputs, hidden state
//! included. Python's onnx, onnxruntime and numpy come from PyPI into the
//! tests' virtual environment.

#[path = "../../tests/pyenv.rs"]
mod pyenv;

use candle_core::{DType, Device, Tensor};
use rand::SeedableRng;
use towline_core::policy::ActionDistribution;
use towline_trainer::nets::Actor;

#[test]
fn exported_actor_matches_the_trainer_within_1e_5() {
    let dev = Device::Cpu;
    let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(11);
    let actor = Actor::new(&mut rng, &dev).expect("actor");
    let b = 4;
    let v = Tensor::randn(0f32, 1.0, (b, 10), &dev).expect("v");
    // The trainer takes the grids' cells as u8, ONNX Runtime as f32.
    let g = Tensor::randn(0f32, 1.0, (b, 3 * 57 * 57), &dev)
        .expect("g")
        .ge(0.7)
        .expect("ge");
    let g_f32 = g.to_dtype(DType::F32).expect("f32");
    let h = Tensor::randn(0f32, 0.5, (b, 128), &dev).expect("h");
    let (mean, std, next) = actor.step(&v, &g, &h).expect("forward");
    let flat = |t: &Tensor| -> Vec<f32> { t.flatten_all().expect("flat").to_vec1().expect("vec") };
    let dir = std::env::temp_dir().join(format!("towline-onnx-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("dir");
    let model = dir.join("actor.onnx");
    towline_trainer::onnx::export_actor(&actor, &model).expect("export");
    let data = serde_json::json!({
        "batch": b,
        "vector": flat(&v), "grids": flat(&g_f32), "hidden": flat(&h),
        "mean": flat(&mean), "std": flat(&std), "hidden_out": flat(&next),
    });
    let data_path = dir.join("data.json");
    std::fs::write(&data_path, data.to_string()).expect("write");
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/onnx_check.py");
    let out = std::process::Command::new(pyenv::python_with(&["onnx", "onnxruntime", "numpy"]))
        .arg(script)
        .arg(&model)
        .arg(&data_path)
        .output()
        .expect("python3");
    let report = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "ONNX check failed:\n{report}");
    assert!(report.contains("hidden_out: max"), "{report}");
    println!("{report}");

    // The agent's runtime path: `ort` with the fetched ONNX Runtime library.
    let mut policy = towline_agent::onnx_policy::OnnxPolicy::load(&model).expect("ort session");
    let [m, s, hn] = policy.run(&flat(&v), &flat(&g_f32), &flat(&h), b).expect("ort run");
    let max_diff = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0f32, f32::max);
    for (name, got, want) in [
        ("mean", &m, flat(&mean)),
        ("std", &s, flat(&std)),
        ("hidden_out", &hn, flat(&next)),
    ] {
        assert_eq!(got.len(), want.len());
        let d = max_diff(got, &want);
        println!("ort {name}: max diff {d:.3e}");
        assert!(d <= 1e-5, "{name}: ort differs from the trainer by {d}");
    }
    assert_eq!(policy.distribution(), ActionDistribution::Clipped);

    // One robot's observation through `act` (its cells as u8, written into
    // the reused input tensors) gives what `run` gives sample 0 at batch 1,
    // after a run at another batch size.
    let (vf, gf, hf) = (flat(&v), flat(&g_f32), flat(&h));
    let mut o = towline_core::observation::Observation::new(towline_core::ids::RobotId(0));
    o.vector.copy_from_slice(&vf[..10]);
    for (cell, &x) in o.grids.iter_mut().zip(&gf[..3 * 57 * 57]) {
        *cell = x as u8;
    }
    let acted = towline_core::policy::Policy::act(&mut policy, &o, &hf[..128]);
    let [m1, _, hn1] = policy
        .run(&vf[..10], &gf[..3 * 57 * 57], &hf[..128], 1)
        .expect("ort run b=1");
    assert_eq!(acted.hidden, hn1);
    assert!(max_diff(&m1, &m[..3]) <= 1e-5 && max_diff(&hn1, &hn[..128]) <= 1e-5);
    // Inputs of the wrong length are an error naming the input.
    let err = policy.run(&vf[..9], &gf[..3 * 57 * 57], &hf[..128], 1).unwrap_err();
    assert!(err.starts_with("vector: 9 values for a batch of 1"), "{err}");

    // A squashed actor says so in its metadata, and the agent squashes.
    let mut squashed = actor;
    squashed.distribution = ActionDistribution::TanhSquashed;
    let model = dir.join("squashed.onnx");
    towline_trainer::onnx::export_actor(&squashed, &model).expect("export");
    let policy = towline_agent::onnx_policy::OnnxPolicy::load(&model).expect("ort session");
    assert_eq!(policy.distribution(), ActionDistribution::TanhSquashed);
    let _ = std::fs::remove_dir_all(&dir);
}
