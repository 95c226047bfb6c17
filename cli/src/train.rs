//! `maca train` with the in-process transport: the learner core on this thread, one acting
//! thread stepping an [`EnvPool`] with the newest actor, a bounded channel between them.
//!
//! The acting thread computes every UAV's action with the plain-Rust actor, adds exploration
//! (Gaussian policy for `pg`, epsilon-noise for `dpg`), optionally filters with EAS, steps the
//! pool and sends one chunk of transitions per pool step. The learner thread ingests chunks
//! under the rate limiter, runs updates, publishes actor weights, evaluates the greedy policy
//! on 100 seeded episodes without EAS every `--eval-every`, logs `metrics.csv`, checkpoints
//! every `--checkpoint-every` and at the end, and writes `eval.json`.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, sync_channel};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use maca_learner::checkpoint::{self, CheckpointMeta};
use maca_learner::{ActorUpdate, Ingest, LearnerCore, TrainConfig, TransitionChunk};
use maca_policy::plain::{ActorPolicy, Scratch};
use maca_policy::{Credit, NetConfig, PlainActor, weights};
use maca_sim::rollout::evaluate;
use maca_sim::{EnvPool, EpisodeMetrics, EvalReport, Scenario};
use rand::Rng;
use rand::SeedableRng;
use rand::rngs::SmallRng;
use serde::{Deserialize, Serialize};

use crate::args::{ActorMode, TrainArgs};

/// What `config.toml` of a run holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct RunConfig {
    scenario: Scenario,
    train: TrainConfig,
    envs: u32,
}

/// The newest actor, shared with the acting thread.
#[derive(Debug)]
struct SharedPolicy {
    version: AtomicU64,
    actor: Mutex<Arc<PlainActor>>,
}

/// What the acting thread reports.
#[derive(Debug, Default)]
struct ActingStats {
    finished: Mutex<Vec<EpisodeMetrics>>,
    env_steps: AtomicU64,
    episodes: AtomicU64,
    next_seed: AtomicU64,
}

fn net_config(cfg: &TrainConfig, sc: &Scenario) -> NetConfig {
    NetConfig {
        actor_hidden: cfg.actor_hidden,
        critic_hidden: cfg.critic_hidden,
        ..NetConfig::paper(sc.layout().dim, sc.n_uavs)
    }
}

fn build_config(args: &TrainArgs, base: Option<TrainConfig>) -> Result<TrainConfig> {
    let mut cfg = match (&args.config, base) {
        (_, Some(b)) => b,
        (Some(path), None) => {
            let text =
                fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
            toml::from_str(&text)
                .with_context(|| format!("{}: malformed training config", path.display()))?
        }
        // TrainConfig's defaults are the measured ones (BENCHMARKS.md, "Training defaults").
        (None, None) => TrainConfig::default(),
    };
    if let Some(a) = args.algo {
        cfg.credit = Credit::by_name(a.name()).unwrap_or(Credit::Maca);
    }
    if let Some(m) = args.actor_update {
        cfg.actor_update = match m {
            ActorMode::Pg => ActorUpdate::Pg,
            ActorMode::Dpg => ActorUpdate::Dpg,
        };
    }
    if let Some(e) = args.eas {
        cfg.eas_in_training = e.is_on();
    }
    if let Some(v) = args.samples_per_insert {
        cfg.limiter.samples_per_insert = v;
    }
    if let Some(v) = args.batch {
        cfg.batch = v;
    }
    if let Some(v) = args.lr_actor {
        cfg.lr_actor = v;
    }
    if let Some(v) = args.lr_critic {
        cfg.lr_critic = v;
    }
    cfg.seed = args.seed;
    cfg.validate()?;
    Ok(cfg)
}

/// Loads the greedy policy of a checkpoint: `(scenario it was trained on, policy)`.
pub(crate) fn load_checkpoint_policy(path: &Path) -> Result<(Scenario, ActorPolicy)> {
    let loaded = checkpoint::load_latest(path)?;
    for s in &loaded.skipped {
        tracing::warn!("skipped a damaged checkpoint: {s}");
    }
    let meta = &loaded.meta;
    let net = net_config(&meta.config, &meta.scenario);
    let tensors = weights::from_bytes(&loaded.weights, &candle_core::Device::Cpu)?;
    let actor =
        PlainActor::from_tensors(&net, |name| tensors.get(&format!("actor.{name}")).cloned())
            .with_context(|| format!("{}: actor weights", loaded.dir.display()))?;
    Ok((
        meta.scenario.clone(),
        ActorPolicy::new(actor, meta.config.credit.name()),
    ))
}

/// Everything the acting thread owns.
struct Acting {
    scenario: Scenario,
    cfg: TrainConfig,
    envs: usize,
    first_seed: u64,
    policy: Arc<SharedPolicy>,
    stats: Arc<ActingStats>,
    stop: Arc<AtomicBool>,
    tx: SyncSender<TransitionChunk>,
}

fn acting_loop(a: Acting) -> Result<()> {
    let Acting {
        scenario,
        cfg,
        envs,
        first_seed,
        policy,
        stats,
        stop,
        tx,
    } = a;
    let mut pool = EnvPool::new(scenario, envs, first_seed)?;
    let (n, dim) = (pool.n_uavs(), pool.dim());
    let mut rng = SmallRng::seed_from_u64(maca_sim::rng::derive_seed(&[cfg.seed, 31, first_seed]));
    let mut version = u64::MAX;
    let mut actor = Arc::clone(
        &*policy
            .actor
            .lock()
            .map_err(|_| anyhow::anyhow!("poisoned"))?,
    );
    let mut scratch = Scratch::default();
    let mut actions = vec![0.0f32; envs * n];
    let mut changed = vec![false; envs * n];
    while !stop.load(Ordering::Relaxed) {
        let v = policy.version.load(Ordering::Acquire);
        if v != version {
            actor = Arc::clone(
                &*policy
                    .actor
                    .lock()
                    .map_err(|_| anyhow::anyhow!("poisoned"))?,
            );
            version = v;
        }
        let steps = stats.env_steps.load(Ordering::Relaxed);
        let eps = cfg.explore.epsilon(steps);
        for (a, o) in actions.iter_mut().zip(pool.obs().chunks_exact(dim)) {
            let mu = actor.forward(o, &mut scratch);
            let noisy = match cfg.actor_update {
                ActorUpdate::Pg => {
                    mu + (cfg.pg_sigma * maca_sim::rng::standard_normal(&mut rng)) as f32
                }
                ActorUpdate::Dpg if rng.random::<f64>() < eps => {
                    mu + (cfg.explore.sigma * maca_sim::rng::standard_normal(&mut rng)) as f32
                }
                ActorUpdate::Dpg => mu,
            };
            *a = noisy.clamp(-1.0, 1.0);
        }
        if cfg.eas_in_training {
            pool.apply_eas(&mut actions, &mut changed);
        } else {
            changed.fill(false);
        }
        let obs = pool.obs().to_vec();
        let s = pool.step(&actions)?;
        let chunk =
            TransitionChunk::from_pool_step(0, version, obs, actions.clone(), changed.clone(), &s);
        if !s.finished.is_empty() {
            stats
                .episodes
                .fetch_add(s.finished.len() as u64, Ordering::Relaxed);
            if let Ok(mut f) = stats.finished.lock() {
                f.extend_from_slice(s.finished);
            }
        }
        stats.env_steps.fetch_add(envs as u64, Ordering::Relaxed);
        stats.next_seed.store(pool.next_seed(), Ordering::Relaxed);
        if tx.send(chunk).is_err() {
            break;
        }
    }
    Ok(())
}

/// Seeds of the periodic (validation) evaluation: disjoint from the test seeds 0..99 of
/// `eval.json` and `maca eval`, and from the training episodes (which start at 1,000,000), so
/// picking the best policy on them does not select on the test set.
const VALIDATION_SEED: u64 = 2_000_000_000;

fn greedy_eval(
    scenario: &Scenario,
    net: &NetConfig,
    actor_bytes: &[u8],
    name: &str,
    eas: bool,
    first_seed: u64,
) -> Result<EvalReport> {
    let actor = weights::plain_actor_from_bytes(net, actor_bytes)?;
    let mut policy = ActorPolicy::new(actor, name);
    Ok(evaluate(scenario, &mut policy, 100, first_seed, eas)?.0)
}

fn default_out(args: &TrainArgs, scenario: &Scenario) -> PathBuf {
    let stamp = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs())
        .unwrap_or(0);
    let algo = args.algo.map_or("maca", |a| a.name());
    PathBuf::from("runs").join(format!("{}-{algo}-{stamp}", scenario.name))
}

pub(crate) fn run(args: &TrainArgs) -> Result<()> {
    if let Some(f) = args.stop_at_failure
        && !(0.0..=1.0).contains(&f)
    {
        bail!("--stop-at-failure must be a fraction in [0, 1], got {f}");
    }
    let scenario_arg = args
        .scenario
        .as_deref()
        .map(Scenario::resolve)
        .transpose()?;
    let out = match &args.out {
        Some(o) => o.clone(),
        None => default_out(
            args,
            scenario_arg.as_ref().unwrap_or(&Scenario::named("3u1o")?),
        ),
    };
    let ck_root = out.join("checkpoint");

    // Resume: the scenario and config come from the checkpoint; flags that differ are refused.
    let resumed = if args.resume {
        let l = checkpoint::load_latest(&out)
            .with_context(|| format!("--resume: no usable checkpoint under {}", out.display()))?;
        for s in &l.skipped {
            eprintln!("warning: skipped a damaged checkpoint: {s}");
        }
        if let Some(scenario_arg) = &scenario_arg
            && (l.meta.layout != scenario_arg.layout()
                || l.meta.scenario.n_uavs != scenario_arg.n_uavs)
        {
            bail!(
                "--resume: the checkpoint in {} was trained on '{}' ({} UAVs, observation dim {}), \
                 not '{}' ({} UAVs, dim {})",
                l.dir.display(),
                l.meta.scenario.name,
                l.meta.scenario.n_uavs,
                l.meta.layout.dim,
                scenario_arg.name,
                scenario_arg.n_uavs,
                scenario_arg.layout().dim
            );
        }
        Some(l)
    } else {
        if ck_root.join("LATEST").exists() {
            bail!(
                "{} already holds a run: pass --resume to continue it, or another --out",
                out.display()
            );
        }
        None
    };
    let scenario = match (&resumed, scenario_arg) {
        (Some(l), _) => l.meta.scenario.clone(),
        (None, Some(s)) => s,
        (None, None) => Scenario::named("3u1o")?,
    };
    let cfg = build_config(args, resumed.as_ref().map(|l| l.meta.config.clone()))?;
    let (n, dim) = (scenario.n_uavs, scenario.layout().dim);
    let net = net_config(&cfg, &scenario);
    fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let run_cfg = RunConfig {
        scenario: scenario.clone(),
        train: cfg.clone(),
        envs: args.envs,
    };
    fs::write(out.join("config.toml"), toml::to_string(&run_cfg)?)
        .with_context(|| format!("writing {}", out.join("config.toml").display()))?;

    let mut core = LearnerCore::new(cfg.clone(), n, dim)?;
    let (mut env_steps0, mut episodes0, mut wall0, mut first_seed) =
        (0u64, 0u64, 0.0f64, 1_000_000u64);
    if let Some(l) = &resumed {
        core.restore(&l.weights, l.meta.counters)?;
        env_steps0 = l.meta.env_steps;
        episodes0 = l.meta.episodes;
        wall0 = l.meta.wall_s;
        first_seed = l.meta.next_env_seed;
        eprintln!(
            "resumed from {} (update {}, {} env steps)",
            l.dir.display(),
            l.meta.counters.updates,
            l.meta.env_steps
        );
    }

    let snap = core.snapshot()?;
    let shared = Arc::new(SharedPolicy {
        version: AtomicU64::new(snap.version),
        actor: Mutex::new(Arc::new(weights::plain_actor_from_bytes(
            &net,
            &snap.actor,
        )?)),
    });
    let stats = Arc::new(ActingStats::default());
    stats.env_steps.store(env_steps0, Ordering::Relaxed);
    stats.episodes.store(episodes0, Ordering::Relaxed);
    stats.next_seed.store(first_seed, Ordering::Relaxed);
    let stop = Arc::new(AtomicBool::new(false));
    {
        let stop = Arc::clone(&stop);
        // A second Ctrl-C while shutting down kills the process the usual way.
        let _ = ctrlc::set_handler(move || {
            if stop.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
        });
    }
    let (tx, rx) = sync_channel::<TransitionChunk>(8);
    let acting = {
        let (sc, cfg, shared, stats, stop) = (
            scenario.clone(),
            cfg.clone(),
            Arc::clone(&shared),
            Arc::clone(&stats),
            Arc::clone(&stop),
        );
        let envs = args.envs as usize;
        std::thread::Builder::new()
            .name("acting".into())
            .spawn(move || {
                acting_loop(Acting {
                    scenario: sc,
                    cfg,
                    envs,
                    first_seed,
                    policy: shared,
                    stats,
                    stop,
                    tx,
                })
            })?
    };

    let result = learn(
        args, &mut core, &scenario, &net, &shared, &stats, &stop, &rx, &out, wall0,
    );
    stop.store(true, Ordering::SeqCst);
    drop(rx);
    let acted = acting
        .join()
        .map_err(|_| anyhow::anyhow!("the acting thread panicked"))?;
    let summary = result?;
    acted?;

    // Final checkpoint and evaluation on the test seeds 0..99: the best policy of the
    // validation evaluations (runs/NAME/best, what eval.json reports) and the last one.
    let wall = wall0 + summary.elapsed_s;
    save_checkpoint(&core, &scenario, &stats, wall, &ck_root)?;
    let name = cfg.credit.name();
    let last_actor = core.trainer().actor_bytes()?;
    let last = greedy_eval(&scenario, &net, &last_actor, name, false, 0)?;
    crate::rollout::write_json_atomically(&out.join("eval_last.json"), &last)?;
    let mut best = match load_checkpoint_policy(&out.join("best")) {
        Ok((_, p)) => p,
        Err(_) => ActorPolicy::new(weights::plain_actor_from_bytes(&net, &last_actor)?, name),
    };
    let no_eas = evaluate(&scenario, &mut best, 100, 0, false)?.0;
    let with_eas = evaluate(&scenario, &mut best, 100, 0, true)?.0;
    crate::rollout::write_json_atomically(&out.join("eval.json"), &no_eas)?;
    crate::rollout::write_json_atomically(&out.join("eval_eas.json"), &with_eas)?;
    if args.json {
        println!("{}", serde_json::to_string(&no_eas)?);
    } else {
        println!(
            "{}: {} updates, {} env steps in {:.0} s ({})",
            out.display(),
            core.counters().updates,
            stats.env_steps.load(Ordering::Relaxed),
            wall,
            summary.reason
        );
        if let Some(t) = summary.first_target_s {
            println!("  periodic eval first reached the target failure rate after {t:.1} s");
        }
        println!(
            "  test (seeds 0..99), best validated policy: failure {:.1} % without EAS, {:.1} % with EAS; mean return {:.2}",
            100.0 * no_eas.failure_rate,
            100.0 * with_eas.failure_rate,
            no_eas.mean_return
        );
        println!(
            "  test, last policy: failure {:.1} % without EAS; mean return {:.2}",
            100.0 * last.failure_rate,
            last.mean_return
        );
    }
    Ok(())
}

fn save_checkpoint(
    core: &LearnerCore,
    scenario: &Scenario,
    stats: &ActingStats,
    wall_s: f64,
    root: &Path,
) -> Result<PathBuf> {
    let meta = CheckpointMeta {
        format: checkpoint::FORMAT,
        scenario: scenario.clone(),
        layout: scenario.layout(),
        config: core.config().clone(),
        counters: core.counters(),
        env_steps: stats.env_steps.load(Ordering::Relaxed),
        episodes: stats.episodes.load(Ordering::Relaxed),
        next_env_seed: stats.next_seed.load(Ordering::Relaxed),
        wall_s,
        model_bytes: 0,
        model_fnv64: 0,
    };
    Ok(checkpoint::save(root, &meta, &core.trainer().all_bytes()?)?)
}

/// Mean return and failure rate of the recent training episodes (0 when there are none).
fn return_and_failure_rate(episodes: &[EpisodeMetrics]) -> (f64, f64) {
    let count = episodes.len().max(1) as f64;
    let ret = episodes.iter().map(|e| e.episode_return).sum::<f64>() / count;
    let fail = episodes.iter().filter(|e| e.failed()).count() as f64 / count;
    (ret, fail)
}

struct Summary {
    elapsed_s: f64,
    reason: &'static str,
    first_target_s: Option<f64>,
}

#[allow(clippy::too_many_arguments)]
fn learn(
    args: &TrainArgs,
    core: &mut LearnerCore,
    scenario: &Scenario,
    net: &NetConfig,
    shared: &SharedPolicy,
    stats: &ActingStats,
    stop: &AtomicBool,
    rx: &Receiver<TransitionChunk>,
    out: &Path,
    wall0: f64,
) -> Result<Summary> {
    let start = Instant::now();
    let metrics_path = out.join("metrics.csv");
    let fresh = !metrics_path.exists();
    let mut metrics = fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&metrics_path)
        .with_context(|| format!("opening {}", metrics_path.display()))?;
    if fresh {
        writeln!(
            metrics,
            "wall_s,env_steps,episodes,updates,policy_version,train_return,train_failure_rate,eval_failure_rate,eval_return,eval_min_dist_obstacle,critic_loss,actor_loss,q_mean,updates_per_s,inserts_blocked,samples_blocked"
        )?;
    }
    let bar = if args.quiet {
        indicatif::ProgressBar::hidden()
    } else {
        let b = match args.time_limit {
            Some(t) => indicatif::ProgressBar::new(t.as_secs().max(1)),
            None => indicatif::ProgressBar::new_spinner(),
        };
        b.set_style(
            indicatif::ProgressStyle::with_template("{elapsed_precise} [{bar:30}] {msg}")
                .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
        );
        b
    };
    let mut recent: Vec<EpisodeMetrics> = Vec::new();
    let mut pending: Option<TransitionChunk> = None;
    let (mut last_eval, mut last_ck, mut last_bar) =
        (Instant::now(), Instant::now(), Instant::now());
    let (mut upd_window_t, mut upd_window_n) = (Instant::now(), core.counters().updates);
    let mut updates_per_s = 0.0;
    let mut first_target_s = None;
    let mut last_eval_report: Option<EvalReport> = None;
    let mut best_so_far: Option<(f64, f64)> = None;
    let mut waited_sample = 0.0;
    let reason = loop {
        if stop.load(Ordering::Relaxed) {
            break "interrupted";
        }
        let elapsed = start.elapsed();
        if args.time_limit.is_some_and(|t| elapsed >= t) {
            break "time limit";
        }
        if args
            .steps
            .is_some_and(|s| stats.env_steps.load(Ordering::Relaxed) >= s)
        {
            break "step limit";
        }
        // Ingest what arrived; train while the limiter allows.
        if pending.is_none() {
            match rx.try_recv() {
                Ok(c) => pending = Some(c),
                Err(std::sync::mpsc::TryRecvError::Empty) => {}
                Err(std::sync::mpsc::TryRecvError::Disconnected) => break "acting thread stopped",
            }
        }
        if let Some(c) = pending.take()
            && core.ingest(&c)? == Ingest::Backpressure
        {
            pending = Some(c);
        }
        let mut trained = false;
        if let Some((_, snap)) = core.train_step()? {
            trained = true;
            if let Some(s) = snap {
                let actor = weights::plain_actor_from_bytes(net, &s.actor)?;
                if let Ok(mut g) = shared.actor.lock() {
                    *g = Arc::new(actor);
                }
                shared.version.store(s.version, Ordering::Release);
            }
        }
        if !trained && pending.is_none() {
            let t = Instant::now();
            match rx.recv_timeout(Duration::from_millis(50)) {
                Ok(c) => pending = Some(c),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => break "acting thread stopped",
            }
            waited_sample += t.elapsed().as_secs_f64();
        }
        if waited_sample > 0.1 {
            core.add_wait(0.0, waited_sample);
            waited_sample = 0.0;
        }
        if let Ok(mut f) = stats.finished.lock() {
            recent.append(&mut f);
        }
        if recent.len() > 200 {
            let cut = recent.len() - 200;
            recent.drain(..cut);
        }
        if upd_window_t.elapsed() >= Duration::from_secs(2) {
            let u = core.counters().updates;
            updates_per_s = (u - upd_window_n) as f64 / upd_window_t.elapsed().as_secs_f64();
            upd_window_t = Instant::now();
            upd_window_n = u;
        }
        let eval_due = last_eval.elapsed() >= args.eval_every;
        if eval_due {
            let actor = core.trainer().actor_bytes()?;
            let r = greedy_eval(
                scenario,
                net,
                &actor,
                core.config().credit.name(),
                false,
                VALIDATION_SEED,
            )?;
            // Keep the best policy so far (fewest failures, then highest return) as a full
            // checkpoint under best/.
            let better = best_so_far.is_none_or(|(f, ret): (f64, f64)| {
                r.failure_rate < f || (r.failure_rate == f && r.mean_return > ret)
            });
            if better {
                best_so_far = Some((r.failure_rate, r.mean_return));
                save_checkpoint(
                    core,
                    scenario,
                    stats,
                    wall0 + start.elapsed().as_secs_f64(),
                    &out.join("best"),
                )?;
            }
            let c = core.counters();
            let l = core.last_losses();
            let (train_ret, train_fail) = return_and_failure_rate(&recent);
            let wall = wall0 + start.elapsed().as_secs_f64();
            writeln!(
                metrics,
                "{wall:.2},{},{},{},{},{train_ret:.4},{train_fail:.4},{:.4},{:.4},{:.3},{:.5},{:.5},{:.4},{updates_per_s:.1},{},{}",
                stats.env_steps.load(Ordering::Relaxed),
                stats.episodes.load(Ordering::Relaxed),
                c.updates,
                c.policy_version,
                r.failure_rate,
                r.mean_return,
                r.min_dist_obstacle.mean,
                l.critic,
                l.actor,
                l.q_mean,
                c.limiter.inserts_blocked,
                c.limiter.samples_blocked,
            )?;
            metrics.flush()?;
            if args.quiet {
                tracing::info!(
                    wall,
                    updates = c.updates,
                    eval_failure = r.failure_rate,
                    "eval"
                );
            }
            if first_target_s.is_none() && r.failure_rate <= args.stop_at_failure.unwrap_or(0.05) {
                first_target_s = Some(wall);
            }
            let hit = args.stop_at_failure.is_some_and(|f| r.failure_rate <= f);
            // The interval counts from the end of an evaluation, so a slow one (a debug
            // build, a large swarm) cannot leave no time for training.
            last_eval = Instant::now();
            last_eval_report = Some(r);
            if hit {
                break "target failure rate reached";
            }
        }
        if last_ck.elapsed() >= args.checkpoint_every {
            last_ck = Instant::now();
            save_checkpoint(
                core,
                scenario,
                stats,
                wall0 + start.elapsed().as_secs_f64(),
                &out.join("checkpoint"),
            )?;
        }
        if last_bar.elapsed() >= Duration::from_millis(500) {
            last_bar = Instant::now();
            let c = core.counters();
            let (ret, fail) = return_and_failure_rate(&recent);
            let ev = last_eval_report.as_ref().map_or("-".to_owned(), |r| {
                format!("{:.0}%", 100.0 * r.failure_rate)
            });
            bar.set_position(start.elapsed().as_secs());
            bar.set_message(format!(
                "steps {} upd {} ({updates_per_s:.0}/s) return {ret:.1} fail {:.0}% eval fail {ev}",
                stats.env_steps.load(Ordering::Relaxed),
                c.updates,
                100.0 * fail
            ));
        }
    };
    bar.finish_and_clear();
    Ok(Summary {
        elapsed_s: start.elapsed().as_secs_f64(),
        reason,
        first_target_s,
    })
}

#[derive(Debug, Serialize)]
struct CurvePoint {
    wall_s: f64,
    env_steps: u64,
    updates: u64,
    eval_failure_rate: f64,
    eval_return: f64,
}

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
pub(crate) fn bench_e2e(args: &crate::args::BenchE2eArgs) -> Result<()> {
    let tmp;
    let out = match &args.out {
        Some(o) => o.clone(),
        None => {
            tmp = std::env::temp_dir().join(format!("maca-e2e-{}", std::process::id()));
            let _ = fs::remove_dir_all(&tmp);
            tmp.clone()
        }
    };
    let train = TrainArgs {
        scenario: Some(args.scenario.clone()),
        algo: Some(args.algo),
        actor_update: None,
        time_limit: Some(args.time_limit),
        steps: None,
        stop_at_failure: Some(args.target),
        out: Some(out.clone()),
        resume: false,
        seed: args.seed,
        envs: 16,
        eas: None,
        config: None,
        samples_per_insert: None,
        batch: None,
        lr_actor: None,
        lr_critic: None,
        eval_every: args.eval_every,
        checkpoint_every: Duration::from_secs(600),
        quiet: true,
        json: false,
    };
    run(&train)?;
    let csv = fs::read_to_string(out.join("metrics.csv"))?;
    let mut curve = Vec::new();
    for line in csv.lines().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let num = |k: usize| {
            f.get(k)
                .and_then(|x| x.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        curve.push(CurvePoint {
            wall_s: num(0),
            env_steps: num(1) as u64,
            updates: num(3) as u64,
            eval_failure_rate: num(7),
            eval_return: num(8),
        });
    }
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
    Ok(())
}
