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
//!
//! The upper bound is checked per transition, as Reverb does for its items: a chunk is admitted
//! when its *first* transition fits, and may then overshoot the bound by the rest of the chunk.
//! Checking the whole chunk against the bound deadlocks: sampling stops as soon as `diff` is
//! within one batch of the lower bound, and a chunk of more than
//! `(2 error_buffer - batch) / spi` transitions then never fits (with the defaults, any chunk over
//! 1,016 transitions froze the learner for good). With the per-transition check neither side can
//! block the other for ever as long as `2 error_buffer >= spi + batch`, which
//! [`LimiterConfig::deadlock_free`] states and the training config enforces.

use serde::{Deserialize, Serialize};

/// Limiter settings. A config's `[limiter]` table may name only the fields it changes.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LimiterConfig {
    /// Transitions sampled per transition inserted (the replay ratio).
    pub samples_per_insert: f64,
    /// Transitions in replay before the first sample.
    pub min_size: u64,
    /// Slack of `inserts * spi - samples` around its target, in sampled transitions.
    pub error_buffer: f64,
}

impl Default for LimiterConfig {
    /// One update of 64 per 8 environment steps (docs/training.md "Replay ratio").
    fn default() -> Self {
        Self {
            samples_per_insert: 8.0,
            min_size: 2_000,
            error_buffer: 4096.0,
        }
    }
}

impl LimiterConfig {
    /// Whether inserts and samples of `batch` transitions can never block each other for ever:
    /// when an insert is refused (`diff > upper - spi`) a sample must fit (`diff - batch >=
    /// lower`), and when a sample is refused an insert must fit. Both hold exactly when
    /// `2 error_buffer >= spi + batch`.
    pub fn deadlock_free(&self, batch: u64) -> bool {
        2.0 * self.error_buffer >= self.samples_per_insert + batch as f64
    }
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

    /// Whether `count` transitions may be inserted now (counts a refusal). The bound is checked
    /// for the first transition of the chunk (see the module documentation), so any chunk is
    /// admitted once the learner has caught up.
    pub fn try_insert(&mut self, count: u64) -> bool {
        let ok = count == 0
            || self.state.inserts < self.cfg.min_size
            || self.diff(self.state.inserts + 1, self.state.samples) <= self.upper();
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
        assert!(
            !l.try_insert(5),
            "neither would a chunk whose first transition does not fit"
        );
        assert_eq!(l.state().inserts_blocked, 2);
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
        // A chunk far larger than the window is admitted once its first transition fits, and
        // overshoots; sampling then catches up.
        assert!(l.try_insert(100)); // diff 16 + 200 = 216
        assert_eq!(l.state().inserts, 113);
        assert!(!l.try_insert(1));
        let mut sampled = 0;
        while l.try_sample(1) {
            sampled += 1;
        }
        assert_eq!(sampled, 200);
    }

    /// Property: for random settings that satisfy `deadlock_free` and random chunk sizes (up to
    /// far beyond the window), a producer and a consumer that each retry only when the limiter
    /// refuses them always make progress, and the ratio converges.
    #[test]
    fn inserts_and_samples_never_deadlock() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        for case in 0..2_000 {
            let batch: u64 = rng.random_range(1..=512);
            let spi: f64 = if rng.random_bool(0.5) {
                rng.random_range(0.05..64.0)
            } else {
                f64::from(rng.random_range(1u32..=32))
            };
            let min_size: u64 = rng.random_range(batch..=batch * 20 + 10);
            let least = (spi + batch as f64) / 2.0;
            let error_buffer = if rng.random_bool(0.3) {
                least
            } else {
                least * rng.random_range(1.0..8.0)
            };
            let cfg = LimiterConfig {
                samples_per_insert: spi,
                min_size,
                error_buffer,
            };
            assert!(cfg.deadlock_free(batch));
            let max_chunk: u64 = rng.random_range(1..=20_000);
            let mut l = RateLimiter::new(cfg);
            let mut pending: u64 = rng.random_range(1..=max_chunk);
            let (mut inserted, mut sampled) = (0u64, 0u64);
            for step in 0..4_000 {
                let ins = l.try_insert(pending);
                if ins {
                    inserted += pending;
                    pending = rng.random_range(1..=max_chunk);
                }
                // The consumer takes at most a few batches per turn.
                let mut s = false;
                for _ in 0..rng.random_range(1..=4) {
                    if l.try_sample(batch) {
                        sampled += batch;
                        s = true;
                    }
                }
                assert!(
                    ins || s,
                    "case {case} step {step}: deadlock with {cfg:?}, batch {batch}, chunk {pending}, state {:?}",
                    l.state()
                );
            }
            assert!(inserted > 0 && sampled > 0, "case {case}");
        }
    }

    #[test]
    fn the_deadlock_condition_is_tight() {
        // 2 * 35 < 8 + 64: refused; 2 * 36 = 72: accepted.
        let mk = |eb| LimiterConfig {
            samples_per_insert: 8.0,
            min_size: 2_000,
            error_buffer: eb,
        };
        assert!(!mk(35.0).deadlock_free(64));
        assert!(mk(36.0).deadlock_free(64));
        // Below the condition a real deadlock exists: diff just above upper - spi refuses the
        // insert, and diff - batch is below the lower bound.
        let cfg = LimiterConfig {
            samples_per_insert: 8.0,
            min_size: 10,
            error_buffer: 20.0,
        };
        assert!(!cfg.deadlock_free(64));
        let mut l = RateLimiter::new(cfg);
        assert!(l.try_insert(10)); // diff 80 = target; lower 60, upper 100
        assert!(l.try_insert(1)); // 88
        assert!(l.try_insert(1)); // 96
        assert!(!l.try_insert(1), "104 > 100");
        assert!(!l.try_sample(64), "96 - 64 = 32 < 60");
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
