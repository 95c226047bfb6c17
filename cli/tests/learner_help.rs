//! `learner --help` teaches its flags and their environment variables. (This test also makes
//! `cargo test --workspace` build the `learner` binary that the tests in `tests/` run.)

#![allow(clippy::unwrap_used)]

use std::process::Command;

#[test]
fn help_names_the_service_flags_and_their_env_vars() {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for flag in [
        "--listen",
        "--transport",
        "--scenario",
        "--resume",
        "MACA_LISTEN",
    ] {
        assert!(text.contains(flag), "{flag} missing from:\n{text}");
    }
}

#[test]
fn a_bad_flag_is_a_clear_error() {
    let out = Command::new(env!("CARGO_BIN_EXE_learner"))
        .args(["--listen", "not-an-address"])
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8(out.stderr).unwrap();
    assert!(err.contains("--listen"), "{err}");
}
