//! Helpers for the real-process tests in `tests/tests/`: locate the workspace's binaries and
//! run them as separate processes.
//!
//! `cargo test --workspace` builds every binary before any test runs (each binary crate has
//! an integration test of its own, which makes cargo build it), so the binaries sit beside
//! this crate's test executables in `target/<profile>/`.
//!
//! The library depends on std and serde_json only, and no crate depends on it; the tests use
//! the libraries only to speak to the running binaries (the gRPC contract, checkpoint files),
//! never to run training in-process.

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

/// A child process killed (SIGKILL) and reaped when dropped, so a failing test leaves none.
#[derive(Debug)]
pub struct Proc {
    /// The process.
    pub child: std::process::Child,
    /// Where its stderr goes.
    pub log: PathBuf,
}

impl Proc {
    /// Starts binary `name` with `args`, stderr (and stdout) into `log`.
    pub fn start(name: &str, args: &[&str], log: PathBuf) -> Self {
        let f = std::fs::File::create(&log).expect("log file");
        let child = Command::new(bin(name))
            .args(args)
            .stdin(std::process::Stdio::null())
            .stdout(f.try_clone().expect("log file"))
            .stderr(f)
            .spawn()
            .expect("spawn");
        Self { child, log }
    }

    /// Sends SIGKILL and waits for the process.
    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// Sends SIGTERM and waits up to `timeout` for the exit status.
    pub fn terminate(&mut self, timeout: std::time::Duration) -> Option<std::process::ExitStatus> {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        let end = std::time::Instant::now() + timeout;
        while std::time::Instant::now() < end {
            if let Ok(Some(s)) = self.child.try_wait() {
                return Some(s);
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
        }
        None
    }

    /// What the process wrote so far.
    pub fn output(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill();
    }
}

/// Polls `f` every 100 ms until it returns `Some` or `timeout` passes.
pub fn wait_for<T>(timeout: std::time::Duration, mut f: impl FnMut() -> Option<T>) -> Option<T> {
    let end = std::time::Instant::now() + timeout;
    loop {
        if let Some(v) = f() {
            return Some(v);
        }
        if std::time::Instant::now() >= end {
            return None;
        }
        std::thread::sleep(std::time::Duration::from_millis(100));
    }
}

/// `maca status --learner URL --json`, parsed; `None` while the learner does not answer.
pub fn status(url: &str) -> Option<serde_json::Value> {
    status_with(url, &[])
}

/// [`status`] with more flags (`--token-file`, `--tls-ca`, ...).
pub fn status_with(url: &str, extra: &[&str]) -> Option<serde_json::Value> {
    let mut args = vec!["status", "--learner", url, "--json"];
    args.extend_from_slice(extra);
    let out = maca(&args);
    if !out.status.success() {
        return None;
    }
    serde_json::from_slice(&out.stdout).ok()
}
