//! Experience: the transition chunks workers send, and the FIFO replay ring they land in.
//!
//! A transition is one swarm step of one environment: joint observation `[N, D]`, joint action
//! `[N]` (as executed, after EAS), global reward, next joint observation and the terminated
//! flag (a truncated episode still bootstraps, so truncation is not stored as terminal).
//!
//! n-step returns: every stored transition remembers its successor in the same environment
//! (the next transition of stream `(worker, env)`), so a sample can follow up to `n - 1` links
//! and return `r_t + g r_{t+1} + ... + g^(m-1) r_{t+m-1}` with the observation `m` steps later
//! and the bootstrap weight `g^m (1 - terminated)`. The walk stops at the end of an episode
//! (terminated: no bootstrap; truncated: bootstrap from the cut) and where the successor is not
//! (yet) in the ring. With `n = 1` this is the one-step transition.
//!
//! Two experimental ways of choosing rows live beside the ring (docs/training.md
//! "Experimental settings"): the collision focus (`focus.rs`) and mirroring (`mirror.rs`).
//!
//! Prioritised replay (`experimental.lap_alpha`, off by default): the uniform draws become draws in
//! proportion to each slot's priority ([`crate::priority`]); the learner reports every
//! trained row's TD error back through [`Replay::update_priorities`], by the slots the batch
//! records.

use std::collections::HashMap;

use rand::Rng;

use crate::priority::Priorities;

pub use maca_transport::chunk::TransitionChunk;

mod focus;
mod mirror;

/// A sampled batch, row-major, `b` transitions.
#[derive(Debug, Clone, Default)]
pub struct Batch {
    /// Transitions.
    pub b: usize,
    /// `[b, n, dim]`.
    pub obs: Vec<f32>,
    /// `[b, n]`.
    pub actions: Vec<f32>,
    /// `[b]`.
    pub rewards: Vec<f32>,
    /// `[b, n, dim]`.
    pub next_obs: Vec<f32>,
    /// `[b]`, 1.0 where terminated.
    pub terminated: Vec<f32>,
    /// `[b]`, the weight of the bootstrap value in the TD target: `g^m (1 - terminated)` for
    /// an `m`-step return (`gamma (1 - terminated)` for one step).
    pub discount: Vec<f32>,
    /// `[b]`, the ring slot each row was drawn from (for [`Replay::update_priorities`]; empty
    /// in a batch built by hand).
    pub slots: Vec<usize>,
}

/// No successor (yet).
const NONE: u32 = u32::MAX;

/// Most transitions a ring may hold (slot indices are `u32`; the memory is the real bound:
/// about 1 KB per 3-UAV transition).
pub const MAX_CAPACITY: usize = 50_000_000;

/// FIFO ring of transitions with uniform sampling and n-step returns.
#[derive(Debug, Clone)]
pub struct Replay {
    cap: usize,
    n: usize,
    dim: usize,
    len: usize,
    head: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
    /// Per slot: the episode ended here (terminated or truncated): no walk past it.
    ended: Vec<bool>,
    /// Per slot: the slot of the same stream's next transition, or [`NONE`].
    successor: Vec<u32>,
    /// Per slot: insertion number of what it holds (tells a reused slot from the original).
    seq: Vec<u64>,
    inserted: u64,
    /// Last transition of each stream `(worker, env)`: slot and insertion number.
    last_of_stream: HashMap<(u64, usize), (u32, u64)>,
    n_step: usize,
    gamma: f32,
    focus: Option<focus::Focus>,
    /// `lap_alpha`: per-slot priorities (uniform draws without them).
    prio: Option<Priorities>,
    /// `mirror`: the observation layout and the UAV permutation of the reflection.
    mirror: Option<(maca_sim::ObsLayout, Vec<usize>)>,
}

impl Replay {
    /// An empty ring of `capacity` transitions of `n` UAVs with `dim` observation values
    /// (one-step returns; see [`Replay::with_n_step`]). `capacity` is clamped to
    /// [`MAX_CAPACITY`] (the configuration refuses more).
    pub fn new(capacity: usize, n: usize, dim: usize) -> Self {
        let capacity = capacity.clamp(1, MAX_CAPACITY);
        Self {
            cap: capacity,
            n,
            dim,
            len: 0,
            head: 0,
            obs: vec![0.0; capacity * n * dim],
            actions: vec![0.0; capacity * n],
            rewards: vec![0.0; capacity],
            next_obs: vec![0.0; capacity * n * dim],
            terminated: vec![0.0; capacity],
            ended: vec![false; capacity],
            successor: vec![NONE; capacity],
            seq: vec![0; capacity],
            inserted: 0,
            last_of_stream: HashMap::new(),
            n_step: 1,
            gamma: 0.99,
            focus: None,
            prio: None,
            mirror: None,
        }
    }

    /// Draws slots in proportion to their priority `max(|TD error|, 1)^alpha` from now on
    /// (alpha in (0, 1]; [`crate::priority`]); 0 keeps (or makes) the draws uniform. Slots
    /// already filled start at priority 1.
    pub fn set_priority(&mut self, alpha: f64) {
        self.prio = (alpha > 0.0).then(|| {
            let mut p = Priorities::new(self.cap, alpha.min(1.0));
            for slot in 0..self.len {
                p.inserted(slot);
            }
            p
        });
    }

    /// The priority of every slot's latest TD error: `slots[k]` was trained with error
    /// `errors[k]` (as many as both hold; nothing without priorities). Call it before the
    /// next insert, which may reuse a slot.
    pub fn update_priorities(&mut self, slots: &[usize], errors: &[f32]) {
        if let Some(p) = self.prio.as_mut() {
            for (&slot, &e) in slots.iter().zip(errors) {
                if slot < self.len {
                    p.update(slot, e);
                }
            }
        }
    }

    /// The priorities, if prioritised replay is on.
    pub fn priorities(&self) -> Option<&Priorities> {
        self.prio.as_ref()
    }

    /// Bytes one stored transition of `n` UAVs with `dim` observation values takes (the ring
    /// allocates `capacity` of them up front; the pages fill as transitions arrive).
    pub fn bytes_per_transition(n: usize, dim: usize) -> usize {
        // obs + next_obs + actions as f32, reward and terminated as f32, the end flag, the
        // successor (u32) and the insertion number (u64).
        (2 * n * dim + n) * 4 + 4 + 4 + 1 + 4 + 8
    }

    /// Samples return `n_step`-step returns discounted by `gamma` (`n_step >= 1`).
    #[must_use]
    pub fn with_n_step(mut self, n_step: usize, gamma: f64) -> Self {
        self.n_step = n_step.max(1);
        self.gamma = gamma as f32;
        self
    }

    /// Transitions stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether nothing is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.cap
    }

    /// Appends a validated chunk, overwriting the oldest transitions when full, and links
    /// every row to its predecessor in the same stream.
    pub fn insert(&mut self, c: &TransitionChunk) {
        let (nd, n) = (self.n * self.dim, self.n);
        for k in 0..c.len() {
            let h = self.head;
            self.obs[h * nd..(h + 1) * nd].copy_from_slice(&c.obs[k * nd..(k + 1) * nd]);
            self.next_obs[h * nd..(h + 1) * nd].copy_from_slice(&c.next_obs[k * nd..(k + 1) * nd]);
            self.actions[h * n..(h + 1) * n].copy_from_slice(&c.actions[k * n..(k + 1) * n]);
            self.rewards[h] = c.rewards[k];
            self.terminated[h] = if c.terminated[k] { 1.0 } else { 0.0 };
            self.ended[h] = c.terminated[k] || c.truncated[k];
            self.successor[h] = NONE;
            self.inserted += 1;
            self.seq[h] = self.inserted;
            if c.envs > 0 {
                let slot = h as u32;
                let prev = self
                    .last_of_stream
                    .insert((c.worker_id, k % c.envs), (slot, self.inserted));
                // The predecessor may have left the ring (a stream silent for a whole ring).
                if let Some((p, ps)) = prev
                    && self.seq[p as usize] == ps
                {
                    self.successor[p as usize] = slot;
                }
            }
            self.note_for_focus(c, k, h as u32, self.inserted);
            if let Some(p) = self.prio.as_mut() {
                p.inserted(h);
            }
            self.head = (h + 1) % self.cap;
            self.len = (self.len + 1).min(self.cap);
        }
        // Streams of workers that left stay behind; once there are many, forget those whose
        // last transition has left the ring.
        if self.last_of_stream.len() > 4096 {
            let seq = &self.seq;
            self.last_of_stream
                .retain(|_, (slot, s)| seq[*slot as usize] == *s);
            if let Some(f) = self.focus.as_mut() {
                f.recent
                    .retain(|_, q| q.back().is_some_and(|(slot, s)| seq[*slot as usize] == *s));
            }
        }
    }

    /// The same stream's next transition after `slot`, if it is in the ring.
    fn next_of(&self, slot: usize) -> Option<usize> {
        let nx = self.successor[slot];
        (nx != NONE && self.seq[nx as usize] > self.seq[slot]).then_some(nx as usize)
    }

    /// Samples `b` transitions with replacement into `out`, each as an up to `n_step`-step
    /// return (module docs): uniformly (in proportion to the priorities with `lap_alpha`),
    /// except for the collision focus's share (at random positions in the batch) while it has
    /// tagged transitions.
    pub fn sample_into<R: Rng + ?Sized>(&self, b: usize, rng: &mut R, out: &mut Batch) {
        out.b = b;
        out.obs.clear();
        out.next_obs.clear();
        out.actions.clear();
        out.rewards.clear();
        out.terminated.clear();
        out.discount.clear();
        out.slots.clear();
        if self.len == 0 {
            out.b = 0;
            return;
        }
        let focus = self.focus.as_ref().filter(|f| !f.tagged.is_empty());
        // Exactly `round(share b)` focused rows at uniformly chosen positions (selection
        // sampling), so that a rule over the first rows of a batch (`critic_dropout`) still
        // sees a uniform sample.
        let mut focused = focus.map_or(0, |f| (((b as f64) * f.share).round() as usize).min(b));
        let mut scratch = Vec::new();
        for k in 0..b {
            let tagged = match focus {
                Some(f) if focused > 0 && rng.random_range(0..b - k) < focused => {
                    focused -= 1;
                    let (slot, seq) = f.tagged[rng.random_range(0..f.tagged.len())];
                    // A tagged slot overwritten since holds another transition: draw uniformly.
                    (self.seq[slot as usize] == seq).then_some(slot as usize)
                }
                _ => None,
            };
            let i = tagged.unwrap_or_else(|| self.draw(rng));
            self.push_sample(i, out);
            if self.mirror.is_some() && rng.random_bool(0.5) {
                self.mirror_last(out, &mut scratch);
            }
        }
    }

    /// One slot: by priority with `lap_alpha`, else uniformly (`len > 0`).
    fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> usize {
        match self.prio.as_ref().and_then(|p| p.draw(rng)) {
            // Slots past `len` have priority 0, so this holds unless the sums round oddly.
            Some(i) if i < self.len => i,
            _ => rng.random_range(0..self.len),
        }
    }

    /// Appends the transition at slot `i` as an up to `n_step`-step return.
    fn push_sample(&self, i: usize, out: &mut Batch) {
        let (nd, n) = (self.n * self.dim, self.n);
        out.slots.push(i);
        out.obs.extend_from_slice(&self.obs[i * nd..(i + 1) * nd]);
        out.actions
            .extend_from_slice(&self.actions[i * n..(i + 1) * n]);
        let (mut j, mut ret, mut g) = (i, 0.0f32, 1.0f32);
        for step in 0..self.n_step {
            ret += g * self.rewards[j];
            g *= self.gamma;
            if self.ended[j] || step + 1 == self.n_step {
                break;
            }
            match self.next_of(j) {
                Some(nx) => j = nx,
                None => break,
            }
        }
        out.next_obs
            .extend_from_slice(&self.next_obs[j * nd..(j + 1) * nd]);
        out.rewards.push(ret);
        out.terminated.push(self.terminated[j]);
        out.discount.push(g * (1.0 - self.terminated[j]));
    }
}

#[cfg(test)]
mod tests;
