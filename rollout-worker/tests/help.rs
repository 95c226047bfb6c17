//! `rollout-worker --help` teaches its flags. (This test also makes `cargo test --workspace`
//! build the `rollout-worker` binary that the tests in `tests/` run.)

#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn help_names_the_worker_flags_and_their_env_vars() {
    let out = Command::new(env!("CARGO_BIN_EXE_rollout-worker"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in ["--learner", "--envs", "--transport", "MACA_LEARNER"] {
        assert!(text.contains(flag), "{flag} missing from:\n{text}");
    }
}

#[test]
fn a_malformed_learner_url_is_refused_at_once() {
    let out = Command::new(env!("CARGO_BIN_EXE_rollout-worker"))
        .args(["--learner", "not a url", "--envs", "2"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(1), "{out:?}");
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("http://HOST:PORT"), "{err}");
}
