//! The E2Coop planning loop, one control step at a time.
//!
//! Each step:
//! 1. **Detections.** An obstacle becomes known to the whole swarm once any UAV senses it
//!    (within the scenario's sensing radius); E2Coop shares detections by radio.
//! 2. **Modes.** A UAV *avoids* while it is within the start distance of a known obstacle that
//!    it has not passed yet, `(obstacle - p) . (destination - p) >= 0`. Otherwise it flies to
//!    its slot on the pre-planned path (the planned position one step ahead): that is plain
//!    path following before any encounter and the return to formation after one.
//! 3. **Field.** Only when some UAV avoids: the APF on the grid, made of every known obstacle
//!    at the position it will have at the end of the step (intensity times the steps since it
//!    was detected) plus the trail of the swarm's virtual centre (one source per past step).
//! 4. **Arcs.** Avoiding UAVs plan one after another, nearest to an obstacle first. Each takes
//!    the contour of the field through its position, builds its external-energy map and runs
//!    the PSO; the separation penalty uses the plans of the UAVs that have planned already
//!    this step (those that do not avoid plan first) and, for the others, their straight
//!    continuation.
//! 5. **Action.** A UAV turns once and then flies straight for one step, so it takes the
//!    heading of the chord from its position to the point of its planned arc one step of
//!    flight ahead; the yaw change over the scenario's yaw bound is the action, clipped to
//!    [-1, 1].
//!
//! Every random draw comes from (episode seed, step, UAV), so an episode is reproducible.

use crate::rng::FastRng;
use nalgebra::Vector2;
use rand::SeedableRng;

use super::contour::ContourEnergy;
use super::field::{Grid, Source};
use super::pso::{ArcPlan, ArcProblem, Pso, PsoResult};
use super::{E2CoopConfig, wrap_angle};
use crate::env::MacaEnv;
use crate::rng::{derive_seed, purpose};
use crate::rollout::Policy;

/// What a UAV did in the last step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Mode {
    /// Flying its pre-planned path; it has not avoided anything yet.
    Follow,
    /// Planning arcs around an obstacle with the PSO.
    Avoid,
    /// Flying back to its slot after avoiding.
    Return,
}

/// Points on each guard circle where the field's guard level is probed.
const GUARD_PROBES: usize = 16;

/// The E2Coop planner as a [`Policy`]. See the module documentation of
/// [`crate::e2coop`] for the algorithm.
#[derive(Debug, Clone)]
pub struct E2Coop {
    config: E2CoopConfig,
    /// The episode's seed (`None` until an episode is announced or first seen).
    seed: Option<u64>,
    /// Step of the last decision, to notice a new episode that was not announced.
    last_t: Option<u32>,
    /// Per obstacle: the step it was first sensed by the swarm.
    detected_at: Vec<Option<u32>>,
    /// Per UAV, this episode.
    has_avoided: Vec<bool>,
    avoided_last: Vec<bool>,
    kappa_last: Vec<f64>,
    modes: Vec<Mode>,
    plans: Vec<ArcPlan>,
    planned: Vec<bool>,
    order: Vec<(f64, usize)>,
    neighbours: Vec<ArcPlan>,
    /// The virtual centre at steps 0..=t, and how many of them `trail_grid` holds.
    trail: Vec<Vector2<f64>>,
    trail_in_grid: usize,
    trail_grid: Grid,
    field: Grid,
    sources: Vec<Source>,
    contour: Option<ContourEnergy>,
    pso: Pso,
    last_results: Vec<Option<PsoResult>>,
}

impl E2Coop {
    /// A planner with `config` (check it with [`E2CoopConfig::validate`] first; invalid
    /// values are not rejected here).
    pub fn new(config: E2CoopConfig) -> Self {
        Self {
            config,
            seed: None,
            last_t: None,
            detected_at: Vec::new(),
            has_avoided: Vec::new(),
            avoided_last: Vec::new(),
            kappa_last: Vec::new(),
            modes: Vec::new(),
            plans: Vec::new(),
            planned: Vec::new(),
            order: Vec::new(),
            neighbours: Vec::new(),
            trail: Vec::new(),
            trail_in_grid: 0,
            trail_grid: Grid::new(0, 0, 1.0),
            field: Grid::new(0, 0, 1.0),
            sources: Vec::new(),
            contour: None,
            pso: Pso::new(),
            last_results: Vec::new(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &E2CoopConfig {
        &self.config
    }

    /// Each UAV's mode in the last step.
    pub fn modes(&self) -> &[Mode] {
        &self.modes
    }

    /// Each UAV's plan in the last step (a straight segment unless it avoided).
    pub fn plans(&self) -> &[ArcPlan] {
        &self.plans
    }

    /// Each UAV's PSO result in the last step (`None` unless it avoided).
    pub fn pso_results(&self) -> &[Option<PsoResult>] {
        &self.last_results
    }

    /// The APF of the last step in which some UAV avoided.
    pub fn field(&self) -> &Grid {
        &self.field
    }

    fn reset_episode(&mut self, seed: u64) {
        self.seed = Some(seed);
        self.last_t = None;
        self.detected_at.clear();
        self.has_avoided.clear();
        self.avoided_last.clear();
        self.kappa_last.clear();
        self.modes.clear();
        self.trail.clear();
        self.trail_in_grid = 0;
        self.trail_grid.fill(0.0);
    }

    /// Sizes the per-UAV and per-obstacle state and the grids for `env`.
    fn ensure_shapes(&mut self, env: &MacaEnv) {
        let n = env.n_uavs();
        if self.has_avoided.len() != n {
            self.has_avoided = vec![false; n];
            self.avoided_last = vec![false; n];
            self.kappa_last = vec![0.0; n];
            self.modes = vec![Mode::Follow; n];
        }
        self.plans
            .resize(n, ArcPlan::straight(Vector2::zeros(), 0.0, 0.0));
        self.planned.resize(n, false);
        self.last_results.resize(n, None);
        let m = env.obstacles().len();
        if self.detected_at.len() != m {
            self.detected_at = vec![None; m];
        }
        let sc = env.scenario();
        let cell = self.config.cell;
        let w = (sc.arena_width / cell).ceil().max(1.0) as usize;
        let h = (sc.arena_height / cell).ceil().max(1.0) as usize;
        if self.field.width() != w || self.field.height() != h || self.field.cell() != cell {
            self.field = Grid::new(w, h, cell);
            self.trail_grid = Grid::new(w, h, cell);
            self.trail_in_grid = 0;
            self.contour = Some(ContourEnergy::new(&self.field, self.config.smoothing_sigma));
        }
    }

    fn guard(&self, env: &MacaEnv) -> f64 {
        env.scenario().safety.d_obs + self.config.guard_margin
    }

    /// The swarm's virtual centre at step `t`: the formation's planned centroid, led towards
    /// the destination (+x) by `swarm_lead` formation radii.
    fn virtual_centre(env: &MacaEnv, lead: f64, t: u32) -> Vector2<f64> {
        let sc = env.scenario();
        let n = env.n_uavs().max(1) as f64;
        let centroid = env
            .uavs()
            .iter()
            .fold(Vector2::zeros(), |acc, u| acc + u.start)
            / n;
        let radius = env
            .uavs()
            .iter()
            .map(|u| (u.start - centroid).norm())
            .fold(0.0, f64::max);
        centroid + Vector2::new(sc.uav_speed * sc.dt * f64::from(t) + lead * radius, 0.0)
    }

    /// Whether the field has a swarm term: only for two UAVs or more (a single UAV would sit
    /// on its own centre's trail, and has no swarm to keep together).
    fn has_swarm_term(&self, env: &MacaEnv) -> bool {
        self.config.swarm_intensity > 0.0 && env.n_uavs() >= 2
    }

    fn swarm_source(&self, env: &MacaEnv, pos: Vector2<f64>) -> Source {
        Source {
            pos,
            intensity: self.config.swarm_intensity * env.scenario().uav_speed,
            guard: self.config.swarm_guard,
        }
    }

    /// The field at `p`, computed from the sources (not interpolated).
    fn field_value_at(&self, env: &MacaEnv, p: Vector2<f64>) -> f64 {
        let mut v: f64 = self.sources.iter().map(|s| s.value_at(p)).sum();
        if self.has_swarm_term(env) {
            for &c in self.trail_used() {
                v += self.swarm_source(env, c).value_at(p);
            }
        }
        v
    }

    /// The centres the swarm term sums over: the virtual centre of every step since the
    /// swarm's first detection, so that the swarm term grows with time as the obstacle term
    /// does (summing from the start of the episode instead let the trail outweigh the
    /// obstacles: 20 % failures in 3U1O and 80 % in 4U2O over seeds 0..9, against 0 % and 40 %).
    fn trail_used(&self) -> &[Vector2<f64>] {
        &self.trail[self.first_detection().min(self.trail.len())..]
    }

    /// The step at which the swarm first sensed an obstacle (0 before that).
    fn first_detection(&self) -> usize {
        self.detected_at
            .iter()
            .flatten()
            .min()
            .copied()
            .unwrap_or(0) as usize
    }

    /// The lowest field value on any obstacle's guard circle: a UAV whose own value is higher
    /// is inside a guard, and takes the guard's contour instead of its own.
    fn guard_level(&self, env: &MacaEnv) -> f64 {
        let mut level = f64::INFINITY;
        for s in &self.sources {
            for k in 0..GUARD_PROBES {
                let a = std::f64::consts::TAU * k as f64 / GUARD_PROBES as f64;
                let q = s.pos + Vector2::new(a.cos(), a.sin()) * s.guard;
                level = level.min(self.field_value_at(env, q));
            }
        }
        level
    }

    fn update_detections(&mut self, env: &MacaEnv, t: u32) {
        let r = env.scenario().sensing.radius;
        for (k, ob) in env.obstacles().iter().enumerate() {
            if self.detected_at[k].is_none()
                && env
                    .uavs()
                    .iter()
                    .enumerate()
                    .any(|(i, u)| env.is_alive(i) && (u.pos - ob.pos).norm() <= r)
            {
                self.detected_at[k] = Some(t);
            }
        }
    }

    /// UAV `i`'s destination: the end of its pre-planned path (its slot at the last step).
    fn destination(&self, env: &MacaEnv, i: usize) -> Vector2<f64> {
        let sc = env.scenario();
        env.uavs()[i].start + Vector2::new(sc.uav_speed * sc.dt * f64::from(sc.max_steps), 0.0)
    }

    /// Whether UAV `i` must avoid: near a known obstacle it has not passed (a removed UAV
    /// never does).
    fn must_avoid(&self, env: &MacaEnv, i: usize) -> bool {
        if !env.is_alive(i) {
            return false;
        }
        let sc = env.scenario();
        let u = &env.uavs()[i];
        let dest = self.destination(env, i);
        let guard = self.guard(env);
        env.obstacles().iter().enumerate().any(|(k, ob)| {
            let start_distance = self.config.start_margin + guard + ob.vel.norm() * sc.dt;
            let rel = ob.pos - u.pos;
            self.detected_at[k].is_some()
                && rel.norm() <= start_distance
                && rel.dot(&(dest - u.pos)) >= 0.0
        })
    }

    /// Builds the field of this step into `self.field`.
    fn build_field(&mut self, env: &MacaEnv, t: u32) {
        let sc = env.scenario();
        let guard = self.guard(env);
        self.sources.clear();
        for (k, ob) in env.obstacles().iter().enumerate() {
            if let Some(t0) = self.detected_at[k] {
                let speed = ob.vel.norm().max(sc.uav_speed);
                self.sources.push(Source {
                    pos: ob.pos + ob.vel * sc.dt,
                    intensity: self.config.obstacle_intensity * speed * f64::from(t - t0 + 1),
                    guard,
                });
            }
        }
        if self.has_swarm_term(env) {
            self.trail_in_grid = self.trail_in_grid.max(self.first_detection());
            while self.trail_in_grid < self.trail.len() {
                let s = self.swarm_source(env, self.trail[self.trail_in_grid]);
                self.trail_grid.add_source(&s);
                self.trail_in_grid += 1;
            }
            self.field.copy_from(&self.trail_grid);
        } else {
            self.field.fill(0.0);
        }
        for s in &self.sources {
            self.field.add_source(s);
        }
    }

    /// Plans UAV `i`'s arc with the PSO.
    fn plan_avoiding(&mut self, env: &MacaEnv, i: usize, t: u32, length: f64, level_cap: f64) {
        let sc = env.scenario();
        let u = env.uavs()[i];
        let yaw_bound = sc.yaw_max_deg.to_radians();
        let step = sc.uav_speed * sc.dt;
        let level = self.field_value_at(env, u.pos).min(level_cap);
        self.neighbours.clear();
        for (j, v) in env.uavs().iter().enumerate() {
            // A removed UAV is in no collision any more: nothing to keep clear of.
            if j != i && env.is_alive(j) {
                self.neighbours.push(if self.planned[j] {
                    self.plans[j]
                } else {
                    ArcPlan::straight(v.pos, v.heading, length)
                });
            }
        }
        let Some(contour) = self.contour.as_mut() else {
            return;
        };
        let energy = contour.compute(&self.field, level);
        let problem = ArcProblem {
            start: u.pos,
            heading: u.heading,
            yaw_bound,
            length,
            flown: step,
            samples: self.config.arc_samples,
            stride: self.config.cost_stride,
            energy,
            lambda_curv: self.config.lambda_curv,
            lambda_ext: self.config.lambda_ext,
            neighbours: &self.neighbours,
            v2v_distance: sc.safety.d_v2v,
            v2v_weight: self.config.v2v_weight,
        };
        // Start around the continuation of the last arc (its curvature, and the heading the
        // arc would have had after the chord just flown).
        let kappa0 = if self.avoided_last[i] {
            self.kappa_last[i]
        } else {
            0.0
        };
        let omega0 = u.heading + 0.5 * kappa0 * step;
        let mut rng = FastRng::seed_from_u64(derive_seed(&[
            self.seed.unwrap_or_else(|| env.seed()),
            purpose::E2COOP,
            u64::from(t),
            i as u64,
        ]));
        let result = self
            .pso
            .solve(&problem, &self.config.pso, (kappa0, omega0), &mut rng);
        self.plans[i] = result.plan;
        self.kappa_last[i] = result.plan.kappa;
        self.last_results[i] = Some(result);
    }

    /// Step 2 of the module documentation: each UAV's mode. The UAVs that must avoid are
    /// queued in `order` with their distance to the nearest obstacle; every other UAV gets
    /// its plan now, straight towards its slot on the pre-planned path (a removed UAV: straight
    /// on as it stands, its action is ignored).
    fn assign_modes(&mut self, env: &MacaEnv, step: f64, yaw_bound: f64) {
        self.order.clear();
        for i in 0..env.n_uavs() {
            let u = env.uavs()[i];
            self.planned[i] = false;
            self.last_results[i] = None;
            if !env.is_alive(i) {
                // Removed: its action is ignored; plan it straight on, as it stands.
                self.modes[i] = Mode::Follow;
                self.plans[i] = ArcPlan::straight(u.pos, u.heading, step);
                self.planned[i] = true;
            } else if self.must_avoid(env, i) {
                let nearest = env
                    .obstacles()
                    .iter()
                    .map(|o| (o.pos - u.pos).norm())
                    .fold(f64::INFINITY, f64::min);
                self.order.push((nearest, i));
                self.modes[i] = Mode::Avoid;
                self.has_avoided[i] = true;
            } else {
                self.modes[i] = if self.has_avoided[i] {
                    Mode::Return
                } else {
                    Mode::Follow
                };
                let slot = env.planned_position(i) + Vector2::new(step, 0.0);
                let to = slot - u.pos;
                let desired = to.y.atan2(to.x);
                let turn = wrap_angle(desired - u.heading).clamp(-yaw_bound, yaw_bound);
                self.plans[i] = ArcPlan::straight(u.pos, u.heading + turn, step);
                self.planned[i] = true;
            }
        }
    }

    /// Steps 3 and 4 of the module documentation, once some UAV avoids: the field, then the
    /// arcs of the avoiding UAVs in `order`, nearest to an obstacle first (ties by index),
    /// each at least as long as the fastest known obstacle flies in a step.
    fn plan_avoiders(&mut self, env: &MacaEnv, t: u32) {
        let sc = env.scenario();
        self.build_field(env, t);
        let level_cap = self.guard_level(env);
        let fastest = env
            .obstacles()
            .iter()
            .enumerate()
            .filter(|(k, _)| self.detected_at[*k].is_some())
            .map(|(_, o)| o.vel.norm() * sc.dt)
            .fold(0.0, f64::max);
        let length = fastest.max(self.config.min_arc_length);
        self.order
            .sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
        for idx in 0..self.order.len() {
            let i = self.order[idx].1;
            self.plan_avoiding(env, i, t, length, level_cap);
            self.planned[i] = true;
        }
    }
}

impl Policy for E2Coop {
    fn name(&self) -> &str {
        self.config.method_name()
    }

    /// The PSO arc of every UAV that is avoiding, as 17 points along its circle from its start
    /// over `ARC_SHOWN` metres: the planner flies the first `min_arc_length` of each arc and
    /// plans again, so the arc itself is one step long; prolonged, it shows where it turns.
    fn planned_arcs(&self) -> Vec<Vec<[f64; 2]>> {
        const POINTS: usize = 17;
        const ARC_SHOWN: f64 = 40.0;
        self.modes
            .iter()
            .zip(&self.plans)
            .map(|(mode, arc)| match mode {
                Mode::Avoid => (0..POINTS)
                    .map(|k| {
                        let span = arc.length.max(ARC_SHOWN);
                        let p = arc.point_at(span * k as f64 / (POINTS - 1) as f64);
                        [p.x, p.y]
                    })
                    .collect(),
                Mode::Follow | Mode::Return => Vec::new(),
            })
            .collect()
    }

    fn begin_episode(&mut self, seed: u64) {
        self.reset_episode(seed);
    }

    fn act(&mut self, env: &MacaEnv, actions: &mut [f32]) {
        let t = env.t();
        if self.seed.is_none() || self.last_t.is_some_and(|lt| t < lt) {
            // A new episode (or a hand-made state) that was not announced by begin_episode.
            self.reset_episode(env.seed());
        }
        self.last_t = Some(t);
        self.ensure_shapes(env);
        let sc = env.scenario();
        let n = env.n_uavs();
        let yaw_bound = sc.yaw_max_deg.to_radians();
        let step = sc.uav_speed * sc.dt;
        self.update_detections(env, t);
        let lead = self.config.swarm_lead;
        while self.trail.len() <= t as usize {
            let c = Self::virtual_centre(env, lead, self.trail.len() as u32);
            self.trail.push(c);
        }
        self.assign_modes(env, step, yaw_bound);
        if !self.order.is_empty() {
            self.plan_avoiders(env, t);
        }
        for i in 0..n.min(actions.len()) {
            let u = &env.uavs()[i];
            let heading = self.plans[i].chord_heading(step);
            let a = if yaw_bound > 0.0 {
                (wrap_angle(heading - u.heading) / yaw_bound).clamp(-1.0, 1.0)
            } else {
                0.0
            };
            actions[i] = a as f32;
            self.avoided_last[i] = self.modes[i] == Mode::Avoid;
        }
    }
}
