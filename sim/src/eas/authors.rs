//! The `authors` reading of EAS: the authors' prototype as its description reads (issue 34,
//! SPEC B7), written from that description and not from their code.
//!
//! - **Emergency.** Only when the nearest sensed obstacle, at its current position, is within
//!   [`THRESHOLD_M`] (30 m, centre to centre, `<=`). Neighbours are ignored throughout; no
//!   emergency keeps the proposed action.
//! - **Candidates.** During an emergency turns of up to +-[`EMERGENCY_YAW_DEG`] (90 deg) are
//!   allowed, beyond the normal yaw limit: a grid of [`GRID`] = 19 headings from -90 to +90
//!   deg in 10 deg steps, as actions `heading change / yaw_max` (+-2 with the 45 deg limit).
//!   The proposed action is not a candidate: in an emergency the UAV flies a grid heading.
//! - **Choice.** A candidate keeps clear when the UAV, after one step on it, is outside the
//!   emergency threshold of the nearest obstacle held at its current position (a clearance
//!   over 30 m: the turn ends the emergency; the obstacle's motion is not predicted). Among those
//!   that keep clear the one nearest to the proposed action wins; when none does, the one with
//!   the largest clearance (`feasible = false`). A tie among the clear ones goes to the larger
//!   clearance, in the fallback to the one nearer to the proposed action, and then to the
//!   lower heading.
//!
//! "Keeps clear" is the ambiguous part: read as "more than d_obs away" instead, a head-on
//! obstacle inside 30 m almost never looks dangerous one step ahead (it is held still), so
//! EAS rarely acts and flying straight fails about as often as without it (BENCHMARKS.md
//! "EAS readings"); the +-90 deg range only makes sense for a rule that leaves the 30 m zone.

use nalgebra::Vector2;

use super::{EasDecision, EasParams, Entity, LocalView};

/// Emergency threshold: the nearest obstacle within this distance, metres.
pub const THRESHOLD_M: f64 = 30.0;

/// The largest turn in an emergency, degrees.
pub const EMERGENCY_YAW_DEG: f64 = 90.0;

/// Headings in the emergency grid (-90 to +90 deg in 10 deg steps).
pub const GRID: usize = 19;

/// The emergency range in action units: `EMERGENCY_YAW_DEG / yaw_max` (2 for 45 deg).
pub(crate) fn emergency_range(params: &EasParams) -> f64 {
    EMERGENCY_YAW_DEG.to_radians() / params.yaw_max
}

/// Grid candidate `j` in 0..GRID, as an action: evenly from `-range` to `+range`.
pub fn grid_action(params: &EasParams, j: usize) -> f32 {
    let range = emergency_range(params);
    (-range + 2.0 * range * j as f64 / (GRID - 1) as f64) as f32
}

/// Distance from the UAV after one step on action `c` to `obstacle` held where it is now.
pub fn clearance(view: &LocalView, params: &EasParams, obstacle: &Entity, c: f32) -> f64 {
    let heading = view.heading + params.yaw_max * f64::from(c);
    let (s, co) = heading.sin_cos();
    (obstacle.rel - Vector2::new(co, s) * (view.speed * params.dt)).norm()
}

/// The sensed obstacle nearest now, if any, and whether it makes an emergency.
pub fn emergency_obstacle(view: &LocalView) -> Option<&Entity> {
    view.obstacles
        .iter()
        .min_by(|x, y| x.rel.norm().total_cmp(&y.rel.norm()))
        .filter(|o| o.rel.norm() <= THRESHOLD_M)
}

/// Runs the `authors` reading on the proposed action `a` (module documentation).
pub fn decide(view: &LocalView, a: f32, params: &EasParams) -> EasDecision {
    let Some(obstacle) = emergency_obstacle(view) else {
        return EasDecision {
            action: a,
            changed: false,
            feasible: true,
        };
    };
    // (candidate, |c - a|, clearance), in grid order.
    let scored: Vec<(f32, f32, f64)> = (0..GRID)
        .map(|j| {
            let c = grid_action(params, j);
            (c, (c - a).abs(), clearance(view, params, obstacle, c))
        })
        .collect();
    let clear = scored
        .iter()
        .filter(|s| s.2 > THRESHOLD_M)
        .min_by(|x, y| x.1.total_cmp(&y.1).then(y.2.total_cmp(&x.2)));
    let (action, feasible) = match clear {
        Some(s) => (s.0, true),
        None => {
            // min_by keeps the first of equals: the lower heading.
            let safest = scored
                .iter()
                .min_by(|x, y| y.2.total_cmp(&x.2).then(x.1.total_cmp(&y.1)));
            (safest.map_or(a, |s| s.0), false)
        }
    };
    EasDecision {
        action,
        changed: action != a,
        feasible,
    }
}
