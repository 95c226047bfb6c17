//! Episode metrics and the Fig. 5 row (docs/model.md, Metrics).
//!
//! Per episode: minimum true UAV-obstacle and UAV-UAV distance over every state (the spawn
//! included), collision, energy per UAV (our model, docs/model.md, Energy model), return and length. Over episodes:
//! mean and (population) standard deviation, the failure rate as a fraction of episodes (the
//! headline), beside it the authors' per-step failure rate and the per-UAV safety, and the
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
    /// Steps the authors' failure rate counts (their `avoid_times`, docs/model.md, Metrics):
    /// steps that began with some UAV closer than 2 d_obs to an obstacle and ended without a
    /// collision.
    #[serde(default)]
    pub near_obstacle_steps: u32,
    /// Distinct UAVs in the episode's collisions: 0 unless it ended in one, 1 for a
    /// UAV-obstacle collision, 2 for two UAVs, more when several collide on the same step.
    #[serde(default)]
    pub uavs_collided: u32,
    /// UAVs that flew the episode (a size range's draw; 0 in metrics written before it was
    /// recorded: then a report takes the scenario's `n_uavs`).
    #[serde(default)]
    pub n_uavs: u32,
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
    /// Which EAS reading filtered them (`paper`, `authors` or `horizon`; docs/model.md,
    /// Emergency avoidance); left out without EAS and in a report written before the readings.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eas_reading: Option<crate::scenario::EasReading>,
    /// Episodes run (seeds `first_seed .. first_seed + episodes`).
    pub episodes: usize,
    /// First seed.
    pub first_seed: u64,
    /// Fraction of episodes that ended in a collision, in [0, 1]: the headline.
    pub failure_rate: f64,
    /// The authors' per-step failure rate (their public code, docs/model.md, Metrics):
    /// collided episodes / (near-obstacle steps without a collision + 1), over all episodes.
    /// Not a per-episode rate and not comparable with `failure_rate`. `None` only in a report
    /// written before it existed.
    #[serde(default)]
    pub authors_failure_rate: Option<f64>,
    /// The authors' `avoid_times` over all episodes, the denominator above less 1 (`None` as
    /// above).
    #[serde(default)]
    pub authors_near_obstacle_steps: Option<u64>,
    /// Fraction of the UAVs of all episodes that were in no collision, in [0, 1] (`None` as
    /// above).
    #[serde(default)]
    pub per_uav_safety: Option<f64>,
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
        let failures = episodes.iter().filter(|e| e.failed()).count();
        let near: u64 = episodes
            .iter()
            .map(|e| u64::from(e.near_obstacle_steps))
            .sum();
        let collided: u64 = episodes.iter().map(|e| u64::from(e.uavs_collided)).sum();
        let uavs = episodes
            .iter()
            .map(|e| match e.n_uavs {
                0 => n_uavs as u64,
                k => u64::from(k),
            })
            .sum::<u64>()
            .max(1);
        let per_step = if decide_steps > 0 {
            decide_secs / decide_steps as f64
        } else {
            0.0
        };
        Self {
            scenario: scenario.to_owned(),
            method: method.to_owned(),
            eas,
            eas_reading: None,
            episodes: episodes.len(),
            first_seed: episodes.iter().map(|e| e.seed).min().unwrap_or(0),
            failure_rate: failures as f64 / count,
            authors_failure_rate: Some(failures as f64 / (near + 1) as f64),
            authors_near_obstacle_steps: Some(near),
            per_uav_safety: Some(1.0 - collided as f64 / uavs as f64),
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
            near_obstacle_steps: 4,
            uavs_collided: u32::from(outcome == Outcome::Collision),
            n_uavs: 0,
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

    #[test]
    fn authors_rate_and_per_uav_safety_by_hand() {
        // Four episodes of 3 UAVs: a UAV-obstacle crash after 3 near steps, a UAV-UAV crash
        // (2 UAVs) after 5, and two clean episodes with 7 and 0 near steps. Authors' rate:
        // 2 failures / (3 + 5 + 7 + 0 + 1) = 2 / 16 = 0.125; per episode 2 / 4 = 0.5. UAVs
        // safe: 1 - (1 + 2) / (3 x 4) = 0.75.
        let ep = |seed, outcome, near, uavs| EpisodeMetrics {
            seed,
            outcome: Some(outcome),
            length: 20,
            episode_return: 0.0,
            min_dist_obstacle: 30.0,
            min_dist_uav: Some(80.0),
            energy_kj: 1.0,
            eas_interventions: 0,
            near_obstacle_steps: near,
            uavs_collided: uavs,
            n_uavs: 0,
        };
        let eps = [
            ep(0, Outcome::Collision, 3, 1),
            ep(1, Outcome::Collision, 5, 2),
            ep(2, Outcome::Cleared, 7, 0),
            ep(3, Outcome::Timeout, 0, 0),
        ];
        let r = EvalReport::from_episodes("3u1o", "straight", false, 3, &eps, 0.0, 0);
        assert_eq!(r.failure_rate, 0.5);
        assert_eq!(r.authors_failure_rate, Some(0.125));
        assert_eq!(r.authors_near_obstacle_steps, Some(15));
        assert_eq!(r.per_uav_safety, Some(0.75));
        // No episodes: nothing failed, every (absent) UAV safe, and the +1 keeps it finite.
        let r = EvalReport::from_episodes("3u1o", "straight", false, 3, &[], 0.0, 0);
        assert_eq!(r.authors_failure_rate, Some(0.0));
        assert_eq!(r.per_uav_safety, Some(1.0));
    }

    #[test]
    fn a_report_written_before_the_authors_metrics_still_reads() {
        let ep = EpisodeMetrics {
            seed: 0,
            outcome: Some(Outcome::Cleared),
            length: 51,
            episode_return: 150.0,
            min_dist_obstacle: 30.0,
            min_dist_uav: Some(80.0),
            energy_kj: 3.0,
            eas_interventions: 0,
            near_obstacle_steps: 0,
            uavs_collided: 0,
            n_uavs: 0,
        };
        let r = EvalReport::from_episodes("3u1o", "straight", false, 3, &[ep], 0.0, 0);
        let mut v = serde_json::to_value(&r).unwrap();
        let o = v.as_object_mut().unwrap();
        for k in [
            "authors_failure_rate",
            "authors_near_obstacle_steps",
            "per_uav_safety",
        ] {
            assert!(o.remove(k).is_some(), "{k}");
        }
        let old: EvalReport = serde_json::from_value(v).unwrap();
        assert_eq!(old.authors_failure_rate, None);
        assert_eq!(old.per_uav_safety, None);
    }
}
