//! Unit and property tests of MACAEnv against hand-computed values.

use super::*;
use proptest::prelude::*;

use crate::scenario::CollisionCheck;
use crate::testkit::{env, obstacle, uav};

#[test]
fn one_step_of_kinematics() {
    // UAV at (100, 100) heading 0 turns by a = 0.5 (22.5 deg): new heading 22.5 deg, new
    // position (100 + 5 cos 22.5, 100 + 5 sin 22.5) = (104.6194, 101.9134). The obstacle at
    // (250, 200) flying -x moves to (245, 200).
    let mut e = env("1u1o");
    e.set_state(
        &[uav(100.0, 100.0, 0.0)],
        &[obstacle(250.0, 200.0, -5.0, 0.0)],
        0,
    )
    .unwrap();
    e.step(&[0.5]).unwrap();
    let u = e.uavs()[0];
    assert!((u.heading.to_degrees() - 22.5).abs() < 1e-12);
    assert!(
        (u.pos.x - 104.619_397_662_556_4).abs() < 1e-9,
        "{}",
        u.pos.x
    );
    assert!(
        (u.pos.y - 101.913_417_161_825_4).abs() < 1e-9,
        "{}",
        u.pos.y
    );
    assert_eq!(e.obstacles()[0].pos, Vector2::new(245.0, 200.0));
    assert_eq!(e.t(), 1);
}

#[test]
fn collision_exactly_at_the_safeguard_distances() {
    // After one straight step the UAV is at (105, 100) and the obstacle at (125, 100): 20 m.
    let mut e = env("1u1o");
    e.set_state(
        &[uav(100.0, 100.0, 0.0)],
        &[obstacle(130.0, 100.0, -5.0, 0.0)],
        0,
    )
    .unwrap();
    let s = e.step(&[0.0]).unwrap();
    assert_eq!(s.outcome, Some(Outcome::Collision));
    assert!(s.terminated && !s.truncated);
    assert!(matches!(
        s.collisions[0],
        Collision::UavObstacle {
            uav: 0,
            obstacle: 0,
            ..
        }
    ));
    // 20.001 m is clear.
    e.set_state(
        &[uav(100.0, 100.0, 0.0)],
        &[obstacle(130.001, 100.0, -5.0, 0.0)],
        0,
    )
    .unwrap();
    let s = e.step(&[0.0]).unwrap();
    assert_eq!(s.outcome, None);
    assert!(s.collisions.is_empty());
    // Two UAVs 5 m apart, flying in parallel, collide; 5.001 m apart they do not.
    let far = obstacle(290.0, 290.0, 0.0, 0.0);
    let mut e = env("2u1o");
    e.set_state(&[uav(100.0, 100.0, 0.0), uav(100.0, 105.0, 0.0)], &[far], 0)
        .unwrap();
    let s = e.step(&[0.0, 0.0]).unwrap();
    assert_eq!(s.outcome, Some(Outcome::Collision));
    assert!(matches!(
        s.collisions[0],
        Collision::UavUav { a: 0, b: 1, .. }
    ));
    e.set_state(
        &[uav(100.0, 100.0, 0.0), uav(100.0, 105.001, 0.0)],
        &[far],
        0,
    )
    .unwrap();
    assert_eq!(e.step(&[0.0, 0.0]).unwrap().outcome, None);
}

#[test]
fn swept_check_catches_uavs_passing_through_each_other() {
    // At 5 m/s and d_v2v = 5 m a head-on pass (closing 10 m/step) always leaves an end point
    // within 5 m. At 10 m/s, 12 m apart head-on: after one step they are 8 m apart on swapped
    // sides, having passed through each other.
    let mut sc = Scenario::named("2u1o").unwrap();
    sc.uav_speed = 10.0;
    let far = obstacle(290.0, 290.0, 0.0, 0.0);
    let state = [uav(100.0, 100.0, 0.0), uav(112.0, 100.0, 180.0)];
    let mut e = MacaEnv::new(sc.clone()).unwrap();
    e.set_state(&state, &[far], 0).unwrap();
    assert_eq!(e.step(&[0.0, 0.0]).unwrap().outcome, None);
    sc.safety.check = CollisionCheck::Swept;
    let mut e = MacaEnv::new(sc).unwrap();
    e.set_state(&state, &[far], 0).unwrap();
    assert_eq!(
        e.step(&[0.0, 0.0]).unwrap().outcome,
        Some(Outcome::Collision)
    );
}

#[test]
fn reward_matches_eq1_on_a_hand_made_step() {
    // 2U1O spawn: UAVs at (50, 100) and (50, 200), heading 0. Actions (1, -0.5) turn them by
    // +45 and -22.5 deg. A turn by theta leaves a UAV 10 sin(theta / 2) from its planned
    // position (55, y0):
    // r0 = cos 45 - 1 - 10 sin(22.5) / 150 = 0.7071068 - 1 - 0.0255122 = -0.3184054
    // r1 = cos 22.5 - 0.5 - 10 sin(11.25) / 150 = 0.9238795 - 0.5 - 0.0130060 = 0.4108735
    let mut e = env("2u1o");
    e.reset(0);
    let s = e.step(&[1.0, -0.5]).unwrap();
    assert!((s.reward - 0.092_468_1).abs() < 1e-6, "{}", s.reward);
    // Flying straight on the planned path pays N per step.
    let mut e = env("3u1o");
    e.reset(0);
    assert!((e.step(&[0.0; 3]).unwrap().reward - 3.0).abs() < 1e-12);
}

#[test]
fn the_reward_is_the_sum_of_the_shares_read_back_from_the_observations() {
    // Random actions in both deviation modes; every step until the episode ends.
    use crate::layout::{EGO_DIM, reward_share};
    for (name, lateral) in [("3u1o", false), ("4u2o", false), ("3u1o", true)] {
        let mut sc = Scenario::named(name).unwrap();
        if lateral {
            sc.reward.deviation = crate::scenario::Deviation::Lateral;
        }
        let n = sc.n_uavs;
        let mut e = MacaEnv::new(sc).unwrap();
        let mut rng = <rand::rngs::StdRng as rand::SeedableRng>::seed_from_u64(7);
        let mut checked = 0;
        for seed in 0..5 {
            e.reset(seed);
            loop {
                let a: Vec<f32> = (0..n)
                    .map(|_| rand::Rng::random_range(&mut rng, -1.0f32..=1.0))
                    .collect();
                let s = e.step(&a).unwrap();
                let total: f64 = (0..n)
                    .map(|i| {
                        let ego: &[f32; EGO_DIM] = s.obs_of(i)[..EGO_DIM].try_into().unwrap();
                        f64::from(reward_share(ego, a[i]))
                    })
                    .sum();
                assert!(
                    (total - s.reward).abs() < 1e-4,
                    "{name}: {total} vs {}",
                    s.reward
                );
                checked += 1;
                if s.done() {
                    break;
                }
            }
        }
        assert!(checked > 50, "{checked}");
    }
}

#[test]
fn collision_penalty_is_subtracted() {
    let mut sc = Scenario::named("1u1o").unwrap();
    sc.reward.collision_penalty = 10.0;
    let mut e = MacaEnv::new(sc).unwrap();
    e.set_state(
        &[uav(100.0, 100.0, 0.0)],
        &[obstacle(130.0, 100.0, -5.0, 0.0)],
        0,
    )
    .unwrap();
    assert!((e.step(&[0.0]).unwrap().reward - (1.0 - 10.0)).abs() < 1e-12);
}

#[test]
fn observation_slots_sorted_masked_and_padded() {
    // UAV 0 at (100, 100); UAV 1 at 30 m, UAV 2 at 10 m, UAV 3 at 60 m (beyond 50 m: hidden).
    // Obstacle 0 at 40 m, obstacle 1 at 51 m (hidden).
    let mut e = env("4u2o");
    let uavs = [
        uav(100.0, 100.0, 0.0),
        uav(130.0, 100.0, 0.0),
        uav(100.0, 110.0, 90.0),
        uav(160.0, 100.0, 0.0),
    ];
    let obstacles = [
        obstacle(100.0, 60.0, -5.0, 0.0),
        obstacle(100.0, 151.0, -5.0, 0.0),
    ];
    let obs = e.set_state(&uavs, &obstacles, 0).unwrap().to_vec();
    let lay = e.layout();
    assert_eq!(lay.dim, 38);
    let o = &obs[..lay.dim];
    let close = |got: &[f32], want: &[f32]| {
        got.len() == want.len() && got.iter().zip(want).all(|(a, b)| (a - b).abs() < 1e-6)
    };
    // Ego: x/300, y/300, cos, sin, planned direction, deviation / D_max (on plan: 0).
    assert!(
        close(
            &o[..8],
            &[1.0 / 3.0, 1.0 / 3.0, 1.0, 0.0, 1.0, 0.0, 0.0, 0.0]
        ),
        "{o:?}"
    );
    // Nearest neighbour first: UAV 2 (dx 0, dy 10, heading 90 deg).
    assert!(
        close(&o[8..14], &[1.0, 0.0, 0.2, 0.0, 1.0, 0.2]),
        "{:?}",
        &o[8..14]
    );
    assert!(
        close(&o[14..20], &[1.0, 0.6, 0.0, 1.0, 0.0, 0.6]),
        "{:?}",
        &o[14..20]
    );
    assert!(o[20..26].iter().all(|&v| v == 0.0), "UAV 3 is beyond 50 m");
    assert!(
        close(&o[26..32], &[1.0, 0.0, -0.8, -1.0, 0.0, 0.8]),
        "{:?}",
        &o[26..32]
    );
    assert!(
        o[32..38].iter().all(|&v| v == 0.0),
        "obstacle 1 is beyond 50 m"
    );
}

#[test]
fn shared_detections_keep_a_seen_obstacle_in_view() {
    let mut sc = Scenario::named("2u1o").unwrap();
    sc.sensing.share_detections = true;
    let mut e = MacaEnv::new(sc).unwrap();
    // UAV 0 sees the obstacle (40 m); UAV 1 is 100 m away but observes it too.
    let obs = e
        .set_state(
            &[uav(100.0, 100.0, 0.0), uav(100.0, 200.0, 0.0)],
            &[obstacle(140.0, 100.0, 5.0, 0.0)],
            0,
        )
        .unwrap()
        .to_vec();
    let lay = e.layout();
    let o1 = &obs[lay.dim..];
    assert_eq!(o1[lay.obstacle_offset(0)], 1.0);
}

#[test]
fn cleared_when_every_obstacle_has_left() {
    let mut e = env("1u1o");
    e.set_state(
        &[uav(50.0, 100.0, 0.0)],
        &[obstacle(2.0, 290.0, -5.0, 0.0)],
        0,
    )
    .unwrap();
    let s = e.step(&[0.0]).unwrap();
    assert_eq!(s.outcome, Some(Outcome::Cleared));
    assert!(s.terminated && !s.truncated);
    assert_eq!(e.step(&[0.0]).unwrap_err(), SimError::EpisodeOver);
}

#[test]
fn truncated_at_max_steps() {
    let mut e = env("1u1o");
    e.set_state(
        &[uav(50.0, 100.0, 0.0)],
        &[obstacle(150.0, 290.0, 0.0, 0.0)],
        0,
    )
    .unwrap();
    for t in 1..=100 {
        let s = e.step(&[0.0]).unwrap();
        if t < 100 {
            assert!(!s.done(), "ended early at {t}");
        } else {
            assert!(s.truncated && !s.terminated);
            assert_eq!(s.outcome, Some(Outcome::Timeout));
        }
    }
}

#[test]
fn bad_actions_are_errors_and_change_nothing() {
    let mut e = env("3u1o");
    e.reset(5);
    let before = e.observations().to_vec();
    for bad in [
        [0.0, f32::NAN, 0.0],
        [0.0, 0.0, 1.0001],
        [-1.5, 0.0, 0.0],
        [f32::INFINITY; 3],
    ] {
        let err = e.step(&bad).unwrap_err();
        assert!(matches!(err, SimError::InvalidAction { .. }), "{err}");
    }
    assert!(matches!(
        e.step(&[0.0; 2]),
        Err(SimError::ActionLength { got: 2, want: 3 })
    ));
    assert_eq!(e.observations(), &before[..]);
    assert_eq!(e.t(), 0);
    assert!(
        e.step(&[1.0, -1.0, 0.0]).is_ok(),
        "the bounds themselves are valid"
    );
}

#[test]
fn straight_flight_failure_rates_match_the_lane_geometry() {
    // Obstacle y is uniform in [100, 200]. 3U1O lanes: y = 100 (blocked for y in [100, 120])
    // and y = 175 (about [155.3, 194.7]): 59.4 %. 2U1O lanes 100 and 200: 40 %. 4U2O: three
    // lanes cover 80 % for each of two independent obstacles: 1 - 0.2^2 = 96 %.
    let rate = |name: &str| {
        let mut e = env(name);
        let mut fails = 0;
        for seed in 0..2000 {
            e.reset(seed);
            let n = e.n_uavs();
            loop {
                let s = e.step(&vec![0.0; n]).unwrap();
                if s.done() {
                    fails += usize::from(s.outcome == Some(Outcome::Collision));
                    break;
                }
            }
        }
        fails as f64 / 2000.0
    };
    let r3 = rate("3u1o");
    assert!((0.55..0.64).contains(&r3), "3u1o {r3}");
    let r2 = rate("2u1o");
    assert!((0.36..0.44).contains(&r2), "2u1o {r2}");
    let r4 = rate("4u2o");
    assert!(r4 > 0.9, "4u2o {r4}");
}

#[test]
fn spawn_is_far_from_obstacles_and_metrics_start_there() {
    let mut e = env("3u1o");
    e.reset(11);
    let m = e.episode_metrics();
    assert!(m.min_dist_obstacle >= 150.0, "{m:?}");
    // The N = 3 circle of radius 50 has sides 50 sqrt 3 = 86.60 m.
    assert!((m.min_dist_uav.unwrap() - 86.602_540_378).abs() < 1e-6);
    assert_eq!(m.length, 0);
}

#[test]
fn paired_obstacles_make_walls_and_the_default_is_unchanged() {
    let sc = Scenario::named("4u2o").unwrap();
    let mut walls = sc.clone();
    walls.obstacles.pair_prob = 1.0;
    let mut off = sc.clone();
    off.obstacles.pair_prob = 0.0;
    let (mut e, mut w, mut z) = (
        MacaEnv::new(sc).unwrap(),
        MacaEnv::new(walls).unwrap(),
        MacaEnv::new(off).unwrap(),
    );
    let mut spread = 0.0f64;
    for seed in 0..200 {
        e.reset(seed);
        z.reset(seed);
        w.reset(seed);
        // pair_prob = 0 draws nothing more: the same obstacles as the named scenario.
        let ys = |env: &MacaEnv| env.obstacles().iter().map(|o| o.pos.y).collect::<Vec<_>>();
        assert_eq!(ys(&e), ys(&z));
        let wy = ys(&w);
        assert!((wy[0] - wy[1]).abs() <= 40.0, "seed {seed}: {wy:?}");
        assert!(
            wy.iter().all(|y| (100.0..=200.0).contains(y)),
            "within the jitter"
        );
        spread = spread.max((wy[0] - wy[1]).abs());
    }
    assert!(
        spread > 30.0,
        "the second is drawn around the first, not on it"
    );
    let mut bad = Scenario::named("4u2o").unwrap();
    bad.obstacles.pair_prob = 1.5;
    let err = MacaEnv::new(bad).unwrap_err().to_string();
    assert!(err.contains("obstacles.pair_prob"), "{err}");
}

fn run_actions(name: &str, seed: u64, actions: &[f32]) -> Vec<Vec<f32>> {
    let mut e = env(name);
    let n = e.n_uavs();
    let mut out = vec![e.reset(seed).to_vec()];
    for chunk in actions.chunks(n) {
        if chunk.len() < n || e.is_done() {
            break;
        }
        out.push(e.step(chunk).unwrap().obs.to_vec());
    }
    out
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(64))]

    #[test]
    fn speed_is_constant_and_turns_are_bounded(
        seed in 0u64..10_000,
        actions in prop::collection::vec(-1.0f32..=1.0, 3..300),
    ) {
        let mut e = env("3u1o");
        e.reset(seed);
        for chunk in actions.chunks_exact(3) {
            let before = e.uavs().to_vec();
            let s = e.step(chunk).unwrap();
            let done = s.done();
            for (b, a) in before.iter().zip(e.uavs()) {
                prop_assert!(((a.pos - b.pos).norm() - 5.0).abs() < 1e-9);
                let turn = wrap_angle(a.heading - b.heading).abs();
                prop_assert!(turn <= 45f64.to_radians() + 1e-12);
            }
            for o in e.obstacles() {
                prop_assert!((o.vel.norm() - 5.0).abs() < 1e-9);
            }
            if done {
                break;
            }
        }
    }

    #[test]
    fn same_seed_same_episode(
        seed in any::<u64>(),
        actions in prop::collection::vec(-1.0f32..=1.0, 3..300),
    ) {
        prop_assert_eq!(run_actions("3u1o", seed, &actions), run_actions("3u1o", seed, &actions));
    }
}

/// The reflection `y -> H - y` with the UAVs reordered by the scenario's mirror permutation is
/// a symmetry of the environment: from the mirrored state, the mirrored (negated, reordered)
/// actions give the mirrored next observations, the same reward and the same episode end.
#[test]
fn the_mirror_image_of_a_transition_is_a_transition() {
    use rand::{Rng, SeedableRng};
    for name in ["2u1o", "4u2o"] {
        let sc = Scenario::named(name).unwrap();
        let perm = sc.mirror_permutation().unwrap();
        let (n, h, lay) = (sc.n_uavs, sc.arena_height, sc.layout());
        let dim = lay.dim;
        let mirror_joint = |obs: &[f32]| {
            let mut out = vec![0.0f32; obs.len()];
            for i in 0..n {
                let block = &mut out[perm[i] * dim..(perm[i] + 1) * dim];
                block.copy_from_slice(&obs[i * dim..(i + 1) * dim]);
                lay.mirror_in_place(block);
            }
            out
        };
        let close = |what: &str, a: &[f32], b: &[f32]| {
            for (k, (x, y)) in a.iter().zip(b).enumerate() {
                assert!((x - y).abs() < 1e-5, "{name} {what}[{k}]: {x} vs {y}");
            }
        };
        let mut rng = rand::rngs::StdRng::seed_from_u64(11);
        let (mut steps, mut ends) = (0, 0);
        for seed in 0..20u64 {
            let mut e = MacaEnv::new(sc.clone()).unwrap();
            let mut m = MacaEnv::new(sc.clone()).unwrap();
            e.reset(seed);
            while !e.is_done() {
                let mut uavs = e.uavs().to_vec();
                for (i, u) in e.uavs().iter().enumerate() {
                    uavs[perm[i]] = UavState {
                        pos: Vector2::new(u.pos.x, h - u.pos.y),
                        heading: -u.heading,
                        vel: Vector2::new(u.vel.x, -u.vel.y),
                        start: Vector2::new(u.start.x, h - u.start.y),
                    };
                }
                let obstacles: Vec<ObstacleState> = e
                    .obstacles()
                    .iter()
                    .map(|o| ObstacleState {
                        pos: Vector2::new(o.pos.x, h - o.pos.y),
                        vel: Vector2::new(o.vel.x, -o.vel.y),
                        detected: o.detected,
                    })
                    .collect();
                let mirrored = m.set_state(&uavs, &obstacles, e.t()).unwrap().to_vec();
                close("obs", &mirrored, &mirror_joint(e.observations()));
                let a: Vec<f32> = (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect();
                let mut ma = vec![0.0f32; n];
                for i in 0..n {
                    ma[perm[i]] = -a[i];
                }
                let s = e.step(&a).unwrap();
                let (r, term, trunc, next) = (s.reward, s.terminated, s.truncated, s.obs.to_vec());
                let ms = m.step(&ma).unwrap();
                assert!(
                    (r - ms.reward).abs() < 1e-6,
                    "{name} reward {r} vs {}",
                    ms.reward
                );
                assert_eq!((term, trunc), (ms.terminated, ms.truncated), "{name}");
                close("next obs", ms.obs, &mirror_joint(&next));
                steps += 1;
                ends += usize::from(term);
            }
        }
        assert!(
            steps > 200 && ends > 5,
            "{name}: {steps} steps, {ends} terminations"
        );
    }
}
