//! `maca bench env`: simulator throughput on one thread, observations built every step.
//!
//! Two measurements: one [`MacaEnv`] stepped in a loop (reset on episode end, with a fresh
//! seed), and an [`EnvPool`] of `--envs` environments stepped together into one buffer (what a
//! rollout worker does). Actions come from a pre-drawn table of uniform values so the random
//! number generator is not what is measured. Each figure is the median, min and max over
//! `--repeats` windows of `--window-s` seconds, after one warm-up window.

use std::time::{Duration, Instant};

use anyhow::Result;
use maca_sim::{EnvPool, MacaEnv, Proximity, Scenario};
use rand::{Rng, SeedableRng};
use serde::Serialize;

use crate::args::{BenchEnvArgs, ProximityArg};

pub(crate) use crate::spread::Spread;

#[derive(Debug, Serialize)]
struct PoolReport {
    envs: u32,
    swarm_steps_per_s: Spread,
    agent_steps_per_s: Spread,
}

#[derive(Debug, Serialize)]
struct EnvReport {
    scenario: String,
    n_uavs: usize,
    obs_dim: usize,
    /// How proximity was computed (`matrix` or `grid`).
    proximity: Proximity,
    threads: u32,
    profile: &'static str,
    swarm_steps_per_s: Spread,
    agent_steps_per_s: Spread,
    pool: PoolReport,
}

/// Runs `work` (which returns swarm-steps done) in windows of `window`, returning the rate of
/// each window after a warm-up one.
fn rates(
    repeats: u32,
    window: Duration,
    mut work: impl FnMut() -> Result<u64>,
) -> Result<Vec<f64>> {
    let mut out = Vec::with_capacity(repeats as usize);
    for k in 0..=repeats {
        let start = Instant::now();
        let mut steps = 0u64;
        while start.elapsed() < window {
            steps += work()?;
        }
        if k > 0 {
            out.push(steps as f64 / start.elapsed().as_secs_f64());
        }
    }
    Ok(out)
}

/// `"debug"` or `"release"`: the build the numbers come from.
fn profile() -> &'static str {
    if cfg!(debug_assertions) {
        "debug"
    } else {
        "release"
    }
}

/// Uniform actions in [-1, 1] for 4096 joint actions of `n` UAVs, drawn before timing.
fn action_table(n: usize) -> Vec<f32> {
    let mut rng = rand::rngs::SmallRng::seed_from_u64(1);
    (0..4096 * n)
        .map(|_| rng.random_range(-1.0f32..=1.0))
        .collect()
}

/// Swarm-steps per second of one [`MacaEnv`] stepped in a loop, reset with a fresh seed at
/// every episode end.
fn single_env_rates(
    scenario: &Scenario,
    prox: Proximity,
    table: &[f32],
    repeats: u32,
    window: Duration,
) -> Result<Vec<f64>> {
    let n = scenario.n_uavs;
    let joint = table.len() / n;
    let mut env = MacaEnv::new(scenario.clone())?;
    env.set_proximity(prox);
    let mut seed = 0u64;
    env.reset(seed);
    let mut cursor = 0usize;
    const BATCH: u64 = 512;
    rates(repeats, window, || {
        for _ in 0..BATCH {
            let a = &table[cursor * n..(cursor + 1) * n];
            cursor = (cursor + 1) % joint;
            if env.step(a)?.done() {
                seed += 1;
                env.reset(seed);
            }
        }
        Ok(BATCH)
    })
}

/// Swarm-steps per second of an [`EnvPool`] of `envs` environments stepped together.
fn pool_rates(
    scenario: &Scenario,
    prox: Proximity,
    table: &[f32],
    envs: usize,
    repeats: u32,
    window: Duration,
) -> Result<Vec<f64>> {
    let n = scenario.n_uavs;
    let mut pool = EnvPool::new(scenario.clone(), envs, 0)?;
    pool.set_proximity(prox);
    let per_call = envs * n;
    let calls = (table.len() / per_call).max(1);
    let pool_table: Vec<f32> = if table.len() >= per_call {
        table.to_vec()
    } else {
        (0..per_call).map(|i| table[i % table.len()]).collect()
    };
    let mut k = 0usize;
    rates(repeats, window, || {
        let a = &pool_table[k * per_call..(k + 1) * per_call];
        k = (k + 1) % calls;
        pool.step(a)?;
        Ok(envs as u64)
    })
}

/// `maca bench env`.
pub(crate) fn env(args: &BenchEnvArgs) -> Result<()> {
    if !(args.window_s.is_finite() && args.window_s > 0.0 && args.window_s <= 60.0) {
        anyhow::bail!(
            "--window-s must be in (0, 60] seconds, got {}",
            args.window_s
        );
    }
    let scenario = Scenario::resolve(&args.scenario)?;
    let n = scenario.n_uavs;
    if cfg!(debug_assertions) {
        eprintln!("warning: debug build; benchmark numbers need `cargo run --release`");
    }
    let window = Duration::from_secs_f64(args.window_s);
    let table = action_table(n);
    let prox = match args.proximity {
        ProximityArg::Auto => Proximity::for_scenario(&scenario),
        ProximityArg::Matrix => Proximity::Matrix,
        ProximityArg::Grid => Proximity::Grid,
    };
    let single = single_env_rates(&scenario, prox, &table, args.repeats, window)?;
    let pooled = pool_rates(
        &scenario,
        prox,
        &table,
        args.envs as usize,
        args.repeats,
        window,
    )?;

    let single = Spread::of(single);
    let pooled = Spread::of(pooled);
    let report = EnvReport {
        scenario: scenario.name.clone(),
        n_uavs: n,
        obs_dim: scenario.layout().dim,
        proximity: prox,
        threads: 1,
        profile: profile(),
        swarm_steps_per_s: single,
        agent_steps_per_s: single.scaled(n as f64),
        pool: PoolReport {
            envs: args.envs,
            swarm_steps_per_s: pooled,
            agent_steps_per_s: pooled.scaled(n as f64),
        },
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        print_env(&report, args.envs);
    }
    Ok(())
}

/// The human-readable `maca bench env`: rates in millions per second.
fn print_env(report: &EnvReport, envs: u32) {
    let m = |s: Spread| {
        format!(
            "{:.3} M/s (min {:.3}, max {:.3})",
            s.median / 1e6,
            s.min / 1e6,
            s.max / 1e6
        )
    };
    println!(
        "{} ({} UAVs, obs dim {}, proximity {:?}), one thread, {} build",
        report.scenario, report.n_uavs, report.obs_dim, report.proximity, report.profile
    );
    println!("  single env  swarm-steps {}", m(report.swarm_steps_per_s));
    println!("              agent-steps {}", m(report.agent_steps_per_s));
    println!(
        "  pool of {:<4}swarm-steps {}",
        envs,
        m(report.pool.swarm_steps_per_s)
    );
    println!(
        "              agent-steps {}",
        m(report.pool.agent_steps_per_s)
    );
}

#[derive(Debug, Serialize)]
struct LearnerReport {
    scenario: String,
    batch: usize,
    algo: &'static str,
    actor_update: &'static str,
    backend: &'static str,
    actor_search: usize,
    update_threads: usize,
    tensor_threads: String,
    profile: &'static str,
    update_ms: Spread,
    /// Mean update time: with TD3's delayed actor step every second update carries it, so
    /// the distribution is bimodal and the mean is what sets a training run's pace.
    update_ms_mean: f64,
    updates_per_s: f64,
    /// `joint` or `local` (the per-UAV critic).
    critic_scope: &'static str,
    /// Rows one update trains on: transitions, or per-UAV rows with the local critic.
    rows_per_update: f64,
    /// Mean update time per row, microseconds: the cost per sample against N.
    us_per_row: f64,
}

/// The UAVs alive before the step in `batch`'s transitions (the per-UAV critic's rows).
fn alive_rows(batch: &maca_learner::replay::Batch, dim: usize) -> usize {
    batch
        .obs
        .chunks_exact(dim)
        .filter(|o| maca_sim::layout::is_alive(o))
        .count()
}

/// The trainer's configuration for `maca bench learner`: the training defaults with a batch
/// of 256 unless `--batch` says otherwise, the flags and `--set` over them, a replay the size
/// of 20,000 swarm steps (or the batch; unless `--replay-capacity` is given) and a limiter
/// that never waits.
fn learner_config(args: &crate::args::BenchLearnerArgs) -> Result<maca_learner::TrainConfig> {
    let mut cfg = maca_learner::TrainConfig {
        batch: 256,
        replay_capacity: 1 << 20,
        ..maca_learner::TrainConfig::default()
    };
    args.train.apply(&mut cfg)?;
    if args.train.replay_capacity.is_none() {
        cfg.replay_capacity = cfg.batch.max(20_000);
    }
    cfg.limiter = maca_learner::limiter::LimiterConfig {
        samples_per_insert: 1.0,
        min_size: cfg.batch as u64,
        error_buffer: cfg.batch as f64,
    };
    cfg.validate()?;
    Ok(cfg)
}

/// A replay of real transitions: 20,000 swarm steps of uniform random flight.
fn random_flight_replay(
    scenario: &Scenario,
    capacity: usize,
    rng: &mut rand::rngs::SmallRng,
) -> Result<maca_learner::replay::Replay> {
    use maca_learner::replay::{Replay, TransitionChunk};
    let (n, dim) = (scenario.n_uavs, scenario.layout().dim);
    let mut replay = Replay::new(capacity, n, dim);
    let mut pool = EnvPool::new(scenario.clone(), 100, 0)?;
    for _ in 0..200 {
        let obs = pool.obs().to_vec();
        let actions: Vec<f32> = (0..100 * n)
            .map(|_| rng.random_range(-1.0f32..=1.0))
            .collect();
        let s = pool.step(&actions)?;
        let eas = vec![false; actions.len()];
        replay.insert(&TransitionChunk::from_pool_step(
            0, 0, obs, actions, eas, &s,
        ));
    }
    Ok(replay)
}

/// `maca bench learner`.
pub(crate) fn learner(args: &crate::args::BenchLearnerArgs) -> Result<()> {
    use maca_learner::replay::Batch;
    use maca_learner::trainer::Trainer;

    let scenario = Scenario::resolve(&args.scenario)?;
    let (n, dim) = (scenario.n_uavs, scenario.layout().dim);
    let mut cfg = learner_config(args)?;
    cfg.resolve_for(&scenario)?;
    let mut trainer = Trainer::new(&cfg, n, dim, candle_core::Device::Cpu)?;
    trainer.set_agent_terms(maca_learner::trainer::AgentTerms::of(&scenario));
    let mut rng = rand::rngs::SmallRng::seed_from_u64(2);
    let replay = random_flight_replay(&scenario, cfg.replay_capacity, &mut rng)?;
    let mut batch = Batch::default();
    let mut times = Vec::with_capacity(args.updates as usize);
    let mut rows_sum = 0usize;
    for k in 0..(5 + args.updates) {
        replay.sample_into(cfg.batch, &mut rng, &mut batch);
        let start = Instant::now();
        trainer.update(&batch)?;
        if k >= 5 {
            times.push(start.elapsed().as_secs_f64() * 1e3);
            rows_sum += alive_rows(&batch, dim);
        }
    }
    let update_ms_mean = times.iter().sum::<f64>() / times.len().max(1) as f64;
    // What one update trains on: the batch's transitions, or with the per-UAV critic the
    // rows of the UAVs alive in them (about batch x N).
    let rows_per_update = match cfg.critic_scope {
        maca_learner::config::CriticScope::Local => rows_sum as f64 / times.len().max(1) as f64,
        _ => cfg.batch as f64,
    };
    let update_ms = Spread::of(times);
    let report = LearnerReport {
        scenario: scenario.name.clone(),
        batch: cfg.batch,
        algo: cfg.credit.name(),
        actor_update: cfg.actor_update.name(),
        backend: trainer.backend().name(),
        actor_search: cfg.actor_search,
        update_threads: cfg.update_threads,
        tensor_threads: std::env::var("RAYON_NUM_THREADS").unwrap_or_default(),
        profile: profile(),
        update_ms,
        update_ms_mean,
        updates_per_s: 1e3 / update_ms.median,
        critic_scope: cfg.critic_scope.name(),
        rows_per_update,
        us_per_row: 1e3 * update_ms_mean / rows_per_update.max(1.0),
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{} batch {} {} {} {} ({} critic): update {:.3} ms median (min {:.3}, max {:.3}), mean {:.3} ms, {:.0} updates/s, {:.0} rows per update, {:.2} us per row, {} update thread(s), {} tensor thread(s)",
            report.scenario,
            report.batch,
            report.algo,
            report.actor_update,
            report.backend,
            report.critic_scope,
            update_ms.median,
            update_ms.min,
            update_ms.max,
            update_ms_mean,
            report.updates_per_s,
            report.rows_per_update,
            report.us_per_row,
            report.update_threads,
            report.tensor_threads
        );
    }
    Ok(())
}

#[derive(Debug, Serialize)]
struct DecisionReport {
    scenario: String,
    n_uavs: usize,
    eas: bool,
    profile: &'static str,
    per_uav_us: Spread,
    per_step_us: Spread,
}

pub(crate) fn decision(args: &crate::args::BenchDecisionArgs) -> Result<()> {
    use maca_sim::rollout::Policy;
    let (scenario, mut policy) = match &args.checkpoint {
        Some(dir) => {
            let ck = maca_learner::driver::load_checkpoint_policy(dir)?;
            (ck.0, ck.1)
        }
        None => {
            let scenario = Scenario::resolve(&args.scenario)?;
            let cfg = maca_policy::NetConfig::paper(scenario.layout().dim, scenario.n_uavs);
            let actor = maca_policy::nets::new_actor(&cfg, &candle_core::Device::Cpu, 0)?;
            let bytes = maca_policy::weights::to_bytes(&[("", &actor.vars)])?;
            let plain = maca_policy::weights::plain_actor_from_bytes(&cfg, &bytes)?;
            (
                scenario,
                maca_policy::plain::ActorPolicy::new(plain, "maca"),
            )
        }
    };
    let n = scenario.n_uavs;
    let mut env = MacaEnv::new(scenario.clone())?;
    let mut actions = vec![0.0f32; n];
    let mut changed = vec![false; n];
    let mut per_step = Vec::new();
    for seed in 0..u64::from(args.episodes) {
        env.reset(seed);
        loop {
            let start = Instant::now();
            policy.act(&env, &mut actions);
            env.apply_eas(&mut actions, &mut changed);
            per_step.push(start.elapsed().as_secs_f64() * 1e6);
            if env.step(&actions)?.done() {
                break;
            }
        }
    }
    let per_uav: Vec<f64> = per_step.iter().map(|t| t / n as f64).collect();
    let report = DecisionReport {
        scenario: scenario.name.clone(),
        n_uavs: n,
        eas: true,
        profile: profile(),
        per_uav_us: Spread::of(per_uav),
        per_step_us: Spread::of(per_step),
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "{} ({n} UAVs), actor forward + EAS on the plain-Rust path: {:.2} us per UAV, {:.2} us per swarm step (median; max {:.1} us)",
            report.scenario,
            report.per_uav_us.median,
            report.per_step_us.median,
            report.per_step_us.max
        );
    }
    Ok(())
}

/// `maca bench transport`.
pub(crate) fn transport(args: &crate::args::BenchTransportArgs) -> Result<()> {
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0) {
        anyhow::bail!("--seconds must be in (0, 3600], got {}", args.seconds);
    }
    let opts = crate::transport_bench::TransportOptions {
        scenario: Scenario::resolve(&args.scenario)?,
        envs: args.envs as usize,
        steps: args.steps as usize,
        seconds: args.seconds,
        repeats: args.repeats as usize,
        broadcasts: args.broadcasts as usize,
        tls: if args.tls {
            let m = crate::certs::generate(&[])?;
            Some(crate::transport_bench::BenchTls {
                cert: m.learner_pem.into_bytes(),
                key: m.learner_key.into_bytes(),
                ca: m.ca_pem.into_bytes(),
            })
        } else {
            None
        },
    };
    let r = crate::transport_bench::transport(&opts)?;
    if args.json {
        println!("{}", serde_json::to_string(&r)?);
        return Ok(());
    }
    println!(
        "{}: chunks of {} transitions ({} bytes), weights {} bytes",
        r.scenario, r.chunk_transitions, r.chunk_bytes, r.weights_bytes
    );
    let mut rows = vec![("grpc", &r.grpc), ("shm", &r.shm)];
    if let Some(t) = &r.grpc_tls {
        rows.push(("grpc+tls", t));
    }
    for (name, i) in rows {
        println!(
            "  {name:<8} ingest {:>12.0} transitions/s (min {:.0}, max {:.0}), {:.0} MB/s",
            i.transitions_per_s.median,
            i.transitions_per_s.min,
            i.transitions_per_s.max,
            i.mb_per_s
        );
    }
    let mut rows = vec![
        ("grpc", &r.broadcast_latency_us.grpc),
        ("shm", &r.broadcast_latency_us.shm),
    ];
    if let Some(t) = &r.broadcast_latency_us.grpc_tls {
        rows.push(("grpc+tls", t));
    }
    for (name, p) in rows {
        println!(
            "  {name:<8} weight broadcast p50 {:.1} us, p99 {:.1} us ({} updates)",
            p.p50, p.p99, p.n
        );
    }
    let a = &r.weights_to_actor_us;
    println!(
        "  weights to the plain actor, one thread: protobuf + safetensors {:.1} us, raw frame \
         {:.1} us (medians)",
        a.protobuf_safetensors.median, a.raw_frame.median
    );
    Ok(())
}
