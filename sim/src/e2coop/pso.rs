//! Particle swarm optimisation of one UAV's next circular arc.
//!
//! A candidate trajectory is a circular arc of fixed length `ΔS` that leaves the UAV's
//! position with initial heading `ω` and constant curvature `κ`. Both decision variables are
//! bounded by the yaw limit θ: `|ω - ψ| <= θ` around the current heading ψ and `|κ ΔS| <= θ`,
//! so the planner never asks for more turning than the learned policies may use. The search
//! runs in a unit box `[0, 1]^2` that maps linearly onto those ranges.
//!
//! The cost of an arc is `λ1 E_curv - λ2 E_ext + w_v2v P_v2v`:
//! - `E_curv` sums the norms of the second differences along the previous step's straight
//!   segment followed by the candidate, both at the same spacing: it grows with the heading
//!   change at the junction and with the arc's curvature (terms that do not depend on the
//!   candidate are left out);
//! - `E_ext` sums the external-energy map along the arc, so arcs that stay on the UAV's
//!   contour score best;
//! - `P_v2v` sums `max(0, d_v2v - d)` over the neighbours' planned arcs, `d` the distance to
//!   the neighbour at the same arc length (all UAVs fly at one speed, so the same time).
//!
//! The arc is described by `samples` points at `s = ΔS m / samples`, `m = 1..=samples` (its
//! start belongs to the previous arc); every `stride`-th of them enters the cost, and only
//! those are computed.
//!
//! The optimiser is a constriction PSO with adaptive inertia: `v <- w v + c1 r1 (pbest - x) +
//! c2 r2 (g~ - x)` with `c = χ φ` (χ = 0.7298, φ = 2.05, so c1 = c2 = 1.496), where `g~` is
//! the global best shifted by Gaussian noise of a tenth of the search range every iteration
//! (exploration; the unshifted best is what is kept and returned) and the inertia follows the
//! evolutionary factor `f = (d_g - d_min) / (d_max - d_min)` of the swarm's mean pairwise
//! distances as `w = 1 / (1 + 1.5 10^(-2.6 f))`, starting at `w0 = 0.9`. Velocities are
//! clamped to the box's width and positions to the box. Every particle buffer
//! is a struct of arrays allocated once, and the cost of all particles is computed in loops
//! over particles per sample point.

use nalgebra::Vector2;
use rand::Rng;

use super::field::Grid;
use crate::rng::standard_normal;

/// The optimiser's settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PsoParams {
    /// Particles.
    pub population: usize,
    /// Iterations after the initial evaluation.
    pub iterations: usize,
    /// Constriction factor χ; the acceleration coefficients are `χ φ1` and `χ φ2`.
    pub chi: f64,
    /// Cognitive φ1 (pull towards a particle's own best).
    pub phi1: f64,
    /// Social φ2 (pull towards the global best).
    pub phi2: f64,
    /// Inertia of the first iteration, w0.
    pub inertia_start: f64,
    /// `a` in `w = 1 / (1 + a 10^(-b f))`.
    pub inertia_a: f64,
    /// `b` in `w = 1 / (1 + a 10^(-b f))`.
    pub inertia_b: f64,
    /// Standard deviation of the global best's jitter, as a fraction of each variable's range.
    pub jitter: f64,
    /// Standard deviation of the initial particles around the predicted arc, as a fraction of
    /// each variable's range (initial velocities are uniform within the same width).
    pub init_spread: f64,
}

impl PsoParams {
    /// Cognitive acceleration coefficient c1 = χ φ1.
    pub fn c1(&self) -> f64 {
        self.chi * self.phi1
    }

    /// Social acceleration coefficient c2 = χ φ2.
    pub fn c2(&self) -> f64 {
        self.chi * self.phi2
    }

    /// Inertia for evolutionary factor `f` in [0, 1].
    pub fn inertia(&self, f: f64) -> f64 {
        1.0 / (1.0 + self.inertia_a * 10f64.powf(-self.inertia_b * f))
    }
}

/// A circular arc: where it starts, its initial heading, its curvature and its length.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArcPlan {
    /// Start point, metres.
    pub start: Vector2<f64>,
    /// Initial heading ω, radians.
    pub omega: f64,
    /// Curvature κ, 1/m (positive turns left).
    pub kappa: f64,
    /// Length ΔS, metres.
    pub length: f64,
}

/// `sin(x) / x`, exact at 0.
#[inline]
fn sinc(x: f64) -> f64 {
    if x.abs() < 1e-4 {
        1.0 - x * x / 6.0
    } else {
        x.sin() / x
    }
}

/// The point at arc length `s` of the arc from `start` with heading `omega` and curvature
/// `kappa`: the chord of length `s sinc(κ s / 2)` in direction `ω + κ s / 2`.
#[inline]
fn arc_point(sx: f64, sy: f64, omega: f64, kappa: f64, s: f64) -> (f64, f64) {
    let half = 0.5 * kappa * s;
    let chord = s * sinc(half);
    let (sin, cos) = (omega + half).sin_cos();
    (sx + chord * cos, sy + chord * sin)
}

impl ArcPlan {
    /// The straight segment from `start` along `heading`.
    pub fn straight(start: Vector2<f64>, heading: f64, length: f64) -> Self {
        Self {
            start,
            omega: heading,
            kappa: 0.0,
            length,
        }
    }

    /// The point at arc length `s` (beyond the end the circle continues).
    pub fn point_at(&self, s: f64) -> Vector2<f64> {
        let (x, y) = arc_point(self.start.x, self.start.y, self.omega, self.kappa, s);
        Vector2::new(x, y)
    }

    /// The direction of the chord from the start to the point at arc length `s`: the heading
    /// a UAV that moves in straight steps must take to land on the arc after flying `s`.
    pub fn chord_heading(&self, s: f64) -> f64 {
        self.omega + 0.5 * self.kappa * s
    }
}

/// One arc-planning problem.
#[derive(Debug, Clone, Copy)]
pub struct ArcProblem<'a> {
    /// Where the arc starts (the UAV's position).
    pub start: Vector2<f64>,
    /// The UAV's heading ψ: the direction of the previous segment and the centre of ω's range.
    pub heading: f64,
    /// θ, radians: `|ω - ψ| <= θ` and `|κ ΔS| <= θ`.
    pub yaw_bound: f64,
    /// ΔS, metres.
    pub length: f64,
    /// Arc length the UAV flies this step (speed times dt): the chord to that point must
    /// also stay within θ of ψ, so that the arc can be flown as planned.
    pub flown: f64,
    /// Points that describe the arc.
    pub samples: usize,
    /// Every `stride`-th point enters the cost.
    pub stride: usize,
    /// The UAV's external-energy map.
    pub energy: &'a Grid,
    /// λ1, weight of the curvature energy.
    pub lambda_curv: f64,
    /// λ2, weight of the external energy.
    pub lambda_ext: f64,
    /// The other UAVs' planned arcs (shared by communication).
    pub neighbours: &'a [ArcPlan],
    /// Predicted separations below this are penalised, metres.
    pub v2v_distance: f64,
    /// Weight of the separation penalty.
    pub v2v_weight: f64,
}

impl ArcProblem<'_> {
    fn kappa_max(&self) -> f64 {
        self.yaw_bound / self.length
    }

    /// `(κ, ω)` of the unit-box point `(u_k, u_w)`. ω is clamped so that the chord flown
    /// this step, `ω + κ flown / 2`, also stays within θ of ψ (the box edges where it would
    /// not map onto the nearest arc that can be flown).
    #[inline]
    fn decode(&self, u_k: f64, u_w: f64) -> (f64, f64) {
        let km = self.kappa_max();
        let kappa = -km + 2.0 * km * u_k;
        let half_turn = 0.5 * kappa * self.flown.min(self.length);
        // Bounds on ω - ψ.
        let lo = -self.yaw_bound + (-half_turn).max(0.0);
        let hi = self.yaw_bound - half_turn.max(0.0);
        let rel = (-self.yaw_bound + 2.0 * self.yaw_bound * u_w).clamp(lo, hi);
        (kappa, self.heading + rel)
    }

    /// The unit-box point of `(κ, ω)`, clamped into the box.
    fn encode(&self, kappa: f64, omega: f64) -> (f64, f64) {
        let km = self.kappa_max();
        let dw = super::wrap_angle(omega - self.heading);
        (
            ((kappa + km) / (2.0 * km)).clamp(0.0, 1.0),
            ((dw + self.yaw_bound) / (2.0 * self.yaw_bound)).clamp(0.0, 1.0),
        )
    }

    /// Points in the cost.
    fn cost_points(&self) -> usize {
        (self.samples / self.stride.max(1)).max(1)
    }

    /// Arc length of the `j`-th cost point, `j = 1..=cost_points()`.
    #[inline]
    fn s_of(&self, j: usize) -> f64 {
        let k = self.cost_points() as f64;
        self.length * j as f64 / k
    }
}

/// The best arc found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PsoResult {
    /// The arc.
    pub plan: ArcPlan,
    /// Its cost.
    pub cost: f64,
    /// Its curvature energy.
    pub e_curv: f64,
    /// Its external energy.
    pub e_ext: f64,
    /// Its separation penalty.
    pub v2v_penalty: f64,
}

/// The optimiser's buffers (struct of arrays over particles), reused across calls.
#[derive(Debug, Clone, Default)]
pub struct Pso {
    x_k: Vec<f64>,
    x_w: Vec<f64>,
    v_k: Vec<f64>,
    v_w: Vec<f64>,
    best_k: Vec<f64>,
    best_w: Vec<f64>,
    best_cost: Vec<f64>,
    cost: Vec<f64>,
    kappa: Vec<f64>,
    omega: Vec<f64>,
    /// Cost points, `j * population + p`, for `j = 0..=cost_points` (0 is the start).
    px: Vec<f64>,
    py: Vec<f64>,
    e_curv: Vec<f64>,
    e_ext: Vec<f64>,
    v2v: Vec<f64>,
    /// Neighbours' points, `j * n + i`, `j = 1..=cost_points`.
    nx: Vec<f64>,
    ny: Vec<f64>,
    mean_dist: Vec<f64>,
}

impl Pso {
    /// Empty buffers; they grow to the population on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// Minimises the cost of `problem`, starting the particles around the arc `(κ0, ω0)`.
    pub fn solve<R: Rng + ?Sized>(
        &mut self,
        problem: &ArcProblem<'_>,
        params: &PsoParams,
        init: (f64, f64),
        rng: &mut R,
    ) -> PsoResult {
        let n = params.population.max(1);
        let k = problem.cost_points();
        self.prepare(problem, n, k);
        self.init_swarm(problem, params.init_spread, init, n, rng);
        self.evaluate(problem, n, k);
        self.best_k[..n].copy_from_slice(&self.x_k[..n]);
        self.best_w[..n].copy_from_slice(&self.x_w[..n]);
        self.best_cost[..n].copy_from_slice(&self.cost[..n]);
        let mut g = argmin(&self.best_cost[..n]);
        let mut w = params.inertia_start;
        for _ in 0..params.iterations {
            (g, w) = self.iterate(problem, params, n, (g, w), rng);
        }
        self.best_result(problem, g, k)
    }

    /// Places particles `0..n` around the prediction `init` (particle 0 on it) with velocities
    /// uniform within `spread`.
    fn init_swarm<R: Rng + ?Sized>(
        &mut self,
        problem: &ArcProblem<'_>,
        spread: f64,
        init: (f64, f64),
        n: usize,
        rng: &mut R,
    ) {
        let (u0_k, u0_w) = problem.encode(init.0, init.1);
        for p in 0..n {
            // The first particle is the prediction itself, so the result is never worse.
            let (a, b) = if p == 0 {
                (u0_k, u0_w)
            } else {
                (
                    (u0_k + spread * standard_normal(rng)).clamp(0.0, 1.0),
                    (u0_w + spread * standard_normal(rng)).clamp(0.0, 1.0),
                )
            };
            self.x_k[p] = a;
            self.x_w[p] = b;
            self.v_k[p] = spread * (2.0 * rng.random::<f64>() - 1.0);
            self.v_w[p] = spread * (2.0 * rng.random::<f64>() - 1.0);
        }
    }

    /// One iteration from the global best `g` and the inertia `w`: every particle moves, is
    /// evaluated and keeps its best. Returns the new global best and the next inertia.
    fn iterate<R: Rng + ?Sized>(
        &mut self,
        problem: &ArcProblem<'_>,
        params: &PsoParams,
        n: usize,
        (g, w): (usize, f64),
        rng: &mut R,
    ) -> (usize, f64) {
        // The attractor: the global best, jittered.
        let g_k = (self.best_k[g] + params.jitter * standard_normal(rng)).clamp(0.0, 1.0);
        let g_w = (self.best_w[g] + params.jitter * standard_normal(rng)).clamp(0.0, 1.0);
        self.move_particles(params, n, w, (g_k, g_w), rng);
        self.evaluate(problem, n, problem.cost_points());
        for p in 0..n {
            if self.cost[p] < self.best_cost[p] {
                self.best_cost[p] = self.cost[p];
                self.best_k[p] = self.x_k[p];
                self.best_w[p] = self.x_w[p];
            }
        }
        let g = argmin(&self.best_cost[..n]);
        (g, params.inertia(self.evolutionary_factor(n, g_k, g_w)))
    }

    /// The velocity and position update of particles `0..n` with inertia `w` towards their own
    /// bests and the attractor `(g_k, g_w)`; velocities clamped to the box's width, positions
    /// to the box.
    fn move_particles<R: Rng + ?Sized>(
        &mut self,
        params: &PsoParams,
        n: usize,
        w: f64,
        (g_k, g_w): (f64, f64),
        rng: &mut R,
    ) {
        let (c1, c2) = (params.c1(), params.c2());
        for p in 0..n {
            let (r1k, r1w, r2k, r2w) = (
                rng.random::<f64>(),
                rng.random::<f64>(),
                rng.random::<f64>(),
                rng.random::<f64>(),
            );
            let vk = w * self.v_k[p]
                + c1 * r1k * (self.best_k[p] - self.x_k[p])
                + c2 * r2k * (g_k - self.x_k[p]);
            let vw = w * self.v_w[p]
                + c1 * r1w * (self.best_w[p] - self.x_w[p])
                + c2 * r2w * (g_w - self.x_w[p]);
            self.v_k[p] = vk.clamp(-1.0, 1.0);
            self.v_w[p] = vw.clamp(-1.0, 1.0);
            self.x_k[p] = (self.x_k[p] + self.v_k[p]).clamp(0.0, 1.0);
            self.x_w[p] = (self.x_w[p] + self.v_w[p]).clamp(0.0, 1.0);
        }
    }

    /// The arc of particle `g`'s best, re-evaluated in slot 0 to report its cost terms.
    fn best_result(&mut self, problem: &ArcProblem<'_>, g: usize, k: usize) -> PsoResult {
        let (bk, bw) = (self.best_k[g], self.best_w[g]);
        self.x_k[0] = bk;
        self.x_w[0] = bw;
        self.evaluate(problem, 1, k);
        let (kappa, omega) = problem.decode(bk, bw);
        PsoResult {
            plan: ArcPlan {
                start: problem.start,
                omega,
                kappa,
                length: problem.length,
            },
            cost: self.cost[0],
            e_curv: self.e_curv[0],
            e_ext: self.e_ext[0],
            v2v_penalty: self.v2v[0],
        }
    }

    /// The cost of one arc (for tests and diagnostics).
    pub fn cost_of(&mut self, problem: &ArcProblem<'_>, kappa: f64, omega: f64) -> f64 {
        let k = problem.cost_points();
        self.prepare(problem, 1, k);
        let (a, b) = problem.encode(kappa, omega);
        self.x_k[0] = a;
        self.x_w[0] = b;
        self.evaluate(problem, 1, k);
        self.cost[0]
    }

    fn prepare(&mut self, problem: &ArcProblem<'_>, n: usize, k: usize) {
        for v in [
            &mut self.x_k,
            &mut self.x_w,
            &mut self.v_k,
            &mut self.v_w,
            &mut self.best_k,
            &mut self.best_w,
            &mut self.best_cost,
            &mut self.cost,
            &mut self.kappa,
            &mut self.omega,
            &mut self.e_curv,
            &mut self.e_ext,
            &mut self.v2v,
            &mut self.mean_dist,
        ] {
            v.resize(n, 0.0);
        }
        self.px.resize((k + 1) * n, 0.0);
        self.py.resize((k + 1) * n, 0.0);
        // The neighbours' positions at the cost points' arc lengths, once per problem.
        let m = problem.neighbours.len();
        self.nx.resize(k * m, 0.0);
        self.ny.resize(k * m, 0.0);
        for j in 1..=k {
            let s = problem.s_of(j);
            for (i, nb) in problem.neighbours.iter().enumerate() {
                let q = nb.point_at(s);
                self.nx[(j - 1) * m + i] = q.x;
                self.ny[(j - 1) * m + i] = q.y;
            }
        }
    }

    /// Costs of particles `0..n` at their positions `x`.
    fn evaluate(&mut self, problem: &ArcProblem<'_>, n: usize, k: usize) {
        let (sx, sy) = (problem.start.x, problem.start.y);
        for p in 0..n {
            let (kappa, omega) = problem.decode(self.x_k[p], self.x_w[p]);
            self.kappa[p] = kappa;
            self.omega[p] = omega;
        }
        // Points, one sample index at a time over all particles.
        self.px[..n].fill(sx);
        self.py[..n].fill(sy);
        for j in 1..=k {
            let s = problem.s_of(j);
            let (row_x, row_y) = (
                &mut self.px[j * n..(j + 1) * n],
                &mut self.py[j * n..(j + 1) * n],
            );
            for p in 0..n {
                let (x, y) = arc_point(sx, sy, self.omega[p], self.kappa[p], s);
                row_x[p] = x;
                row_y[p] = y;
            }
        }
        // External energy along the arc.
        self.e_ext[..n].fill(0.0);
        for j in 1..=k {
            let (row_x, row_y) = (&self.px[j * n..(j + 1) * n], &self.py[j * n..(j + 1) * n]);
            for p in 0..n {
                self.e_ext[p] += problem.energy.sample(row_x[p], row_y[p]);
            }
        }
        // Curvature energy: second differences over the previous straight segment's last
        // point before the start, the start, and the candidate's points.
        let spacing = problem.s_of(1);
        let (hs, hc) = problem.heading.sin_cos();
        let (qx, qy) = (sx - spacing * hc, sy - spacing * hs);
        self.e_curv[..n].fill(0.0);
        for j in 0..k {
            // Centre point j (0 = the start); its neighbours j - 1 (the previous segment's
            // point for j = 0) and j + 1.
            for p in 0..n {
                let (ax, ay) = if j == 0 {
                    (qx, qy)
                } else {
                    (self.px[(j - 1) * n + p], self.py[(j - 1) * n + p])
                };
                let (bx, by) = (self.px[j * n + p], self.py[j * n + p]);
                let (cx, cy) = (self.px[(j + 1) * n + p], self.py[(j + 1) * n + p]);
                let (dx, dy) = (ax - 2.0 * bx + cx, ay - 2.0 * by + cy);
                self.e_curv[p] += (dx * dx + dy * dy).sqrt();
            }
        }
        // Separation from the neighbours' plans at equal arc length (equal time).
        self.v2v[..n].fill(0.0);
        let m = problem.neighbours.len();
        let d = problem.v2v_distance;
        if m > 0 && problem.v2v_weight != 0.0 {
            for j in 1..=k {
                let (row_x, row_y) = (&self.px[j * n..(j + 1) * n], &self.py[j * n..(j + 1) * n]);
                for i in 0..m {
                    let (qx, qy) = (self.nx[(j - 1) * m + i], self.ny[(j - 1) * m + i]);
                    for p in 0..n {
                        let (dx, dy) = (row_x[p] - qx, row_y[p] - qy);
                        let sep = (dx * dx + dy * dy).sqrt();
                        self.v2v[p] += (d - sep).max(0.0);
                    }
                }
            }
        }
        for p in 0..n {
            self.cost[p] = problem.lambda_curv * self.e_curv[p]
                - problem.lambda_ext * self.e_ext[p]
                + problem.v2v_weight * self.v2v[p];
        }
    }

    /// `(d_g - d_min) / (d_max - d_min)` in [0, 1], with `d_i` the mean distance from
    /// particle i to the others and `d_g` the mean distance from the attractor to them.
    fn evolutionary_factor(&mut self, n: usize, g_k: f64, g_w: f64) -> f64 {
        if n < 2 {
            return 0.0;
        }
        self.mean_dist[..n].fill(0.0);
        for a in 0..n {
            let (ak, aw) = (self.x_k[a], self.x_w[a]);
            let mut sum = 0.0;
            for b in (a + 1)..n {
                let (dk, dw) = (self.x_k[b] - ak, self.x_w[b] - aw);
                let d = (dk * dk + dw * dw).sqrt();
                sum += d;
                self.mean_dist[b] += d;
            }
            self.mean_dist[a] += sum;
        }
        let scale = 1.0 / (n - 1) as f64;
        let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for d in &mut self.mean_dist[..n] {
            *d *= scale;
            lo = lo.min(*d);
            hi = hi.max(*d);
        }
        let mut d_g = 0.0;
        for p in 0..n {
            let (dk, dw) = (self.x_k[p] - g_k, self.x_w[p] - g_w);
            d_g += (dk * dk + dw * dw).sqrt();
        }
        d_g /= n as f64;
        if hi - lo <= 1e-12 {
            0.0
        } else {
            ((d_g - lo) / (hi - lo)).clamp(0.0, 1.0)
        }
    }
}

/// Index of the smallest value (the first on ties).
fn argmin(xs: &[f64]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x < xs[best] {
            best = i;
        }
    }
    best
}

#[cfg(test)]
mod tests;
