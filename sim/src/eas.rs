//! The emergency avoidance scheme (EAS, paper Eq. 7-8, docs/model.md, Emergency avoidance) as a pure, seeded function
//! over one UAV's local view, in three readings (`[eas] reading`).
//!
//! `paper` (the default, this file): EAS predicts where the UAV will be after one step under
//! its proposed action and where the neighbours and obstacles it senses will be (constant
//! velocity: other UAVs' actions are not known in decentralised execution). A feasible action
//! is kept. An infeasible one is replaced by the feasible candidate nearest to it among
//! `samples` draws from N(a, sigma_exe^2), clipped to [-1, 1] and de-duplicated; when none is
//! feasible the candidate (with -1 and +1 added) with the largest safety margin
//! min(d_obs_pred - d_obs, d_v2v_pred - d_v2v) is taken. The draws come from `seed`, so the
//! same inputs always give the same decision.
//!
//! `authors` ([`authors`]): the authors' prototype as its description reads (a 30 m
//! emergency threshold, +-90 deg over a 19-heading grid, the nearest obstacle only).
//! `horizon` ([`horizon`]): ours, an H-step look-ahead over everything sensed.

use crate::error::SimError;
use crate::rng::FastRng;
use nalgebra::Vector2;
use rand::SeedableRng;

use crate::rng::standard_normal;
use crate::scenario::{EasReading, HorizonTurn, Scenario};

pub mod authors;
pub mod horizon;

/// Another UAV or an obstacle as the ego UAV senses it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Entity {
    /// Position relative to the ego UAV, in metres.
    pub rel: Vector2<f64>,
    /// Velocity in m/s (world frame).
    pub vel: Vector2<f64>,
}

/// What one UAV knows when it decides: its own heading and speed, and the entities inside its
/// sensing disc.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LocalView {
    /// Ego heading in radians.
    pub heading: f64,
    /// Ego speed in m/s.
    pub speed: f64,
    /// Neighbouring UAVs within sensing range.
    pub neighbors: Vec<Entity>,
    /// Obstacles within sensing range (or shared, when detections are shared).
    pub obstacles: Vec<Entity>,
}

/// EAS parameters, taken from a [`Scenario`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EasParams {
    /// Yaw change for |a| = 1, radians.
    pub yaw_max: f64,
    /// Step length in seconds.
    pub dt: f64,
    /// UAV-obstacle safeguard distance.
    pub d_obs: f64,
    /// UAV-UAV safeguard distance.
    pub d_v2v: f64,
    /// Candidates drawn (K_exe).
    pub samples: usize,
    /// Standard deviation of the candidates.
    pub sigma: f64,
    /// Candidates closer than this are duplicates.
    pub dedup_tol: f64,
    /// Which reading runs.
    pub reading: EasReading,
    /// Look-ahead of the `horizon` reading, in steps (at least 1).
    pub horizon: usize,
    /// How the `horizon` reading flies a candidate over its look-ahead.
    pub horizon_turn: HorizonTurn,
}

impl EasParams {
    /// The parameters of `scenario`.
    pub fn from_scenario(scenario: &Scenario) -> Self {
        Self {
            yaw_max: scenario.yaw_max_deg.to_radians(),
            dt: scenario.dt,
            d_obs: scenario.safety.d_obs,
            d_v2v: scenario.safety.d_v2v,
            samples: scenario.eas.samples,
            sigma: scenario.eas.sigma,
            dedup_tol: scenario.eas.dedup_tol,
            reading: scenario.eas.reading,
            horizon: scenario.eas.horizon.max(1) as usize,
            horizon_turn: scenario.eas.horizon_turn,
        }
    }

    /// The largest |action| this reading may execute: 1, except for the `authors` reading,
    /// whose emergency turns reach +-90 deg (2 with the 45 deg yaw limit).
    pub fn action_limit(&self) -> f32 {
        match self.reading {
            EasReading::Authors => (authors::emergency_range(self) as f32).max(1.0),
            EasReading::Paper | EasReading::Horizon => 1.0,
        }
    }
}

/// Checks a joint action that EAS may have produced: the rule of
/// `crate::env::check_actions` (the length, finite values in [-1, 1]; the same errors) with
/// the range `[-limit, limit]` when `limit` is above 1 (the `authors` reading's emergency
/// turns).
pub fn check_executed_actions(actions: &[f32], want: usize, limit: f32) -> Result<(), SimError> {
    if actions.len() != want {
        return Err(SimError::ActionLength {
            got: actions.len(),
            want,
        });
    }
    let limit = limit.max(1.0);
    match actions
        .iter()
        .enumerate()
        .find(|(_, a)| !(a.is_finite() && a.abs() <= limit))
    {
        Some((agent, &value)) if limit <= 1.0 => Err(SimError::InvalidAction { agent, value }),
        Some((agent, &value)) => Err(SimError::ActionOverLimit {
            agent,
            value,
            limit,
        }),
        None => Ok(()),
    }
}

/// The outcome of EAS for one UAV and step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EasDecision {
    /// The action to execute.
    pub action: f32,
    /// Whether EAS replaced the proposed action.
    pub changed: bool,
    /// Whether the executed action is predicted feasible (false only in the fallback).
    pub feasible: bool,
}

/// Adds the paper's `samples` seeded draws from N(a, sigma^2), clipped to [-1, 1], to
/// `candidates`, each unless it is within `dedup_tol` of one already there.
pub(crate) fn push_draws(candidates: &mut Vec<f32>, a: f32, params: &EasParams, seed: u64) {
    let mut rng = FastRng::seed_from_u64(seed);
    for _ in 0..params.samples {
        let c = (f64::from(a) + params.sigma * standard_normal(&mut rng)).clamp(-1.0, 1.0) as f32;
        if !candidates
            .iter()
            .any(|&o| f64::from((o - c).abs()) <= params.dedup_tol)
        {
            candidates.push(c);
        }
    }
}

/// Predicted distances after one step under action `a`: (nearest obstacle, nearest neighbour),
/// each `f64::INFINITY` when nothing of that kind is sensed.
pub fn predicted_clearance(view: &LocalView, params: &EasParams, a: f32) -> (f64, f64) {
    let heading = view.heading + params.yaw_max * f64::from(a);
    let (s, c) = heading.sin_cos();
    let ego_next = Vector2::new(c, s) * (view.speed * params.dt);
    let nearest = |ents: &[Entity]| {
        ents.iter()
            .map(|e| (e.rel + e.vel * params.dt - ego_next).norm())
            .fold(f64::INFINITY, f64::min)
    };
    (nearest(&view.obstacles), nearest(&view.neighbors))
}

/// Eq. 7: `a` is feasible when the predicted distances stay outside both safeguards.
pub fn is_feasible(view: &LocalView, params: &EasParams, a: f32) -> bool {
    let (d_obs, d_v2v) = predicted_clearance(view, params, a);
    d_obs > params.d_obs && d_v2v > params.d_v2v
}

/// Runs EAS, in the reading `params.reading`, on the proposed action `a` (in [-1, 1]) of
/// one UAV.
pub fn eas(view: &LocalView, a: f32, params: &EasParams, seed: u64) -> EasDecision {
    match params.reading {
        EasReading::Paper => paper(view, a, params, seed),
        EasReading::Authors => authors::decide(view, a, params),
        EasReading::Horizon => horizon::decide(view, a, params, seed),
    }
}

/// The `paper` reading (Eq. 7-8): the module documentation's rule.
fn paper(view: &LocalView, a: f32, params: &EasParams, seed: u64) -> EasDecision {
    if is_feasible(view, params, a) {
        return EasDecision {
            action: a,
            changed: false,
            feasible: true,
        };
    }
    let mut candidates: Vec<f32> = Vec::with_capacity(params.samples + 2);
    push_draws(&mut candidates, a, params, seed);
    let nearest_feasible = candidates
        .iter()
        .copied()
        .filter(|&c| is_feasible(view, params, c))
        .min_by(|x, y| (x - a).abs().total_cmp(&(y - a).abs()));
    if let Some(c) = nearest_feasible {
        return EasDecision {
            action: c,
            changed: c != a,
            feasible: true,
        };
    }
    for extreme in [-1.0f32, 1.0] {
        if !candidates
            .iter()
            .any(|&o| f64::from((o - extreme).abs()) <= params.dedup_tol)
        {
            candidates.push(extreme);
        }
    }
    let margin = |c: f32| {
        let (d_obs, d_v2v) = predicted_clearance(view, params, c);
        (d_obs - params.d_obs).min(d_v2v - params.d_v2v)
    };
    let mut best = a;
    let mut best_margin = f64::NEG_INFINITY;
    for &c in &candidates {
        let m = margin(c);
        if m > best_margin {
            best = c;
            best_margin = m;
        }
    }
    EasDecision {
        action: best,
        changed: best != a,
        feasible: false,
    }
}

#[cfg(test)]
mod pin_tests;
#[cfg(test)]
mod reading_tests;
#[cfg(test)]
mod setting_tests;

#[cfg(test)]
mod tests {
    use super::*;

    fn params() -> EasParams {
        EasParams::from_scenario(&Scenario::default())
    }

    fn obstacle(x: f64, y: f64, vx: f64, vy: f64) -> Entity {
        Entity {
            rel: Vector2::new(x, y),
            vel: Vector2::new(vx, vy),
        }
    }

    #[test]
    fn prediction_matches_hand_computed_distances() {
        // Ego flies +x at 5 m/s; obstacle 40 m ahead flying -x at 5 m/s. Straight: ego at
        // (5, 0), obstacle at (35, 0): 30 m.
        let view = LocalView {
            heading: 0.0,
            speed: 5.0,
            obstacles: vec![obstacle(40.0, 0.0, -5.0, 0.0)],
            neighbors: vec![],
        };
        let (d_obs, d_v2v) = predicted_clearance(&view, &params(), 0.0);
        assert!((d_obs - 30.0).abs() < 1e-12, "{d_obs}");
        assert_eq!(d_v2v, f64::INFINITY);
        // Turn +45 deg: ego at (3.5355, 3.5355); distance to (35, 0) = sqrt(31.4645^2 +
        // 3.5355^2) = 31.6625.
        let (d_obs, _) = predicted_clearance(&view, &params(), 1.0);
        assert!((d_obs - 31.6625).abs() < 1e-3, "{d_obs}");
    }

    #[test]
    fn keeps_a_feasible_action() {
        let view = LocalView {
            heading: 0.0,
            speed: 5.0,
            obstacles: vec![obstacle(40.0, 0.0, -5.0, 0.0)],
            neighbors: vec![],
        };
        let d = eas(&view, 0.3, &params(), 1);
        assert_eq!(
            d,
            EasDecision {
                action: 0.3,
                changed: false,
                feasible: true
            }
        );
    }

    #[test]
    fn replaces_an_infeasible_action_with_the_nearest_feasible_candidate() {
        // Obstacle at (29, 0) closing at 5 m/s: straight ahead predicts 29 - 5 - 5 = 19 m
        // (infeasible, <= 20). Turning by a predicts the ego at 5 (cos 45a, sin 45a) and the
        // obstacle at (24, 0); feasible iff |a| is large enough.
        let view = LocalView {
            heading: 0.0,
            speed: 5.0,
            obstacles: vec![obstacle(29.0, 0.0, -5.0, 0.0)],
            neighbors: vec![],
        };
        let p = params();
        assert!(!is_feasible(&view, &p, 0.0));
        let d = eas(&view, 0.0, &p, 42);
        assert!(d.changed && d.feasible, "{d:?}");
        assert!(is_feasible(&view, &p, d.action));
        // It is the nearest feasible one among the seeded candidates: recompute them.
        let mut rng = FastRng::seed_from_u64(42);
        let cands: Vec<f32> = (0..p.samples)
            .map(|_| (p.sigma * standard_normal(&mut rng)).clamp(-1.0, 1.0) as f32)
            .collect();
        let best = cands
            .iter()
            .copied()
            .filter(|&c| is_feasible(&view, &p, c))
            .min_by(|x, y| x.abs().total_cmp(&y.abs()))
            .unwrap();
        assert_eq!(d.action, best);
        // Same seed, same decision; the function is pure.
        assert_eq!(eas(&view, 0.0, &p, 42), d);
    }

    #[test]
    fn falls_back_to_the_largest_margin_when_nothing_is_feasible() {
        // Obstacles all around at 21 m closing in: every candidate is infeasible.
        let mut obstacles = Vec::new();
        for k in 0..16 {
            let ang = (k as f64) * std::f64::consts::TAU / 16.0;
            let (s, c) = ang.sin_cos();
            obstacles.push(obstacle(21.0 * c, 21.0 * s, -5.0 * c, -5.0 * s));
        }
        let view = LocalView {
            heading: 0.0,
            speed: 5.0,
            obstacles,
            neighbors: vec![],
        };
        let p = params();
        let d = eas(&view, 0.0, &p, 3);
        assert!(!d.feasible, "{d:?}");
        // The chosen action's margin is no worse than that of -1, +1 or the proposed action's
        // candidates: check against -1 and +1, which are always in the fallback set.
        let margin = |c: f32| {
            let (o, v) = predicted_clearance(&view, &p, c);
            (o - p.d_obs).min(v - p.d_v2v)
        };
        assert!(margin(d.action) >= margin(-1.0) && margin(d.action) >= margin(1.0));
    }

    #[test]
    fn neighbours_count_with_the_v2v_distance() {
        // A neighbour 9 m ahead, standing still: straight predicts 4 m <= 5 (infeasible).
        let view = LocalView {
            heading: 0.0,
            speed: 5.0,
            obstacles: vec![],
            neighbors: vec![Entity {
                rel: Vector2::new(9.0, 0.0),
                vel: Vector2::zeros(),
            }],
        };
        assert!(!is_feasible(&view, &params(), 0.0));
        assert!(is_feasible(&view, &params(), 1.0));
        let d = eas(&view, 0.0, &params(), 9);
        assert!(d.changed && d.feasible, "{d:?}");
    }
}
