//! `maca train` and `maca eval --checkpoint` as real processes: run directory contents,
//! resume, damaged checkpoints, layout mismatches.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use maca_tests::{maca_err, maca_ok};
use serde_json::Value;

fn train(out: &Path, steps: &str, extra: &[&str]) -> String {
    let mut args = vec![
        "train",
        "--scenario",
        "2u1o",
        "--algo",
        "maca",
        "--steps",
        steps,
        "--batch",
        "64",
        "--envs",
        "8",
        "--eval-every",
        "2s",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    maca_ok(&args)
}

fn latest_meta(out: &Path) -> Value {
    let ck = out.join("checkpoint");
    let name = std::fs::read_to_string(ck.join("LATEST")).unwrap();
    serde_json::from_str(&std::fs::read_to_string(ck.join(name.trim()).join("meta.json")).unwrap())
        .unwrap()
}

#[test]
fn train_leaves_a_complete_run_directory_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    // --set reaches nested and experimental keys, and config.toml records what it set.
    train(
        &out,
        "4000",
        &[
            "--set",
            "train.explore.sigma=0.15",
            "--set",
            "train.experimental.collision_focus_steps=9",
        ],
    );
    for f in [
        "config.toml",
        "metrics.csv",
        "eval.json",
        "eval_eas.json",
        "checkpoint/LATEST",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let csv = std::fs::read_to_string(out.join("metrics.csv")).unwrap();
    let mut lines = csv.lines();
    let header = lines.next().unwrap();
    assert!(header.starts_with("wall_s,env_steps,episodes,updates"));
    // Columns are appended at the end, never moved.
    assert!(
        header.ends_with(",batch_terminal,eval_authors_failure_rate,eval_per_uav_safety"),
        "{header}"
    );
    let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(
        config.contains("seed = 0"),
        "the seed is recorded:\n{config}"
    );
    let recorded: toml::Table = toml::from_str(&config).unwrap();
    assert_eq!(recorded["train"]["explore"]["sigma"].as_float(), Some(0.15));
    assert_eq!(
        recorded["train"]["experimental"]["collision_focus_steps"].as_integer(),
        Some(9)
    );
    let eval: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    assert_eq!(eval["method"], "maca");
    assert_eq!(eval["episodes"], 100);
    assert_eq!(eval["eas"], false);
    // The last policy is reported beside the best.
    assert_eq!(eval["last"]["episodes"], 100);
    assert!(eval["last"]["mean_return"].is_number(), "{eval}");
    // The authors' per-step rate and the per-UAV safety beside ours, in every eval file.
    let eas: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval_eas.json")).unwrap()).unwrap();
    for r in [&eval, &eval["last"], &eas] {
        for k in ["failure_rate", "authors_failure_rate", "per_uav_safety"] {
            let v = r[k].as_f64().unwrap_or(f64::NAN);
            assert!((0.0..=1.0).contains(&v), "{k} in {r}");
        }
    }
    let meta = latest_meta(&out);
    let updates = meta["counters"]["updates"].as_u64().unwrap();
    let steps = meta["env_steps"].as_u64().unwrap();
    assert!(updates > 0 && steps >= 4000, "{meta}");

    // The same directory without --resume is refused; with it, training continues.
    let err = maca_err(&[
        "train",
        "--scenario",
        "2u1o",
        "--steps",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(err.contains("--resume"), "{err}");
    // Scenario and algorithm come from the checkpoint when not given.
    maca_ok(&[
        "train",
        "--steps",
        "8000",
        "--batch",
        "64",
        "--envs",
        "8",
        "--quiet",
        "--resume",
        "--out",
        out.to_str().unwrap(),
    ]);
    let meta2 = latest_meta(&out);
    assert!(meta2["counters"]["updates"].as_u64().unwrap() > updates);
    assert!(meta2["env_steps"].as_u64().unwrap() > steps);
    assert_eq!(meta2["scenario"]["name"], "2u1o");
    assert_eq!(meta2["config"]["credit"]["method"], "maca");
    assert!(
        meta2["counters"]["policy_version"].as_u64().unwrap()
            >= meta["counters"]["policy_version"].as_u64().unwrap()
    );

    // The checkpoint evaluates, on its scenario and on another with the same layout.
    let r: Value = serde_json::from_str(&maca_ok(&[
        "eval",
        "--checkpoint",
        out.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    assert_eq!(r["scenario"], "2u1o");
    let r: Value = serde_json::from_str(&maca_ok(&[
        "eval",
        "--checkpoint",
        out.to_str().unwrap(),
        "--scenario",
        "4u2o",
        "--episodes",
        "5",
        "--eas",
        "on",
        "--json",
    ]))
    .unwrap();
    assert_eq!(r["scenario"], "4u2o");
    assert_eq!(r["eas"], true);
    // The actor exports as one safetensors file whose header names its shapes and scenario
    // (python/tests/test_export.py checks its actions against `maca rollout`).
    let actor = dir.path().join("actor.safetensors");
    let r: Value = serde_json::from_str(&maca_ok(&[
        "export",
        "--checkpoint",
        out.to_str().unwrap(),
        "--out",
        actor.to_str().unwrap(),
        "--json",
    ]))
    .unwrap();
    assert_eq!(
        (r["scenario"].as_str(), r["obs_dim"].as_u64()),
        (Some("2u1o"), Some(38))
    );
    let bytes = std::fs::read(&actor).unwrap();
    let header_len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: Value = serde_json::from_slice(&bytes[8..8 + header_len]).unwrap();
    assert_eq!(header["__metadata__"]["format"], "maca-actor");
    assert_eq!(header["l1.weight"]["shape"][1], 38);
    assert_eq!(header["out.bias"]["shape"], serde_json::json!([1]));
    let err = maca_err(&[
        "export",
        "--checkpoint",
        dir.path().join("nope").to_str().unwrap(),
        "--out",
        dir.path().join("x.safetensors").to_str().unwrap(),
    ]);
    assert!(err.contains("no such checkpoint"), "{err}");
    assert!(!dir.path().join("x.safetensors").exists());
    // A scenario whose layout differs is refused, and so is resuming on it.
    let err = maca_err(&[
        "eval",
        "--checkpoint",
        out.to_str().unwrap(),
        "--scenario",
        "8u4o",
    ]);
    assert!(err.contains("layout"), "{err}");
    let err = maca_err(&[
        "train",
        "--scenario",
        "8u4o",
        "--resume",
        "--steps",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(err.contains("trained on '2u1o'"), "{err}");
}

#[test]
fn damaged_checkpoints_are_refused_or_skipped() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    train(&out, "2500", &[]);
    let ck = out.join("checkpoint");
    let name = std::fs::read_to_string(ck.join("LATEST")).unwrap();
    let model = ck.join(name.trim()).join("model.safetensors");
    let bytes = std::fs::read(&model).unwrap();
    std::fs::write(&model, &bytes[..bytes.len() - 1000]).unwrap();
    let err = maca_err(&["eval", "--checkpoint", out.to_str().unwrap()]);
    assert!(err.contains("truncated"), "{err}");
    std::fs::write(&model, &bytes).unwrap();
    maca_ok(&[
        "eval",
        "--checkpoint",
        out.to_str().unwrap(),
        "--episodes",
        "3",
    ]);
    let mut flipped = bytes.clone();
    flipped[bytes.len() / 2] ^= 0x55;
    std::fs::write(&model, &flipped).unwrap();
    let err = maca_err(&["eval", "--checkpoint", out.to_str().unwrap()]);
    assert!(err.contains("checksum"), "{err}");
    let err = maca_err(&[
        "eval",
        "--checkpoint",
        dir.path().join("nope").to_str().unwrap(),
    ]);
    assert!(err.contains("no such checkpoint"), "{err}");
}

#[test]
fn bad_training_input_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("train.toml");
    std::fs::write(&cfg, "gamma = 1.5\n").unwrap();
    let out = dir.path().join("run");
    let err = maca_err(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--steps",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(err.contains("gamma"), "{err}");
    std::fs::write(&cfg, "gama = 0.9\n").unwrap();
    let err = maca_err(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--steps",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(err.contains("gama"), "{err}");
    let err = maca_err(&[
        "train",
        "--batch",
        "0",
        "--steps",
        "10",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(err.contains("batch"), "{err}");
    let err = maca_err(&[
        "train",
        "--stop-at-failure",
        "2",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(err.contains("stop-at-failure"), "{err}");
}

/// Environment steps of the short run: the budget of a quiet five-minute 3U1O run with the
/// candle backend, where every measured seed met the 5 % target with the defaults (BENCHMARKS.md,
/// "Training quality"). 200k steps with a faster actor (3e-4) passed in most runs but once, in
/// a debug build beside the other training tests, kept a policy at 15 % / +95.4 against
/// straight flight's 54 % / +96.0.
const SHORT_RUN_STEPS: &str = "300000";

fn json_of(text: &str) -> Value {
    serde_json::from_str(text.trim()).unwrap()
}

/// Keeps the trainer honest: a short run must fly better than the pre-planned path (every
/// action 0) on the test seeds 0..99, which neither training (seeds 1,000,000 and up) nor the
/// choice of `best/` (validation seeds 2,000,000,000 and up) has seen. Judged on return, since
/// a policy can avoid collisions by fleeing its lane (return about -100).
#[test]
fn a_short_training_run_beats_flying_straight_on_held_out_seeds() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    maca_ok(&[
        "train",
        "--scenario",
        "3u1o",
        "--steps",
        SHORT_RUN_STEPS,
        "--eval-every",
        "5s",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    let straight = json_of(&maca_ok(&[
        "eval",
        "--scenario",
        "3u1o",
        "--policy",
        "straight",
        "--json",
    ]));
    let best = json_of(&std::fs::read_to_string(out.join("eval.json")).unwrap());
    let num = |v: &Value, k: &str| v[k].as_f64().unwrap();
    assert_eq!(best["first_seed"], 0);
    let (sr, br) = (num(&straight, "mean_return"), num(&best, "mean_return"));
    let (sf, bf) = (num(&straight, "failure_rate"), num(&best, "failure_rate"));
    assert!(
        br > sr && bf < 0.5 * sf,
        "the trained policy (test failure {bf:.2}, return {br:.1}) does not beat flying \
         straight (failure {sf:.2}, return {sr:.1}); metrics:\n{}",
        std::fs::read_to_string(out.join("metrics.csv")).unwrap()
    );
}

#[test]
fn several_seeds_write_a_summary() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("multi");
    maca_ok(&[
        "train",
        "--scenario",
        "2u1o",
        "--seeds",
        "3,4",
        "--steps",
        "2500",
        "--envs",
        "8",
        "--eval-every",
        "1s",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    for s in [3, 4] {
        let config = std::fs::read_to_string(out.join(format!("seed-{s}/config.toml"))).unwrap();
        assert!(config.contains(&format!("seed = {s}")), "{config}");
        assert!(out.join(format!("seed-{s}/eval_last.json")).is_file());
    }
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(
        md.contains("| 3 |") && md.contains("| 4 |") && md.contains("median"),
        "{md}"
    );
    let js = json_of(&std::fs::read_to_string(out.join("summary.json")).unwrap());
    assert_eq!(js.as_array().unwrap().len(), 2);
    // --seeds needs a directory to put the runs in (a usage error, before anything runs).
    let o = maca_tests::maca(&["train", "--seeds", "0,1", "--steps", "10"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("--out"), "{err}");
}

/// The README's first command (`maca train` with a time limit, here 25 s instead of 5 min):
/// progress lines while it runs when stderr is not a terminal, the report, and every file it
/// names; then `--config` of the run's own config.toml repeats its configuration.
#[test]
fn the_first_command_reports_progress_and_leaves_the_files_it_names() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("first");
    let o = maca_tests::maca(&[
        "train",
        "--time-limit",
        "25s",
        "--eval-every",
        "5s",
        "--test-episodes",
        "10",
        "--seed",
        "3",
        "--out",
        out.to_str().unwrap(),
    ]);
    let (stdout, stderr) = (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    );
    assert!(o.status.success(), "{stdout}\n{stderr}");
    assert!(
        stderr.contains(&format!("training into {}", out.display())),
        "{stderr}"
    );
    let lines = stderr.lines().filter(|l| l.contains("ETA")).count();
    assert!(lines >= 2, "a progress line per validation:\n{stderr}");
    assert!(
        !stderr.contains('\u{1b}'),
        "no terminal codes into a pipe:\n{stderr}"
    );
    for f in [
        "eval.json",
        "curves.png",
        "trajectory-seed0.png",
        "trajectory-seed0.json",
        "trajectory-seed0.gif",
        "metrics.csv",
    ] {
        assert!(stdout.contains(f), "the report names {f}:\n{stdout}");
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let gif = std::fs::read(out.join("trajectory-seed0.gif")).unwrap();
    assert!(gif.starts_with(b"GIF89a") && gif.len() > 10_000);
    for png in ["curves.png", "trajectory-seed0.png"] {
        let bytes = std::fs::read(out.join(png)).unwrap();
        assert!(
            bytes.starts_with(b"\x89PNG") && bytes.len() > 10_000,
            "{png}"
        );
    }
    let eval = json_of(&std::fs::read_to_string(out.join("eval.json")).unwrap());
    assert!(eval["failure_rate"].is_number() && eval["last"]["mean_return"].is_number());

    // The run's own config.toml is a valid --config: the same scenario and hyper-parameters
    // (the seed included) without naming them again.
    let again = dir.path().join("again");
    let cfg = out.join("config.toml");
    maca_ok(&[
        "train",
        "--config",
        cfg.to_str().unwrap(),
        "--steps",
        "3000",
        "--test-episodes",
        "2",
        "--quiet",
        "--out",
        again.to_str().unwrap(),
    ]);
    assert_eq!(
        std::fs::read_to_string(&cfg).unwrap(),
        std::fs::read_to_string(again.join("config.toml")).unwrap()
    );
    // The example config is accepted as it is.
    let example = Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/train.toml");
    maca_ok(&[
        "train",
        "--config",
        example.to_str().unwrap(),
        "--scenario",
        "2u1o",
        "--steps",
        "500",
        "--test-episodes",
        "2",
        "--quiet",
        "--out",
        dir.path().join("example").to_str().unwrap(),
    ]);
}

/// In-process training with `--listen` serves the learner's status: `maca status` reads it
/// while the run trains, and the run still ends with its report.
#[test]
fn in_process_training_serves_status_when_asked() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("served");
    let mut run = maca_tests::Proc::start(
        "maca",
        &[
            "train",
            "--scenario",
            "2u1o",
            "--listen",
            "127.0.0.1:0",
            "--time-limit",
            "25s",
            "--eval-every",
            "5s",
            "--test-episodes",
            "5",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ],
        dir.path().join("train.log"),
    );
    let addr_file = out.join("learner.addr");
    let t0 = std::time::Instant::now();
    let mut status = None;
    while t0.elapsed() < std::time::Duration::from_secs(60) {
        if let Ok(a) = std::fs::read_to_string(&addr_file) {
            let url = format!("http://{}", a.trim());
            let o = maca_tests::maca(&["status", "--learner", &url, "--json"]);
            if o.status.success() {
                let s = json_of(&String::from_utf8_lossy(&o.stdout));
                if s["env_steps"].as_u64().unwrap_or(0) > 0
                    && s["updates"].as_u64().unwrap_or(0) > 0
                {
                    status = Some(s);
                    break;
                }
            }
        }
        std::thread::sleep(std::time::Duration::from_millis(500));
    }
    let log = || std::fs::read_to_string(dir.path().join("train.log")).unwrap_or_default();
    let s = status.unwrap_or_else(|| panic!("no status with steps and updates:\n{}", log()));
    assert_eq!(s["scenario"], "2u1o", "{s}");
    let code = run.child.wait().unwrap();
    assert!(code.success(), "{}", log());
    assert!(out.join("eval.json").is_file(), "{}", log());
}
