//! `maca train`. With `--workers 0` the learner loop ([`Driver`]) runs on this thread and one
//! acting thread steps an [`maca_sim::EnvPool`] with the newest actor (exploration and EAS as
//! in the rollout worker, [`Acting`]), a bounded channel between them. With `--workers N` the
//! learner service runs here and N `rollout-worker` processes act (`crate::distributed`).

mod e2e;
mod seeds;

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{SyncSender, sync_channel};
use std::time::Duration;

use anyhow::{Result, anyhow};
use maca_learner::driver::{Driver, EpisodeSummary, Experience, FinalReport, StopReason, Summary};
use maca_learner::run::{Prepared, RunRequest, prepare};
use maca_learner::{PolicySnapshot, TrainConfig, TransitionChunk};
use maca_policy::{Credit, NetConfig};
use maca_sim::Scenario;
use maca_worker::acting::{Acted, Acting, ActingSink, LatestActor, act_until_stopped};
use serde::Serialize;

pub(crate) use self::e2e::bench_e2e;
use self::seeds::run_seeds;
use crate::args::{TrainArgs, TrainFlags};

/// Everything the acting thread owns.
struct ActingThread {
    scenario: Scenario,
    cfg: TrainConfig,
    envs: usize,
    first_seed: u64,
    /// Environment steps of the run so far (exploration schedule).
    first_steps: u64,
    policy: Arc<LatestActor>,
    /// Seed of the pool's next episode (for checkpoints).
    next_seed: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    tx: SyncSender<Experience>,
}

/// Starts the acting thread.
fn spawn_acting(a: ActingThread) -> std::io::Result<std::thread::JoinHandle<Result<()>>> {
    std::thread::Builder::new()
        .name("acting".into())
        .spawn(move || acting_loop(a))
}

/// The in-process side of the acting loop: every pool step straight to the driver (nothing
/// encoded), and the pool's next episode seed for the checkpoints.
struct DriverSink {
    pending: Option<Experience>,
    steps: u64,
    envs: u64,
    next_seed: Arc<AtomicU64>,
    tx: SyncSender<Experience>,
}

impl ActingSink for DriverSink {
    type Error = maca_sim::SimError;

    fn run_env_steps(&self) -> u64 {
        self.steps
    }

    fn step(&mut self, a: &Acted<'_>, version: u64) -> Result<(), Self::Error> {
        self.pending = Some(Experience {
            chunk: TransitionChunk::from_pool_step(
                0,
                version,
                a.obs.to_vec(),
                a.actions.to_vec(),
                a.eas.to_vec(),
                &a.step,
            ),
            episodes: a.step.finished.iter().map(EpisodeSummary::from).collect(),
        });
        self.steps += self.envs;
        Ok(())
    }

    fn segment_end(
        &mut self,
        _version: u64,
        pool: &maca_sim::EnvPool,
    ) -> Result<bool, Self::Error> {
        self.next_seed.store(pool.next_seed(), Ordering::Relaxed);
        Ok(match self.pending.take() {
            Some(e) => self.tx.send(e).is_ok(),
            None => true,
        })
    }
}

/// The acting thread's body: acts until stopped, every pool step to the driver.
fn acting_loop(a: ActingThread) -> Result<()> {
    let mut acting = Acting::new(a.scenario, (&a.cfg).into(), a.envs, a.first_seed)?;
    let mut sink = DriverSink {
        pending: None,
        steps: a.first_steps,
        envs: a.envs as u64,
        next_seed: a.next_seed,
        tx: a.tx,
    };
    // One pool step per segment: the driver sees every step as it happens.
    act_until_stopped(&mut acting, &a.policy, 1, &a.stop, &mut sink)?;
    Ok(())
}

/// The newest actor of `snapshot`'s safetensors bytes.
fn latest_actor(net: &NetConfig, bytes: &[u8], version: u64) -> Result<Arc<LatestActor>> {
    let actor = LatestActor::empty();
    actor.load(net, bytes, version)?;
    Ok(Arc::new(actor))
}

/// Replaces the actor with a published one (logged and kept as it was if it does not load).
fn publish(actor: &LatestActor, net: &NetConfig, bytes: &[u8], version: u64) {
    if let Err(e) = actor.load(net, bytes, version) {
        tracing::error!("could not load the published actor: {e}");
    }
}

/// One finished run, as `--seeds` summarises it.
#[derive(Debug, Serialize)]
pub(crate) struct SeedResult {
    seed: u64,
    out: String,
    pub(crate) reason: StopReason,
    pub(crate) updates: u64,
    pub(crate) env_steps: u64,
    wall_s: f64,
    first_target_s: Option<f64>,
    worst_after_target: Option<f64>,
    best_failure_rate: f64,
    best_return: f64,
    best_eas_failure_rate: f64,
    last_failure_rate: f64,
    last_return: f64,
}

/// `maca train`: one run, or with `--seeds` one per seed and a summary.
pub(crate) fn run(args: &TrainArgs) -> Result<()> {
    // Ctrl-C or SIGTERM stops cleanly (a final checkpoint); a second one exits at once.
    let stop = maca_transport::process::stop_on_signals()?;
    if !args.seeds.is_empty() {
        return run_seeds(args, &stop);
    }
    run_one(args, &args.flags, &stop, true).map(|_| ())
}

/// One training run; `print` writes its report (run, best, last, flying straight) on stdout.
pub(crate) fn run_one(
    args: &TrainArgs,
    flags: &TrainFlags,
    stop: &Arc<AtomicBool>,
    print: bool,
) -> Result<SeedResult> {
    let mut prepared = prepare(&flags.request())?;
    for n in prepared.notices.drain(..) {
        eprintln!("{n}");
    }
    // Embedded in a command with its own progress (reproduce), the run only logs (prepare's
    // default); else the bar or the lines.
    if print {
        prepared.progress = crate::progress::for_run(flags.quiet, flags.time_limit, flags.steps);
    }
    let out = prepared.opts.out.clone();
    if !flags.json && print {
        eprintln!(
            "training into {} ({}; validation every {} s)",
            out.display(),
            match (flags.time_limit, flags.steps) {
                (Some(t), _) => format!("for {}", humantime::format_duration(t)),
                (None, Some(s)) => format!("for {s} env steps"),
                (None, None) => "until Ctrl-C: no --time-limit or --steps".to_owned(),
            },
            flags.eval_every.as_secs()
        );
    }
    let scenario = prepared.scenario.clone();
    let seed = prepared.cfg.seed;
    let (driver, summary, report) = if args.workers == 0 {
        match args.listen {
            Some(addr) => served_in_process(flags, prepared, stop, addr)?,
            None => in_process(flags, prepared, stop)?,
        }
    } else {
        crate::distributed::run(args, prepared, stop)?
    };
    if print {
        print_report(flags, &out, &scenario, &driver, &summary, &report)?;
        if !flags.json {
            draw_run_pictures(&out, &scenario);
        }
    }
    Ok(SeedResult {
        seed,
        out: out.display().to_string(),
        reason: summary.reason,
        updates: driver.core().counters().updates,
        env_steps: driver.env_steps(),
        wall_s: summary.elapsed_s,
        first_target_s: summary.first_target_s,
        worst_after_target: summary.worst_after_target,
        best_failure_rate: report.best_no_eas.failure_rate,
        best_return: report.best_no_eas.mean_return,
        best_eas_failure_rate: report.best_with_eas.failure_rate,
        last_failure_rate: report.last.failure_rate,
        last_return: report.last.mean_return,
    })
}

/// After a run: its learning curves (`curves.png`) and one test episode of the best policy
/// (seed 0, no EAS: `trajectory-seed0.json`, `.png` and its animation `.gif`), then where
/// everything is. A picture that cannot be drawn (no font) is a warning: the run itself is
/// complete.
fn draw_run_pictures(out: &Path, scenario: &Scenario) {
    let curves = out.join("curves.png");
    let drawn = crate::curves::Curves::load(out).and_then(|c| {
        if c.len() == 0 {
            anyhow::bail!("no evaluation rows in metrics.csv yet");
        }
        crate::curves::draw(&[c], &curves)
    });
    if let Err(e) = &drawn {
        eprintln!("warning: no learning-curve plot: {e:#}");
    }
    let (traced, animated) = draw_test_episode(out, scenario);
    println!("  files in {}:", out.display());
    println!(
        "    eval.json (best and last policy), eval_eas.json, metrics.csv (one row per validation)"
    );
    if drawn.is_ok() {
        println!("    curves.png (validation failure and return, critic diagnostics)");
    }
    if traced {
        println!(
            "    trajectory-seed0.png (best policy, test seed 0, no EAS; trace in trajectory-seed0.json)"
        );
    }
    if animated {
        println!("    trajectory-seed0.gif (the same episode, one frame per step)");
    }
    if out.join("tb").is_dir() {
        println!(
            "    tb/ (the same numbers for TensorBoard: tensorboard --logdir {})",
            out.display()
        );
    }
    println!(
        "    best/ and checkpoint/ (maca eval --checkpoint {}/best; maca train --resume --out {})",
        out.display(),
        out.display()
    );
}

/// The best policy's test episode 0 without EAS: its trace, PNG and GIF in `out`. Says which
/// of the PNG and the GIF were drawn; a failure is a warning.
fn draw_test_episode(out: &Path, scenario: &Scenario) -> (bool, bool) {
    let trace = (|| -> Result<maca_sim::Trace> {
        let (_, mut policy) = maca_learner::driver::load_checkpoint_policy(&out.join("best"))?;
        let mut env = maca_sim::MacaEnv::new(scenario.clone())?;
        let run = maca_sim::rollout::run_episode(&mut env, &mut policy, 0, false, true)?;
        let trace = run
            .trace
            .ok_or_else(|| anyhow!("the episode recorded no trace"))?;
        maca_learner::driver::write_json_atomically(&out.join("trajectory-seed0.json"), &trace)?;
        Ok(trace)
    })();
    let trace = match trace {
        Ok(t) => t,
        Err(e) => {
            eprintln!("warning: no trajectory plot: {e:#}");
            return (false, false);
        }
    };
    let png = crate::plot::register_font()
        .and_then(|()| crate::plot::draw(&trace, &out.join("trajectory-seed0.png"), 900));
    if let Err(e) = &png {
        eprintln!("warning: no trajectory plot: {e:#}");
    }
    let gif_path = out.join("trajectory-seed0.gif");
    let gif = crate::anim::write_gif(&trace, &gif_path, crate::anim::DEFAULT_SIZE, 10);
    if let Err(e) = &gif {
        eprintln!("warning: no trajectory animation: {e:#}");
    }
    (png.is_ok(), gif.is_ok())
}

/// `--workers 0`: one acting thread in this process, the learner loop on this thread.
fn in_process(
    flags: &TrainFlags,
    p: Prepared,
    stop: &Arc<AtomicBool>,
) -> Result<(Driver, Summary, FinalReport)> {
    let Prepared {
        core,
        scenario,
        cfg,
        net,
        mut opts,
        resume,
        first_seed,
        progress,
        ..
    } = p;
    opts.stop_when_disconnected = true;
    let snap = core.snapshot()?;
    let shared = latest_actor(&net, &snap.actor, snap.version)?;
    let next_seed = Arc::new(AtomicU64::new(first_seed));
    let publish = {
        let (shared, net) = (Arc::clone(&shared), net);
        Box::new(move |s: &PolicySnapshot, _env_steps: u64| {
            publish(&shared, &net, &s.actor, s.version);
        })
    };
    let mut driver = Driver::new(
        core,
        scenario.clone(),
        opts,
        resume,
        Arc::clone(&next_seed),
        publish,
    )
    .with_progress(progress);
    let (tx, rx) = sync_channel::<Experience>(8);
    // The acting thread has its own flag, raised when the driver returns (Ctrl-C, the time
    // limit or an error): the caller's `stop` is only read, so the next run of a series
    // (`--seeds`, `maca reproduce`) can share it.
    let acting_stop = Arc::new(AtomicBool::new(false));
    let acting = spawn_acting(ActingThread {
        scenario,
        cfg,
        envs: flags.envs as usize,
        first_seed,
        first_steps: resume.env_steps,
        policy: shared,
        next_seed,
        stop: Arc::clone(&acting_stop),
        tx,
    })?;
    let result = driver.run(&rx, stop);
    acting_stop.store(true, Ordering::SeqCst);
    drop(rx);
    let acted = acting
        .join()
        .map_err(|_| anyhow::anyhow!("the acting thread panicked"))?;
    let summary = result?;
    acted?;
    let report = driver.finish(&summary)?;
    Ok((driver, summary, report))
}

/// `--workers 0 --listen ADDR`: the acting thread of [`in_process`], with the learner's gRPC
/// service around the driver, so `maca status` can watch the run (and remote workers may join).
/// The acting thread draws its episode seeds as a worker does and follows the published weights.
fn served_in_process(
    flags: &TrainFlags,
    p: Prepared,
    stop: &Arc<AtomicBool>,
    listen: std::net::SocketAddr,
) -> Result<(Driver, Summary, FinalReport)> {
    use maca_learner::LearnerError;
    use maca_learner_service::{LocalPorts, SEED_BLOCK, ServiceOptions, serve};
    let out = p.opts.out.clone();
    let (scenario, cfg, net) = (p.scenario.clone(), p.cfg.clone(), p.net);
    let (envs, first_steps) = (flags.envs as usize, p.resume.env_steps);
    let opts = ServiceOptions::local(listen, &out, false);
    let local_stop = Arc::new(AtomicBool::new(false));
    let mut threads = None;
    let start = |addr: std::net::SocketAddr, ports: LocalPorts| -> Result<(), LearnerError> {
        if !flags.json {
            eprintln!("status: maca status --learner http://{addr} --follow");
        }
        let bad = |e: String| LearnerError::Usage(format!("the published actor: {e}"));
        let first = Arc::clone(&*ports.policy.borrow());
        let shared = latest_actor(&net, &first.actor_safetensors, first.version)
            .map_err(|e| bad(e.to_string()))?;
        let follower = {
            let (shared, stop, mut rx) = (
                Arc::clone(&shared),
                Arc::clone(&local_stop),
                ports.policy.clone(),
            );
            std::thread::Builder::new()
                .name("weights".into())
                .spawn(move || {
                    while !stop.load(Ordering::Relaxed) {
                        if rx.has_changed().unwrap_or(false) {
                            let u = Arc::clone(&*rx.borrow_and_update());
                            publish(&shared, &net, &u.actor_safetensors, u.version);
                        }
                        std::thread::sleep(Duration::from_millis(20));
                    }
                })
                .map_err(|e| bad(e.to_string()))?
        };
        let first_seed = ports.seeds.fetch_add(SEED_BLOCK, Ordering::SeqCst);
        let acting = spawn_acting(ActingThread {
            scenario,
            cfg,
            envs,
            first_seed,
            first_steps,
            policy: shared,
            next_seed: Arc::new(AtomicU64::new(first_seed)),
            stop: Arc::clone(&local_stop),
            tx: ports.experience,
        })
        .map_err(|e| bad(e.to_string()))?;
        threads = Some((follower, acting));
        Ok(())
    };
    let stop_acting = || local_stop.store(true, Ordering::SeqCst);
    let result = serve(p, &opts, stop, start, stop_acting);
    local_stop.store(true, Ordering::SeqCst);
    if let Some((follower, acting)) = threads {
        let _ = follower.join();
        acting
            .join()
            .map_err(|_| anyhow!("the acting thread panicked"))??;
    }
    Ok(result?)
}

/// The run's report on stdout: its counts, the test of the best and the last policy beside
/// flying straight (`--json`: the best policy's eval JSON).
fn print_report(
    args: &TrainFlags,
    out: &Path,
    scenario: &Scenario,
    driver: &Driver,
    summary: &Summary,
    report: &FinalReport,
) -> Result<()> {
    let (no_eas, with_eas, last) = (&report.best_no_eas, &report.best_with_eas, &report.last);
    if args.json {
        println!("{}", serde_json::to_string(no_eas)?);
        return Ok(());
    }
    // Flying straight on the same test seeds: the bar a learned policy must clear.
    let n = args.test_episodes.max(1) as usize;
    let straight =
        maca_sim::rollout::evaluate(scenario, &mut maca_sim::rollout::Straight, n, 0, false)?.0;
    println!(
        "{}: {} updates, {} env steps in {:.0} s ({})",
        out.display(),
        driver.core().counters().updates,
        driver.env_steps(),
        summary.elapsed_s,
        summary.reason
    );
    if let Some(t) = summary.first_target_s {
        println!("  periodic eval first reached the target failure rate after {t:.1} s");
    }
    if let Some(w) = summary.worst_after_target {
        println!(
            "  worst periodic eval after that: {:.0} % failures",
            100.0 * w
        );
    }
    println!(
        "  test (seeds 0..{}), best validated policy: failure {:.1} % without EAS, {:.1} % with EAS; mean return {:.2}",
        n - 1,
        100.0 * no_eas.failure_rate,
        100.0 * with_eas.failure_rate,
        no_eas.mean_return
    );
    println!(
        "  test, last policy: failure {:.1} % without EAS; mean return {:.2}",
        100.0 * last.failure_rate,
        last.mean_return
    );
    println!(
        "  test, flying straight: failure {:.1} %; mean return {:.2}",
        100.0 * straight.failure_rate,
        straight.mean_return
    );
    let authors = |r: &maca_sim::EvalReport| {
        r.authors_failure_rate
            .map_or("n/a".to_owned(), |x| format!("{:.1} %", 100.0 * x))
    };
    println!(
        "  authors' per-step rate (their formula, NOT per episode; docs/model.md, Metrics): best {} ({} with EAS), last {}, flying straight {}",
        authors(no_eas),
        authors(with_eas),
        authors(last),
        authors(&straight)
    );
    for (what, r) in [("best", no_eas), ("last", last)] {
        if r.mean_return < straight.mean_return {
            println!(
                "  warning: the {what} policy's return ({:.1}) is below flying straight's \
                 ({:.1}): it has not learned to dodge and return to its lane; train longer \
                 (metrics.csv: eval_final_lateral_m shows how far it leaves the lane)",
                r.mean_return, straight.mean_return
            );
        }
    }
    Ok(())
}

/// The flags of a quiet in-process run with `maca train`'s defaults (no time or step limit,
/// no config file, 100 test episodes), for the commands that train themselves (`maca bench
/// e2e`, `maca reproduce`); `MACA_*` variables do not apply.
pub(crate) fn quiet_flags(scenario: &str, credit: Credit, seed: u64, out: &Path) -> TrainFlags {
    let req = RunRequest {
        scenario: Some(scenario.to_owned()),
        out: Some(out.to_path_buf()),
        train: maca_learner::config::TrainOverrides {
            credit: Some(credit),
            seed: Some(seed),
            ..Default::default()
        },
        ..RunRequest::default()
    };
    TrainFlags::from_request(req, true)
}
