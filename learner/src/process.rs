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
