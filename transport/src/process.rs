//! Process plumbing shared by the `learner` and `rollout-worker` binaries and `maca train`.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};

/// Logs to stderr, filtered by `RUST_LOG` (default `default`, e.g. "info"); colours only when
/// stderr is a terminal (a log redirected to a file stays plain text).
pub fn init_logging(default: &str) {
    use std::io::IsTerminal;
    tracing_subscriber::fmt()
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(default)),
        )
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal())
        .init();
}

/// A flag that Ctrl-C or SIGTERM sets, so the process stops cleanly; a second signal while
/// stopping exits at once (status 130).
pub fn stop_on_signals() -> Result<Arc<AtomicBool>, ctrlc::Error> {
    let stop = Arc::new(AtomicBool::new(false));
    let flag = Arc::clone(&stop);
    on_stop_signals(move || flag.swap(true, Ordering::SeqCst))?;
    Ok(stop)
}

/// Calls `stop` on Ctrl-C or SIGTERM (on the signal handler's thread), for a stop that wakes
/// what waits on it (a cancellation token) rather than a flag that is polled. `stop` says
/// whether the process was stopping already; if it was, the process exits at once (status
/// 130). One handler per process: this or [`stop_on_signals`], once.
pub fn on_stop_signals(stop: impl Fn() -> bool + Send + 'static) -> Result<(), ctrlc::Error> {
    ctrlc::set_handler(move || {
        if stop() {
            std::process::exit(130);
        }
    })
}

/// An exclusive lock on `path` (created if missing), held as long as the returned file lives;
/// the kernel releases it when the process dies, even by SIGKILL. The file records the holder's
/// pid and `label`. `Err` says who holds it, or what failed.
pub fn lock_exclusive(path: &std::path::Path, label: &str) -> Result<std::fs::File, String> {
    use std::io::Write;
    // A holder that stops removes its lock file (RunLock); a process that opened the file just
    // before that holds a lock on a file no longer at `path`, so it opens the path again.
    for _ in 0..16 {
        let file = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .read(true)
            .write(true)
            .open(path)
            .map_err(|e| format!("cannot open {}: {e}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {
                if !same_file(&file, path) {
                    continue;
                }
                let mut f = &file;
                let _ = f.set_len(0);
                let _ = writeln!(f, "{} {label}", std::process::id());
                return Ok(file);
            }
            Err(std::fs::TryLockError::WouldBlock) => {
                let holder = std::fs::read_to_string(path).unwrap_or_default();
                let pid = holder.split_whitespace().next().unwrap_or("?").to_owned();
                return Err(format!("a live process (pid {pid}) holds it"));
            }
            Err(std::fs::TryLockError::Error(e)) => {
                return Err(format!("locking {}: {e}", path.display()));
            }
        }
    }
    Err(format!(
        "{} keeps being replaced while locking it",
        path.display()
    ))
}

/// Whether `file` is still the file at `path` (not removed or replaced since it was opened).
fn same_file(file: &std::fs::File, path: &std::path::Path) -> bool {
    #[cfg(unix)]
    {
        use std::os::unix::fs::MetadataExt;
        match (file.metadata(), std::fs::metadata(path)) {
            (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
            _ => false,
        }
    }
    #[cfg(not(unix))]
    {
        let _ = (file, path);
        true
    }
}
