//! A Reverb-style rate limiter on samples per insert.
//!
//! Inserts and samples are counted in transitions. With `spi` samples per insert and a
//! tolerance `error_buffer`, the quantity `diff = inserts * spi - samples` must stay in
//! `[min_size * spi - error_buffer, min_size * spi + error_buffer]`: an insert that would push
//! it above the upper bound is blocked (the actors are too far ahead of the learner), a sample
//! that would push it below the lower bound is blocked (the learner would reuse data more than
//! `spi` times), and no sample happens before `min_size` transitions were inserted. The replay
//! ratio is then the same whatever the number of workers. Blocked attempts are counted, and the
//! driver reports the time it waited.

use serde::{Deserialize, Serialize};

/// Limiter settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct LimiterConfig {
    /// Transitions sampled per transition inserted (the replay ratio).
    pub samples_per_insert: f64,
    /// Transitions in replay before the first sample.
    pub min_size: u64,
    /// Slack of `inserts * spi - samples` around its target, in sampled transitions.
    pub error_buffer: f64,
}

/// Counters, persisted in checkpoints.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LimiterState {
    /// Transitions inserted.
    pub inserts: u64,
    /// Transitions sampled.
    pub samples: u64,
    /// Insert attempts refused.
    pub inserts_blocked: u64,
    /// Sample attempts refused.
    pub samples_blocked: u64,
    /// Seconds the inserting side waited (reported by the driver).
    pub insert_wait_s: f64,
    /// Seconds the sampling side waited (reported by the driver).
    pub sample_wait_s: f64,
}

/// The limiter.
#[derive(Debug, Clone)]
pub struct RateLimiter {
    cfg: LimiterConfig,
    state: LimiterState,
}

impl RateLimiter {
    /// A limiter with counters at zero.
    pub fn new(cfg: LimiterConfig) -> Self {
        Self {
            cfg,
            state: LimiterState::default(),
        }
    }

    /// A limiter resuming from saved counters.
    pub fn with_state(cfg: LimiterConfig, state: LimiterState) -> Self {
        Self { cfg, state }
    }

    /// The counters.
    pub fn state(&self) -> LimiterState {
        self.state
    }

    /// The settings.
    pub fn config(&self) -> LimiterConfig {
        self.cfg
    }

    fn diff(&self, inserts: u64, samples: u64) -> f64 {
        inserts as f64 * self.cfg.samples_per_insert - samples as f64
    }

    fn upper(&self) -> f64 {
        self.cfg.min_size as f64 * self.cfg.samples_per_insert + self.cfg.error_buffer
    }

    /// Whether `count` transitions may be inserted now (counts a refusal).
    pub fn try_insert(&mut self, count: u64) -> bool {
        let ok = self.state.inserts < self.cfg.min_size
            || self.diff(self.state.inserts + count, self.state.samples) <= self.upper();
        if ok {
            self.state.inserts += count;
        } else {
            self.state.inserts_blocked += 1;
        }
        ok
    }

    /// Whether `count` transitions may be sampled now (counts a refusal).
    pub fn try_sample(&mut self, count: u64) -> bool {
        let ok = self.can_sample(count);
        if ok {
            self.state.samples += count;
        } else {
            self.state.samples_blocked += 1;
        }
        ok
    }

    /// Whether a sample of `count` would be allowed, without counting anything.
    pub fn can_sample(&self, count: u64) -> bool {
        let lower = self.cfg.min_size as f64 * self.cfg.samples_per_insert - self.cfg.error_buffer;
        self.state.inserts >= self.cfg.min_size
            && self.diff(self.state.inserts, self.state.samples + count) >= lower
    }

    /// Adds waiting time reported by the driver.
    pub fn add_wait(&mut self, insert_s: f64, sample_s: f64) {
        self.state.insert_wait_s += insert_s;
        self.state.sample_wait_s += sample_s;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blocks_and_releases_at_the_right_counts() {
        // 2 samples per insert, 10 before sampling, slack 4.
        // Lower bound of diff: 10 * 2 - 4 = 16; upper: 24.
        let mut l = RateLimiter::new(LimiterConfig {
            samples_per_insert: 2.0,
            min_size: 10,
            error_buffer: 4.0,
        });
        for _ in 0..9 {
            assert!(l.try_insert(1));
            assert!(!l.try_sample(1), "no sampling below min_size");
        }
        assert!(l.try_insert(1)); // 10 inserted: diff 20
        assert!(l.try_insert(1)); // 11: diff 22
        assert!(l.try_insert(1)); // 12: diff 24 = upper
        assert!(!l.try_insert(1), "13 would make diff 26 > 24");
        assert_eq!(l.state().inserts_blocked, 1);
        // Sampling 8 brings diff to 16 = lower; the ninth is refused.
        for _ in 0..8 {
            assert!(l.try_sample(1));
        }
        assert!(!l.try_sample(1));
        assert_eq!(l.state().samples, 8);
        // Inserting one releases two more samples.
        assert!(l.try_insert(1)); // diff 18
        assert!(l.try_sample(2)); // 16
        assert!(!l.try_sample(1));
        assert_eq!(l.state().samples_blocked, 9 + 1 + 1);
        assert_eq!(l.state().inserts, 13);
    }

    #[test]
    fn ratio_holds_over_a_long_run() {
        let mut l = RateLimiter::new(LimiterConfig {
            samples_per_insert: 4.0,
            min_size: 100,
            error_buffer: 64.0,
        });
        for _ in 0..10_000 {
            let _ = l.try_insert(1);
            while l.try_sample(16) {}
        }
        let s = l.state();
        let ratio = s.samples as f64 / s.inserts as f64;
        assert!((ratio - 4.0).abs() < 0.1, "{ratio}");
    }
}
