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
    /// Writes the row in [`METRICS_HEADER`]'s order.
    fn write_to(&self, w: &mut impl Write) -> std::io::Result<()> {
        let (c, v, l, r) = (
            self.counters,
            self.validation,
            self.losses,
            &self.validation.report,
        );
        writeln!(
            w,
            "{:.2},{},{},{},{},{:.4},{:.4},{:.4},{:.4},{:.3},{:.5},{:.5},{:.4},{:.1},{},{},{:.4},{:.4},{:.3},{:.4},{:.5},{:.4},{:.4},{:.4},{:.4},{},{:.4},{:.5},{:.4},{:.4},{:.4}",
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

    /// Appends one row and flushes it.
    pub(super) fn write(&mut self, row: &MetricsRow<'_>) -> std::io::Result<()> {
        let mut line = Vec::with_capacity(256);
        row.write_to(&mut line)?;
        self.file.write_all(&line)?;
        self.file.flush()
    }
}
