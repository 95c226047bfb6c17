//! Episode metrics and the Fig. 5 row (docs/model.md, Metrics).
//!
//! Per episode: minimum true UAV-obstacle and UAV-UAV distance over every state (the spawn
//! included), collision, energy per UAV (our model, docs/model.md, Energy model), return and length. Over episodes:
//! mean and (population) standard deviation, the failure rate as a fraction of episodes, and the
//! response time per control step and per UAV.

use serde::{Deserialize, Serialize};

/// How an episode ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Outcome {
    /// A UAV came within a safeguard distance (terminated).
    Collision,
    /// Every obstacle left the arena without a collision (terminated, success).
    Cleared,
    /// `max_steps` reached (truncated: the value of the last state still bootstraps).
    Timeout,
}

/// The metrics of one episode.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// The episode's seed: (scenario, seed) reproduces it.
    pub seed: u64,
    /// How it ended (`None` while it runs).
    pub outcome: Option<Outcome>,
    /// Steps taken.
    pub length: u32,
    /// Sum of the global rewards.
    pub episode_return: f64,
    /// Minimum UAV-obstacle distance over the episode, metres.
    pub min_dist_obstacle: f64,
    /// Minimum UAV-UAV distance over the episode, metres (`None` for a single UAV).
    pub min_dist_uav: Option<f64>,
    /// Energy per UAV over the episode, kJ (our model, docs/model.md, Energy model).
    pub energy_kj: f64,
    /// Actions EAS replaced.
    pub eas_interventions: u32,
}

impl EpisodeMetrics {
    /// Whether the episode ended in a collision.
    pub fn failed(&self) -> bool {
        self.outcome == Some(Outcome::Collision)
    }
}

/// Mean and population standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MeanStd {
    /// Mean.
    pub mean: f64,
    /// Population standard deviation.
    pub std: f64,
}

impl MeanStd {
    /// Of `xs`; `None` when empty.
    pub fn of(xs: impl IntoIterator<Item = f64>) -> Option<Self> {
        let xs: Vec<f64> = xs.into_iter().collect();
        if xs.is_empty() {
            return None;
        }
        let n = xs.len() as f64;
        let mean = xs.iter().sum::<f64>() / n;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        Some(Self {
            mean,
            std: var.sqrt(),
        })
    }
}

/// Wall-clock seconds spent deciding (policy forward plus EAS).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ResponseTime {
    /// Mean seconds per control step for the whole swarm, UAVs computed one after another.
    pub per_step: f64,
    /// `per_step / N`.
    pub per_uav: f64,
}

/// One row of the paper's Fig. 5 table (the eval JSON: docs/model.md, Eval and trace JSON).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Scenario name.
    pub scenario: String,
    /// Policy or method (`straight`, `random`, `maca`, ...).
    pub method: String,
    /// Whether EAS filtered the actions.
    pub eas: bool,
    /// Episodes run (seeds `first_seed .. first_seed + episodes`).
    pub episodes: usize,
    /// First seed.
    pub first_seed: u64,
    /// Fraction of episodes that ended in a collision, in [0, 1].
    pub failure_rate: f64,
    /// Per-episode minimum UAV-obstacle distance, metres.
    pub min_dist_obstacle: MeanStd,
    /// Per-episode minimum UAV-UAV distance, metres (`null` for one UAV).
    pub min_dist_uav: Option<MeanStd>,
    /// Energy per UAV per episode, kJ (our model, docs/model.md, Energy model).
    pub energy_kj: MeanStd,
    /// Decision time.
    pub response_time_s: ResponseTime,
    /// Mean episodic return.
    pub mean_return: f64,
    /// Mean episode length, steps.
    pub mean_length: f64,
    /// Mean count of actions EAS replaced per episode.
    pub mean_eas_interventions: f64,
}

impl EvalReport {
    /// Aggregates `episodes`; `decide_secs` and `decide_steps` are the total decision time and
    /// the control steps it covers.
    pub fn from_episodes(
        scenario: &str,
        method: &str,
        eas: bool,
        n_uavs: usize,
        episodes: &[EpisodeMetrics],
        decide_secs: f64,
        decide_steps: u64,
    ) -> Self {
        let count = episodes.len().max(1) as f64;
        let nan = MeanStd {
            mean: f64::NAN,
            std: f64::NAN,
        };
        let per_step = if decide_steps > 0 {
            decide_secs / decide_steps as f64
        } else {
            0.0
        };
        Self {
            scenario: scenario.to_owned(),
            method: method.to_owned(),
            eas,
            episodes: episodes.len(),
            first_seed: episodes.iter().map(|e| e.seed).min().unwrap_or(0),
            failure_rate: episodes.iter().filter(|e| e.failed()).count() as f64 / count,
            min_dist_obstacle: MeanStd::of(episodes.iter().map(|e| e.min_dist_obstacle))
                .unwrap_or(nan),
            min_dist_uav: MeanStd::of(episodes.iter().filter_map(|e| e.min_dist_uav)),
            energy_kj: MeanStd::of(episodes.iter().map(|e| e.energy_kj)).unwrap_or(nan),
            response_time_s: ResponseTime {
                per_step,
                per_uav: per_step / n_uavs.max(1) as f64,
            },
            mean_return: episodes.iter().map(|e| e.episode_return).sum::<f64>() / count,
            mean_length: episodes.iter().map(|e| f64::from(e.length)).sum::<f64>() / count,
            mean_eas_interventions: episodes
                .iter()
                .map(|e| f64::from(e.eas_interventions))
                .sum::<f64>()
                / count,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mean_std_is_the_population_form() {
        let m = MeanStd::of([1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(m.mean, 2.5);
        assert!((m.std - 1.25f64.sqrt()).abs() < 1e-12);
        assert!(MeanStd::of(std::iter::empty()).is_none());
    }

    #[test]
    fn report_counts_failures_over_episodes() {
        let ep = |seed, outcome| EpisodeMetrics {
            seed,
            outcome: Some(outcome),
            length: 10,
            episode_return: 1.0,
            min_dist_obstacle: 30.0,
            min_dist_uav: Some(80.0),
            energy_kj: 1.0,
            eas_interventions: 2,
        };
        let eps = [
            ep(0, Outcome::Collision),
            ep(1, Outcome::Cleared),
            ep(2, Outcome::Timeout),
        ];
        let r = EvalReport::from_episodes("3u1o", "straight", false, 3, &eps, 0.3, 30);
        assert!((r.failure_rate - 1.0 / 3.0).abs() < 1e-12);
        assert!((r.response_time_s.per_step - 0.01).abs() < 1e-12);
        assert!((r.response_time_s.per_uav - 0.01 / 3.0).abs() < 1e-12);
        assert_eq!(r.mean_eas_interventions, 2.0);
    }
}
