//! The `paper` reading is bit-identical to the EAS that existed before the readings: a
//! digest over many seeded decisions on random local views, pinned from the code as it was.

use nalgebra::Vector2;
use rand::{Rng, SeedableRng};

use super::{EasParams, Entity, LocalView, eas};
use crate::rng::FastRng;
use crate::scenario::Scenario;

/// FNV-1a over `bytes`, continuing from `h`.
fn fnv(mut h: u64, bytes: &[u8]) -> u64 {
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    h
}

/// A random entity within 60 m, moving at up to 8 m/s.
fn entity(rng: &mut FastRng) -> Entity {
    Entity {
        rel: Vector2::new(rng.random_range(-60.0..60.0), rng.random_range(-60.0..60.0)),
        vel: Vector2::new(rng.random_range(-8.0..8.0), rng.random_range(-8.0..8.0)),
    }
}

/// Digest of 4000 decisions of `params` on seeded random views, and how many changed the
/// action (so the pin cannot pass on views where nothing ever happens).
fn decisions_digest(params: &EasParams) -> (u64, usize) {
    let mut rng = FastRng::seed_from_u64(2024);
    let mut h = 0xcbf2_9ce4_8422_2325;
    let mut changed = 0;
    for k in 0..4000u64 {
        let view = LocalView {
            heading: rng.random_range(-3.0..3.0),
            speed: 5.0,
            neighbors: (0..rng.random_range(0..4))
                .map(|_| entity(&mut rng))
                .collect(),
            obstacles: (0..rng.random_range(0..3))
                .map(|_| entity(&mut rng))
                .collect(),
        };
        let a: f32 = rng.random_range(-1.0..=1.0);
        let d = eas(&view, a, params, k.wrapping_mul(0x9E37_79B9));
        h = fnv(h, &d.action.to_bits().to_le_bytes());
        h = fnv(h, &[u8::from(d.changed), u8::from(d.feasible)]);
        changed += usize::from(d.changed);
    }
    (h, changed)
}

#[test]
fn paper_reading_decides_as_before() {
    let params = EasParams::from_scenario(&Scenario::default());
    let (digest, changed) = decisions_digest(&params);
    assert_eq!(
        (digest, changed),
        (0x30e6_8cf7_b894_579f, 368),
        "digest {digest:#018x}, changed {changed}"
    );
}
