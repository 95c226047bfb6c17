//! Golden digests of seeded episodes: every published episode is a function of (scenario,
//! seed), and this test makes any change of one a visible decision. A change of the
//! simulator, of a scenario default, or of a random generator's stream (a `rand` upgrade)
//! fails here; if it is intended, update the digest and say why in the commit.
//!
//! The digest is FNV-1a over the episode's JSON trace (every position, heading, action, EAS
//! flag and reward of every step, as serde_json writes f64: the shortest round-trip form, so
//! one bit of difference shows). The simulator is scalar f64 code, so the digests hold on any
//! IEEE-754 machine.

#![allow(clippy::unwrap_used)]

use maca_sim::rollout::{Policy, RandomPolicy, Straight, run_episode};
use maca_sim::{MacaEnv, Scenario};

fn fnv64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// Digest of episodes `0..8` of `scenario` flown by `policy`, with or without EAS.
fn digest(scenario: &str, policy: &mut dyn Policy, eas: bool) -> u64 {
    let mut env = MacaEnv::new(Scenario::named(scenario).unwrap()).unwrap();
    let mut all = Vec::new();
    for seed in 0..8 {
        let run = run_episode(&mut env, policy, seed, eas, true).unwrap();
        all.extend(serde_json::to_vec(&run.trace.unwrap()).unwrap());
    }
    fnv64(&all)
}

/// (scenario, policy, EAS, digest).
const PINNED: &[(&str, &str, bool, u64)] = &[
    ("2u1o", "straight", false, 0xdbcc1b49497a7b7f),
    ("2u1o", "random", false, 0x35885437f9531406),
    ("2u1o", "straight", true, 0xd63c336ddef18966),
    ("2u1o", "random", true, 0x5f9ea8139e9b4d7f),
    ("3u1o", "straight", false, 0x22b1533206e1e99d),
    ("3u1o", "random", false, 0x27f0b9be9731b8da),
    ("3u1o", "straight", true, 0x2c8d31ec1877481b),
    ("3u1o", "random", true, 0x58cf35b6c998ca23),
    ("4u2o", "straight", false, 0x13b2d6fc254b0e7c),
    ("4u2o", "random", false, 0x8d08a045263486e8),
    ("4u2o", "straight", true, 0x6273f757010018b0),
    ("4u2o", "random", true, 0xba991d09eef13695),
];

#[test]
fn seeded_episodes_keep_their_digests() {
    let mut got = Vec::new();
    for scenario in ["2u1o", "3u1o", "4u2o"] {
        for eas in [false, true] {
            for name in ["straight", "random"] {
                let d = match name {
                    "straight" => digest(scenario, &mut Straight, eas),
                    _ => digest(scenario, &mut RandomPolicy::default(), eas),
                };
                got.push((scenario, name, eas, d));
            }
        }
    }
    let listing: Vec<String> = got
        .iter()
        .map(|(s, p, e, d)| format!("    (\"{s}\", \"{p}\", {e}, 0x{d:016x}),"))
        .collect();
    eprintln!("{}", listing.join("\n"));
    assert_eq!(got.len(), PINNED.len(), "every case is pinned");
    for (g, p) in got.iter().zip(PINNED) {
        assert_eq!(
            g, p,
            "the seeded episodes of {} / {} / EAS {} changed",
            g.0, g.1, g.2
        );
    }
}
