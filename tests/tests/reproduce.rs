//! `maca reproduce` as a real process: the report, the curves, resuming and refused settings
//! (moved out of train.rs, which keeps the `maca train` and `maca eval --checkpoint` tests).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use maca_tests::{maca_err, maca_ok};
use serde_json::Value;

fn json_of(text: &str) -> Value {
    serde_json::from_str(text.trim()).unwrap()
}

/// `maca reproduce --quick` end to end on one scenario: real training cells (pg with MACA's
/// credit, and dpg) two at a time (`--jobs 2`), E2Coop, the report with the paper's numbers in
/// the plan's order, the curves, and a rerun that resumes (nothing retrained) while other
/// settings in the same folder are refused.
#[test]
fn reproduce_quick_writes_the_report_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("repro");
    let o = out.to_str().unwrap();
    let args = [
        "reproduce",
        "--quick",
        "--scenarios",
        "2u1o",
        "--methods",
        "maca,dpg,e2coop",
        "--budget",
        "12s",
        "--episodes",
        "8",
        "--jobs",
        "2",
        "--set",
        "train.lr_critic=1e-3",
        "--out",
        o,
    ];
    let md = maca_ok(&args);
    assert!(md.contains("up to 2 cells ran at once"), "{md}");
    for needle in [
        "## Failure rate %",
        "## Mean test return (ours; not in the paper's table)",
        "| E2Coop | 0 (0?) |",
        "MACA (no EAS)",
        "MACA (EAS)",
        "dpg (no EAS)",
        "MACA's gain over it",
        "| 2u1o | dpg |",
    ] {
        assert!(md.contains(needle), "missing {needle:?} in\n{md}");
    }
    let report = json_of(&std::fs::read_to_string(out.join("report.json")).unwrap());
    let cells = report["cells"].as_array().unwrap();
    assert_eq!(cells.len(), 3, "{report}");
    let order: Vec<_> = cells.iter().map(|c| c["method"].clone()).collect();
    assert_eq!(order, ["e2coop", "maca", "dpg"], "{report}");
    for c in cells {
        assert_eq!(c["jobs"], 2, "{c}");
        assert_eq!(c["no_eas"]["episodes"], 8, "{c}");
        if c["method"] != "e2coop" {
            assert!(c["updates"].as_u64().unwrap() > 0, "{c}");
            assert!(c["last"]["episodes"] == 8, "{c}");
        }
    }
    assert!(out.join("curves-2u1o.png").is_file());
    assert!(out.join("fig5.png").is_file());
    assert!(out.join("2u1o/maca/seed-0/metrics.csv").is_file());
    // --set reaches every training cell's config.toml, after the method's own settings.
    for (cell, update) in [("maca", "pg"), ("dpg", "dpg")] {
        let cfg =
            std::fs::read_to_string(out.join(format!("2u1o/{cell}/seed-0/config.toml"))).unwrap();
        let cfg: toml::Table = toml::from_str(&cfg).unwrap();
        assert_eq!(cfg["train"]["lr_critic"].as_float(), Some(1e-3), "{cfg}");
        assert_eq!(cfg["train"]["actor_update"].as_str(), Some(update), "{cfg}");
    }
    // `maca plot table` draws the same tables again from report.json; a folder without one is
    // a clear error naming the flag.
    let png = dir.path().join("table.png");
    maca_ok(&[
        "plot",
        "table",
        "--repro",
        o,
        "--out",
        png.to_str().unwrap(),
    ]);
    assert_eq!(&std::fs::read(&png).unwrap()[1..4], b"PNG");
    let err = maca_err(&["plot", "table", "--repro", dir.path().to_str().unwrap()]);
    assert!(
        err.contains("--repro") && err.contains("report.json"),
        "{err}"
    );
    // A rerun with the same flags keeps every finished cell (the same report, at once).
    let before = std::fs::metadata(out.join("2u1o/maca/seed-0/cell.json"))
        .unwrap()
        .modified()
        .unwrap();
    let again = maca_ok(&args);
    assert_eq!(
        std::fs::metadata(out.join("2u1o/maca/seed-0/cell.json"))
            .unwrap()
            .modified()
            .unwrap(),
        before
    );
    assert!(again.contains("| 2u1o | dpg |"), "{again}");
    // Other settings in the same folder, and bad lists, are refused before anything runs.
    let err = maca_err(&[
        "reproduce",
        "--quick",
        "--scenarios",
        "2u1o",
        "--budget",
        "30s",
        "--out",
        o,
    ]);
    assert!(
        err.contains("--out") && err.contains("other settings"),
        "{err}"
    );
    let err = maca_err(&["reproduce", "--scenarios", "2u1o,9x9", "--out", o]);
    assert!(err.contains("--scenarios") && err.contains("9x9"), "{err}");
    let err = maca_err(&["reproduce", "--budget", "0s", "--out", o]);
    assert!(err.contains("--budget"), "{err}");
    // A --set that is unknown, ill-typed or the methods' own is refused by name.
    for (set, needle) in [
        ("train.lr_critc=1e-3", "unknown key 'lr_critc'"),
        ("train.batch=big", "train.batch"),
        ("train.credit=coma", "--methods"),
    ] {
        let fresh = dir.path().join("refused");
        let err = maca_err(&[
            "reproduce",
            "--methods",
            "maca",
            "--set",
            set,
            "--out",
            fresh.to_str().unwrap(),
        ]);
        assert!(err.contains(needle), "{set}: {err}");
        assert!(
            !fresh.exists(),
            "{set}: the refused reproduction left {}",
            fresh.display()
        );
    }
    let o2 = maca_tests::maca(&["reproduce", "--methods", "maca,mappo"]);
    assert_eq!(o2.status.code(), Some(2));
}
