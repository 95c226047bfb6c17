//! Tests of the planner as a whole: presets, modes, the yaw bound, clearance and determinism.

use super::*;
use crate::env::MacaEnv;
use crate::rollout::{Policy, run_episode};
use crate::testkit::{env, obstacle, uav};

#[test]
fn presets_carry_the_papers_numbers() {
    let full = E2CoopConfig::preset(Preset::Full);
    assert_eq!((full.pso.population, full.pso.iterations), (200, 100));
    assert!((full.pso.c1() - 1.496).abs() < 1e-3 && (full.pso.c2() - 1.496).abs() < 1e-3);
    assert_eq!((full.lambda_curv, full.lambda_ext), (0.5, 0.5));
    assert_eq!((full.arc_samples, full.cost_stride), (100, 10));
    assert_eq!(full.guard_margin, 0.0);
    // w(0) = 1 / (1 + 1.5) = 0.4; w(1) = 1 / (1 + 1.5 * 10^-2.6) = 0.996244.
    assert!((full.pso.inertia(0.0) - 0.4).abs() < 1e-12);
    assert!((full.pso.inertia(1.0) - 0.996_246_3).abs() < 1e-6);
    let light = E2CoopConfig::preset(Preset::Light);
    assert_eq!((light.pso.population, light.pso.iterations), (10, 5));
    assert_eq!(light.guard_margin, 10.0);
    assert!(full.validate().is_ok() && light.validate().is_ok());
    assert_eq!("Light".parse::<Preset>(), Ok(Preset::Light));
    let err = "fast".parse::<Preset>().unwrap_err();
    assert!(err.to_string().contains("'fast'"), "{err}");
    let bad = E2CoopConfig {
        cell: 0.0,
        ..full.clone()
    };
    assert!(bad.validate().unwrap_err().to_string().contains("`cell`"));
}

#[test]
fn comm_power_is_charged_only_in_the_e2coop_scenario() {
    let sc = Scenario::named("2u1o").unwrap();
    let e2 = with_comm_power(&sc);
    assert_eq!(sc.energy.comm_power_w, 0.0);
    assert_eq!(e2.energy.comm_power_w, COMM_POWER_W);
    // Flying straight for the same episode, the E2Coop scenario pays 2 W more per UAV per
    // second: 2 * steps J per UAV.
    let mut straight = crate::rollout::Straight;
    let a = run_episode(
        &mut MacaEnv::new(sc).unwrap(),
        &mut straight,
        4,
        false,
        false,
    )
    .unwrap();
    let b = run_episode(
        &mut MacaEnv::new(e2).unwrap(),
        &mut straight,
        4,
        false,
        false,
    )
    .unwrap();
    assert_eq!(a.metrics.length, b.metrics.length);
    let extra_kj = b.metrics.energy_kj - a.metrics.energy_kj;
    assert!((extra_kj - 2.0 * f64::from(a.metrics.length) / 1000.0).abs() < 1e-9);
}

#[test]
fn far_from_obstacles_every_uav_follows_its_path() {
    let mut e = env("3u1o");
    e.reset(0);
    let mut p = E2Coop::new(E2CoopConfig::preset(Preset::Full));
    p.begin_episode(0);
    let mut actions = [9.0f32; 3];
    p.act(&e, &mut actions);
    assert_eq!(actions, [0.0; 3]);
    assert!(p.modes().iter().all(|&m| m == Mode::Follow));
}

/// One UAV at (100, 150) heading +x; one obstacle `gap` metres ahead flying -x at 5 m/s.
fn head_on(gap: f64) -> MacaEnv {
    let mut e = env("1u1o");
    e.set_state(
        &[uav(100.0, 150.0, 0.0)],
        &[obstacle(100.0 + gap, 150.0, -5.0, 0.0)],
        10,
    )
    .unwrap();
    e
}

#[test]
fn planned_arc_turns_away_from_a_head_on_obstacle_and_clears_it() {
    let e = head_on(40.0);
    let theta = 45f64.to_radians();
    for preset in [Preset::Full, Preset::Light] {
        let mut p = E2Coop::new(E2CoopConfig::preset(preset));
        p.begin_episode(1);
        let mut a = [0.0f32];
        p.act(&e, &mut a);
        assert_eq!(p.modes()[0], Mode::Avoid, "{preset}");
        let plan = p.plans()[0];
        // Inside the bounds: |omega - psi| <= 45 deg, |kappa dS| <= 45 deg, and the action
        // (the chord flown this step) within [-1, 1].
        assert!(plan.omega.abs() <= theta + 1e-12, "{preset}: {plan:?}");
        assert!(
            (plan.kappa * plan.length).abs() <= theta + 1e-12,
            "{preset}: {plan:?}"
        );
        assert!(a[0].abs() <= 1.0, "{preset}: {a:?}");
        // Along the whole arc the UAV stays clear of where the obstacle will be at the same
        // time (both fly 5 m/s, so arc length s is reached after s / 5 s).
        let ob = e.obstacles()[0];
        let min_d = (0..=100)
            .map(|m| {
                let s = plan.length * f64::from(m) / 100.0;
                (plan.point_at(s) - (ob.pos + ob.vel * (s / 5.0))).norm()
            })
            .fold(f64::INFINITY, f64::min);
        assert!(min_d > 20.0, "{preset}: {min_d}");
        if preset == Preset::Full {
            // The contour through the UAV is a circle around the obstacle, perpendicular to
            // the line of sight: the best arc within the bound turns as far as allowed.
            assert!(a[0].abs() > 0.9, "{a:?}");
            let r = p.pso_results()[0].unwrap();
            assert!(r.e_ext > 1.0 && r.cost < 0.0, "{r:?}");
        }
    }
}

#[test]
fn closed_loop_head_on_encounter_is_survived_within_the_yaw_bound() {
    // Head-on from 50 m (detection at the sensing radius), flown to the end with the full
    // preset: no collision, every action in [-1, 1], every plan within the bounds, and after
    // passing the UAV returns towards its path.
    let mut e = env("1u1o");
    e.set_state(
        &[uav(100.0, 150.0, 0.0)],
        &[obstacle(150.0, 150.0, -5.0, 0.0)],
        10,
    )
    .unwrap();
    let mut p = E2Coop::new(E2CoopConfig::preset(Preset::Full));
    p.begin_episode(5);
    let theta = 45f64.to_radians();
    let mut a = [0.0f32];
    let mut min_d = f64::INFINITY;
    let mut modes = Vec::new();
    for _ in 0..40 {
        p.act(&e, &mut a);
        assert!(a[0].is_finite() && a[0].abs() <= 1.0, "{a:?}");
        let plan = p.plans()[0];
        let psi = e.uavs()[0].heading;
        assert!(wrap_angle(plan.omega - psi).abs() <= theta + 1e-9);
        assert!((plan.kappa * plan.length).abs() <= theta + 1e-9);
        modes.push(p.modes()[0]);
        let step = e.step(&a).unwrap();
        let (collided, done) = (!step.collisions.is_empty(), step.done());
        assert!(!collided, "collided at t = {}", e.t());
        min_d = min_d.min((e.uavs()[0].pos - e.obstacles()[0].pos).norm());
        if done {
            break;
        }
    }
    assert!(min_d > 20.0, "{min_d}");
    assert!(
        modes.contains(&Mode::Avoid) && modes.last() == Some(&Mode::Return),
        "{modes:?}"
    );
    // Back towards y0 = 150 after the encounter: the lateral offset shrinks.
    let dy = (e.uavs()[0].pos.y - 150.0).abs();
    assert!(dy < 20.0, "{dy}");
}

#[test]
fn same_seed_same_episode() {
    let sc = with_comm_power(&Scenario::named("3u1o").unwrap());
    let mut e = MacaEnv::new(sc).unwrap();
    let run = |e: &mut MacaEnv, seed| {
        let mut p = E2Coop::new(E2CoopConfig::preset(Preset::Light));
        run_episode(e, &mut p, seed, false, true).unwrap()
    };
    let a = run(&mut e, 3);
    let b = run(&mut e, 3);
    assert_eq!(a.metrics, b.metrics);
    let (ta, tb) = (a.trace.unwrap(), b.trace.unwrap());
    assert_eq!(ta.steps, tb.steps);
    // One planner over two episodes gives the same as fresh planners.
    let mut p = E2Coop::new(E2CoopConfig::preset(Preset::Light));
    let _ = run_episode(&mut e, &mut p, 8, false, false).unwrap();
    let c = run_episode(&mut e, &mut p, 3, false, false).unwrap();
    assert_eq!(c.metrics, a.metrics);
    // Some UAV avoided in this episode, so the PSO (and its seed) mattered.
    assert!(
        ta.steps
            .iter()
            .any(|s| s.uavs.iter().any(|u| u.action != 0.0))
    );
}

/// An E2Coop trace holds the arcs of the avoiding UAVs (17 points over 40 m from the arc's start),
/// a trace of a policy that plans nothing holds none, and its JSON does not name them.
#[test]
fn traces_record_the_planned_arcs() {
    let sc = with_comm_power(&Scenario::named("3u1o").unwrap());
    let mut e = MacaEnv::new(sc).unwrap();
    let mut p = E2Coop::new(E2CoopConfig::preset(Preset::Light));
    let trace = run_episode(&mut e, &mut p, 3, false, true)
        .unwrap()
        .trace
        .unwrap();
    let arcs: Vec<&Vec<[f64; 2]>> = trace
        .steps
        .iter()
        .flat_map(|s| s.planned_arcs.iter())
        .filter(|a| !a.is_empty())
        .collect();
    assert!(!arcs.is_empty());
    assert!(
        arcs.iter()
            .all(|a| a.len() == 17 && a.iter().flatten().all(|v| v.is_finite()))
    );
    for s in &trace.steps[1..] {
        assert!(s.planned_arcs.is_empty() || s.planned_arcs.len() == 3);
    }
    let mut straight = crate::rollout::Straight;
    let plain = run_episode(&mut e, &mut straight, 3, false, true)
        .unwrap()
        .trace
        .unwrap();
    assert!(plain.steps.iter().all(|s| s.planned_arcs.is_empty()));
    let json = serde_json::to_string(&plain).unwrap();
    assert!(!json.contains("planned_arcs"));
    let back: crate::Trace = serde_json::from_str(&json).unwrap();
    assert_eq!(back, plain);
}

#[test]
fn pso_draws_depend_on_the_seed() {
    let e = head_on(40.0);
    let act = |seed| {
        let mut p = E2Coop::new(E2CoopConfig::preset(Preset::Full));
        p.begin_episode(seed);
        let mut a = [0.0f32];
        p.act(&e, &mut a);
        (a[0], p.plans()[0])
    };
    assert_eq!(act(11), act(11));
    assert!((0..5).any(|s| act(s) != act(11)));
}
