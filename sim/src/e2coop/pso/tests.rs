//! Unit tests of the arc geometry and of the cost against hand-computed values.

use super::*;

#[test]
fn arc_points_lie_on_the_circle() {
    // Heading +y from the origin, curvature 1/10 turning left: the circle of radius 10
    // centred on (-10, 0). A quarter turn (s = 5 pi) ends at (-10, 10).
    let arc = ArcPlan {
        start: Vector2::zeros(),
        omega: std::f64::consts::FRAC_PI_2,
        kappa: 0.1,
        length: 5.0 * std::f64::consts::PI,
    };
    let end = arc.point_at(arc.length);
    assert!((end - Vector2::new(-10.0, 10.0)).norm() < 1e-12, "{end}");
    for s in [0.3, 2.0, 7.0, 11.0] {
        let r = (arc.point_at(s) - Vector2::new(-10.0, 0.0)).norm();
        assert!((r - 10.0).abs() < 1e-12);
    }
    // A straight arc is a segment; the chord heading is the mean of start and end headings.
    let seg = ArcPlan::straight(Vector2::new(1.0, 2.0), 0.0, 5.0);
    assert!((seg.point_at(5.0) - Vector2::new(6.0, 2.0)).norm() < 1e-12);
    assert!((arc.chord_heading(arc.length) - 0.75 * std::f64::consts::PI).abs() < 1e-12);
}

#[test]
fn curvature_energy_of_a_straight_continuation_is_zero() {
    let grid = Grid::new(4, 4, 1.0);
    let p = ArcProblem {
        start: Vector2::new(50.0, 50.0),
        heading: 0.3,
        yaw_bound: 45f64.to_radians(),
        length: 5.0,
        flown: 5.0,
        samples: 100,
        stride: 10,
        energy: &grid,
        lambda_curv: 0.5,
        lambda_ext: 0.5,
        neighbours: &[],
        v2v_distance: 5.0,
        v2v_weight: 1.0,
    };
    let mut pso = Pso::new();
    assert!(pso.cost_of(&p, 0.0, 0.3).abs() < 1e-12);
    // Turning by 45 deg at the junction with 0.5 m spacing: the only non-zero second
    // difference is at the start, |q - 2 s + c1| = 0.5 |(cos 45 - 1, sin 45)| =
    // 0.5 * 2 sin(22.5 deg) = 0.382683; weighted by 0.5.
    let c = pso.cost_of(&p, 0.0, 0.3 + 45f64.to_radians());
    assert!((c - 0.5 * 0.382_683_432_365_089_8).abs() < 1e-9, "{c}");
}
