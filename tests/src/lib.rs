//! Helpers for the real-process tests in `tests/tests/`: locate the workspace's binaries and
//! run them as separate processes.
//!
//! `cargo test --workspace` builds every binary before any test runs (each binary crate has
//! an integration test of its own, which makes cargo build it), so the binaries sit beside
//! this crate's test executables in `target/<profile>/`.

#![allow(clippy::expect_used, clippy::panic, clippy::unwrap_used)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// Path of the workspace binary `name` (e.g. `maca`) of the profile the tests were built with.
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test-binary>
    let profile_dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>");
    let path = profile_dir.join(format!("{name}{}", std::env::consts::EXE_SUFFIX));
    assert!(
        path.is_file(),
        "{} not found: run the whole suite with `cargo test --workspace` (which builds every \
         binary) or `cargo build --workspace --bins` first",
        path.display()
    );
    path
}

/// Runs `maca` with `args` and returns its output.
pub fn maca(args: &[&str]) -> Output {
    Command::new(bin("maca"))
        .args(args)
        .output()
        .expect("spawn maca")
}

/// Stdout of a run that must succeed.
pub fn maca_ok(args: &[&str]) -> String {
    let out = maca(args);
    assert!(
        out.status.success(),
        "maca {args:?} failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).expect("utf-8 stdout")
}

/// Stderr of a run that must fail with exit code 1 (an error, not a crash).
pub fn maca_err(args: &[&str]) -> String {
    let out = maca(args);
    assert_eq!(
        out.status.code(),
        Some(1),
        "maca {args:?} should fail cleanly: {}\nstdout: {}\nstderr: {}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stderr).expect("utf-8 stderr")
}
