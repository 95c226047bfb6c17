//! The `horizon` reading of EAS (ours): the paper's rule with a look-ahead of H steps
//! (`eas.horizon`, default 3) instead of one, still over the UAV's own local view.
//!
//! - **Predict.** Every sensed neighbour and obstacle keeps its current velocity (the others'
//!   actions are unknown in decentralised execution). The UAV flies the candidate's turn on
//!   the first step and straight on after it (`horizon_turn = "first"`, the default), or the
//!   same turn on every step (`"hold"`, a steady arc).
//! - **Feasible.** A candidate is feasible when at every predicted step 1..=H the UAV is more
//!   than `d_obs` from every obstacle and more than `d_v2v` from every neighbour, that is when
//!   its margin, the smallest of `d_obs_pred - d_obs` and `d_v2v_pred - d_v2v` over the steps,
//!   is above 0.
//! - **Choose.** A feasible proposed action is kept. Otherwise the candidates are a
//!   deterministic grid of [`GRID`] actions over [-1, 1] (steps of 0.1) and then the paper's
//!   `samples` seeded draws from N(a, sigma^2); the feasible one nearest to `a` wins (a tie to
//!   the earlier one), else the one with the largest margin, the proposed action included
//!   (a tie keeps it).

use nalgebra::Vector2;

use super::{EasDecision, EasParams, LocalView, push_draws};
use crate::scenario::HorizonTurn;

/// Actions in the deterministic grid: -1, -0.9, ..., 1.
pub const GRID: usize = 21;

/// The smallest predicted margin over the look-ahead under candidate `c` (module
/// documentation); `f64::INFINITY` when nothing is sensed.
pub fn margin(view: &LocalView, params: &EasParams, c: f32) -> f64 {
    let turn = params.yaw_max * f64::from(c);
    let step = view.speed * params.dt;
    let mut heading = view.heading;
    let mut ego = Vector2::zeros();
    let mut worst = f64::INFINITY;
    for k in 1..=params.horizon {
        if k == 1 || params.horizon_turn == HorizonTurn::Hold {
            heading += turn;
        }
        let (s, co) = heading.sin_cos();
        ego += Vector2::new(co, s) * step;
        let t = k as f64 * params.dt;
        let gap = |rel: Vector2<f64>, vel: Vector2<f64>| (rel + vel * t - ego).norm();
        for o in &view.obstacles {
            worst = worst.min(gap(o.rel, o.vel) - params.d_obs);
        }
        for n in &view.neighbors {
            worst = worst.min(gap(n.rel, n.vel) - params.d_v2v);
        }
    }
    worst
}

/// Whether `c` keeps every predicted step outside both safeguards.
pub fn is_feasible(view: &LocalView, params: &EasParams, c: f32) -> bool {
    margin(view, params, c) > 0.0
}

/// Runs the `horizon` reading on the proposed action `a` (module documentation); the draws
/// come from `seed`.
pub fn decide(view: &LocalView, a: f32, params: &EasParams, seed: u64) -> EasDecision {
    let own = margin(view, params, a);
    if own > 0.0 {
        return EasDecision {
            action: a,
            changed: false,
            feasible: true,
        };
    }
    let mut candidates: Vec<f32> = (0..GRID)
        .map(|j| (-1.0 + 2.0 * j as f64 / (GRID - 1) as f64) as f32)
        .collect();
    push_draws(&mut candidates, a, params, seed);
    let scored: Vec<(f32, f64)> = candidates
        .iter()
        .map(|&c| (c, margin(view, params, c)))
        .collect();
    let nearest_feasible = scored
        .iter()
        .filter(|s| s.1 > 0.0)
        .min_by(|x, y| (x.0 - a).abs().total_cmp(&(y.0 - a).abs()));
    if let Some(&(c, _)) = nearest_feasible {
        return EasDecision {
            action: c,
            changed: c != a,
            feasible: true,
        };
    }
    let (mut best, mut best_margin) = (a, own);
    for &(c, m) in &scored {
        if m > best_margin {
            (best, best_margin) = (c, m);
        }
    }
    EasDecision {
        action: best,
        changed: best != a,
        feasible: false,
    }
}
