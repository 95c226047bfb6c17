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

/// The authors' reading inside its threshold: clear means more than 30 m away after one step
/// from the obstacle held where it is.
#[test]
fn authors_head_on_inside_the_threshold() {
    let p = params(EasReading::Authors);
    // 30 m ahead: d^2 = (30 - 5 cos)^2 + (5 sin)^2 = 925 - 300 cos theta > 900 iff cos < 1/12,
    // |theta| > 85.2 deg: only +-90 deg (clearance sqrt(925) = 30.41); a = 0.1 takes +90,
    // action 2, beyond the policy's +-1.
    let v = view(vec![entity(30.0, 0.0, -5.0, 0.0)], vec![]);
    let d = eas(&v, 0.1, &p, 1);
    assert_eq!(
        (d.action, d.changed, d.feasible),
        (2.0, true, true),
        "{d:?}"
    );
    assert!(close(
        authors::clearance(&v, &p, &v.obstacles[0], 2.0),
        30.414,
        1e-3
    ));
    assert_eq!(p.action_limit(), 2.0);
    // 20 m ahead, 22 m to the left (29.73 m): d^2 = 909 - 200 cos - 220 sin > 900 iff
    // 200 cos + 220 sin < 9: -50 deg gives 128.56 - 168.53 < 9 (clearance sqrt(948.97) =
    // 30.805), -40 deg gives 153.21 - 141.41 = 11.8: the turn is 50 deg right, action -1.111.
    let v = view(vec![entity(20.0, 22.0, -5.0, 0.0)], vec![]);
    let d = eas(&v, 0.0, &p, 1);
    assert!(
        close(f64::from(d.action), -50.0 / 45.0, 1e-6) && d.feasible,
        "{d:?}"
    );
    assert!(close(
        authors::clearance(&v, &p, &v.obstacles[0], d.action),
        30.805,
        1e-3
    ));
    // 24 m ahead: d^2 = 601 - 240 cos is at most 601 (24.5 m) < 900: nothing is clear, the
    // largest clearance is at +-90 deg and a = 0.1 is nearer to +90.
    let v = view(vec![entity(24.0, 0.0, -5.0, 0.0)], vec![]);
    let d = eas(&v, 0.1, &p, 1);
    assert_eq!((d.action, d.feasible), (2.0, false), "{d:?}");
    // 31 m: outside the threshold, no emergency.
    let v = view(vec![entity(31.0, 0.0, -5.0, 0.0)], vec![]);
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
    // The authors' reading, an obstacle 28 m to the left (0, 28): d^2 = 25 cos^2 + (28 -
    // 5 sin)^2 = 809 - 280 sin theta > 900 iff sin theta < -0.325 (theta < -18.97 deg); a =
    // 0.5 (22.5 deg) becomes the nearest clear grid heading, -20 deg (action -0.4444,
    // clearance sqrt(809 + 280 * 0.34202) = 30.079).
    let v = view(vec![entity(0.0, 28.0, 0.0, -5.0)], vec![]);
    let p = params(EasReading::Authors);
    let d = eas(&v, 0.5, &p, 3);
    assert!(
        close(f64::from(d.action), -20.0 / 45.0, 1e-6) && d.feasible,
        "{d:?}"
    );
    assert!(close(
        authors::clearance(&v, &p, &v.obstacles[0], d.action),
        30.079,
        1e-3
    ));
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
    // authors: d^2 = 125 - 100 cos theta, largest at +-90 deg (sqrt 125 = 11.18 m), both as
    // near to a = 0: the lower heading, -90 deg.
    let d = eas(&v, 0.0, &params(EasReading::Authors), 11);
    assert_eq!((d.action, d.feasible), (-2.0, false), "{d:?}");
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
