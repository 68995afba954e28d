//! The Python the tests run: one virtual environment under the target
//! folder, made on first use, into which each test installs the PyPI
//! packages it needs (pip is quick when they are already there), so the
//! test command needs nothing installed beforehand but python3.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::Mutex;

/// Tests of one binary install one at a time.
static INSTALLING: Mutex<()> = Mutex::new(());

/// The environment's `python` with `requirements` (pip requirement
/// specifiers or local paths) installed.
pub fn python_with(requirements: &[&str]) -> PathBuf {
    let _one_at_a_time = INSTALLING.lock().unwrap_or_else(|e| e.into_inner());
    let venv = Path::new(env!("CARGO_TARGET_TMPDIR")).join("python-venv");
    let python = venv.join("bin/python");
    if !python.exists() {
        run(
            Command::new("python3").args(["-m", "venv"]).arg(&venv),
            "python3 -m venv",
        );
    }
    run(
        Command::new(&python)
            .args(["-m", "pip", "install", "--quiet", "--disable-pip-version-check"])
            .args(requirements),
        &format!("pip install {}", requirements.join(" ")),
    );
    python
}

/// Runs `cmd`, panicking with its output unless it succeeds; its output.
pub fn run(cmd: &mut Command, what: &str) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{what} failed:\n{text}");
    text
}
