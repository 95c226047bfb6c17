//! Tests of the `swarm-N` family and of UAV removal: the lattice, the presets, removal
//! semantics on hand-made states, per-UAV rewards read back from observations, and the grid
//! path against the matrices.

use super::*;
use crate::layout::agent_reward;
use crate::rollout::{Policy, RandomPolicy, Straight, run_episode};
use crate::scenario::{
    Aim, CollisionCheck, Formation, OnCollision, SWARM_COLLISION_PENALTY, grid_shape,
    swarm_obstacle_count,
};
use crate::testkit::{obstacle, uav};
use rand::{Rng, SeedableRng};

/// `name` with collisions removing UAVs and a penalty of 10 per removed UAV.
fn removing(name: &str) -> MacaEnv {
    let mut sc = Scenario::named(name).unwrap();
    sc.on_collision = OnCollision::RemoveUav;
    sc.reward.collision_penalty = 10.0;
    MacaEnv::new(sc).unwrap()
}

#[test]
fn lattice_shape_and_positions_by_hand() {
    for (n, want) in [
        (1, (1, 1)),
        (2, (2, 1)),
        (3, (2, 2)),
        (4, (2, 2)),
        (5, (3, 2)),
        (9, (3, 3)),
        (10, (4, 3)),
        (1024, (32, 32)),
        (1025, (33, 32)),
    ] {
        assert_eq!(grid_shape(n), want, "{n}");
    }
    // swarm-5: 3 columns, 2 rows, 40 m apart; the 80 m x 40 m lattice box has its lower left
    // corner at (50, 150), so its centre is (90, 170). Row 0 (y = 150): x = 50, 90, 130; row 1
    // (y = 190), left-aligned: x = 50, 90.
    let sc = Scenario::named("swarm-5").unwrap();
    assert_eq!(sc.formation, Formation::Grid { spacing: 40.0 });
    assert_eq!(sc.spawn_center, [90.0, 170.0]);
    let want = [
        [50.0, 150.0],
        [90.0, 150.0],
        [130.0, 150.0],
        [50.0, 190.0],
        [90.0, 190.0],
    ];
    assert_eq!(sc.spawn_points(), want);
    let mut e = MacaEnv::new(sc).unwrap();
    e.reset(3);
    for (u, p) in e.uavs().iter().zip(want) {
        assert_eq!((u.pos.x, u.pos.y, u.heading), (p[0], p[1], 0.0));
    }
}

#[test]
fn swarm_presets_parse_scale_and_share_one_layout() {
    let s = Scenario::named("Swarm-16").unwrap();
    assert_eq!(s.name, "swarm-16");
    assert_eq!((s.n_uavs, s.layout().dim), (16, 56));
    assert_eq!(s.on_collision, OnCollision::RemoveUav);
    assert_eq!(s.obstacles.aim, Aim::Intercept);
    assert_eq!(s.reward.collision_penalty, SWARM_COLLISION_PENALTY);
    assert_eq!(s.n_obstacles, swarm_obstacle_count(16));
    let mut prev = Scenario::named("swarm-2").unwrap();
    for n in [8, 64, 1024, 4096] {
        let s = Scenario::named(&format!("swarm-{n}")).unwrap();
        assert_eq!(s.layout(), prev.layout(), "one layout for every N");
        assert!(s.arena_width > prev.arena_width && s.max_steps > prev.max_steps);
        assert!(s.n_obstacles >= prev.n_obstacles && s.obstacles.jitter > prev.obstacles.jitter);
        prev = s;
    }
    // The TOML form round-trips; the paper's scenes do not mention the new fields.
    let s = Scenario::named("swarm-16").unwrap();
    let text = s.to_toml_string();
    assert!(text.contains("on_collision = \"remove_uav\""), "{text}");
    assert_eq!(Scenario::from_toml_str(&text).unwrap(), s);
    let paper = Scenario::named("4u2o").unwrap().to_toml_string();
    assert!(!paper.contains("formation") && !paper.contains("on_collision"));
    for bad in ["swarm-", "swarm-x", "swarm--3", "swarm-8u"] {
        assert!(
            matches!(Scenario::named(bad), Err(ScenarioError::UnknownName { .. })),
            "{bad}"
        );
    }
    for bad in [
        "swarm-0",
        "swarm-1",
        "swarm-4097",
        "swarm-99999999999999999999999",
    ] {
        assert!(
            matches!(Scenario::named(bad), Err(ScenarioError::Invalid { ref field, .. }) if field == "n_uavs"),
            "{bad}"
        );
    }
}

#[test]
fn new_fields_are_validated_and_read_from_toml() {
    let text = "n_uavs = 6\nn_obstacles = 2\non_collision = \"remove_uav\"\n\
                [formation]\nkind = \"grid\"\nspacing = 30.0\n[obstacles]\naim = \"intercept\"\n";
    let s = Scenario::from_toml_str(text).unwrap();
    assert_eq!(s.formation, Formation::Grid { spacing: 30.0 });
    assert_eq!(s.on_collision, OnCollision::RemoveUav);
    assert_eq!(s.obstacles.aim, Aim::Intercept);
    for (bad, field) in [
        (
            "[formation]\nkind = \"grid\"\nspacing = 4.0\n",
            "formation.spacing",
        ),
        (
            "[formation]\nkind = \"grid\"\nspacing = -1.0\n",
            "formation.spacing",
        ),
        (
            "[formation]\nkind = \"grid\"\nspacing = nan\n",
            "formation.spacing",
        ),
        ("on_collision = \"explode\"\n", "on_collision"),
        ("[formation]\nkind = \"hexagon\"\n", "hexagon"),
        ("[formation]\nkind = \"grid\"\n", "spacing"),
    ] {
        let e = Scenario::from_toml_str(bad).unwrap_err().to_string();
        assert!(e.contains(field), "{bad}: {e}");
    }
}

#[test]
fn the_family_is_feasible_at_every_size() {
    for n in [2, 3, 5, 8, 16, 17, 64, 100, 256, 1024] {
        let sc = Scenario::named(&format!("swarm-{n}")).unwrap();
        let r = crate::density::measure(&sc, 40, 0).unwrap();
        assert!(
            r.min_spawn_gap_obstacle > sc.sensing.radius,
            "swarm-{n}: an obstacle spawns {} m from a UAV",
            r.min_spawn_gap_obstacle
        );
        assert!(r.min_spawn_gap_uav.unwrap() > sc.safety.d_v2v, "swarm-{n}");
        // Straight flight meets obstacles, and the episode normally ends before truncation.
        assert!(r.lane_conflict > 0.2, "swarm-{n}: {r:?}");
        assert!(r.mean_steps < f64::from(sc.max_steps), "swarm-{n}: {r:?}");
    }
}

#[test]
fn the_family_matches_4u2o_density_within_20_percent() {
    let base = crate::density::measure(&Scenario::named("4u2o").unwrap(), 4000, 0).unwrap();
    for n in [8, 16, 64] {
        let r = crate::density::measure(&Scenario::named(&format!("swarm-{n}")).unwrap(), 1500, 0)
            .unwrap();
        for (what, got, want) in [
            ("lane", r.lane_conflict, base.lane_conflict),
            ("multi", r.multi_conflict, base.multi_conflict),
        ] {
            assert!(
                (got / want - 1.0).abs() <= 0.2,
                "swarm-{n} {what}: {got} vs 4u2o {want}"
            );
        }
    }
}

#[test]
fn a_collision_removes_the_uav_and_the_episode_goes_on() {
    // UAV 0 at (100, 100) flies into the obstacle (after one step 20 m apart: a collision).
    // UAV 1 at (100, 130) is 30 m from UAV 0 (a neighbour) and 36 m from the obstacle after
    // the step; UAV 2 is far away.
    let mut e = removing("3u1o");
    let uavs = [
        uav(100.0, 100.0, 0.0),
        uav(100.0, 130.0, 0.0),
        uav(200.0, 280.0, 0.0),
    ];
    let obs0 = e
        .set_state(&uavs, &[obstacle(130.0, 100.0, -5.0, 0.0)], 0)
        .unwrap()
        .to_vec();
    let lay = e.layout();
    let dim = lay.dim;
    // Before: UAV 1 senses UAV 0 30 m below it.
    assert_eq!(obs0[dim + lay.neighbor_offset(0)], 1.0);
    let s = e.step(&[0.0, 0.0, 0.0]).unwrap();
    assert_eq!(s.collisions.len(), 1);
    assert_eq!(s.outcome, None);
    assert!(!s.terminated && !s.truncated);
    // -10 for UAV 0, +1 for each UAV on its lane.
    assert!(
        (s.reward - (-10.0 + 1.0 + 1.0)).abs() < 1e-12,
        "{}",
        s.reward
    );
    let next = s.obs.to_vec();
    assert!(
        next[..dim].iter().all(|&v| v == 0.0),
        "removed row is all zeros"
    );
    assert_eq!(next[dim + 4], 1.0, "alive rows keep the alive flag");
    assert!(
        next[dim + lay.neighbor_offset(0)..dim + lay.obstacle_offset(0)]
            .iter()
            .all(|&v| v == 0.0),
        "a removed UAV is nobody's neighbour"
    );
    assert_eq!(e.alive(), &[false, true, true]);
    assert_eq!(
        (e.n_alive(), e.is_alive(0), e.is_alive(9)),
        (2, false, false)
    );
    assert_eq!(e.uav_rewards(), &[-10.0, 1.0, 1.0]);
    for (i, want) in [-10.0f32, 1.0, 1.0].into_iter().enumerate() {
        let row = |o: &[f32]| o[i * dim..(i + 1) * dim].to_vec();
        let got = agent_reward(&row(&obs0), &row(&next), 0.0, 10.0).unwrap();
        assert!((got - want).abs() < 1e-6, "{i}: {got}");
    }
    // EAS leaves a removed UAV alone.
    let (mut a, mut changed) = ([0.7, 0.0, 0.0], [true; 3]);
    e.apply_eas(&mut a, &mut changed);
    assert_eq!((a[0], changed[0]), (0.7, false));
    let mut view = LocalView::default();
    e.local_view_into(0, &mut view);
    assert!(view.neighbors.is_empty() && view.obstacles.is_empty());
    // Its action is still validated, then ignored: it stays where it collided, and the
    // obstacle flies through it without a second collision. It earns nothing.
    assert!(e.step(&[2.0, 0.0, 0.0]).is_err());
    let frozen = e.uavs()[0];
    let energy = e.episode_metrics().energy_kj;
    let s = e.step(&[1.0, 0.0, 0.0]).unwrap();
    assert!((s.reward - 2.0).abs() < 1e-12, "{}", s.reward);
    assert!(s.collisions.is_empty());
    assert_eq!(agent_reward(&next[..dim], &s.obs[..dim], 1.0, 10.0), None);
    assert_eq!(e.uavs()[0], frozen);
    // Two UAVs fly on: the energy per UAV (over all three) grows by two shares only.
    let grew = e.episode_metrics().energy_kj - energy;
    let per_uav = EnergyMeter::new(&e.scenario().energy).power_at_speed_w(
        Vector2::new(5.0, 0.0),
        Vector2::new(5.0, 0.0),
        5.0,
        1.0,
    ) / 1000.0;
    assert!(
        (grew - 2.0 * per_uav / 3.0).abs() < 1e-9,
        "{grew} vs {per_uav}"
    );
    // The obstacle leaves at x < 0: terminated, and the episode failed.
    let end = loop {
        let s = e.step(&[0.0; 3]).unwrap();
        assert!(s.collisions.is_empty());
        if s.done() {
            break (s.terminated, s.truncated, s.outcome);
        }
    };
    assert_eq!(end, (true, false, Some(Outcome::Collision)));
    let m = e.episode_metrics();
    assert!(m.failed());
    assert_eq!(m.uavs_collided, 1);
}

#[test]
fn removing_every_uav_terminates_and_a_uav_pair_goes_together() {
    // Two UAVs 8 m apart head-on: after one step 2 m apart, both removed; nothing is left.
    let mut e = removing("2u1o");
    e.set_state(
        &[uav(100.0, 100.0, 0.0), uav(108.0, 100.0, 180.0)],
        &[obstacle(250.0, 250.0, 0.0, 0.0)],
        0,
    )
    .unwrap();
    let s = e.step(&[0.0, 0.0]).unwrap();
    assert!(matches!(
        s.collisions,
        [Collision::UavUav { a: 0, b: 1, .. }]
    ));
    assert_eq!((s.terminated, s.truncated), (true, false));
    assert_eq!(s.outcome, Some(Outcome::Collision));
    assert!((s.reward + 20.0).abs() < 1e-12);
    assert!(s.obs.iter().all(|&v| v == 0.0));
    assert_eq!(e.episode_metrics().uavs_collided, 2);
}

#[test]
fn a_timeout_after_a_removal_is_truncated_and_failed() {
    let mut sc = Scenario::named("2u1o").unwrap();
    sc.on_collision = OnCollision::RemoveUav;
    sc.max_steps = 3;
    let mut e = MacaEnv::new(sc).unwrap();
    // The obstacle stands still next to UAV 0's path: removed on step 1, then nothing leaves.
    e.set_state(
        &[uav(100.0, 100.0, 0.0), uav(100.0, 200.0, 0.0)],
        &[obstacle(120.0, 100.0, 0.0, 0.0)],
        0,
    )
    .unwrap();
    assert_eq!(e.step(&[0.0, 0.0]).unwrap().outcome, None);
    assert_eq!(e.step(&[0.0, 0.0]).unwrap().outcome, None);
    let s = e.step(&[0.0, 0.0]).unwrap();
    assert_eq!(
        (s.terminated, s.truncated, s.outcome),
        (false, true, Some(Outcome::Collision))
    );
}

/// Every step of whole episodes: the global reward is the sum over UAVs of `agent_reward`
/// read back from the rows before and after, within 1e-4 per UAV.
#[test]
fn agent_rewards_from_observations_sum_to_the_global_reward() {
    let mut rng = rand::rngs::StdRng::seed_from_u64(5);
    for name in ["swarm-8", "swarm-16"] {
        let sc = Scenario::named(name).unwrap();
        let (n, c) = (sc.n_uavs, sc.reward.collision_penalty);
        let mut e = MacaEnv::new(sc).unwrap();
        let dim = e.layout().dim;
        let (mut steps, mut removals) = (0, 0);
        for seed in 0..12u64 {
            let random = seed % 2 == 1;
            let mut before = e.reset(seed).to_vec();
            loop {
                let a: Vec<f32> = (0..n)
                    .map(|_| {
                        if random {
                            rng.random_range(-1.0f32..=1.0)
                        } else {
                            0.0
                        }
                    })
                    .collect();
                let s = e.step(&a).unwrap();
                let total: f64 = (0..n)
                    .filter_map(|i| {
                        agent_reward(&before[i * dim..(i + 1) * dim], s.obs_of(i), a[i], c)
                    })
                    .map(f64::from)
                    .sum();
                assert!(
                    (total - s.reward).abs() <= 1e-4 * n as f64,
                    "{name} seed {seed}: {total} vs {}",
                    s.reward
                );
                removals += s.collisions.len();
                steps += 1;
                before = s.obs.to_vec();
                if s.done() {
                    break;
                }
            }
        }
        assert!(
            steps > 300 && removals > 5,
            "{name}: {steps} steps, {removals}"
        );
    }
}

/// Two copies of an environment, one on the matrices and one on the grid, step through the
/// same seeded episodes: observations, rewards, collisions, EAS decisions and metrics agree
/// bit for bit.
fn grid_and_matrix_agree(sc: &Scenario, seeds: std::ops::Range<u64>, eas: bool) {
    let mut m = MacaEnv::new(sc.clone()).unwrap();
    m.set_proximity(Proximity::Matrix);
    let mut g = MacaEnv::new(sc.clone()).unwrap();
    g.set_proximity(Proximity::Grid);
    let n = sc.n_uavs;
    let mut rng = rand::rngs::StdRng::seed_from_u64(17);
    let (mut steps, mut collisions) = (0, 0);
    for seed in seeds {
        assert_eq!(m.reset(seed), g.reset(seed));
        loop {
            let mut a: Vec<f32> = (0..n).map(|_| rng.random_range(-0.6f32..=0.6)).collect();
            if eas {
                let (mut b, mut cm, mut cg) = (a.clone(), vec![false; n], vec![false; n]);
                m.apply_eas(&mut a, &mut cm);
                g.apply_eas(&mut b, &mut cg);
                assert_eq!((&a, &cm), (&b, &cg), "seed {seed}");
            }
            let sm = m.step(&a).unwrap();
            let (rm, om, cm, tm) = (
                sm.reward,
                sm.obs.to_vec(),
                sm.collisions.to_vec(),
                sm.done(),
            );
            let sg = g.step(&a).unwrap();
            assert_eq!(rm.to_bits(), sg.reward.to_bits(), "seed {seed}");
            assert_eq!(cm, sg.collisions, "seed {seed}");
            if let Some(k) = (0..om.len()).find(|&k| om[k].to_bits() != sg.obs[k].to_bits()) {
                panic!(
                    "seed {seed}: observations differ at row {} column {}: {} vs {}",
                    k / sg.dim,
                    k % sg.dim,
                    om[k],
                    sg.obs[k]
                );
            }
            assert_eq!(tm, sg.done());
            collisions += cm.len();
            steps += 1;
            if tm {
                break;
            }
        }
        assert_eq!(m.episode_metrics(), g.episode_metrics(), "seed {seed}");
    }
    assert!(steps > 100 && collisions > 0, "{steps} steps, {collisions}");
}

#[test]
fn the_grid_gives_the_matrices_results_on_swarm_64() {
    let sc = Scenario::named("swarm-64").unwrap();
    assert_eq!(Proximity::for_scenario(&sc), Proximity::Grid);
    grid_and_matrix_agree(&sc, 0..6, false);
    grid_and_matrix_agree(&sc, 6..8, true);
    // Swept checks and shared detections take the other branches.
    let mut other = sc.clone();
    other.safety.check = CollisionCheck::Swept;
    other.sensing.share_detections = true;
    grid_and_matrix_agree(&other, 0..3, false);
    // The paper's scenes, on the grid, too.
    grid_and_matrix_agree(&Scenario::named("4u2o").unwrap(), 0..20, true);
}

#[test]
fn straight_e2coop_and_random_run_on_large_swarms() {
    use crate::e2coop::{E2Coop, E2CoopConfig, Preset, with_comm_power};
    let sc = Scenario::named("swarm-64").unwrap();
    let mut policies: Vec<Box<dyn Policy>> = vec![
        Box::new(Straight),
        Box::new(RandomPolicy::default()),
        Box::new(E2Coop::new(E2CoopConfig::preset(Preset::Light))),
    ];
    for p in &mut policies {
        let scenario = if p.name().starts_with("e2coop") {
            with_comm_power(&sc)
        } else {
            sc.clone()
        };
        let mut e = MacaEnv::new(scenario).unwrap();
        let run = run_episode(&mut e, p.as_mut(), 1, true, true).unwrap();
        let trace = run.trace.unwrap();
        assert_eq!(trace.steps.len() as u32, run.metrics.length + 1);
        let removed = trace
            .steps
            .last()
            .unwrap()
            .uavs
            .iter()
            .filter(|u| u.removed);
        assert_eq!(
            removed.count() as u32,
            run.metrics.uavs_collided,
            "{}",
            p.name()
        );
    }
    let sc = Scenario::named("swarm-1024").unwrap();
    let mut e = MacaEnv::new(sc).unwrap();
    let run = run_episode(&mut e, &mut Straight, 0, false, false).unwrap();
    let m = run.metrics;
    assert!(m.outcome.is_some() && m.uavs_collided > 0, "{m:?}");
}
