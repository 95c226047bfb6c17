//! The oracle: a full-information centralised planner that says what failure rate a scene
//! allows (issue 33).
//!
//! It knows what no policy is shown: every obstacle's whole future (they fly at constant
//! velocity from the state [`MacaEnv::obstacles`] gives), every UAV's exact position and
//! heading, the swarm's dynamics and when the episode will end. It plans the whole episode at
//! once by **prioritized planning**: the UAVs take turns in a priority order (those whose
//! straight flight would collide first, earliest conflict first, then the others), and each
//! searches its own whole action sequence (a beam search over a discretised action set,
//! `search.rs`) against the obstacles and the tracks of the UAVs planned before it, with a
//! safety margin. It minimises collisions first, then maximises the reward terms of Eq. 1
//! (`cos psi - |a| - deviation / D_max`); a UAV whose straight flight is clear of everything
//! planned before it flies straight, which no plan beats. A UAV that finds no collision-free
//! plan is moved to the front of the order and everything is planned again, a bounded number
//! of times; the best attempt (fewest predicted collisions, then the highest reward) is kept.
//!
//! The plan is then flown in the real [`MacaEnv`] through `env.step`: [`Oracle`] is a
//! [`Policy`] that plans on its first decision of an episode and replays the plan, so the
//! simulator alone judges the episode and the ordinary evaluator writes the report. It plans
//! again whenever the state leaves the plan (EAS replaced an action, a UAV was removed). The
//! plan is a pure function of the state: the same (scenario, seed) gives the same plan.
//!
//! Its failure rate is a floor of what is achievable, not a proof of optimality: prioritized
//! planning is incomplete (a plan may exist that no priority order finds), and the actions
//! are discretised.

use std::time::Instant;

use thiserror::Error;

use crate::env::MacaEnv;
use crate::rollout::Policy;

mod model;
mod search;

use model::{Index, Track, World};
use search::{Found, Margins, Others, Role, SearchParams};

/// The oracle's settings; [`Default`] is what `maca oracle` uses.
#[derive(Debug, Clone, PartialEq)]
pub struct OracleConfig {
    /// The actions searched at each step, each in [-1, 1].
    pub actions: Vec<f32>,
    /// The most nodes the beam keeps per step.
    pub beam_width: usize,
    /// Width of the beam's lateral cells, metres.
    pub lateral_bin_m: f64,
    /// Plans that stray farther than this from their lane are not considered, metres.
    pub max_lateral_m: f64,
    /// Margin added to d_obs in the planner's collision test, metres.
    pub obstacle_margin_m: f64,
    /// Margin added to d_v2v in the planner's collision test, metres.
    pub uav_margin_m: f64,
    /// Reward a UAV gives up per step of contact with a UAV not planned yet (which is assumed
    /// to fly straight), so that it does not push into the others' lanes when it need not.
    pub soft_penalty: f64,
    /// How many times a UAV without a collision-free plan is moved to the front of the order
    /// and everything is planned again.
    pub max_reorders: usize,
}

impl Default for OracleConfig {
    fn default() -> Self {
        Self {
            actions: vec![-1.0, -0.5, 0.0, 0.5, 1.0],
            beam_width: 3000,
            lateral_bin_m: 3.0,
            max_lateral_m: 150.0,
            obstacle_margin_m: 0.5,
            uav_margin_m: 0.5,
            soft_penalty: 5.0,
            max_reorders: 4,
        }
    }
}

/// An oracle setting that no plan can be made with.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("invalid oracle setting `{field}`: {reason}")]
pub struct OracleConfigError {
    /// The field.
    pub field: &'static str,
    /// What is wrong.
    pub reason: String,
}

impl OracleConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), OracleConfigError> {
        let bad = |field, reason: String| Err(OracleConfigError { field, reason });
        if self.actions.is_empty() || self.actions.len() > usize::from(u8::MAX) {
            return bad(
                "actions",
                format!("{} actions, need 1..=255", self.actions.len()),
            );
        }
        if let Some(a) = self
            .actions
            .iter()
            .find(|a| !(a.is_finite() && a.abs() <= 1.0))
        {
            return bad("actions", format!("{a} is not in [-1, 1]"));
        }
        if self.beam_width == 0 {
            return bad("beam_width", "must be at least 1".to_owned());
        }
        let positive = [
            ("lateral_bin_m", self.lateral_bin_m),
            ("max_lateral_m", self.max_lateral_m),
        ];
        let non_negative = [
            ("obstacle_margin_m", self.obstacle_margin_m),
            ("uav_margin_m", self.uav_margin_m),
            ("soft_penalty", self.soft_penalty),
        ];
        for (field, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(field, format!("{v} must be finite and > 0"));
            }
        }
        for (field, v) in non_negative {
            if !(v.is_finite() && v >= 0.0) {
                return bad(field, format!("{v} must be finite and >= 0"));
            }
        }
        Ok(())
    }

    fn search_params(&self, world: &World) -> SearchParams {
        // Headings move in multiples of the smallest turn the action set makes.
        let step = self
            .actions
            .iter()
            .map(|a| f64::from(a.abs()))
            .filter(|&a| a > 1e-6)
            .fold(1.0, f64::min);
        SearchParams {
            actions: self.actions.clone(),
            beam_width: self.beam_width,
            lateral_bin: self.lateral_bin_m,
            heading_bin: (step * world.yaw_max()).max(1e-3),
            max_lateral: self.max_lateral_m,
            soft_penalty: self.soft_penalty,
        }
    }
}

/// A plan for the rest of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct OraclePlan {
    /// The step it starts at.
    pub t0: u32,
    /// The joint action of each step from `t0` until the episode ends: `actions[s][i]`.
    pub actions: Vec<Vec<f32>>,
    /// Each UAV's planned positions `[x, y]` from step `t0` on (empty for a removed UAV).
    pub paths: Vec<Vec<[f64; 2]>>,
    /// The UAVs for which no collision-free plan was found: the planner predicts that they
    /// collide. The simulator, flying the plan, is the judge.
    pub predicted_collisions: Vec<usize>,
    /// UAVs that needed a search (the rest fly straight).
    pub searched: usize,
    /// Times the priority order was changed.
    pub reorders: usize,
    /// Seconds spent planning.
    pub plan_secs: f64,
}

/// One pass of prioritized planning in `order`.
struct Attempt {
    tracks: Vec<Option<Track>>,
    failed: Vec<usize>,
    searched: usize,
    reward: f64,
}

/// The order of the first pass: the UAVs whose straight flight collides (with an obstacle or
/// another UAV flying straight), earliest collision first, then the others by index.
fn initial_order(world: &World, straight: &[Option<Track>]) -> Vec<usize> {
    let n = world.n();
    let roles: Vec<Role> = straight
        .iter()
        .map(|t| {
            if t.is_some() {
                Role::Committed
            } else {
                Role::Absent
            }
        })
        .collect();
    let index = Index::new(straight, world.horizon);
    let others = Others {
        tracks: straight,
        roles: &roles,
        index: &index,
    };
    let zero = Margins {
        obstacle: 0.0,
        uav: 0.0,
    };
    let mut keyed: Vec<(usize, usize)> = (0..n)
        .filter_map(|i| {
            let t = straight[i].as_ref()?;
            let first = search::first_conflict(world, others, i, t, zero).unwrap_or(usize::MAX);
            Some((first, i))
        })
        .collect();
    keyed.sort_unstable();
    keyed.into_iter().map(|(_, i)| i).collect()
}

/// Plans every flying UAV in `order`.
fn plan_in_order(world: &World, p: &SearchParams, cfg: &OracleConfig, order: &[usize]) -> Attempt {
    let n = world.n();
    let mut tracks: Vec<Option<Track>> = (0..n)
        .map(|i| world.alive[i].then(|| world.fly(i, &[])))
        .collect();
    let mut roles: Vec<Role> = (0..n)
        .map(|i| {
            if world.alive[i] {
                Role::Pending
            } else {
                Role::Absent
            }
        })
        .collect();
    let mut index = Index::new(&tracks, world.horizon);
    let margins = Margins {
        obstacle: cfg.obstacle_margin_m,
        uav: cfg.uav_margin_m,
    };
    let (mut failed, mut searched) = (Vec::new(), 0);
    for &i in order {
        let Some(straight) = tracks[i].as_ref() else {
            continue;
        };
        let others = Others {
            tracks: &tracks,
            roles: &roles,
            index: &index,
        };
        if search::first_conflict(world, others, i, straight, margins).is_some() {
            searched += 1;
            let mut found = search::beam(world, p, i, others, margins);
            if !found.feasible {
                // The model is exact: without the margin a plan may still exist.
                let exact = Margins {
                    obstacle: 0.0,
                    uav: 0.0,
                };
                let retry = search::beam(world, p, i, others, exact);
                if retry.feasible {
                    found = retry;
                }
            }
            let Found { track, feasible } = found;
            if !feasible {
                failed.push(i);
            }
            index.replace(i, &track);
            tracks[i] = Some(track);
        }
        roles[i] = Role::Committed;
    }
    let reward = tracks.iter().flatten().map(|t| t.reward).sum();
    Attempt {
        tracks,
        failed,
        searched,
        reward,
    }
}

/// Plans the rest of the episode `env` is in. `config` should be valid
/// ([`OracleConfig::validate`]); an invalid one gives a plan of straight flight.
pub fn plan(env: &MacaEnv, config: &OracleConfig) -> OraclePlan {
    let started = Instant::now();
    let world = World::from_env(env);
    let n = world.n();
    let params = config.search_params(&world);
    let straight: Vec<Option<Track>> = (0..n)
        .map(|i| world.alive[i].then(|| world.fly(i, &[])))
        .collect();
    let mut order = initial_order(&world, &straight);
    let mut fronted = vec![false; n];
    let mut best: Option<Attempt> = None;
    let mut reorders = 0;
    let mut searched = 0;
    let valid = config.validate().is_ok();
    loop {
        let attempt = if valid {
            plan_in_order(&world, &params, config, &order)
        } else {
            Attempt {
                tracks: straight.clone(),
                failed: Vec::new(),
                searched: 0,
                reward: 0.0,
            }
        };
        searched = searched.max(attempt.searched);
        if let Some(&front) = order.first() {
            fronted[front] = true;
        }
        let next = attempt.failed.iter().copied().find(|&f| !fronted[f]);
        let better = best
            .as_ref()
            .is_none_or(|b| (attempt.failed.len(), -attempt.reward) < (b.failed.len(), -b.reward));
        let done = attempt.failed.is_empty() || reorders >= config.max_reorders;
        if better {
            best = Some(attempt);
        }
        match next {
            Some(f) if !done => {
                order.retain(|&i| i != f);
                order.insert(0, f);
                reorders += 1;
            }
            _ => break,
        }
    }
    let best = best.unwrap_or(Attempt {
        tracks: straight,
        failed: Vec::new(),
        searched: 0,
        reward: 0.0,
    });
    let mut failed = best.failed;
    failed.sort_unstable();
    let actions = (0..world.horizon)
        .map(|s| {
            best.tracks
                .iter()
                .map(|t| t.as_ref().map_or(0.0, |t| t.actions[s]))
                .collect()
        })
        .collect();
    let paths = best
        .tracks
        .iter()
        .map(|t| {
            t.as_ref()
                .map_or_else(Vec::new, |t| t.pos.iter().map(|p| [p.x, p.y]).collect())
        })
        .collect();
    OraclePlan {
        t0: world.t0,
        actions,
        paths,
        predicted_collisions: failed,
        searched,
        reorders,
        plan_secs: started.elapsed().as_secs_f64(),
    }
}

/// Counts over the episodes an [`Oracle`] has flown.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OracleStats {
    /// Plans made (one per episode, more when the state left a plan).
    pub plans: u64,
    /// Plans made because the state left the previous plan.
    pub replans: u64,
    /// UAVs the plans predicted to collide, summed over plans.
    pub predicted_collisions: u64,
    /// UAVs that needed a search, summed over plans.
    pub searched: u64,
    /// Seconds spent planning.
    pub plan_secs: f64,
}

/// The oracle as a [`Policy`]: plans at the episode's first decision, then replays the plan.
#[derive(Debug, Clone)]
pub struct Oracle {
    config: OracleConfig,
    plan: Option<OraclePlan>,
    /// Step of the plan decided last.
    at: usize,
    stats: OracleStats,
}

impl Oracle {
    /// An oracle with `config` (checked).
    pub fn new(config: OracleConfig) -> Result<Self, OracleConfigError> {
        config.validate()?;
        Ok(Self {
            config,
            plan: None,
            at: 0,
            stats: OracleStats::default(),
        })
    }

    /// The plan being flown, if any.
    pub fn current_plan(&self) -> Option<&OraclePlan> {
        self.plan.as_ref()
    }

    /// Counts over every episode flown so far.
    pub fn stats(&self) -> OracleStats {
        self.stats
    }

    /// Whether `env`'s state is where the plan says it should be: same step range, same UAVs
    /// flying, each at its planned position.
    fn on_plan(plan: &OraclePlan, env: &MacaEnv) -> bool {
        let Some(s) = env.t().checked_sub(plan.t0).map(|s| s as usize) else {
            return false;
        };
        if s >= plan.actions.len() {
            return false;
        }
        env.uavs()
            .iter()
            .zip(&plan.paths)
            .zip(env.alive().iter().copied())
            .all(|((u, path), alive)| match (alive, path.get(s)) {
                (true, Some(p)) => (u.pos.x - p[0]).abs() < 1e-6 && (u.pos.y - p[1]).abs() < 1e-6,
                // A UAV removed since the plan was made: plan again, the others may use
                // the room it leaves.
                (false, Some(_)) | (true, None) => false,
                (false, None) => true,
            })
    }
}

impl Policy for Oracle {
    fn name(&self) -> &str {
        "oracle"
    }

    fn begin_episode(&mut self, _seed: u64) {
        self.plan = None;
    }

    fn act(&mut self, env: &MacaEnv, actions: &mut [f32]) {
        let stale = self.plan.as_ref().is_none_or(|p| !Self::on_plan(p, env));
        if stale {
            if self.plan.is_some() {
                self.stats.replans += 1;
            }
            let p = plan(env, &self.config);
            self.stats.plans += 1;
            self.stats.predicted_collisions += p.predicted_collisions.len() as u64;
            self.stats.searched += p.searched as u64;
            self.stats.plan_secs += p.plan_secs;
            self.plan = Some(p);
        }
        actions.fill(0.0);
        if let Some(p) = &self.plan {
            let s = env.t().saturating_sub(p.t0) as usize;
            self.at = s;
            if let Some(joint) = p.actions.get(s) {
                for (a, &b) in actions.iter_mut().zip(joint) {
                    *a = b;
                }
            }
        }
    }

    /// The next 10 planned positions of every UAV.
    fn planned_arcs(&self) -> Vec<Vec<[f64; 2]>> {
        const SHOWN: usize = 10;
        self.plan.as_ref().map_or_else(Vec::new, |p| {
            p.paths
                .iter()
                .map(|path| path.iter().skip(self.at + 1).take(SHOWN).copied().collect())
                .collect()
        })
    }
}

#[cfg(test)]
mod tests;
