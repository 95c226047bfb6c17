//! The per-episode counters behind the authors' per-step failure rate and the per-UAV safety
//! (docs/model.md, Metrics), on hand-built encounters.

use super::*;
use crate::metrics::EvalReport;
use crate::testkit::{env, obstacle, uav};

/// Flies every UAV straight from the hand-made state to the episode's end; the final metrics.
fn fly_straight(e: &mut MacaEnv, uavs: &[UavState], obstacles: &[ObstacleState]) -> EpisodeMetrics {
    // The counters run from a reset, as an episode's do.
    e.reset(0);
    e.set_state(uavs, obstacles, 0).unwrap();
    let zeros = vec![0.0; uavs.len()];
    while !e.step(&zeros).unwrap().done() {}
    e.episode_metrics()
}

#[test]
fn near_steps_are_counted_before_the_move_and_the_crash_step_is_not() {
    // UAV 0 at (100, 100) flies +x at 5 m/s; an obstacle at (165, 100) flies -x at 5 m/s, so
    // they close 10 m per step. Distance at the start of steps 1..5: 65, 55, 45, 35, 25; after
    // step 5 it is 15 <= d_obs = 20: a collision. Only step 4 starts under 2 d_obs = 40 m and
    // ends without a collision (step 5 starts at 25 m but collides): 1 near step. UAV 1 flies
    // 100 m away and is in no collision.
    let mut e = env("2u1o");
    let swarm = [uav(100.0, 100.0, 0.0), uav(100.0, 200.0, 0.0)];
    let m = fly_straight(&mut e, &swarm, &[obstacle(165.0, 100.0, -5.0, 0.0)]);
    assert_eq!(m.outcome, Some(Outcome::Collision));
    assert_eq!(m.length, 5);
    assert_eq!(m.near_obstacle_steps, 1);
    assert_eq!(m.uavs_collided, 1);
    // From (160, 100): 60, 50, 40, 30, then 20 (a collision). Exactly 40 m is not closer
    // than 2 d_obs (the authors' `<`), and the step from 30 m collides: no near step.
    let m = fly_straight(&mut e, &swarm, &[obstacle(160.0, 100.0, -5.0, 0.0)]);
    assert_eq!(
        (m.length, m.near_obstacle_steps, m.uavs_collided),
        (4, 0, 1)
    );

    // An obstacle passing 30 m below the lane without touching: it is closer than 40 m at the
    // start of every step from x distance sqrt(40^2 - 30^2) = 26.46 m down to the crossing and
    // back out, and no step collides. Closing 10 m per step from 125 m ahead, the starting x
    // gaps are 125, 115, ..., 5, -5, ..., so |gap| < 26.46 at 25, 15, 5, -5, -15, -25: 6 steps.
    let far = [uav(100.0, 100.0, 0.0), uav(100.0, 260.0, 0.0)];
    e.reset(0);
    e.set_state(&far, &[obstacle(225.0, 70.0, -5.0, 0.0)], 0)
        .unwrap();
    for _ in 0..30 {
        assert!(e.step(&[0.0, 0.0]).unwrap().outcome.is_none());
    }
    let m = e.episode_metrics();
    assert_eq!((m.near_obstacle_steps, m.uavs_collided), (6, 0));
}

#[test]
fn both_uavs_of_a_pair_collision_count_and_feed_the_report() {
    // Two UAVs 10 m apart fly at each other and meet at (105, 100): both are in the collision.
    let mut e = env("2u1o");
    let pair = [uav(100.0, 100.0, 0.0), uav(110.0, 100.0, 180.0)];
    let crash = fly_straight(&mut e, &pair, &[obstacle(290.0, 290.0, 0.0, 0.0)]);
    assert_eq!(crash.outcome, Some(Outcome::Collision));
    assert_eq!((crash.length, crash.uavs_collided), (1, 2));
    assert_eq!(crash.near_obstacle_steps, 0);
    // With the obstacle crash above (1 near step, 1 UAV) and a clean episode of 6 near steps
    // (the counts of the pass 30 m below the lane), the authors' rate is 2 failures /
    // (1 + 0 + 6 + 1) = 0.25 against 2 / 3 per episode, and 3 of 6 UAVs were in a collision.
    let swarm = [uav(100.0, 100.0, 0.0), uav(100.0, 200.0, 0.0)];
    let obstacle_crash = fly_straight(&mut e, &swarm, &[obstacle(165.0, 100.0, -5.0, 0.0)]);
    let clean = EpisodeMetrics {
        near_obstacle_steps: 6,
        uavs_collided: 0,
        outcome: Some(Outcome::Cleared),
        ..obstacle_crash
    };
    let r = EvalReport::from_episodes(
        "2u1o",
        "straight",
        false,
        2,
        &[obstacle_crash, crash, clean],
        0.0,
        0,
    );
    assert!((r.failure_rate - 2.0 / 3.0).abs() < 1e-12);
    assert_eq!(r.authors_failure_rate, Some(0.25));
    assert_eq!(r.authors_near_obstacle_steps, Some(7));
    assert_eq!(r.per_uav_safety, Some(0.5));
}
