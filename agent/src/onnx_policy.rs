//! The learned policy in the agent: the exported actor (`actor.onnx`) run by
//! ONNX Runtime through `ort` (load-dynamic), one thread, B = 1.
//!
//! The runtime library comes from the `onnxruntime` wheel on PyPI — the only
//! way to get it here — fetched with pip on first need, checked against its
//! SHA-256 and cached in `$XDG_CACHE_HOME/towline` (or `~/.cache/towline`).
//! `ORT_DYLIB_PATH` names another library instead.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::Tensor;
use towline_core::observation::{Observation, GRID_CELLS, GRID_CHANNELS, VECTOR_DIM};
use towline_core::twist::Twist;

use towline_core::policy::{choose_command, ActionDistribution, ActionSampler, Policy, PolicyOutput};

/// The ONNX Runtime release fetched.
pub const ORT_VERSION: &str = "1.31.1";
/// SHA-256 of `onnxruntime/capi/libonnxruntime.so.1.31.1` in that wheel.
pub const ORT_SHA256: &str = "fc44112fbe06d7d689c57e11d3862031f64711007e4ee020f8eed5185fd2c1d3";
/// Hidden state size of the actor.
const HIDDEN: usize = 128;

/// Where the runtime library is, fetching it on first need. Processes that
/// fetch at once (parallel tests, a demo's agents) each download into their
/// own temporary names and rename the checked library into place, which is
/// atomic: whichever lands last replaces an identical file.
pub fn runtime_library() -> Result<PathBuf, String> {
    if let Ok(p) = std::env::var("ORT_DYLIB_PATH") {
        return Ok(PathBuf::from(p));
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .ok_or("neither XDG_CACHE_HOME nor HOME is set: set ORT_DYLIB_PATH")?;
    let dir = base.join("towline").join(format!("onnxruntime-{ORT_VERSION}"));
    let lib = dir.join(format!("libonnxruntime.so.{ORT_VERSION}"));
    if lib.exists() && sha256_of(&lib)? == ORT_SHA256 {
        return Ok(lib);
    }
    std::fs::create_dir_all(&dir).map_err(|e| format!("{}: {e}", dir.display()))?;
    static FETCHES: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let unique = format!(
        "{}-{}",
        std::process::id(),
        FETCHES.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
    );
    let wheels = dir.join(format!("wheel-{unique}"));
    let status = std::process::Command::new("python3")
        .args([
            "-m",
            "pip",
            "download",
            &format!("onnxruntime=={ORT_VERSION}"),
            "--no-deps",
            "--only-binary=:all:",
            "--quiet",
            "-d",
        ])
        .arg(&wheels)
        .status()
        .map_err(|e| format!("running pip to fetch ONNX Runtime: {e}"))?;
    if !status.success() {
        return Err(format!(
            "pip could not download onnxruntime=={ORT_VERSION} (set ORT_DYLIB_PATH to a local copy)"
        ));
    }
    let wheel = std::fs::read_dir(&wheels)
        .map_err(|e| e.to_string())?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "whl"))
        .ok_or("pip downloaded no wheel")?;
    let tmp = dir.join(format!("libonnxruntime.part-{unique}"));
    let script = format!(
        "import zipfile,sys; open(sys.argv[2],'wb').write(zipfile.ZipFile(sys.argv[1]).read('onnxruntime/capi/libonnxruntime.so.{ORT_VERSION}'))"
    );
    let status = std::process::Command::new("python3")
        .args(["-c", &script])
        .arg(&wheel)
        .arg(&tmp)
        .status()
        .map_err(|e| e.to_string())?;
    if !status.success() {
        return Err(format!("{}: no libonnxruntime inside", wheel.display()));
    }
    let got = sha256_of(&tmp)?;
    if got != ORT_SHA256 {
        let _ = std::fs::remove_file(&tmp);
        return Err(format!(
            "libonnxruntime checksum mismatch: got {got}, expected {ORT_SHA256}"
        ));
    }
    let _ = std::fs::remove_dir_all(&wheels);
    std::fs::rename(&tmp, &lib).map_err(|e| format!("{}: {e}", lib.display()))?;
    Ok(lib)
}

fn sha256_of(path: &Path) -> Result<String, String> {
    let out = std::process::Command::new("python3")
        .args([
            "-c",
            "import hashlib,sys; print(hashlib.sha256(open(sys.argv[1],'rb').read()).hexdigest())",
        ])
        .arg(path)
        .output()
        .map_err(|e| format!("hashing {}: {e}", path.display()))?;
    Ok(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

static ENVIRONMENT: OnceLock<Result<ort::environment::Environment, String>> = OnceLock::new();

fn environment() -> Result<&'static ort::environment::Environment, String> {
    ENVIRONMENT
        .get_or_init(|| {
            let lib = runtime_library()?;
            ort::init_from(&lib)
                .map_err(|e| format!("loading {}: {e}", lib.display()))?
                .build()
                .map_err(|e| e.to_string())
        })
        .as_ref()
        .map_err(|e| e.clone())
}

/// The exported actor, run by ONNX Runtime: its Gaussian's mean as the
/// command, or samples of it with [`OnnxPolicy::sampled`].
pub struct OnnxPolicy {
    session: Session,
    distribution: ActionDistribution,
    sampler: Option<ActionSampler>,
    /// The input tensors of the last batch size run, filled in place.
    inputs: Option<Inputs>,
}

/// The model's three input tensors for one batch size.
struct Inputs {
    batch: usize,
    vector: Tensor<f32>,
    grids: Tensor<f32>,
    hidden: Tensor<f32>,
}

impl Inputs {
    fn new(batch: usize) -> Result<Self, ort::Error> {
        let zeros = |width: usize| Tensor::from_array(([batch, width], vec![0.0f32; batch * width]));
        Ok(Self {
            batch,
            vector: zeros(VECTOR_DIM)?,
            grids: zeros(GRID_CHANNELS * GRID_CELLS)?,
            hidden: zeros(HIDDEN)?,
        })
    }
}

impl OnnxPolicy {
    /// Loads `model` (an `actor.onnx` from training).
    pub fn load(model: &Path) -> Result<Self, String> {
        let env = environment()?;
        let err = |e: ort::Error| format!("{}: {e}", model.display());
        let session = Session::builder(env)
            .map_err(err)?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|e| err(e.into()))?
            .with_intra_threads(1)
            .map_err(|e| err(e.into()))?
            .with_inter_threads(1)
            .map_err(|e| err(e.into()))?
            .with_parallel_execution(false)
            .map_err(|e| err(e.into()))?
            .with_intra_op_spinning(false)
            .map_err(|e| err(e.into()))?
            .commit_from_file(model)
            .map_err(err)?;
        let named = session
            .metadata()
            .map_err(err)?
            .custom(ActionDistribution::METADATA_KEY);
        let distribution = match named {
            Some(name) => ActionDistribution::from_name(&name).map_err(|e| format!("{}: {e}", model.display()))?,
            None => ActionDistribution::Clipped,
        };
        Ok(Self {
            session,
            distribution,
            sampler: None,
            inputs: None,
        })
    }

    /// How the model's Gaussian becomes commands (its metadata's
    /// [`ActionDistribution::METADATA_KEY`]).
    pub fn distribution(&self) -> ActionDistribution {
        self.distribution
    }

    /// The same policy drawing its commands from its Gaussian with
    /// `sampler` (as the paper executes it) instead of sending the mean.
    pub fn sampled(mut self, sampler: Option<ActionSampler>) -> Self {
        self.sampler = sampler;
        self
    }

    /// Runs the model: (mean, std, hidden_out), each flattened.
    pub fn run(
        &mut self,
        vector: &[f32],
        grids: &[f32],
        hidden: &[f32],
        batch: usize,
    ) -> Result<[Vec<f32>; 3], String> {
        let widths = [
            ("vector", vector, VECTOR_DIM),
            ("grids", grids, GRID_CHANNELS * GRID_CELLS),
            ("hidden", hidden, HIDDEN),
        ];
        for (name, values, width) in widths {
            if values.len() != batch * width {
                return Err(format!(
                    "{name}: {} values for a batch of {batch} (expected {width} per sample)",
                    values.len()
                ));
            }
        }
        self.run_filled(batch, |v, g, h| {
            v.copy_from_slice(vector);
            g.copy_from_slice(grids);
            h.copy_from_slice(hidden);
        })
    }

    /// Runs the model on `batch` samples whose vector, grids and hidden
    /// inputs `fill` writes in place (slices of `batch` samples each):
    /// (mean, std, hidden_out), each flattened.
    fn run_filled(
        &mut self,
        batch: usize,
        fill: impl FnOnce(&mut [f32], &mut [f32], &mut [f32]),
    ) -> Result<[Vec<f32>; 3], String> {
        let e = |x: ort::Error| x.to_string();
        let inputs = match &mut self.inputs {
            Some(i) if i.batch == batch => i,
            slot => slot.insert(Inputs::new(batch).map_err(e)?),
        };
        fill(
            inputs.vector.extract_tensor_mut().1,
            inputs.grids.extract_tensor_mut().1,
            inputs.hidden.extract_tensor_mut().1,
        );
        let outputs = self
            .session
            .run(ort::inputs![
                "vector" => &inputs.vector,
                "grids" => &inputs.grids,
                "hidden" => &inputs.hidden,
            ])
            .map_err(e)?;
        let get = |name: &str| -> Result<Vec<f32>, String> {
            let (_, data) = outputs[name].try_extract_tensor::<f32>().map_err(|x| x.to_string())?;
            Ok(data.to_vec())
        };
        Ok([get("mean")?, get("std")?, get("hidden_out")?])
    }
}

impl Policy for OnnxPolicy {
    fn initial_hidden(&self) -> Vec<f32> {
        vec![0.0; HIDDEN]
    }

    fn act(&mut self, o: &Observation, hidden: &[f32]) -> PolicyOutput {
        let h = if hidden.len() == HIDDEN {
            hidden.to_vec()
        } else {
            vec![0.0; HIDDEN]
        };
        let ran = self.run_filled(1, |v, g, hid| {
            v.copy_from_slice(&o.vector);
            for (cell, &c) in g.iter_mut().zip(o.grids.iter()) {
                *cell = f32::from(c);
            }
            hid.copy_from_slice(&h);
        });
        match ran {
            Ok([mean, std, next]) => PolicyOutput {
                command: choose_command(self.sampler.as_mut(), self.distribution, &mean, &std),
                std: [std[0], std[1], std[2]],
                hidden: next,
            },
            // A failed inference stops the robot (a zero command) and keeps the state.
            Err(_) => PolicyOutput {
                command: Twist::default(),
                std: [0.0; 3],
                hidden: h,
            },
        }
    }
}
