//! Service names of a run, the run lock, and the cleanup of what dead processes left.

use super::*;

/// Names of a run's services.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmNames {
    /// The experience publish-subscribe service (`maca/<run>/experience`).
    pub experience: String,
    /// The policy-weights publish-subscribe service (`maca/<run>/policy`).
    pub policy: String,
}

impl ShmNames {
    /// The service names of run `run_id`: `maca/<run>/experience` and `maca/<run>/policy`.
    pub fn for_run(run_id: &str) -> Self {
        Self {
            experience: format!("maca/{run_id}/experience"),
            policy: format!("maca/{run_id}/policy"),
        }
    }
}

/// The claim of one learner on a run's shared-memory services, held for the life of the
/// process (an exclusive lock on a file named after the run id; the kernel releases it when the
/// process dies, even by SIGKILL, so a crash never leaves a run locked).
///
/// Without it a second learner whose run id collides with a live one would attach to the same
/// iceoryx2 services: its workers would train on the other run's weights and feed the other
/// run's replay, while it waits for ever.
#[derive(Debug)]
pub struct RunLock {
    _file: std::fs::File,
    path: std::path::PathBuf,
}

impl RunLock {
    /// Where the lock files live: beside iceoryx2's shared memory when there is a `/dev/shm`
    /// (so containers that share it share the locks), else the temporary directory.
    pub(super) fn dir() -> std::path::PathBuf {
        let shm = std::path::Path::new("/dev/shm");
        if shm.is_dir() {
            shm.to_path_buf()
        } else {
            std::env::temp_dir()
        }
    }

    /// Takes the run's lock, or says which process holds it.
    pub fn acquire(run_id: &str) -> Result<Self, ShmError> {
        let key = crate::fnv64(run_id.as_bytes());
        let path = Self::dir().join(format!("maca-run-{key:016x}.lock"));
        let file = crate::process::lock_exclusive(&path, run_id).map_err(|detail| {
            ShmError::RunLocked {
                run_id: run_id.to_owned(),
                detail,
            }
        })?;
        Ok(Self { _file: file, path })
    }

    /// The lock file.
    pub fn path(&self) -> &std::path::Path {
        &self.path
    }
}

/// Removes the run-lock files that no live process holds (left by learners killed with
/// SIGKILL: the kernel drops the lock, the empty file stays); returns how many. A learner that
/// opened one of them just before it went re-opens the path (`process::lock_exclusive`).
pub fn remove_stale_run_locks() -> usize {
    let Ok(entries) = std::fs::read_dir(RunLock::dir()) else {
        return 0;
    };
    let mut removed = 0;
    for e in entries.flatten() {
        let name = e.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with("maca-run-") && name.ends_with(".lock")) {
            continue;
        }
        let path = e.path();
        let Ok(file) = std::fs::OpenOptions::new()
            .read(true)
            .write(true)
            .open(&path)
        else {
            continue;
        };
        if file.try_lock().is_ok() && std::fs::remove_file(&path).is_ok() {
            removed += 1;
        }
    }
    removed
}

impl Drop for RunLock {
    /// Removes the lock file while still holding the lock, so a stopped learner leaves nothing
    /// in /dev/shm (a learner killed with SIGKILL leaves the empty file; its lock dies with it).
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// The event service that wakes the readers of publish-subscribe service `service`.
pub(super) fn ready_name(service: &str) -> String {
    format!("{service}/ready")
}

/// Limits iceoryx2's own console log to errors (it warns, for instance, that no config file
/// was loaded, which is expected here) unless `IOX2_LOG_LEVEL` says otherwise.
pub fn quiet_iceoryx2_logs() {
    iceoryx2::prelude::set_log_level_from_env_or(iceoryx2::prelude::LogLevel::Error);
}

/// Removes the resources of dead iceoryx2 nodes on this host and returns how many were removed.
///
/// A process killed without running its destructors (SIGKILL, abort) leaves its node, ports and
/// shared memory behind; its stale ports keep occupying slots of the services and, for a dead
/// learner, keep workers waiting on a buffer that nobody drains. This lists all nodes
/// (`Node::list`) and calls `remove_stale_resources` on every dead one, which detaches its ports
/// from all services and deletes its files. Nodes another process is cleaning up right now are
/// skipped. Nodes that cannot be cleaned (e.g. another user's) are logged and skipped; only
/// failing to list nodes at all is an error.
pub fn cleanup_dead_nodes() -> Result<usize, ShmError> {
    let mut cleaned = 0usize;
    let mut failed = 0usize;
    let mut first_failure = None;
    Node::<Ipc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(dead) = state {
            let id = *dead.id();
            let who = dead
                .details()
                .as_ref()
                .map(|d| format!("{} (pid {:?})", d.name().as_str(), d.process_id()))
                .unwrap_or_else(|| "unknown".to_owned());
            match dead.try_remove_stale_resources() {
                Ok(()) => {
                    cleaned += 1;
                    tracing::debug!(node = %id, %who, "removed the resources of a dead iceoryx2 node");
                }
                Err(
                    NodeCleanupFailure::ResourcesAlreadyCleanedUp
                    | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
                ) => {}
                Err(e) => {
                    failed += 1;
                    first_failure.get_or_insert_with(|| format!("{who}: {e:?}"));
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ShmError::Cleanup { detail: format!("{e:?}") })?;
    if cleaned > 0 {
        tracing::warn!(
            cleaned,
            "removed the stale shared-memory resources of {cleaned} dead iceoryx2 node(s) \
             (killed or crashed workers/learner)"
        );
    }
    if let Some(first) = first_failure {
        tracing::warn!(
            failed,
            first = %first,
            "could not remove the resources of {failed} dead iceoryx2 node(s); if they block this \
             run, remove /dev/shm/iox2_* and /tmp/iceoryx2 with no run active"
        );
    }
    Ok(cleaned)
}

/// Runs [`cleanup_dead_nodes`], logging instead of failing.
pub(super) fn cleanup_best_effort() {
    if let Err(e) = cleanup_dead_nodes() {
        tracing::warn!(error = %e, "cleanup of dead iceoryx2 nodes failed");
    }
}
