//! The Python package's pytest suite (python/tests) against real server
//! processes of this build: the test makes its own virtual environment under
//! the target folder, installs `./python` with its test and torch extras from
//! PyPI (the first run downloads them; later runs reuse the environment),
//! and runs pytest with `TOWLINE_BIN` naming this build's binary. Every test
//! must pass and none may be skipped.

use std::path::{Path, PathBuf};
use std::process::Command;

fn run(cmd: &mut Command, what: &str) -> String {
    let out = cmd.output().unwrap_or_else(|e| panic!("{what}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(out.status.success(), "{what} failed:\n{text}");
    text
}

/// The virtual environment with the package installed (rebuilt from this
/// checkout's python/ and proto/ on every run).
fn environment(root: &Path) -> PathBuf {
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
            .arg(format!("{}[test,torch]", root.join("python").display())),
        "pip install ./python[test,torch]",
    );
    python
}

#[test]
fn the_python_suite_passes_against_real_servers() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = environment(root);
    // From a folder outside python/, so that the installed package (with its
    // generated stubs) is the one imported.
    let out = run(
        Command::new(&python)
            .args([
                "-m",
                "pytest",
                "-q",
                "-rs",
                "-p",
                "no:cacheprovider",
                "--import-mode=importlib",
            ])
            .arg(root.join("python/tests"))
            .current_dir(env!("CARGO_TARGET_TMPDIR"))
            .env("TOWLINE_BIN", env!("CARGO_BIN_EXE_towline")),
        "pytest python/tests",
    );
    println!("{out}");
    let summary = out.lines().rev().find(|l| l.contains(" passed")).unwrap_or_default();
    let passed: usize = summary
        .split_whitespace()
        .zip(summary.split_whitespace().skip(1))
        .find(|(_, w)| w.starts_with("passed"))
        .and_then(|(n, _)| n.parse().ok())
        .unwrap_or(0);
    assert!(passed >= 20, "pytest passed {passed} tests: {summary}");
    assert!(!summary.contains("skipped") && !summary.contains("failed"), "{summary}");
}
