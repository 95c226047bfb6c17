//! The per-UAV critic against hand-built rows and against the fused trainer for one agent.

use rand::SeedableRng;

use super::*;
use crate::config::{ActorUpdate, CriticScope};
use crate::trainer::{Trainer, random_batch};
use candle_core::Device;
use maca_sim::rng::SeedRng;

const D: usize = 38;

fn terms(collision_penalty: f64) -> AgentTerms {
    AgentTerms {
        collision_penalty,
        arena: [300.0, 300.0],
        sensing_radius: 50.0,
    }
}

fn local_cfg() -> TrainConfig {
    TrainConfig {
        critic_scope: CriticScope::Local,
        actor_hidden: 16,
        critic_hidden: 16,
        batch: 8,
        ..TrainConfig::default()
    }
}

/// An observation row: alive (flag 1) with `cos psi`, the deviation over D_max at 6 and 7,
/// or all zero (removed).
fn row(alive: bool, cos: f32, dev: (f32, f32)) -> Vec<f32> {
    let mut r = vec![0.0; D];
    if alive {
        r[2] = cos;
        r[ALIVE_INDEX] = 1.0;
        r[6] = dev.0;
        r[7] = dev.1;
    }
    r
}

/// Two joint transitions of two UAVs: in the first UAV 0 flies on (cos 0.8, deviation (0.3,
/// 0.4)) and UAV 1 is removed by a collision; in the second UAV 1 was removed already and the
/// episode ends (terminated) with UAV 0 alive.
fn hand_batch() -> Batch {
    let mut obs = Vec::new();
    let mut next = Vec::new();
    for (o, o2) in [
        (row(true, 1.0, (0.0, 0.0)), row(true, 0.8, (0.3, 0.4))),
        (row(true, 1.0, (0.0, 0.0)), row(false, 0.0, (0.0, 0.0))),
        (row(true, 0.8, (0.3, 0.4)), row(true, 0.6, (0.0, 0.5))),
        (row(false, 0.0, (0.0, 0.0)), row(false, 0.0, (0.0, 0.0))),
    ] {
        obs.extend(o);
        next.extend(o2);
    }
    Batch {
        b: 2,
        obs,
        actions: vec![0.5, -0.25, -1.0, 0.75],
        rewards: vec![0.0, 0.0],
        next_obs: next,
        terminated: vec![0.0, 1.0],
        discount: vec![0.99, 0.0],
        slots: Vec::new(),
    }
}

#[test]
fn split_recomputes_each_uavs_reward_and_end() {
    let mut t = LocalTrainer::new(&local_cfg(), 2, D).unwrap();
    t.set_agent_terms(terms(10.0));
    t.split(&hand_batch()).unwrap();
    let r = &t.rows;
    // Three rows: UAV 0 and 1 of the first transition, UAV 0 of the second (UAV 1 removed).
    assert_eq!(r.b, 3);
    // 0.8 - |0.5| - hypot(0.3, 0.4) = -0.2; the removed UAV -10; 0.6 - 1 - 0.5 = -0.9.
    let want = [-0.2f32, -10.0, -0.9];
    for (got, want) in r.rewards.iter().zip(want) {
        assert!((got - want).abs() < 1e-6, "{:?}", r.rewards);
    }
    assert_eq!(r.terminated, vec![0.0, 1.0, 1.0]);
    assert_eq!(r.discount, vec![0.99, 0.0, 0.0]);
    assert_eq!(r.actions, vec![0.5, -0.25, -1.0]);
    assert_eq!(&r.obs[2 * D..3 * D], &hand_batch().obs[2 * D..3 * D]);
    // A batch of the wrong shape is refused, not sliced.
    let mut bad = hand_batch();
    bad.actions.pop();
    assert!(matches!(t.split(&bad), Err(LearnerError::BadBatch(_))));
}

#[test]
fn an_update_is_the_one_agent_update_on_the_split_rows() {
    let cfg = local_cfg();
    let mut rng = SeedRng::seed_from_u64(3);
    let n = 4;
    let mut batch = random_batch(&mut rng, 8, (n, D), 5);
    // Every UAV alive before; every third removed after.
    for (k, chunk) in batch.obs.chunks_exact_mut(D).enumerate() {
        chunk[ALIVE_INDEX] = 1.0;
        let _ = k;
    }
    for (k, chunk) in batch.next_obs.chunks_exact_mut(D).enumerate() {
        if k % 3 == 0 {
            chunk.fill(0.0);
        } else {
            chunk[ALIVE_INDEX] = 1.0;
        }
    }
    let mut local = LocalTrainer::new(&cfg, n, D).unwrap();
    local.set_agent_terms(terms(5.0));
    local.split(&batch).unwrap();
    let rows = local.rows.clone();
    assert_eq!(rows.b, 8 * n);
    let one_agent = TrainConfig {
        critic_scope: CriticScope::Joint,
        ..cfg.clone()
    };
    let mut reference = FusedTrainer::new(&one_agent, 1, D).unwrap();
    for _ in 0..4 {
        let a = local.update(&batch).unwrap();
        let b = reference.update(&rows).unwrap();
        assert_eq!(a, b);
    }
    assert_eq!(local.all_bytes().unwrap(), reference.all_bytes().unwrap());
    assert_eq!(local.updates(), 4);
}

#[test]
fn q_greedy_sums_over_the_alive_uavs() {
    let t = LocalTrainer::new(&local_cfg(), 2, D).unwrap();
    let b = hand_batch();
    // Joint rows: (alive, alive) and (alive, removed).
    let q = t.q_greedy(&b.obs, 2).unwrap();
    let per_uav = t.inner.q_greedy(&b.obs, 4).unwrap();
    assert!((q[0] - (per_uav[0] + per_uav[1])).abs() < 1e-6);
    assert!((q[1] - per_uav[2]).abs() < 1e-6);
    assert!(t.q_greedy(&b.obs[..D], 2).is_err());
}

#[test]
fn the_local_scope_refuses_what_it_does_not_compute() {
    for (cfg, field) in [
        (
            TrainConfig {
                actor_update: ActorUpdate::Pg,
                ..local_cfg()
            },
            "actor_update",
        ),
        (
            TrainConfig {
                n_step: 3,
                ..local_cfg()
            },
            "n_step",
        ),
        (
            TrainConfig {
                experimental: crate::config::Experimental {
                    lap_alpha: 0.4,
                    ..Default::default()
                },
                ..local_cfg()
            },
            "experimental.lap_alpha",
        ),
        (
            TrainConfig {
                backend: Backend::Candle,
                actor_search: 0,
                ..local_cfg()
            },
            "backend",
        ),
    ] {
        let e = Trainer::new(&cfg, 8, D, Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains(field) && e.contains("critic_scope"), "{e}");
    }
    assert!(Trainer::new(&local_cfg(), 8, D, Device::Cpu).is_ok());
    assert_eq!(CriticScope::Auto.resolve(true), CriticScope::Local);
    assert_eq!(CriticScope::Auto.resolve(false), CriticScope::Joint);
    assert_eq!(CriticScope::Joint.resolve(true), CriticScope::Joint);
}

/// A UAV at (x, y) metres in a 300 m arena, alive, with `cos psi` 1.
fn at(x: f32, y: f32) -> Vec<f32> {
    let mut r = row(true, 1.0, (0.0, 0.0));
    r[0] = x / 300.0;
    r[1] = y / 300.0;
    r
}

#[test]
fn each_row_reads_its_nearest_alive_neighbours_within_range() {
    // Four UAVs: 0 at (100, 100); 1 at 30 m, 2 at 20 m (both in range), 3 at 60 m (out of
    // range); in the second transition UAV 2 is removed already.
    let cfg = TrainConfig {
        critic_neighbors: 2,
        ..local_cfg()
    };
    let mut t = LocalTrainer::new(&cfg, 4, D).unwrap();
    t.set_agent_terms(terms(10.0));
    let first = [
        at(100.0, 100.0),
        at(130.0, 100.0),
        at(100.0, 120.0),
        at(160.0, 100.0),
    ];
    let mut second = first.clone();
    second[2] = row(false, 0.0, (0.0, 0.0));
    let (mut obs, mut next) = (Vec::new(), Vec::new());
    for r in first.iter().chain(&second) {
        obs.extend_from_slice(r);
        next.extend_from_slice(r);
    }
    let batch = Batch {
        b: 2,
        obs,
        actions: vec![0.1, 0.2, 0.3, 0.4, 0.1, 0.2, 0.3, 0.4],
        rewards: vec![0.0; 2],
        next_obs: next,
        terminated: vec![0.0; 2],
        discount: vec![0.99; 2],
        slots: Vec::new(),
    };
    t.split(&batch).unwrap();
    let r = &t.rows;
    // Rows: 4 in the first transition, 3 in the second (UAV 2 removed); groups of 3.
    assert_eq!(r.b, 7);
    assert_eq!(r.actions.len(), 7 * 3);
    // UAV 0's group: itself, UAV 2 (20 m), UAV 1 (30 m); UAV 3 is 60 m away.
    assert_eq!(&r.actions[..3], &[0.1, 0.3, 0.2]);
    assert_eq!(&r.obs[D..2 * D], &first[2][..]);
    // UAV 3's group: itself and UAV 1 (30 m); the third place empty (zeros, action 0).
    assert_eq!(&r.actions[9..12], &[0.4, 0.2, 0.0]);
    assert!(r.obs[11 * D..12 * D].iter().all(|&v| v == 0.0));
    // Second transition, UAV 0: UAV 2 is gone, so UAV 1 then nothing.
    assert_eq!(&r.actions[12..15], &[0.1, 0.2, 0.0]);
    // The critic-estimate diagnostic builds the same groups.
    assert_eq!(t.q_greedy(&batch.obs, 2).unwrap().len(), 2);
}
