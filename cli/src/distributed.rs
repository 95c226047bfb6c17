//! `maca train --workers N`: the learner service in this process, N `rollout-worker`
//! processes beside it (experience over iceoryx2 or gRPC), remote workers welcome over gRPC.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use maca_learner::LearnerError;
use maca_learner::driver::{Driver, FinalReport, Summary};
use maca_learner::run::Prepared;
use maca_learner_service::{ServiceOptions, Transport, serve};

use crate::args::TrainArgs;

/// The worker binary: beside this one, or `MACA_WORKER_BIN`.
fn worker_binary() -> Result<PathBuf> {
    if let Some(p) = std::env::var_os("MACA_WORKER_BIN") {
        return Ok(PathBuf::from(p));
    }
    let me = std::env::current_exe().context("locating this executable")?;
    let p = me.with_file_name(format!("rollout-worker{}", std::env::consts::EXE_SUFFIX));
    if !p.exists() {
        anyhow::bail!(
            "{} not found: build it (cargo build --release --bins) or set MACA_WORKER_BIN",
            p.display()
        );
    }
    Ok(p)
}

/// Local worker processes, stopped (SIGTERM, then SIGKILL after 3 s) when dropped.
#[derive(Debug, Default)]
struct Workers(Vec<Child>);

/// How local worker `k` is started (and restarted).
#[derive(Debug, Clone)]
struct Spawn {
    bin: PathBuf,
    url: String,
    envs: u32,
    transport: Transport,
    run_id: String,
}

impl Spawn {
    fn start(&self, k: u32) -> std::io::Result<Child> {
        let mut cmd = Command::new(&self.bin);
        cmd.args(["--learner", &self.url, "--envs", &self.envs.to_string()])
            .args([
                "--transport",
                self.transport.name(),
                "--run-id",
                &self.run_id,
            ])
            .args(["--host", &format!("local-{k}")])
            .stdin(Stdio::null());
        if std::env::var_os("RUST_LOG").is_none() {
            cmd.env("RUST_LOG", "warn");
        }
        die_with_parent(&mut cmd);
        cmd.spawn()
    }
}

/// Restarts a local worker that exits while the run goes on (a crash, an OOM kill), at most
/// once per 5 s per worker, until `done`.
fn supervise(workers: &Mutex<Workers>, spawn: &Spawn, done: &AtomicBool) {
    let long_ago = Instant::now()
        .checked_sub(Duration::from_secs(60))
        .unwrap_or_else(Instant::now);
    let mut last_restart = Vec::new();
    while !done.load(Ordering::SeqCst) {
        std::thread::sleep(Duration::from_millis(500));
        let Ok(mut w) = workers.lock() else { return };
        last_restart.resize(w.0.len(), long_ago);
        for (k, child) in w.0.iter_mut().enumerate() {
            let exited = matches!(child.try_wait(), Ok(Some(_)));
            if !exited || done.load(Ordering::SeqCst) {
                continue;
            }
            if last_restart[k].elapsed() < Duration::from_secs(5) {
                continue;
            }
            let status = child.try_wait().ok().flatten();
            tracing::warn!("local worker {k} exited ({status:?}); restarting it");
            eprintln!("local worker {k} exited ({status:?}); restarting it");
            match spawn.start(k as u32) {
                Ok(c) => *child = c,
                Err(e) => tracing::error!("restarting local worker {k}: {e}"),
            }
            last_restart[k] = Instant::now();
        }
    }
}

impl Workers {
    /// SIGTERM to every worker, SIGKILL to those still running after 3 s.
    fn stop_all(&mut self) {
        for c in &mut self.0 {
            terminate(c);
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        for mut c in self.0.drain(..) {
            while Instant::now() < deadline {
                if matches!(c.try_wait(), Ok(Some(_))) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Drop for Workers {
    fn drop(&mut self) {
        self.stop_all();
    }
}

/// Linux: the worker gets SIGTERM when this process dies, however it dies, so a crashed
/// `maca train` leaves no orphans behind.
#[allow(unsafe_code)]
fn die_with_parent(cmd: &mut Command) {
    #[cfg(target_os = "linux")]
    {
        use std::os::unix::process::CommandExt;
        // SAFETY: the closure runs in the forked child before exec and only calls prctl(2),
        // which is async-signal-safe; it touches no memory of the parent.
        unsafe {
            cmd.pre_exec(|| {
                libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
                Ok(())
            });
        }
    }
    #[cfg(not(target_os = "linux"))]
    let _ = cmd;
}

#[allow(unsafe_code)]
fn terminate(c: &Child) {
    if let Ok(pid) = i32::try_from(c.id()) {
        // SAFETY: kill(2) on a child we spawned and have not reaped; no memory is touched.
        unsafe {
            libc::kill(pid, libc::SIGTERM);
        }
    }
}

pub(crate) fn run(
    args: &TrainArgs,
    prepared: Prepared,
    stop: &Arc<AtomicBool>,
) -> Result<(Driver, Summary, FinalReport)> {
    let bin = worker_binary()?;
    let out = prepared.opts.out.clone();
    let listen = args
        .listen
        .unwrap_or_else(|| std::net::SocketAddr::from(([127, 0, 0, 1], 0)));
    let opts = ServiceOptions::local(listen, &out, args.transport == Transport::Shm);
    let run_id = opts.run_id.clone();
    let workers = Arc::new(Mutex::new(Workers::default()));
    let done = Arc::new(AtomicBool::new(false));
    let quiet = args.flags.quiet;
    let n = args.workers;
    let mut supervisor = None;
    let start_workers = |addr: std::net::SocketAddr, _local| {
        let spawn = Spawn {
            bin: bin.clone(),
            url: format!("http://{addr}"),
            envs: args.flags.envs,
            transport: args.transport,
            run_id: run_id.clone(),
        };
        if !quiet {
            eprintln!(
                "learner on {} (run {run_id}); starting {n} workers over {}",
                spawn.url,
                spawn.transport.name()
            );
        }
        {
            let mut w = workers
                .lock()
                .map_err(|_| LearnerError::Usage("worker list poisoned".to_owned()))?;
            for k in 0..n {
                let child = spawn
                    .start(k)
                    .map_err(|e| LearnerError::Usage(format!("starting {}: {e}", bin.display())))?;
                w.0.push(child);
            }
        }
        let (workers, done) = (Arc::clone(&workers), Arc::clone(&done));
        supervisor = Some(std::thread::spawn(move || {
            supervise(&workers, &spawn, &done);
        }));
        Ok(())
    };
    // Training is over: the workers stop before the learner's final test and shutdown, so
    // they exit on SIGTERM instead of warning that they lost the learner.
    let stop_workers = || {
        done.store(true, Ordering::SeqCst);
        if let Ok(mut w) = workers.lock() {
            w.stop_all();
        }
    };
    let result = serve(prepared, &opts, stop, start_workers, stop_workers);
    done.store(true, Ordering::SeqCst);
    if let Some(t) = supervisor {
        let _ = t.join();
    }
    drop(workers);
    Ok(result?)
}
