//! The `maca` CLI run as a real process: traces, eval JSON, plots, benchmarks, bad input, and
//! a swarm policy trained over a size range and flown at another size.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use maca_tests::{maca, maca_err, maca_ok};
use serde_json::Value;

fn keys(v: &Value) -> Vec<&str> {
    let mut k: Vec<&str> = v
        .as_object()
        .expect("object")
        .keys()
        .map(String::as_str)
        .collect();
    k.sort_unstable();
    k
}

#[test]
fn rollout_writes_the_trace_json_of_design_md() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.json");
    let p = path.to_str().unwrap();
    maca_ok(&[
        "rollout",
        "--scenario",
        "3u1o",
        "--seed",
        "4",
        "--policy",
        "random",
        "--eas",
        "on",
        "--trace",
        p,
    ]);
    let t: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert_eq!(keys(&t), ["dt", "outcome", "scenario", "seed", "steps"]);
    assert_eq!(t["seed"], 4);
    assert_eq!(t["dt"], 1.0);
    assert_eq!(t["scenario"]["n_uavs"], 3);
    assert!(["collision", "cleared", "timeout"].contains(&t["outcome"].as_str().unwrap()));
    let steps = t["steps"].as_array().unwrap();
    assert!(steps.len() >= 2);
    let s0 = &steps[0];
    assert_eq!(keys(s0), ["collision", "obstacles", "reward", "t", "uavs"]);
    assert_eq!(s0["t"], 0);
    assert_eq!(s0["reward"], 0.0);
    assert_eq!(
        keys(&s0["uavs"][0]),
        [
            "action",
            "eas",
            "heading_deg",
            "plan_x",
            "plan_y",
            "policy_action",
            "x",
            "y"
        ]
    );
    assert_eq!(keys(&s0["obstacles"][0]), ["vx", "vy", "x", "y"]);
    assert_eq!(s0["uavs"][0]["x"], 50.0);
    assert_eq!(s0["uavs"][0]["y"], 100.0);
    for (k, s) in steps.iter().enumerate() {
        assert_eq!(s["t"], k as u64);
        for u in s["uavs"].as_array().unwrap() {
            let a = u["action"].as_f64().unwrap();
            assert!((-1.0..=1.0).contains(&a));
            if u["eas"] == false {
                assert_eq!(u["action"], u["policy_action"]);
            }
        }
    }
    // The same (scenario, seed) gives the same file.
    let path2 = dir.path().join("t2.json");
    maca_ok(&[
        "rollout",
        "--scenario",
        "3u1o",
        "--seed",
        "4",
        "--policy",
        "random",
        "--eas",
        "on",
        "--trace",
        path2.to_str().unwrap(),
    ]);
    assert_eq!(
        std::fs::read(&path).unwrap(),
        std::fs::read(&path2).unwrap()
    );
}

#[test]
fn eval_prints_the_fig5_row() {
    let out = maca_ok(&[
        "eval",
        "--policy",
        "straight",
        "--scenario",
        "3u1o",
        "--episodes",
        "100",
        "--json",
    ]);
    let r: Value = serde_json::from_str(&out).unwrap();
    for k in [
        "scenario",
        "method",
        "eas",
        "episodes",
        "failure_rate",
        "min_dist_obstacle",
        "min_dist_uav",
        "energy_kj",
        "response_time_s",
        "mean_return",
    ] {
        assert!(r.get(k).is_some(), "missing {k} in {out}");
    }
    assert_eq!(r["scenario"], "3u1o");
    assert_eq!(r["method"], "straight");
    assert_eq!(r["eas"], false);
    assert_eq!(r["episodes"], 100);
    let fr = r["failure_rate"].as_f64().unwrap();
    assert!((0.45..0.7).contains(&fr), "{fr}");
    assert!(r["response_time_s"]["per_step"].as_f64().unwrap() >= 0.0);
    assert!(r["min_dist_obstacle"]["mean"].as_f64().unwrap() > 0.0);
    // EAS on the same seeds changes the outcome of some episodes.
    let on: Value = serde_json::from_str(&maca_ok(&[
        "eval",
        "--scenario",
        "3u1o",
        "--eas",
        "on",
        "--json",
    ]))
    .unwrap();
    assert!(on["failure_rate"].as_f64().unwrap() < fr);
    assert!(on["mean_eas_interventions"].as_f64().unwrap() > 0.0);
    // The default output is a readable table.
    let table = maca_ok(&["eval", "--scenario", "2u1o", "--episodes", "10"]);
    assert!(
        table.contains("failure rate") && table.contains("Fig. 5 row"),
        "{table}"
    );
}

#[test]
fn eval_reports_the_authors_per_step_rate_and_per_uav_safety_beside_ours() {
    // Flying straight on 3U1O, 50 episodes: about half fail, but the authors' formula divides
    // the same failures by the steps spent near an obstacle (docs/model.md, Metrics).
    let out = maca_ok(&[
        "eval",
        "--policy",
        "straight",
        "--scenario",
        "3u1o",
        "--episodes",
        "50",
        "--json",
    ]);
    let r: Value = serde_json::from_str(&out).unwrap();
    let num = |k: &str| {
        r[k].as_f64()
            .unwrap_or_else(|| panic!("{k} is not a number in {out}"))
    };
    let (fr, authors, safe) = (
        num("failure_rate"),
        num("authors_failure_rate"),
        num("per_uav_safety"),
    );
    for (k, v) in [("authors_failure_rate", authors), ("per_uav_safety", safe)] {
        assert!((0.0..=1.0).contains(&v), "{k} = {v} in {out}");
    }
    assert!(fr > 0.0 && authors < fr, "authors {authors} vs ours {fr}");
    // The formula, from its own counts: failed episodes / (near-obstacle steps + 1).
    let near = r["authors_near_obstacle_steps"].as_u64().unwrap() as f64;
    assert!(
        (authors - (fr * 50.0).round() / (near + 1.0)).abs() < 1e-12,
        "{out}"
    );
    // Each 3U1O failure is one UAV hitting the one obstacle (neighbours fly 86.6 m apart).
    assert!((safe - (1.0 - fr / 3.0)).abs() < 1e-12, "{out}");
    // The table names all three so that none reads as another.
    let table = maca_ok(&["eval", "--scenario", "3u1o", "--episodes", "10"]);
    for label in [
        "failure rate (episodes)",
        "authors' per-step rate",
        "UAVs safe",
    ] {
        assert!(table.contains(label), "missing {label:?} in\n{table}");
    }
}

#[test]
fn baseline_e2coop_prints_its_row_and_pays_for_its_radio() {
    // The full preset on 3U1O, 5 episodes: no failures there (100 episodes: 0 %, BENCHMARKS.md),
    // and the energy includes 2 W of radio that flying straight does not pay.
    let args = ["--scenario", "3u1o", "--episodes", "5", "--json"];
    let mut full = vec!["baseline", "e2coop"];
    full.extend_from_slice(&args);
    let r: Value = serde_json::from_str(&maca_ok(&full)).unwrap();
    assert_eq!(r["method"], "e2coop");
    assert_eq!(r["episodes"], 5);
    assert_eq!(r["failure_rate"].as_f64().unwrap(), 0.0, "{r}");
    let mut straight = vec!["eval", "--policy", "straight"];
    straight.extend_from_slice(&args);
    let s: Value = serde_json::from_str(&maca_ok(&straight)).unwrap();
    assert!(s["failure_rate"].as_f64().unwrap() > 0.0, "{s}");
    // 2 W over the ~40-60 s of an episode is ~0.1 kJ; E2Coop's detours cost more on top.
    let (e, es) = (
        r["energy_kj"]["mean"].as_f64().unwrap(),
        s["energy_kj"]["mean"].as_f64().unwrap(),
    );
    assert!(e > es, "e2coop {e} kJ, straight {es} kJ");
    // The same seeds give the same episodes.
    let again: Value = serde_json::from_str(&maca_ok(&full)).unwrap();
    assert_eq!(r["mean_return"], again["mean_return"]);
    assert_eq!(r["min_dist_obstacle"], again["min_dist_obstacle"]);
    // Bad input names the flag.
    let err = maca_err(&["baseline", "e2coop", "--scenario", "3x1o"]);
    assert!(err.contains("--scenario") && err.contains("3x1o"), "{err}");
    assert_eq!(
        maca(&["baseline", "e2coop", "--episodes", "0"])
            .status
            .code(),
        Some(2)
    );
    assert_eq!(
        maca(&["baseline", "e2coop", "--preset", "heavy"])
            .status
            .code(),
        Some(2)
    );
}

#[test]
fn plot_trajectory_writes_a_png() {
    let dir = tempfile::tempdir().unwrap();
    let trace = dir.path().join("t.json");
    let png = dir.path().join("t.png");
    maca_ok(&[
        "rollout",
        "--scenario",
        "4u2o",
        "--seed",
        "1",
        "--eas",
        "on",
        "--trace",
        trace.to_str().unwrap(),
    ]);
    maca_ok(&[
        "plot",
        "trajectory",
        "--trace",
        trace.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
    assert!(bytes.len() > 5_000);
    // A file that is not a trace is refused with a clear message.
    std::fs::write(&trace, "{\"steps\": 3}").unwrap();
    let err = maca_err(&[
        "plot",
        "trajectory",
        "--trace",
        trace.to_str().unwrap(),
        "--out",
        png.to_str().unwrap(),
    ]);
    assert!(err.contains("not a trace JSON"), "{err}");
}

#[test]
fn plot_trajectory_gif_has_one_frame_per_step() {
    let dir = tempfile::tempdir().unwrap();
    let (trace, gif) = (dir.path().join("t.json"), dir.path().join("t.gif"));
    let t = trace.to_str().unwrap();
    maca_ok(&["rollout", "--scenario", "3u1o", "--seed", "7", "--trace", t]);
    let steps =
        serde_json::from_str::<Value>(&std::fs::read_to_string(&trace).unwrap()).unwrap()["steps"]
            .as_array()
            .unwrap()
            .len();
    let out = maca_ok(&[
        "plot",
        "trajectory",
        "--trace",
        t,
        "--gif",
        gif.to_str().unwrap(),
        "--fps",
        "20",
    ]);
    assert!(out.contains(&format!("{steps} frames")), "{out}");
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut dec = opts.read_info(std::fs::File::open(&gif).unwrap()).unwrap();
    assert_eq!((dec.width(), dec.height()), (480, 480));
    let (mut frames, mut delays) = (0, Vec::new());
    while let Some(f) = dec.read_next_frame().unwrap() {
        frames += 1;
        delays.push(f.delay);
    }
    assert_eq!(frames, steps, "one frame per trace step");
    // 20 fps: 5 cs a frame, the last held 2 s longer.
    assert!(delays[..steps - 1].iter().all(|&d| d == 5), "{delays:?}");
    assert_eq!(delays[steps - 1], 205);
    // Without --out or --gif there is nothing to draw: a usage error.
    let none = maca(&["plot", "trajectory", "--trace", t]);
    assert_eq!(none.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&none.stderr).contains("--out"));
}

#[test]
fn bench_env_prints_its_json() {
    let out = maca_ok(&[
        "bench",
        "env",
        "--scenario",
        "3u1o",
        "--json",
        "--repeats",
        "1",
        "--window-s",
        "0.02",
        "--envs",
        "8",
    ]);
    let r: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(r["scenario"], "3u1o");
    for k in ["median", "min", "max"] {
        assert!(r["swarm_steps_per_s"][k].as_f64().unwrap() > 0.0);
        assert!(r["agent_steps_per_s"][k].as_f64().unwrap() > 0.0);
        assert!(r["pool"]["swarm_steps_per_s"][k].as_f64().unwrap() > 0.0);
    }
    assert_eq!(r["pool"]["envs"], 8);
}

#[test]
fn bad_input_gets_a_clear_error() {
    let err = maca_err(&["eval", "--scenario", "3x1o"]);
    assert!(err.contains("unknown scenario '3x1o'"), "{err}");
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        ("malformed.toml", "n_uavs = [", "malformed scenario TOML"),
        ("negative.toml", "uav_speed = -5.0", "uav_speed"),
        ("unknown.toml", "uav_sped = 5.0", "uav_sped"),
        (
            "crowded.toml",
            "n_uavs = 6\nspawn_radius = 4.0",
            "spawn_radius",
        ),
        (
            "obstacle.toml",
            "[obstacles]\nspeed = -1",
            "obstacles.speed",
        ),
    ];
    for (name, body, needle) in cases {
        let p = dir.path().join(name);
        std::fs::write(&p, body).unwrap();
        let err = maca_err(&["rollout", "--scenario", p.to_str().unwrap()]);
        assert!(err.contains(needle), "{name}: {err}");
    }
    let err = maca_err(&["rollout", "--scenario", "/nonexistent/s.toml"]);
    assert!(err.contains("cannot read scenario file"), "{err}");
    // Seeds past u64::MAX are refused (by the evaluator both commands share), not wrapped.
    for cmd in [&["eval"][..], &["baseline", "e2coop"][..]] {
        let mut args = cmd.to_vec();
        args.extend_from_slice(&["--first-seed", "18446744073709551615", "--episodes", "2"]);
        let err = maca_err(&args);
        assert!(err.contains("largest seed"), "{cmd:?}: {err}");
    }
    // Clap refuses bad flags with its usage error (exit 2).
    let out = maca(&["eval", "--episodes", "0"]);
    assert_eq!(out.status.code(), Some(2));
    let out = maca(&["rollout", "--eas", "maybe"]);
    assert_eq!(out.status.code(), Some(2));
    // The training actor of a checkpoint needs a checkpoint.
    let out = maca(&["eval", "--training-actor"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--checkpoint"));
    // Training flags and config values out of range are refused before anything is written.
    let out_dir = dir.path().join("run");
    let out_s = out_dir.to_str().unwrap();
    let avg = dir.path().join("avg.toml");
    std::fs::write(&avg, "actor_average = 3\n").unwrap();
    let avg_s = avg.to_str().unwrap();
    // Mirroring on 3U1O (the default scenario, not symmetric about the midline), and an
    // exponent of prioritised replay out of range.
    let mir = dir.path().join("mir.toml");
    std::fs::write(&mir, "mirror = true\n").unwrap();
    let mir_s = mir.to_str().unwrap();
    let lap = dir.path().join("lap.toml");
    std::fs::write(&lap, "lap_alpha = 2.0\n").unwrap();
    let lap_s = lap.to_str().unwrap();
    for (flags, needle) in [
        (&["--n-step", "0"][..], "n_step"),
        (&["--n-step", "50"][..], "n_step"),
        (&["--replay-capacity", "10"][..], "replay_capacity"),
        (&["--replay-capacity", "49000000"][..], "replay"),
        (&["--config", "AVG"][..], "actor_average"),
        (&["--config", "MIR"][..], "mirror"),
        (&["--config", "LAP"][..], "lap_alpha"),
        (&["--set", "train.btach=3"][..], "btach"),
        (&["--set", "train.batch=many"][..], "train.batch"),
        (&["--set", "trian.batch=3"][..], "trian"),
        (&["--set", "train.experimental.mirror=true"][..], "mirror"),
        (&["--set", "scenario.n_uavs=0"][..], "scenario"),
        // The candle backend has no action search: refused, not run as another algorithm.
        (&["--backend", "candle"][..], "actor_search"),
    ] {
        let mut args = vec!["train", "--steps", "10", "--out", out_s];
        args.extend(flags.iter().map(|&f| match f {
            "AVG" => avg_s,
            "MIR" => mir_s,
            "LAP" => lap_s,
            _ => f,
        }));
        let err = maca_err(&args);
        assert!(err.contains(needle), "{flags:?}: {err}");
        assert!(
            !out_dir.join("config.toml").exists(),
            "{flags:?} wrote a run"
        );
    }
}

#[test]
fn a_toml_scenario_runs() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("wide.toml");
    std::fs::write(&p, "name = \"wide\"\nn_uavs = 5\nn_obstacles = 3\n[obstacles]\nsides = \"any\"\naim = \"swarm\"\n").unwrap();
    let out = maca_ok(&[
        "eval",
        "--scenario",
        p.to_str().unwrap(),
        "--episodes",
        "5",
        "--json",
    ]);
    let r: Value = serde_json::from_str(&out).unwrap();
    assert_eq!(r["scenario"], "wide");
    assert_eq!(r["episodes"], 5);
}

/// The swarm family end to end: `maca train --scenario swarm-4..8` (a size drawn per episode)
/// picks the per-UAV critic (recorded as decided), and its policy runs zero-shot on a swarm
/// of another size (same observation layout), where the report counts UAVs, not only
/// episodes.
#[test]
fn a_swarm_policy_trains_per_uav_over_a_size_range_and_flies_another_size() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("swarm");
    maca_ok(&[
        "train",
        "--scenario",
        "swarm-4..8",
        "--steps",
        "6000",
        "--envs",
        "8",
        "--eval-every",
        "2s",
        "--eval-episodes",
        "10",
        "--test-episodes",
        "10",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    // One run over a size range: every episode draws 4 to 8 UAVs into 8 slots.
    let config = std::fs::read_to_string(out.join("config.toml")).unwrap();
    assert!(config.contains("critic_scope = \"local\""), "{config}");
    assert!(config.contains("swarm_sizes = [4, 8]"), "{config}");
    let best = out.join("best");
    let r = serde_json::from_str::<Value>(
        maca_ok(&[
            "eval",
            "--checkpoint",
            best.to_str().unwrap(),
            "--scenario",
            "swarm-16",
            "--episodes",
            "4",
            "--json",
        ])
        .trim(),
    )
    .unwrap();
    assert_eq!(r["scenario"], "swarm-16", "{r}");
    let safe = r["per_uav_safety"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&safe), "{r}");
    assert!(r["mean_return"].as_f64().unwrap().is_finite(), "{r}");
    // What the per-UAV critic does not compute is refused by name, before a run folder
    // exists.
    let refused = dir.path().join("refused");
    let e = maca_err(&[
        "train",
        "--scenario",
        "swarm-8",
        "--steps",
        "100",
        "--set",
        "train.n_step=3",
        "--out",
        refused.to_str().unwrap(),
    ]);
    assert!(e.contains("n_step") && e.contains("critic_scope"), "{e}");
    assert!(!refused.exists());
    // The neighbourhood critic needs one arena, which a size range does not have.
    let e = maca_err(&[
        "train",
        "--scenario",
        "swarm-4..8",
        "--steps",
        "100",
        "--set",
        "train.critic_neighbors=2",
        "--out",
        refused.to_str().unwrap(),
    ]);
    assert!(
        e.contains("critic_neighbors") && e.contains("swarm-8"),
        "{e}"
    );
    assert!(!refused.exists());
}
