//! The three readings on hand-built encounters (a head-on obstacle, an obstacle from the side,
//! two UAVs converging), against values computed by hand in the comments. The ego UAV always
//! flies +x at 5 m/s, dt = 1 s, yaw_max = 45 deg, d_obs = 20 m, d_v2v = 5 m.

use nalgebra::Vector2;

use super::{EasDecision, EasParams, Entity, LocalView, authors, eas, horizon, is_feasible};
use crate::scenario::{EasReading, HorizonTurn, Scenario};

fn params(reading: EasReading) -> EasParams {
    let mut sc = Scenario::default();
    sc.eas.reading = reading;
    EasParams::from_scenario(&sc)
}

fn entity(x: f64, y: f64, vx: f64, vy: f64) -> Entity {
    Entity {
        rel: Vector2::new(x, y),
        vel: Vector2::new(vx, vy),
    }
}

fn view(obstacles: Vec<Entity>, neighbors: Vec<Entity>) -> LocalView {
    LocalView {
        heading: 0.0,
        speed: 5.0,
        neighbors,
        obstacles,
    }
}

fn close(x: f64, want: f64, tol: f64) -> bool {
    (x - want).abs() < tol
}

/// The decision that keeps `a`.
fn keep(a: f32) -> EasDecision {
    EasDecision {
        action: a,
        changed: false,
        feasible: true,
    }
}

/// Head-on obstacle 45 m ahead closing at 5 m/s.
#[test]
fn head_on_obstacle() {
    let v = view(vec![entity(45.0, 0.0, -5.0, 0.0)], vec![]);
    // paper: after one step the ego is at (5, 0), the obstacle at (40, 0): 35 m > 20, kept.
    assert_eq!(eas(&v, 0.0, &params(EasReading::Paper), 1), keep(0.0));
    // authors: the obstacle is 45 m away now, beyond the 30 m threshold: no emergency.
    assert_eq!(eas(&v, 0.0, &params(EasReading::Authors), 1), keep(0.0));
    // horizon (H = 3, first turn then straight). Straight: step k puts the ego at (5k, 0) and
    // the obstacle at (45 - 5k, 0): 35, 25, 15 m; 15 <= 20, so the margin is -5.
    let p = params(EasReading::Horizon);
    assert!(close(horizon::margin(&v, &p, 0.0), -5.0, 1e-9));
    // Turning by theta once: d_3^2 = (30 - 15 cos)^2 + (15 sin)^2 = 1125 - 900 cos theta,
    // d_2^2 = 1325 - 700 cos theta (always > 400); feasible iff cos theta < 0.80556, i.e.
    // |theta| > 36.34 deg, |c| > 0.8075. c = 1: d_3 = sqrt(488.60) = 22.104, margin 2.104.
    assert!(close(horizon::margin(&v, &p, 1.0), 22.104 - 20.0, 1e-3));
    // With a = 0.2 the grid's 0.9 is feasible (distance 0.7), so the choice lies in
    // (0.8075, 0.9]: nothing negative is as near to 0.2.
    let d = eas(&v, 0.2, &p, 7);
    assert!(d.changed && d.feasible, "{d:?}");
    assert!(d.action > 0.8075 && d.action <= 0.9 + 1e-6, "{d:?}");
}

/// Held turns: the same encounter with `horizon_turn = "hold"`.
#[test]
fn head_on_obstacle_with_a_held_turn() {
    let v = view(vec![entity(45.0, 0.0, -5.0, 0.0)], vec![]);
    let mut p = params(EasReading::Horizon);
    p.horizon_turn = HorizonTurn::Hold;
    // c = 1 turns 45 deg every step: headings 45, 90, 135 deg; the ego at (3.536, 3.536),
    // (3.536, 8.536), (0, 12.071); the obstacle at (40, 0), (35, 0), (30, 0): distances
    // 36.64, 32.60, 32.34 m; margin 12.34.
    assert!(close(horizon::margin(&v, &p, 1.0), 12.34, 1e-2));
    // Straight is the same in both modes: -5.
    assert!(close(horizon::margin(&v, &p, 0.0), -5.0, 1e-9));
}

/// The authors' reading inside its threshold: obstacles 24 m and 21 m ahead.
#[test]
fn authors_head_on_inside_the_threshold() {
    let p = params(EasReading::Authors);
    // 24 m: after one step on heading theta, d^2 = (24 - 5 cos)^2 + (5 sin)^2 = 601 - 240 cos,
    // clear (> 400) iff cos theta < 0.8375, |theta| > 33.1 deg: the nearest grid heading to
    // a = 0.1 (4.5 deg) is +40 deg, action 40/45 = 0.8889, clearance sqrt(417.15) = 20.42.
    let v = view(vec![entity(24.0, 0.0, -5.0, 0.0)], vec![]);
    let d = eas(&v, 0.1, &p, 1);
    assert!(close(f64::from(d.action), 40.0 / 45.0, 1e-6), "{d:?}");
    assert!(d.changed && d.feasible);
    assert!(close(
        authors::clearance(&v, &p, &v.obstacles[0], d.action),
        20.424,
        1e-3
    ));
    // 21 m: d^2 = 466 - 210 cos, clear iff |theta| > 71.7 deg: the turn is 80 deg, action
    // 1.778, beyond the policy's +-1 (the emergency range is +-2).
    let v = view(vec![entity(21.0, 0.0, -5.0, 0.0)], vec![]);
    let d = eas(&v, 0.1, &p, 1);
    assert!(close(f64::from(d.action), 80.0 / 45.0, 1e-6), "{d:?}");
    assert_eq!(p.action_limit(), 2.0);
    // 28 m: d^2 = 809 - 280 cos > 400 for every heading, so straight (on the grid) is clear
    // and kept, although the obstacle closes to 18 m in truth: the obstacle's motion is not
    // predicted.
    let v = view(vec![entity(28.0, 0.0, -5.0, 0.0)], vec![]);
    assert_eq!(eas(&v, 0.0, &p, 1), keep(0.0));
}

/// An obstacle 25 m ahead and 30 m to the left, moving -y at 5 m/s (it crosses the lane).
#[test]
fn obstacle_from_the_side() {
    let v = view(vec![entity(25.0, 30.0, 0.0, -5.0)], vec![]);
    // paper: ego (5, 0), obstacle (25, 25): sqrt(400 + 625) = 32.02 > 20: kept.
    assert_eq!(eas(&v, 0.0, &params(EasReading::Paper), 3), keep(0.0));
    // authors: sqrt(25^2 + 30^2) = 39.05 m > 30: no emergency.
    assert_eq!(eas(&v, 0.0, &params(EasReading::Authors), 3), keep(0.0));
    // horizon, straight: ego (5k, 0), obstacle (25, 30 - 5k): 32.02, 25.00, 18.03 m; margin
    // -1.97. c = -1 (heading -45 deg): ego (3.536k, -3.536k): (21.46, 28.54) 35.71, (17.93,
    // 27.07) 32.47, (14.39, 25.61) 29.38 m: margin 9.38. c = +1: step 3 puts the ego at
    // (10.61, 10.61), the obstacle at (25, 15): 15.05 m, infeasible.
    let p = params(EasReading::Horizon);
    assert!(close(horizon::margin(&v, &p, 0.0), 18.028 - 20.0, 1e-3));
    assert!(close(horizon::margin(&v, &p, -1.0), 9.38, 1e-2));
    assert!(!horizon::is_feasible(&v, &p, 1.0));
    let d = eas(&v, 0.0, &p, 3);
    assert!(d.changed && d.feasible && d.action < 0.0, "{d:?}");
    // The authors' reading, the same obstacle 21 m to the left (0, 21): d^2 = 466 - 210 sin,
    // clear iff sin theta < 0.3143 (theta < 18.3 deg); a = 0.5 (22.5 deg) becomes the
    // nearest clear grid heading, 10 deg (action 0.2222); 20 deg (sin 0.342) is not clear.
    let v = view(vec![entity(0.0, 21.0, 0.0, -5.0)], vec![]);
    let d = eas(&v, 0.5, &params(EasReading::Authors), 3);
    assert!(close(f64::from(d.action), 10.0 / 45.0, 1e-6), "{d:?}");
}

/// Two UAVs converging head-on: the neighbour 20 m ahead flies -x at 5 m/s.
#[test]
fn two_uavs_converging() {
    let v = view(vec![], vec![entity(20.0, 0.0, -5.0, 0.0)]);
    // paper: ego (5, 0), neighbour (15, 0): 10 m > 5: kept (next step it is too late for
    // one step: 0 m).
    assert_eq!(eas(&v, 0.0, &params(EasReading::Paper), 5), keep(0.0));
    // authors: neighbours are ignored, whatever their distance.
    assert_eq!(eas(&v, 0.0, &params(EasReading::Authors), 5), keep(0.0));
    let near = view(vec![], vec![entity(6.0, 0.0, -5.0, 0.0)]);
    assert_eq!(eas(&near, 0.0, &params(EasReading::Authors), 5), keep(0.0));
    // horizon: straight meets it at step 2 (10 - 10 = 0 m): margin -5. Turning theta once:
    // d_2^2 = (10 - 10 cos)^2 + (10 sin)^2 = 200 (1 - cos theta) > 25 iff cos < 0.875,
    // |theta| > 28.96 deg, |c| > 0.6436; d_1^2 = d_3^2 = 250 - 150 cos > 25 always.
    let p = params(EasReading::Horizon);
    assert!(close(horizon::margin(&v, &p, 0.0), -5.0, 1e-9));
    // c = 0.7 (31.5 deg): d_2 = sqrt(200 (1 - 0.85264)) = 5.429, margin 0.429.
    assert!(close(horizon::margin(&v, &p, 0.7), 0.429, 1e-3));
    let d = eas(&v, 0.1, &p, 5);
    assert!(d.changed && d.feasible, "{d:?}");
    assert!(d.action > 0.6436 && d.action <= 0.7 + 1e-6, "{d:?}");
}

/// Nothing feasible: the horizon reading flies the largest margin, the authors' reading the
/// largest clearance.
#[test]
fn fallbacks_take_the_safest_candidate() {
    // An obstacle 10 m ahead standing still: every one-step position is within 15 m.
    let v = view(vec![entity(10.0, 0.0, 0.0, 0.0)], vec![]);
    let p = params(EasReading::Horizon);
    let d = eas(&v, 0.0, &p, 11);
    assert!(!d.feasible && d.changed, "{d:?}");
    for c in [-1.0f32, -0.5, 0.0, 0.5, 1.0] {
        assert!(horizon::margin(&v, &p, d.action) >= horizon::margin(&v, &p, c));
    }
    // authors: d^2 = 125 - 100 cos theta, largest at +-90 deg (sqrt 125 = 11.18 m): one of
    // the grid's ends.
    let d = eas(&v, 0.0, &params(EasReading::Authors), 11);
    assert!(!d.feasible && d.action.abs() == 2.0, "{d:?}");
}

/// The paper's reading is untouched by the new settings: the horizon settings do not reach it.
#[test]
fn paper_ignores_the_horizon_settings() {
    let v = view(vec![entity(29.0, 0.0, -5.0, 0.0)], vec![]);
    let a = params(EasReading::Paper);
    let mut b = a;
    b.horizon = 7;
    b.horizon_turn = HorizonTurn::Hold;
    assert_eq!(eas(&v, 0.0, &a, 42), eas(&v, 0.0, &b, 42));
    assert!(!is_feasible(&v, &a, 0.0));
}
