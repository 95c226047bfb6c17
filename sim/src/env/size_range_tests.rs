//! Tests of the size-range scenes (`swarm-lo..hi`): the preset and its checks, the sizes the
//! episodes draw, and that an episode of a range is the `swarm-n` episode of the same seed
//! laid into the range's slots, step for step.

use super::*;
use crate::rollout::{Policy, RandomPolicy};
use crate::scenario::swarm_obstacle_count;

#[test]
fn range_presets_parse_and_bad_ones_say_why() {
    let sc = Scenario::named("swarm-8..16").unwrap();
    assert_eq!(sc.name, "swarm-8..16");
    assert_eq!((sc.n_uavs, sc.swarm_sizes), (16, Some([8, 16])));
    // The slots and the layout are the upper size's: one 56-value row per slot.
    assert_eq!(
        sc.layout().dim,
        Scenario::named("swarm-16").unwrap().layout().dim
    );
    assert_eq!(sc.mirror_permutation(), None);
    for bad in [
        "swarm-16..8",
        "swarm-8..8",
        "swarm-1..4",
        "swarm-8..",
        "swarm-..8",
        "swarm-8..x",
    ] {
        assert!(Scenario::named(bad).is_err(), "{bad}");
    }
    let err = Scenario::named("swarm-8..8").unwrap_err().to_string();
    assert!(err.contains("write swarm-8"), "{err}");
    // From TOML: the range travels, and one that does not fit the slots is refused by name.
    let text = toml::to_string(&sc).unwrap();
    assert!(text.contains("swarm_sizes = [8, 16]"), "{text}");
    assert_eq!(toml::from_str::<Scenario>(&text).unwrap(), sc);
    let bad = Scenario {
        swarm_sizes: Some([8, 12]),
        ..sc.clone()
    };
    let err = bad.validate().unwrap_err().to_string();
    assert!(err.contains("swarm_sizes"), "{err}");
    let circle = Scenario {
        swarm_sizes: Some([2, 3]),
        ..Scenario::default()
    };
    let err = circle.validate().unwrap_err().to_string();
    assert!(err.contains("grid"), "{err}");
    // A scene without a range writes no key (traces and checkpoints unchanged).
    let plain = toml::to_string(&Scenario::named("swarm-16").unwrap()).unwrap();
    assert!(!plain.contains("swarm_sizes"), "{plain}");
}

#[test]
fn every_size_of_the_range_is_drawn_and_extra_slots_start_removed() {
    let mut env = MacaEnv::new(Scenario::named("swarm-4..9").unwrap()).unwrap();
    let mut seen = [0u32; 10];
    for seed in 0..300 {
        env.reset(seed);
        let n = env.active_uavs();
        assert!((4..=9).contains(&n), "{n}");
        seen[n] += 1;
        assert_eq!(env.n_alive(), n);
        assert!(env.alive()[..n].iter().all(|&a| a));
        assert!(env.alive()[n..].iter().all(|&a| !a));
        let d = env.layout().dim;
        assert!(env.observations()[n * d..].iter().all(|&v| v == 0.0));
        assert_eq!(env.episode_scenario().n_obstacles, swarm_obstacle_count(n));
        // The same seed always draws the same size.
        env.reset(seed);
        assert_eq!(env.active_uavs(), n);
    }
    // Uniform over 6 sizes: 50 expected each; 25 is far below any plausible draw.
    assert!(seen[4..].iter().all(|&c| c >= 25), "{seen:?}");
    assert_eq!(env.scenario().name, "swarm-4..9");
}

#[test]
fn a_range_episode_is_the_swarm_n_episode_of_its_seed() {
    let range = Scenario::named("swarm-3..12").unwrap();
    let mut env = MacaEnv::new(range).unwrap();
    let d = env.layout().dim;
    let mut policy = RandomPolicy::default();
    for seed in 0..12 {
        env.reset(seed);
        let n = env.active_uavs();
        let mut alone = MacaEnv::new(Scenario::swarm(n).unwrap()).unwrap();
        alone.reset(seed);
        policy.begin_episode(seed);
        let mut acts = vec![0.0f32; n];
        let mut padded = vec![0.0f32; 12];
        loop {
            assert_eq!(
                &env.observations()[..n * d],
                alone.observations(),
                "seed {seed}"
            );
            assert!(env.observations()[n * d..].iter().all(|&v| v == 0.0));
            policy.act(&alone, &mut acts);
            padded[..n].copy_from_slice(&acts);
            // The parked slots' actions are ignored whatever they are.
            padded[n..].fill(1.0);
            let a = alone
                .step(&acts)
                .map(|s| (s.reward, s.terminated, s.truncated));
            let b = env
                .step(&padded)
                .map(|s| (s.reward, s.terminated, s.truncated));
            let a = a.unwrap();
            assert_eq!(a, b.unwrap(), "seed {seed} t {}", env.t());
            assert_eq!(&env.uav_rewards()[..n], alone.uav_rewards());
            if a.1 || a.2 {
                break;
            }
        }
        let (ma, mb) = (alone.episode_metrics(), env.episode_metrics());
        assert_eq!(ma, mb, "seed {seed}");
        assert_eq!(mb.n_uavs as usize, n);
    }
}

#[test]
fn without_ego_positions_only_x_over_w_and_y_over_h_change() {
    let with = Scenario::named("swarm-8").unwrap();
    let mut without = with.clone();
    without.sensing.ego_position = false;
    // Left out of a serialised scenario at its default, written when false.
    assert!(!toml::to_string(&with).unwrap().contains("ego_position"));
    assert!(
        toml::to_string(&without)
            .unwrap()
            .contains("ego_position = false")
    );
    let (mut a, mut b) = (MacaEnv::new(with).unwrap(), MacaEnv::new(without).unwrap());
    let d = a.layout().dim;
    for seed in 0..4 {
        a.reset(seed);
        b.reset(seed);
        for _ in 0..30 {
            for (ra, rb) in a.observations().chunks(d).zip(b.observations().chunks(d)) {
                if ra.iter().all(|&v| v == 0.0) {
                    assert!(rb.iter().all(|&v| v == 0.0), "a removed row stays zero");
                    continue;
                }
                assert_eq!(&rb[..2], &[0.5, 0.5]);
                assert_eq!(&ra[2..], &rb[2..]);
            }
            let acts = vec![0.3f32; 8];
            let done = a.step(&acts).map(|s| s.terminated || s.truncated).unwrap();
            b.step(&acts).unwrap();
            if done {
                break;
            }
        }
    }
}
