//! The driver's loop on an injected clock, and its stop reasons.

use std::cell::Cell;
use std::sync::mpsc::sync_channel;

use maca_policy::weights;

use maca_sim::EnvPool;

use std::fs;

use super::*;
use crate::limiter::LimiterConfig;
use crate::replay::TransitionChunk;

/// A clock that moves one second each time it is read: the loop's decisions then depend
/// on how often it asks, not on how fast this machine is.
struct TickingClock(Cell<u64>);

impl Clock for TickingClock {
    fn now(&self) -> Duration {
        let t = self.0.get();
        self.0.set(t + 1);
        Duration::from_secs(t)
    }
}

/// Records what the driver reports.
#[derive(Default)]
struct Recorder(Arc<Mutex<(Vec<EvalProgress>, usize, bool)>>);

impl ProgressSink for Recorder {
    fn evaluated(&mut self, p: &EvalProgress) {
        self.0.lock().unwrap().0.push(*p);
    }
    fn tick(&mut self, _p: &TickProgress) {
        self.0.lock().unwrap().1 += 1;
    }
    fn finished(&mut self) {
        self.0.lock().unwrap().2 = true;
    }
}

fn small_core(sc: &Scenario) -> LearnerCore {
    small_core_with(sc, 0)
}

/// [`small_core`] with `actor_average = average`.
fn small_core_with(sc: &Scenario, average: u64) -> LearnerCore {
    let cfg = TrainConfig {
        actor_average: average,
        batch: 16,
        replay_capacity: 4096,
        limiter: LimiterConfig {
            samples_per_insert: 2.0,
            min_size: 64,
            error_buffer: 256.0,
        },
        actor_hidden: 16,
        critic_hidden: 16,
        ..TrainConfig::default()
    };
    LearnerCore::new(cfg, sc.n_uavs, sc.layout().dim).unwrap()
}

/// Without threads or sockets: experience queued in a channel, a clock that ticks per
/// reading, and the loop's stop, evaluations, metrics, best policy and status follow the
/// schedule.
#[test]
fn the_loop_follows_its_schedule_on_an_injected_clock() {
    let sc = Scenario::named("2u1o").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rx = straight_flight(&sc, 150);
    let opts = step_limited(dir.path(), 400);
    let published = Arc::new(AtomicU64::new(0));
    let p = Arc::clone(&published);
    let publish: PublishFn = Box::new(move |_, _| {
        p.fetch_add(1, Ordering::SeqCst);
    });
    let seen = Recorder::default();
    let log = Arc::clone(&seen.0);
    let mut driver = Driver::new(
        small_core(&sc),
        sc,
        opts,
        Resume::default(),
        Arc::new(AtomicU64::new(0)),
        publish,
    )
    .with_clock(Box::new(TickingClock(Cell::new(0))))
    .with_progress(Box::new(seen));
    let summary = driver.run(&rx, &AtomicBool::new(false)).unwrap();
    // 400 env steps = 100 chunks of 4: the step limit stops it before the channel runs dry.
    assert_eq!(summary.reason, StopReason::StepLimit);
    assert_eq!(driver.env_steps(), 400);
    let (evals, ticks, finished) = log.lock().unwrap().clone();
    assert!(finished);
    assert!(ticks > 0);
    assert!(
        !evals.is_empty(),
        "40 clock readings see at least one evaluation"
    );
    // Evaluations are at least eval_every apart on the clock, and only after an update.
    for w in evals.windows(2) {
        assert!(
            w[1].elapsed - w[0].elapsed >= Duration::from_secs(40),
            "{w:?}"
        );
    }
    assert!(evals.iter().all(|e| e.updates > 0));
    // One metrics row per evaluation, the best policy kept, the status says it stopped.
    let csv = fs::read_to_string(dir.path().join("metrics.csv")).unwrap();
    assert_eq!(csv.lines().next(), Some(METRICS_HEADER));
    assert_eq!(csv.lines().count(), 1 + evals.len());
    assert!(dir.path().join("best").join("LATEST").is_file());
    let status = driver.status();
    assert_eq!(status.lock().unwrap().state, RunState::Stopping);
    assert!(
        published.load(Ordering::SeqCst) >= 1,
        "the start weights are published"
    );
    // The final report reads best/ back.
    let report = driver.finish(&summary).unwrap();
    assert_eq!(report.last.episodes, 5);
    assert!(dir.path().join("eval.json").is_file());
    tensorboard_holds_the_metrics(dir.path(), &csv, &report);
}

/// `tb/` holds one event file: the version, no config (none was written here), one event per
/// metrics row with every column at its env_steps, then the final test's numbers.
fn tensorboard_holds_the_metrics(out: &Path, csv: &str, report: &FinalReport) {
    let files: Vec<_> = fs::read_dir(out.join("tb")).unwrap().collect();
    assert_eq!(files.len(), 1);
    let events = tb::read_events(&files[0].as_ref().unwrap().path());
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(events.len(), 1 + rows.len() + 1);
    assert_eq!(events[0].file_version.as_deref(), Some(tb::FILE_VERSION));
    for (ev, row) in events[1..].iter().zip(&rows) {
        let values = &ev.summary.as_ref().unwrap().value;
        let want: Vec<(&str, f64)> = metrics::columns(row).collect();
        assert_eq!(values.len(), METRICS_HEADER.split(',').count());
        assert_eq!(ev.step as f64, want[1].1, "step = env_steps");
        for (v, (name, x)) in values.iter().zip(want) {
            assert_eq!(v.tag, name);
            let got = v.simple_value.unwrap();
            assert!(got == x as f32 || (got.is_nan() && x.is_nan()), "{name}");
        }
    }
    let last = events.last().unwrap().summary.as_ref().unwrap();
    assert_eq!(last.value[0].tag, "final/best_failure_rate");
    assert_eq!(
        last.value[0].simple_value,
        Some(report.best_no_eas.failure_rate as f32)
    );
}

/// `chunks` chunks of 4 envs flying straight, queued in a closed channel.
fn straight_flight(sc: &Scenario, chunks: usize) -> Receiver<Experience> {
    let (tx, rx) = sync_channel::<Experience>(chunks);
    let mut pool = EnvPool::new(sc.clone(), 4, 0).unwrap();
    for _ in 0..chunks {
        let obs = pool.obs().to_vec();
        let actions = vec![0.0f32; 4 * sc.n_uavs];
        let step = pool.step(&actions).unwrap();
        let episodes = step.finished.iter().map(EpisodeSummary::from).collect();
        let eas = vec![false; actions.len()];
        let chunk = TransitionChunk::from_pool_step(0, 0, obs, actions, eas, &step);
        tx.send(Experience { chunk, episodes }).unwrap();
    }
    rx
}

/// Options of a run into `out` that stops after `steps` env steps, evaluating every 40 clock
/// readings.
fn step_limited(out: &Path, steps: u64) -> DriverOptions {
    DriverOptions {
        out: out.to_owned(),
        eval_every: Duration::from_secs(40),
        checkpoint_every: Duration::from_secs(100_000),
        time_limit: None,
        steps: Some(steps),
        stop_at_failure: None,
        stop_when_disconnected: true,
        run_lock: None,
        test_episodes: 5,
        eval_episodes: 100,
    }
}

/// With `actor_average` the run validates, keeps and reports the averaged actor, checkpoints
/// hold it beside the training actor, and a resumed core continues from it.
#[test]
fn the_averaged_actor_is_what_a_run_keeps_and_resumes() {
    let sc = Scenario::named("2u1o").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let rx = straight_flight(&sc, 150);
    let mut driver = Driver::new(
        small_core_with(&sc, 16),
        sc.clone(),
        step_limited(dir.path(), 400),
        Resume::default(),
        Arc::new(AtomicU64::new(0)),
        Box::new(|_, _| {}),
    )
    .with_clock(Box::new(TickingClock(Cell::new(0))));
    let summary = driver.run(&rx, &AtomicBool::new(false)).unwrap();
    driver.finish(&summary).unwrap();
    let core = driver.core();
    assert!(core.counters().updates >= 16 && core.deploys_average());
    let avg = core.deployed_actor().unwrap();
    assert_ne!(avg, core.trainer().plain_actor().unwrap());
    assert!(dir.path().join("eval_last_training_actor.json").is_file());
    // The final checkpoint holds both actors; every reader of its policy takes the average.
    let net = *driver.net();
    let (_, policy) = load_checkpoint_policy(&dir.path().join("checkpoint")).unwrap();
    assert_eq!(policy.actor(), &avg);
    let (_, training) =
        load_checkpoint_actor(&dir.path().join("checkpoint"), CheckpointActor::Training).unwrap();
    let raw = weights::plain_actor_from_bytes(&net, &core.trainer().actor_bytes().unwrap());
    assert_eq!(training.actor(), &raw.unwrap());
    assert_eq!(training.actor(), &core.trainer().plain_actor().unwrap());
    let best = checkpoint::load_latest(&dir.path().join("best")).unwrap();
    assert!(
        crate::core::stored_average(&best.weights, &net)
            .unwrap()
            .is_some()
    );
    // A resumed core deploys the stored average; one without averaging ignores it.
    let last = checkpoint::load_latest(&dir.path().join("checkpoint")).unwrap();
    let mut resumed = small_core_with(&sc, 16);
    resumed.restore(&last.weights, last.meta.counters).unwrap();
    assert_eq!(resumed.deployed_actor().unwrap(), avg);
    let mut plain = small_core(&sc);
    plain.restore(&last.weights, last.meta.counters).unwrap();
    assert_eq!(
        plain.deployed_actor().unwrap(),
        core.trainer().plain_actor().unwrap()
    );
    // Without averaging a checkpoint holds no average and resuming with it on starts afresh.
    let none = small_core(&sc).checkpoint_bytes().unwrap();
    assert!(crate::core::stored_average(&none, &net).unwrap().is_none());
    let mut fresh = small_core_with(&sc, 16);
    fresh.restore(&none, last.meta.counters).unwrap();
    assert!(!fresh.deploys_average());
}

/// The stop flag and a closed channel end the loop with their own reasons.
#[test]
fn interruption_and_a_closed_channel_have_their_reasons() {
    let sc = Scenario::named("2u1o").unwrap();
    let dir = tempfile::tempdir().unwrap();
    let opts = DriverOptions {
        out: dir.path().to_owned(),
        eval_every: Duration::from_secs(15),
        checkpoint_every: Duration::from_secs(60),
        time_limit: None,
        steps: None,
        stop_at_failure: None,
        stop_when_disconnected: true,
        run_lock: None,
        test_episodes: 1,
        eval_episodes: 100,
    };
    let make = |opts: DriverOptions| {
        Driver::new(
            small_core(&sc),
            sc.clone(),
            opts,
            Resume::default(),
            Arc::new(AtomicU64::new(0)),
            Box::new(|_, _| {}),
        )
        .with_clock(Box::new(TickingClock(Cell::new(0))))
    };
    let (tx, rx) = sync_channel::<Experience>(1);
    let mut d = make(opts.clone());
    let s = d.run(&rx, &AtomicBool::new(true)).unwrap();
    assert_eq!(s.reason, StopReason::Interrupted);
    drop(tx);
    let s = make(opts).run(&rx, &AtomicBool::new(false)).unwrap();
    assert_eq!(s.reason, StopReason::ActingStopped);
}
