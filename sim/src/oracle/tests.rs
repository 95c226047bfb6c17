//! Tests of the oracle on hand-built encounters and seeded scenes: what straight flight hits
//! the oracle avoids, it does not push one UAV into another, and a scene without an escape is
//! reported as a failure.

use super::*;
use crate::env::{Outcome, UavState};
use crate::rollout::{Straight, evaluate};
use crate::scenario::Scenario;
use crate::testkit::{env, obstacle, uav};

/// Flies `policy` from the environment's current state to the episode's end (no reset).
fn fly(e: &mut MacaEnv, policy: &mut dyn Policy) -> Outcome {
    let mut actions = vec![0.0f32; e.n_uavs()];
    loop {
        policy.act(e, &mut actions);
        let step = e.step(&actions).unwrap();
        if let Some(o) = step.outcome {
            return o;
        }
    }
}

fn oracle() -> Oracle {
    Oracle::new(OracleConfig::default()).unwrap()
}

#[test]
fn a_head_on_obstacle_that_straight_flight_hits_is_avoided() {
    let uavs = [uav(50.0, 150.0, 0.0)];
    let obstacles = [obstacle(250.0, 150.0, -5.0, 0.0)];
    let mut e = env("1u1o");
    e.set_state(&uavs, &obstacles, 0).unwrap();
    assert_eq!(fly(&mut e, &mut Straight), Outcome::Collision);

    // A fresh environment: `set_state` keeps the episode's running statistics.
    let mut e = env("1u1o");
    e.set_state(&uavs, &obstacles, 0).unwrap();
    let mut o = oracle();
    assert_eq!(fly(&mut e, &mut o), Outcome::Cleared);
    let m = e.episode_metrics();
    assert!(m.min_dist_obstacle > 20.0, "{m:?}");
    let p = o.current_plan().unwrap();
    assert!(
        p.predicted_collisions.is_empty() && p.searched == 1,
        "{p:?}"
    );
    // It swerves, but not by much more than it must: the closest approach stays within a few
    // metres of d_obs, and the return beats fleeing the band for good by far.
    assert!(m.min_dist_obstacle < 26.0, "{m:?}");
    assert!(m.episode_return > 30.0, "{m:?}");
    assert!(p.actions.iter().any(|a| a[0] != 0.0));
    assert_eq!(o.stats().replans, 0);
}

/// UAV 0 (lane 150) meets a wall of two obstacles (bands 95..170 m): its only short way out is
/// up, across the lane of UAV 1 (174 m, 6 m ahead), which the wall does not touch: where UAV
/// 0 alone would top out (170.2 m at x = 143.7..148.7), UAV 1 passes 3.8 m away.
fn crossing_state() -> ([UavState; 2], [crate::env::ObstacleState; 2]) {
    (
        [uav(50.0, 150.0, 0.0), uav(44.0, 174.0, 0.0)],
        [
            obstacle(250.0, 150.0, -5.0, 0.0),
            obstacle(250.0, 115.0, -5.0, 0.0),
        ],
    )
}

#[test]
fn an_escape_across_another_lane_does_not_push_one_uav_into_the_other() {
    let (uavs, obstacles) = crossing_state();
    let mut e = env("2u2o");
    e.set_state(&uavs, &obstacles, 0).unwrap();
    assert_eq!(fly(&mut e, &mut Straight), Outcome::Collision);

    // UAV 0 planned as if it were alone, UAV 1 straight: UAV 0 climbs just out of the band,
    // into UAV 1 (this is what the prioritized planning must prevent).
    let mut single = env("1u2o");
    single.set_state(&uavs[..1], &obstacles, 0).unwrap();
    let alone = plan(&single, &OracleConfig::default());
    assert!(alone.predicted_collisions.is_empty(), "{alone:?}");
    let mut e = env("2u2o");
    e.set_state(&uavs, &obstacles, 0).unwrap();
    let naive = alone
        .actions
        .iter()
        .find_map(|a| {
            let step = e.step(&[a[0], 0.0]).unwrap();
            step.outcome.map(|o| (o, step.collisions.to_vec()))
        })
        .unwrap();
    assert_eq!(naive.0, Outcome::Collision, "{naive:?}");
    assert!(
        matches!(naive.1[0], crate::env::Collision::UavUav { .. }),
        "{naive:?}"
    );

    let mut e = env("2u2o");
    e.set_state(&uavs, &obstacles, 0).unwrap();
    let mut o = oracle();
    assert_eq!(fly(&mut e, &mut o), Outcome::Cleared);
    let m = e.episode_metrics();
    assert!(
        m.min_dist_uav.unwrap() > 5.0 && m.min_dist_obstacle > 20.0,
        "{m:?}"
    );
    assert!(o.current_plan().unwrap().predicted_collisions.is_empty());
}

#[test]
fn a_scene_without_an_escape_is_reported_as_a_failure() {
    // Eight obstacles on a 24 m circle around the UAV, all closing in at 5 m/s: after one
    // step each is 19 m from the centre, and wherever the UAV went (5 m) one is within 20 m.
    let obstacles: Vec<_> = (0..8)
        .map(|k| {
            let ang = std::f64::consts::TAU * k as f64 / 8.0;
            let (s, c) = ang.sin_cos();
            obstacle(150.0 + 24.0 * c, 150.0 + 24.0 * s, -5.0 * c, -5.0 * s)
        })
        .collect();
    let mut e = env("1u8o");
    e.set_state(&[uav(150.0, 150.0, 0.0)], &obstacles, 0)
        .unwrap();
    let p = plan(&e, &OracleConfig::default());
    assert_eq!(p.predicted_collisions, vec![0], "{p:?}");
    let mut o = oracle();
    assert_eq!(fly(&mut e, &mut o), Outcome::Collision);
    assert_eq!(e.episode_metrics().uavs_collided, 1);
}

#[test]
fn the_plan_is_a_function_of_scenario_and_seed() {
    let mut a = env("4u2o");
    let mut b = env("4u2o");
    for seed in [3, 11] {
        a.reset(seed);
        b.reset(seed);
        let (pa, pb) = (
            plan(&a, &OracleConfig::default()),
            plan(&b, &OracleConfig::default()),
        );
        assert_eq!(pa.actions, pb.actions);
        assert_eq!(pa.paths, pb.paths);
        assert_eq!(pa.predicted_collisions, pb.predicted_collisions);
    }
}

#[test]
fn seeded_scenes_fail_far_less_than_flying_straight() {
    let sc = Scenario::named("3u1o").unwrap();
    let (straight, _) = evaluate(&sc, &mut Straight, 30, 0, false).unwrap();
    let mut o = oracle();
    let (report, episodes) = evaluate(&sc, &mut o, 30, 0, false).unwrap();
    assert_eq!(report.method, "oracle");
    assert!(straight.failure_rate > 0.3, "{straight:?}");
    assert_eq!(report.failure_rate, 0.0, "{episodes:?}");
    // Planned once per episode, never off the plan.
    assert_eq!((o.stats().plans, o.stats().replans), (30, 0));
    // The simulator agrees with the planner's account: nothing predicted, nothing hit.
    assert_eq!(o.stats().predicted_collisions, 0);
}

#[test]
fn leaving_the_plan_makes_it_plan_again() {
    let mut e = env("1u1o");
    e.set_state(
        &[uav(50.0, 150.0, 0.0)],
        &[obstacle(250.0, 150.0, -5.0, 0.0)],
        0,
    )
    .unwrap();
    let mut o = oracle();
    let mut a = [0.0f32];
    o.act(&e, &mut a);
    // Something other than the oracle (EAS, a user) flies a full turn.
    e.step(&[1.0]).unwrap();
    assert_eq!(fly(&mut e, &mut o), Outcome::Cleared);
    assert_eq!((o.stats().plans, o.stats().replans), (2, 1));
    assert_eq!(o.current_plan().unwrap().t0, 1);
}

#[test]
fn invalid_settings_are_refused_by_name() {
    let bad = |c: OracleConfig| Oracle::new(c).unwrap_err().field;
    let d = OracleConfig::default;
    assert_eq!(
        bad(OracleConfig {
            actions: vec![],
            ..d()
        }),
        "actions"
    );
    assert_eq!(
        bad(OracleConfig {
            actions: vec![0.0, 1.5],
            ..d()
        }),
        "actions"
    );
    assert_eq!(
        bad(OracleConfig {
            beam_width: 0,
            ..d()
        }),
        "beam_width"
    );
    assert_eq!(
        bad(OracleConfig {
            uav_margin_m: f64::NAN,
            ..d()
        }),
        "uav_margin_m"
    );
    assert!(Oracle::new(d()).is_ok());
}
