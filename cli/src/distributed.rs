//! `maca train --workers N`: the learner service in this process, N `rollout-worker`
//! processes beside it (experience over iceoryx2 or gRPC), remote workers welcome over gRPC.

use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::atomic::AtomicBool;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use maca_learner::LearnerError;
use maca_learner::driver::{Driver, FinalReport, Summary};
use maca_learner::run::Prepared;
use maca_learner::service::{ServiceOptions, Transport, serve};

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

impl Drop for Workers {
    fn drop(&mut self) {
        for c in &mut self.0 {
            terminate(c);
        }
        let deadline = Instant::now() + Duration::from_secs(3);
        for c in &mut self.0 {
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
    let run_id = out
        .file_name()
        .map_or("run".to_owned(), |n| n.to_string_lossy().into_owned());
    let opts = ServiceOptions {
        listen: args.listen,
        run_id: run_id.clone(),
        shm: args.transport == Transport::Shm,
        addr_file: Some(out.join("learner.addr")),
        max_workers: 64,
    };
    let workers = Mutex::new(Workers::default());
    let quiet = args.flags.quiet;
    let (n, envs, transport) = (args.workers, args.flags.envs, args.transport);
    let result = serve(prepared, &opts, stop, |addr| {
        let url = format!("http://{addr}");
        if !quiet {
            eprintln!(
                "learner on {url} (run {run_id}); starting {n} workers over {}",
                transport.name()
            );
        }
        let mut w = workers
            .lock()
            .map_err(|_| LearnerError::Usage("worker list poisoned".to_owned()))?;
        for k in 0..n {
            let mut cmd = Command::new(&bin);
            cmd.args(["--learner", &url, "--envs", &envs.to_string()])
                .args(["--transport", transport.name(), "--run-id", &run_id])
                .args(["--host", &format!("local-{k}")])
                .stdin(Stdio::null());
            if std::env::var_os("RUST_LOG").is_none() {
                cmd.env("RUST_LOG", "warn");
            }
            let child = cmd
                .spawn()
                .map_err(|e| LearnerError::Usage(format!("starting {}: {e}", bin.display())))?;
            w.0.push(child);
        }
        Ok(())
    });
    drop(workers);
    Ok(result?)
}
