//! Seed derivation and the few distributions the simulator needs.
//!
//! Every random draw of an episode comes from generators seeded from (episode seed, purpose,
//! step, agent) through [`derive_seed`], so an episode is reproducible from (scenario, seed)
//! and an EAS decision is a pure function of its inputs.

use rand::Rng;

/// The generator of every stream that decides an episode, a network's initial weights or a
/// training run's sampling: ChaCha with 12 rounds, by name. rand documents `StdRng` as free to
/// change its algorithm between versions (which would change every published episode); this
/// is the same stream as rand 0.9's `StdRng` (`sim/tests/golden.rs` pins episodes drawn with
/// it).
pub type SeedRng = rand_chacha::ChaCha12Rng;

/// The fast generator of the acting side's exploration, EAS's candidates, E2Coop's swarms and
/// the `random` policy: xoshiro256++, by name (rand 0.9's `SmallRng` on 64-bit targets, the
/// same stream).
pub type FastRng = rand_xoshiro::Xoshiro256PlusPlus;

/// Mixes `parts` into one 64-bit seed (SplitMix64 finaliser over each part).
pub fn derive_seed(parts: &[u64]) -> u64 {
    let mut h: u64 = 0x9E37_79B9_7F4A_7C15;
    for &p in parts {
        h ^= p
            .wrapping_add(0x9E37_79B9_7F4A_7C15)
            .wrapping_add(h << 6)
            .wrapping_add(h >> 2);
        h = splitmix(h);
    }
    h
}

fn splitmix(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// A standard normal draw (Box-Muller).
pub fn standard_normal<R: Rng + ?Sized>(rng: &mut R) -> f64 {
    // 1 - u is in (0, 1], so the log is finite.
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Purposes that separate the random streams of one episode.
pub(crate) mod purpose {
    /// Obstacle spawning at reset.
    pub(crate) const SPAWN: u64 = 1;
    /// EAS candidates.
    pub(crate) const EAS: u64 = 2;
    /// The `random` scripted policy.
    pub(crate) const RANDOM_POLICY: u64 = 3;
    /// The E2Coop planner's particle swarms.
    pub(crate) const E2COOP: u64 = 4;
    /// The swarm size of an episode of a size range.
    pub(crate) const SWARM_SIZE: u64 = 5;
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn normal_has_unit_moments() {
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| standard_normal(&mut rng)).collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let var = xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64;
        assert!(mean.abs() < 0.01, "{mean}");
        assert!((var - 1.0).abs() < 0.02, "{var}");
    }

    #[test]
    fn derived_seeds_differ_by_each_part() {
        let a = derive_seed(&[1, 2, 3]);
        assert_ne!(a, derive_seed(&[1, 2, 4]));
        assert_ne!(a, derive_seed(&[0, 2, 3]));
        assert_ne!(a, derive_seed(&[2, 1, 3]));
        assert_eq!(a, derive_seed(&[1, 2, 3]));
    }
}
