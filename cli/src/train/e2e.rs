//! `maca bench e2e`: a `maca train` run with its defaults that stops at the target failure
//! rate, reported as the time and env steps it took and its validation curve.

use std::fs;
use std::path::Path;
use std::time::Duration;

use anyhow::Result;
use serde::Serialize;

use super::{quiet_flags, run};
use crate::args::{BenchE2eArgs, TrainArgs, TrainFlags, Transport};

/// One validation of the run (a row of its `metrics.csv`).
#[derive(Debug, Serialize)]
struct CurvePoint {
    wall_s: f64,
    env_steps: u64,
    updates: u64,
    eval_failure_rate: f64,
    eval_return: f64,
}

/// What `maca bench e2e --json` prints.
#[derive(Debug, Serialize)]
struct E2eReport {
    scenario: String,
    algo: &'static str,
    seed: u64,
    target_failure_rate: f64,
    seconds_to_target: Option<f64>,
    env_steps_to_target: Option<u64>,
    curve: Vec<CurvePoint>,
}

/// `maca bench e2e`: a `maca train` run with its defaults that stops at the target.
pub(crate) fn bench_e2e(args: &BenchE2eArgs) -> Result<()> {
    let out = match &args.out {
        Some(o) => o.clone(),
        None => {
            let tmp = std::env::temp_dir().join(format!("maca-e2e-{}", std::process::id()));
            let _ = fs::remove_dir_all(&tmp);
            tmp
        }
    };
    let flags = TrainFlags {
        time_limit: Some(args.time_limit),
        stop_at_failure: Some(args.target),
        eval_every: args.eval_every,
        checkpoint_every: Duration::from_secs(600),
        ..quiet_flags(&args.scenario, args.algo, args.seed, &out)
    };
    run(&TrainArgs {
        flags,
        workers: 0,
        transport: Transport::Grpc,
        listen: None,
        seeds: Vec::new(),
    })?;
    let curve = read_curve(&out)?;
    let hit = curve.iter().find(|p| p.eval_failure_rate <= args.target);
    let report = E2eReport {
        scenario: args.scenario.clone(),
        algo: args.algo.name(),
        seed: args.seed,
        target_failure_rate: args.target,
        seconds_to_target: hit.map(|p| p.wall_s),
        env_steps_to_target: hit.map(|p| p.env_steps),
        curve,
    };
    if args.out.is_none() {
        let _ = fs::remove_dir_all(&out);
    }
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_e2e(args, &report);
    }
    Ok(())
}

/// The run's validation curve, from the columns of `out/metrics.csv` it names.
fn read_curve(out: &Path) -> Result<Vec<CurvePoint>> {
    let csv = fs::read_to_string(out.join("metrics.csv"))?;
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let column = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| anyhow::anyhow!("metrics.csv has no column '{name}'"))
    };
    let (wall, steps, updates, failure, ret) = (
        column("wall_s")?,
        column("env_steps")?,
        column("updates")?,
        column("eval_failure_rate")?,
        column("eval_return")?,
    );
    let mut curve = Vec::new();
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        let num = |k: usize| {
            f.get(k)
                .and_then(|x| x.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        curve.push(CurvePoint {
            wall_s: num(wall),
            env_steps: num(steps) as u64,
            updates: num(updates) as u64,
            eval_failure_rate: num(failure),
            eval_return: num(ret),
        });
    }
    Ok(curve)
}

/// The human-readable result: when the target was reached, then the curve.
fn print_e2e(args: &BenchE2eArgs, report: &E2eReport) {
    match report.seconds_to_target {
        Some(s) => println!(
            "{} {}: failure <= {:.0} % after {s:.1} s ({} env steps)",
            report.scenario,
            report.algo,
            100.0 * args.target,
            report.env_steps_to_target.unwrap_or(0)
        ),
        None => println!(
            "{} {}: target not reached within {:?}",
            report.scenario, report.algo, args.time_limit
        ),
    }
    for p in &report.curve {
        println!(
            "  {:>7.1} s {:>9} steps {:>7} updates  failure {:>5.1} %  return {:>8.2}",
            p.wall_s,
            p.env_steps,
            p.updates,
            100.0 * p.eval_failure_rate,
            p.eval_return
        );
    }
}
