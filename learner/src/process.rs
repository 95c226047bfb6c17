//! Process plumbing shared by the `learner` and `rollout-worker` binaries and `maca train`.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Logs to stderr, filtered by `RUST_LOG` (default `default`, e.g. "info").
pub fn init_logging(default: &str) {
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default)),
        )
        .with_writer(std::io::stderr)
        .init();
}

/// A flag that Ctrl-C or SIGTERM sets, so the process stops cleanly; a second signal while
/// stopping exits at once (status 130).
pub fn stop_on_signals() -> Result<Arc<AtomicBool>, ctrlc::Error> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    ctrlc::set_handler(move || {
        if flag.swap(true, Ordering::SeqCst) {
            std::process::exit(130);
        }
    })?;
    Ok(stop)
}

/// An exclusive lock on `path` (created if missing), held as long as the returned file lives;
/// the kernel releases it when the process dies, even by SIGKILL. The file records the holder's
/// pid and `label`. `Err` says who holds it, or what failed.
pub fn lock_exclusive(path: &std::path::Path, label: &str) -> Result<std::fs::File, String> {
    use std::io::Write;
    let file = std::fs::OpenOptions::new()
        .create(true)
        .truncate(false)
        .read(true)
        .write(true)
        .open(path)
        .map_err(|e| format!("cannot open {}: {e}", path.display()))?;
    match file.try_lock() {
        Ok(()) => {
            let mut f = &file;
            let _ = f.set_len(0);
            let _ = writeln!(f, "{} {label}", std::process::id());
            Ok(file)
        }
        Err(std::fs::TryLockError::WouldBlock) => {
            let holder = std::fs::read_to_string(path).unwrap_or_default();
            let pid = holder.split_whitespace().next().unwrap_or("?").to_owned();
            Err(format!("a live process (pid {pid}) holds it"))
        }
        Err(std::fs::TryLockError::Error(e)) => Err(format!("locking {}: {e}", path.display())),
    }
}
