//! The Python package's pytest suite (python/tests) against real server
//! processes of this build: the test makes its own virtual environment under
//! the target folder, installs `./python` with its test and torch extras from
//! PyPI (the first run downloads them; later runs reuse the environment),
//! and runs pytest with `TOWLINE_BIN` naming this build's binary. Every test
//! must pass and none may be skipped.

use std::path::Path;
use std::process::Command;

use super::pyenv::{python_with, run};

#[test]
fn the_python_suite_passes_against_real_servers() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = python_with(&[&format!("{}[test,torch]", root.join("python").display())]);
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
