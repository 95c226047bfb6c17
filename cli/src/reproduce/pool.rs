//! Cells run a few at a time: what `maca reproduce` and `maca sweep` share to run their cells
//! in plan order, `--jobs` at once, stopping at Ctrl-C or at the first failure.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

use anyhow::Result;

/// Runs `run(k)` for every `k` of `pending`, in that order, `jobs` at a time. `run` returns
/// `Ok(None)` for a cell the stop flag ended before it finished. Stops taking new cells when
/// `stop` is set or at the first failure (which sets `stop`, so the cells running beside it
/// end as at Ctrl-C). Returns the finished cells (index and result) and the first failure.
pub(crate) fn run_parallel<T: Send>(
    jobs: u32,
    pending: &[usize],
    stop: &AtomicBool,
    run: impl Fn(usize) -> Result<Option<T>> + Sync,
) -> (Vec<(usize, T)>, Option<anyhow::Error>) {
    let next = AtomicUsize::new(0);
    let results = Mutex::new(Vec::new());
    let jobs = (jobs as usize).clamp(1, pending.len().max(1));
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            scope.spawn(|| {
                while !stop.load(Ordering::Relaxed) {
                    let Some(&k) = pending.get(next.fetch_add(1, Ordering::SeqCst)) else {
                        return;
                    };
                    let r = run(k);
                    if r.is_err() {
                        stop.store(true, Ordering::SeqCst);
                    }
                    results
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner)
                        .push((k, r));
                }
            });
        }
    });
    let mut done = Vec::new();
    let mut first_error = None;
    let results = results
        .into_inner()
        .unwrap_or_else(std::sync::PoisonError::into_inner);
    for (k, r) in results {
        match r {
            Ok(Some(cell)) => done.push((k, cell)),
            Ok(None) => {}
            Err(e) => {
                first_error.get_or_insert(e);
            }
        }
    }
    (done, first_error)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every pending cell runs once; a failure stops the pool and is returned.
    #[test]
    fn runs_each_pending_cell_once_and_stops_at_a_failure() {
        let stop = AtomicBool::new(false);
        let (mut done, err) = run_parallel(2, &[0, 2, 4], &stop, |k| Ok(Some(10 * k)));
        done.sort_unstable();
        assert_eq!(done, [(0, 0), (2, 20), (4, 40)]);
        assert!(err.is_none());
        let stop = AtomicBool::new(false);
        let (done, err) = run_parallel(1, &[0, 1, 2], &stop, |k| {
            if k == 1 {
                anyhow::bail!("cell 1 broke")
            }
            Ok(Some(k))
        });
        assert_eq!(done, [(0, 0)]);
        assert_eq!(err.map(|e| e.to_string()).as_deref(), Some("cell 1 broke"));
        assert!(stop.load(Ordering::SeqCst));
    }
}
