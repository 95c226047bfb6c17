//! `metrics.csv`: one row per validation evaluation (docs/training.md says what each column
//! means). Columns are written by name in one place, [`MetricsRow::write_to`].

use std::fs;
use std::io::Write;
use std::path::Path;

use crate::core::CoreCounters;
use crate::error::LearnerError;
use crate::trainer::Losses;

use super::Validation;

/// Columns of `metrics.csv`.
pub const METRICS_HEADER: &str = "wall_s,env_steps,episodes,updates,policy_version,train_return,train_failure_rate,eval_failure_rate,eval_return,eval_min_dist_obstacle,critic_loss,actor_loss,q_mean,updates_per_s,inserts_blocked,samples_blocked,eval_mc_return,eval_q_s0,eval_final_lateral_m,eval_saturated,td_abs,critic_grad_norm,actor_grad_norm,batch_saturated,explore_sigma,best,search_share,adv_std,batch_terminal,eval_authors_failure_rate,eval_per_uav_safety";

/// What one row holds.
#[derive(Debug, Clone, Copy)]
pub(crate) struct MetricsRow<'a> {
    pub wall_s: f64,
    pub env_steps: u64,
    pub episodes: u64,
    pub counters: &'a CoreCounters,
    pub train_return: f64,
    pub train_failure_rate: f64,
    pub validation: &'a Validation,
    pub losses: &'a Losses,
    pub updates_per_s: f64,
    pub explore_sigma: f64,
    pub best: bool,
}

impl MetricsRow<'_> {
    /// The row as a line of `metrics.csv` (with its newline), in [`METRICS_HEADER`]'s order.
    pub(super) fn line(&self) -> String {
        let (c, v, l, r) = (
            self.counters,
            self.validation,
            self.losses,
            &self.validation.report,
        );
        format!(
            "{:.2},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.3},{:.5},{:.5},{:.4},{:.1},{},{},{:.4},{:.4},{:.3},{:.4},{:.5},{:.4},{:.4},{:.4},{:.4},{},{:.4},{:.5},{:.4},{:.4},{:.4}\n",
            self.wall_s,
            self.env_steps,
            self.episodes,
            c.updates,
            c.policy_version,
            self.train_return,
            self.train_failure_rate,
            r.failure_rate,
            r.mean_return,
            r.min_dist_obstacle.mean,
            l.critic,
            l.actor,
            l.q_mean,
            self.updates_per_s,
            c.limiter.inserts_blocked,
            c.limiter.samples_blocked,
            v.mc_return,
            v.q_s0,
            v.final_lateral_m,
            v.saturated,
            l.td_abs,
            l.critic_grad_norm,
            l.actor_grad_norm,
            l.saturated,
            self.explore_sigma,
            u8::from(self.best),
            l.search_share,
            l.adv_std,
            l.batch_terminal,
            r.authors_failure_rate.unwrap_or(f64::NAN),
            r.per_uav_safety.unwrap_or(f64::NAN),
        )
    }
}

/// `metrics.csv`, opened for appending (a resumed run continues its file).
#[derive(Debug)]
pub(crate) struct MetricsCsv {
    file: fs::File,
}

impl MetricsCsv {
    /// Opens `path` for appending, writing the header into a new file.
    pub(super) fn open(path: &Path) -> Result<Self, LearnerError> {
        let io = |e: std::io::Error| LearnerError::Io {
            path: path.display().to_string(),
            source: e,
        };
        let fresh = !path.exists();
        let mut file = fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(path)
            .map_err(io)?;
        if fresh {
            writeln!(file, "{METRICS_HEADER}").map_err(io)?;
        }
        Ok(Self { file })
    }

    /// Appends one row ([`MetricsRow::line`]) and flushes it.
    pub(super) fn write(&mut self, line: &str) -> std::io::Result<()> {
        self.file.write_all(line.as_bytes())?;
        self.file.flush()
    }
}

/// The columns of one [`MetricsRow::line`] by name, as the numbers the file holds (so a reader
/// of TensorBoard's copy sees what `metrics.csv` says; `NaN` stays NaN).
pub(super) fn columns(line: &str) -> impl Iterator<Item = (&'static str, f64)> + '_ {
    METRICS_HEADER
        .split(',')
        .zip(line.trim_end().split(','))
        .map(|(name, v)| (name, v.parse().unwrap_or(f64::NAN)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn columns_pair_names_with_the_numbers_written() {
        let line = "12.50,3000,7,40,2,NaN\n";
        let got: Vec<(&str, f64)> = columns(line).collect();
        assert_eq!(got.len(), 6);
        assert_eq!(got[0], ("wall_s", 12.5));
        assert_eq!(got[1], ("env_steps", 3000.0));
        assert_eq!(got[4], ("policy_version", 2.0));
        assert_eq!(got[5].0, "train_return");
        assert!(got[5].1.is_nan());
    }
}
