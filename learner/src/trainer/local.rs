//! The per-UAV critic (`critic_scope = "local"`): one actor and one critic shared by every
//! UAV, the critic of the UAV's own observation and action, trained on the UAV's own reward.
//!
//! The replay keeps joint transitions as every other configuration does. An update turns the
//! sampled joint batch `[b, n, dim]` into rows of single UAVs `[b', 1, dim]`:
//! - a UAV already removed before the step (its observation row all zeros, alive flag 0) gives
//!   no row;
//! - its reward is [`maca_sim::agent_reward`] of its two observation rows and its action (the
//!   terms of Eq. 1 for that UAV, or minus the scenario's collision penalty on the step that
//!   removed it), so no per-UAV reward travels on the wire;
//! - its row is terminal when the step removed it or ended the episode (every obstacle gone,
//!   or every UAV removed); a timeout still bootstraps, as in the joint critic.
//!
//! Those rows train the fused backend built for one agent (the textbook TD3 update with the
//! options it computes: twin critics, target smoothing, delayed actor, action search). The
//! cost of a row does not depend on N, and the actor reads one observation row, so a policy
//! trained at one swarm size runs at any other of the same observation layout.

use maca_policy::PlainActor;
use maca_sim::layout::{ALIVE_INDEX, is_alive};

use super::{Caps, Common, FusedTrainer, Losses, TrainerBackend};
use crate::config::{Backend, TrainConfig};
use crate::error::LearnerError;
use crate::replay::Batch;

/// What the per-UAV critic needs of the scene: the reward of the step that removes a UAV, and
/// the geometry that turns the ego block's normalised position back into metres (to find each
/// UAV's neighbours in a joint observation).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AgentTerms {
    /// `reward.collision_penalty`: a UAV removed by a collision earns minus this.
    pub collision_penalty: f64,
    /// Arena width and height, metres (the ego block holds `x / W`, `y / H`).
    pub arena: [f64; 2],
    /// Sensing radius, metres: the neighbours a UAV's critic reads are within it.
    pub sensing_radius: f64,
}

impl AgentTerms {
    /// The terms of `scenario`.
    pub fn of(scenario: &maca_sim::Scenario) -> Self {
        Self {
            collision_penalty: scenario.reward.collision_penalty,
            arena: [scenario.arena_width, scenario.arena_height],
            sensing_radius: scenario.sensing.radius,
        }
    }
}

impl Default for AgentTerms {
    /// The paper's 3U1O geometry without a penalty.
    fn default() -> Self {
        Self::of(&maca_sim::Scenario::default())
    }
}

/// UAV `i`'s group in the joint observation `obs [n, d]` into `group`: `i` itself, then up to
/// `k` alive UAVs within the sensing radius, nearest first (ties by index, as the environment
/// fills the neighbour slots); `usize::MAX` marks an empty place (`near`: scratch).
fn pick_group(
    obs: &[f32],
    (i, n, d, k): (usize, usize, usize, usize),
    terms: &AgentTerms,
    near: &mut Vec<(f64, usize)>,
    group: &mut Vec<usize>,
) {
    let [w, h] = terms.arena;
    let pos = |j: usize| (f64::from(obs[j * d]) * w, f64::from(obs[j * d + 1]) * h);
    let (xi, yi) = pos(i);
    near.clear();
    for j in (0..n).filter(|&j| j != i && is_alive(&obs[j * d..(j + 1) * d])) {
        let (x, y) = pos(j);
        let dist = (x - xi).hypot(y - yi);
        if dist <= terms.sensing_radius {
            near.push((dist, j));
        }
    }
    near.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
    group.clear();
    group.push(i);
    group.extend(near.iter().take(k).map(|&(_, j)| j));
    group.resize(1 + k, usize::MAX);
}

/// Appends UAV `j`'s observation row of `obs [n, d]` to `out`, or `d` zeros for an empty
/// place of a group.
fn push_row(out: &mut Vec<f32>, obs: &[f32], j: usize, d: usize) {
    if j == usize::MAX {
        out.extend(std::iter::repeat_n(0.0, d));
    } else {
        out.extend_from_slice(&obs[j * d..(j + 1) * d]);
    }
}

/// See the module documentation.
#[derive(Debug)]
pub struct LocalTrainer {
    inner: FusedTrainer,
    /// UAVs per joint transition.
    n: usize,
    dim: usize,
    /// Neighbours in each row's group besides the UAV itself (`critic_neighbors`).
    k: usize,
    terms: AgentTerms,
    /// The per-UAV rows of the last update (reused).
    rows: Batch,
    /// Scratch: (distance, UAV) candidates and the chosen group.
    near: Vec<(f64, usize)>,
    group: Vec<usize>,
}

impl LocalTrainer {
    /// Fresh shared networks for UAVs with `obs_dim` observation values, in joint transitions
    /// of `n` UAVs (the same initial weights as a fused trainer for one agent).
    pub fn new(cfg: &TrainConfig, n: usize, obs_dim: usize) -> Result<Self, LearnerError> {
        if obs_dim <= ALIVE_INDEX {
            return Err(LearnerError::Config {
                field: "critic_scope".to_owned(),
                reason: format!(
                    "the per-UAV critic reads the ego block's alive flag (value {ALIVE_INDEX}); \
                     these observations have {obs_dim} values"
                ),
            });
        }
        let k = cfg.critic_neighbors;
        Ok(Self {
            inner: FusedTrainer::new(cfg, 1 + k, obs_dim)?,
            n,
            dim: obs_dim,
            k,
            terms: AgentTerms::default(),
            rows: Batch::default(),
            near: Vec::new(),
            group: Vec::new(),
        })
    }

    /// The per-UAV rows of `batch` into `self.rows`.
    fn split(&mut self, batch: &Batch) -> Result<(), LearnerError> {
        let (n, d, b) = (self.n, self.dim, batch.b);
        if batch.obs.len() != b * n * d
            || batch.next_obs.len() != b * n * d
            || batch.actions.len() != b * n
            || batch.terminated.len() != b
            || batch.discount.len() != b
        {
            return Err(LearnerError::BadBatch(format!(
                "a batch of {b} rows does not hold {n} UAVs x {d} values per row"
            )));
        }
        let r = &mut self.rows;
        for v in [
            &mut r.obs,
            &mut r.next_obs,
            &mut r.actions,
            &mut r.rewards,
            &mut r.terminated,
            &mut r.discount,
        ] {
            v.clear();
        }
        r.slots.clear();
        for row in 0..b {
            let at = row * n * d;
            let (o, o2) = (&batch.obs[at..at + n * d], &batch.next_obs[at..at + n * d]);
            let acts = &batch.actions[row * n..(row + 1) * n];
            for i in 0..n {
                let (oi, o2i) = (&o[i * d..(i + 1) * d], &o2[i * d..(i + 1) * d]);
                let Some(reward) =
                    maca_sim::agent_reward(oi, o2i, acts[i], self.terms.collision_penalty)
                else {
                    continue;
                };
                let removed = !is_alive(o2i);
                let ended = batch.terminated[row] > 0.5;
                let g = &mut self.group;
                pick_group(o, (i, n, d, self.k), &self.terms, &mut self.near, g);
                let r = &mut self.rows;
                for &j in g.iter() {
                    push_row(&mut r.obs, o, j, d);
                    push_row(&mut r.next_obs, o2, j, d);
                    r.actions.push(if j == usize::MAX { 0.0 } else { acts[j] });
                }
                r.rewards.push(reward);
                let terminal = removed || ended;
                r.terminated.push(if terminal { 1.0 } else { 0.0 });
                r.discount
                    .push(if terminal { 0.0 } else { batch.discount[row] });
            }
        }
        let r = &mut self.rows;
        r.b = r.rewards.len();
        Ok(())
    }
}

impl TrainerBackend for LocalTrainer {
    fn caps() -> Caps {
        // What the fused update computes; what the per-UAV rows rule out (pg, n_step > 1,
        // lap, candle) is refused by `TrainConfig::validate`, naming the scope.
        FusedTrainer::caps()
    }

    fn kind(&self) -> Backend {
        Backend::Fused
    }

    fn common(&self) -> &Common {
        self.inner.common()
    }

    fn common_mut(&mut self) -> &mut Common {
        self.inner.common_mut()
    }

    fn set_learning_rates(&mut self, actor: f64, critic: f64) {
        self.inner.set_learning_rates(actor, critic);
    }

    /// One update on the alive UAVs' rows of `batch` (a batch whose every UAV was already
    /// removed trains nothing and counts no update).
    fn update(&mut self, batch: &Batch) -> Result<Losses, LearnerError> {
        self.split(batch)?;
        if self.rows.b == 0 {
            return Ok(Losses::default());
        }
        let rows = std::mem::take(&mut self.rows);
        let out = self.inner.update(&rows);
        self.rows = rows;
        out
    }

    fn actor_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        self.inner.actor_bytes()
    }

    fn plain_actor(&self) -> Result<PlainActor, LearnerError> {
        self.inner.plain_actor()
    }

    fn all_bytes(&self) -> Result<Vec<u8>, LearnerError> {
        self.inner.all_bytes()
    }

    fn load_all_bytes(&mut self, bytes: &[u8]) -> Result<bool, LearnerError> {
        self.inner.load_all_bytes(bytes)
    }

    fn set_agent_terms(&mut self, terms: AgentTerms) {
        self.terms = terms;
    }

    /// The sum over the alive UAVs of each joint observation of `Q(o_i, mu(o_i), ...)`: the
    /// estimate of the global return (the sum of the UAVs' rewards).
    fn q_greedy(&self, obs: &[f32], rows: usize) -> Result<Vec<f32>, LearnerError> {
        let (n, d) = (self.n, self.dim);
        if obs.len() != rows * n * d {
            return Err(LearnerError::BadBatch(format!(
                "{} observation values for {rows} rows of {n} x {d}",
                obs.len()
            )));
        }
        let mut groups = Vec::with_capacity(rows * n * (1 + self.k) * d);
        let (mut near, mut group) = (Vec::new(), Vec::new());
        for o in obs.chunks_exact(n * d) {
            for i in 0..n {
                pick_group(o, (i, n, d, self.k), &self.terms, &mut near, &mut group);
                for &j in &group {
                    push_row(&mut groups, o, j, d);
                }
            }
        }
        let per_uav = self.inner.q_greedy(&groups, rows * n)?;
        Ok(per_uav
            .chunks_exact(n)
            .zip(obs.chunks_exact(n * d))
            .map(|(q, o)| {
                q.iter()
                    .enumerate()
                    .filter(|&(i, _)| is_alive(&o[i * d..(i + 1) * d]))
                    .map(|(_, q)| q)
                    .sum()
            })
            .collect())
    }
}

#[cfg(test)]
mod tests;
