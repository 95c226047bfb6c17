//! `maca --help` teaches the subcommands. (This test also makes `cargo test --workspace` build

#![allow(clippy::unwrap_used)]
//! the `maca` binary that the real-process tests in `tests/` run.)

use std::process::Command;

#[test]
fn help_lists_every_subcommand() {
    let out = Command::new(env!("CARGO_BIN_EXE_maca"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(out.status.success());
    let text = String::from_utf8(out.stdout).unwrap();
    for sub in ["rollout", "eval", "train", "status", "plot", "bench"] {
        assert!(text.contains(sub), "{sub} missing from:\n{text}");
    }
}
