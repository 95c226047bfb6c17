//! `maca sweep` as a real process: a 2 x 2 grid times 3 seeds with budgets of seconds, its
//! summary, a rerun that resumes without retraining, and refused grids.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use maca_tests::{maca_err, maca_ok};
use serde_json::Value;

/// The modification time of every cell.json under `out`, by path.
fn cell_times(out: &std::path::Path) -> Vec<(String, std::time::SystemTime)> {
    let mut v = Vec::new();
    for point in std::fs::read_dir(out).unwrap().flatten() {
        if !point.path().is_dir() {
            continue;
        }
        for seed in std::fs::read_dir(point.path()).unwrap().flatten() {
            let p = seed.path().join("cell.json");
            let t = std::fs::metadata(&p).unwrap().modified().unwrap();
            v.push((p.display().to_string(), t));
        }
    }
    v.sort();
    v
}

/// 2 x 2 points x 3 seeds, killed after its first cell and run again: a summary row per point
/// with 3 seeds each, every cell's config.toml holding its point, the JSON and the picture; the
/// same command again retrains nothing; other settings in the folder and unknown keys are
/// refused.
#[test]
fn a_2x2x3_sweep_summarises_each_point_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sweep");
    let o = out.to_str().unwrap();
    let args = [
        "sweep",
        "--grid",
        "train.lr_actor=1e-4,3e-4",
        "--grid",
        "train.batch=32,64",
        "--seeds",
        "0,1,2",
        "--scenario",
        "2u1o",
        "--time-limit",
        "2s",
        "--episodes",
        "4",
        "--jobs",
        "2",
        "--set",
        "train.lr_critic=1e-3",
        // Updates start after 256 transitions, not 2000: a 2 s cell on a busy machine updates.
        "--set",
        "train.limiter.min_size=256",
        "--out",
        o,
    ];
    // Killed (SIGKILL) once its first cell is done: the same command resumes, keeping that cell
    // and starting the ones that were running again.
    let mut first = maca_tests::Proc::start("maca", &args, dir.path().join("killed.log"));
    let done = maca_tests::wait_for(std::time::Duration::from_secs(120), || {
        let p = out.join("00_lr_actor=1e-4_batch=32/seed-0/cell.json");
        p.is_file().then_some(p)
    })
    .expect("the first cell finishes");
    first.kill();
    let kept = std::fs::metadata(&done).unwrap().modified().unwrap();
    let md = maca_ok(&args);
    assert_eq!(std::fs::metadata(&done).unwrap().modified().unwrap(), kept);
    let rows: Vec<&str> = md
        .lines()
        .filter(|l| l.starts_with("| lr_actor="))
        .collect();
    assert_eq!(rows.len(), 4, "{md}");
    for (row, point) in rows.iter().zip([
        "lr_actor=1e-4 batch=32",
        "lr_actor=1e-4 batch=64",
        "lr_actor=3e-4 batch=32",
        "lr_actor=3e-4 batch=64",
    ]) {
        assert!(row.starts_with(&format!("| {point} | 3 | ")), "{row}");
    }
    let summary = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(md.starts_with(&summary), "{summary}\n---\n{md}");
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    let points = json["points"].as_array().unwrap();
    assert_eq!(points.len(), 4, "{json}");
    for p in points {
        assert_eq!(p["seeds"], serde_json::json!([0, 1, 2]), "{p}");
        let f = p["best_failure_pct"]["value"].as_f64().unwrap();
        assert!((0.0..=100.0).contains(&f), "{p}");
        assert!(p["last_return"]["value"].is_number(), "{p}");
        for c in p["cells"].as_array().unwrap() {
            assert!(c["updates"].as_u64().unwrap() > 0, "{c}");
        }
    }
    assert_eq!(
        &std::fs::read(out.join("summary.png")).unwrap()[1..4],
        b"PNG"
    );
    // Each cell's config.toml records the point's values and the sweep's --set.
    let cfg =
        std::fs::read_to_string(out.join("03_lr_actor=3e-4_batch=64/seed-2/config.toml")).unwrap();
    let cfg: toml::Table = toml::from_str(&cfg).unwrap();
    let train = cfg.get("train").and_then(|t| t.as_table()).unwrap_or(&cfg);
    assert_eq!(train["batch"].as_integer(), Some(64), "{cfg}");
    assert_eq!(train["lr_actor"].as_float(), Some(3e-4), "{cfg}");
    assert_eq!(train["lr_critic"].as_float(), Some(1e-3), "{cfg}");
    assert_eq!(train["seed"].as_integer(), Some(2), "{cfg}");
    // The same command again: every cell is kept, the summary is the same table.
    let before = cell_times(&out);
    assert_eq!(before.len(), 12);
    let again = maca_ok(&args);
    assert_eq!(cell_times(&out), before);
    assert_eq!(
        again
            .lines()
            .filter(|l| l.starts_with("| lr_actor="))
            .count(),
        4,
        "{again}"
    );
    // Other settings in the same folder, unknown keys and bad grids are refused first.
    let mut other = args;
    other[2] = "train.lr_actor=1e-4,1e-3";
    let err = maca_err(&other);
    assert!(
        err.contains("--out") && err.contains("other settings"),
        "{err}"
    );
    let err = maca_err(&["sweep", "--grid", "train.lr_actr=1e-4,3e-4", "--out", o]);
    assert!(err.contains("unknown key 'lr_actr'"), "{err}");
    let err = maca_err(&["sweep", "--grid", "train.batch=32,big", "--out", o]);
    assert!(err.contains("train.batch"), "{err}");
    let err = maca_err(&["sweep", "--grid", "train.batch", "--out", o]);
    assert!(err.contains("no '='"), "{err}");
}
