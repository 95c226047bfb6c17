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
//! Collision focus (`collision_focus`, off by default): the ring also remembers the slots of
//! the last few transitions of every episode that ended in a collision, and a fixed share of
//! each batch is drawn from them (the rest uniformly). The chunk carries no outcome, so a
//! collision is recognised as an episode that terminates while some UAV senses an obstacle in
//! its next observation: a cleared episode ends with every obstacle outside the arena, far
//! beyond the 50 m sensing range of UAVs that fly inside it (with `share_detections` on, every
//! termination would count).
//!
//! Mirroring (`mirror`, off by default): in a scenario that the reflection `y -> H - y` maps
//! onto itself ([`maca_sim::Scenario::mirror_permutation`]), each sampled row is, with
//! probability 1/2, replaced by its mirror image: every UAV's observation reflected
//! ([`maca_sim::ObsLayout::mirror_in_place`]), its action negated, the UAVs reordered by the
//! permutation; reward, discount and episode end unchanged. That is a transition the
//! scenario produces as often as the original, so the critic and the actor see twice the
//! situations for the same environment steps, and an escape learned one way round is shown
//! the other way round too.
//!
//! Prioritised replay (`lap_alpha`, off by default): the uniform draws become draws in
//! proportion to each slot's priority ([`crate::priority`]); the learner reports every
//! trained row's TD error back through [`Replay::update_priorities`], by the slots the batch
//! records.

use std::collections::{HashMap, VecDeque};

use rand::Rng;

use crate::priority::Priorities;

pub use maca_transport::chunk::TransitionChunk;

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
    focus: Option<Focus>,
    /// `lap_alpha`: per-slot priorities (uniform draws without them).
    prio: Option<Priorities>,
    /// `mirror`: the observation layout and the UAV permutation of the reflection.
    mirror: Option<(maca_sim::ObsLayout, Vec<usize>)>,
}

/// What [`Replay::set_collision_focus`] keeps.
#[derive(Debug, Clone)]
struct Focus {
    /// Share of each batch drawn from the tagged slots.
    share: f64,
    /// Transitions before (and including) a collision that are tagged.
    steps: usize,
    /// Offsets of the obstacle slots' presence flags in one UAV's observation.
    flags: Vec<usize>,
    /// Per stream: the current episode's last `steps` transitions (slot, insertion number).
    recent: HashMap<(u64, usize), VecDeque<(u32, u64)>>,
    /// Tagged transitions, a ring of at most the replay's capacity (slot, insertion number);
    /// an entry whose slot was overwritten since is skipped.
    tagged: Vec<(u32, u64)>,
    tagged_head: usize,
    /// Episodes that ended in a collision.
    collisions: u64,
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

    /// Draws `share` (in (0, 1)) of every batch from the last `steps` transitions of episodes
    /// that ended in a collision (module docs); `obstacle_flags` are the offsets of the
    /// obstacle slots' presence flags in one UAV's observation
    /// (`maca_sim::ObsLayout::obstacle_offset`). A share of 0 (or no flags) leaves sampling
    /// uniform.
    pub fn set_collision_focus(&mut self, share: f64, steps: usize, obstacle_flags: Vec<usize>) {
        let flags: Vec<usize> = obstacle_flags
            .into_iter()
            .filter(|&f| f < self.dim)
            .collect();
        self.focus = (share > 0.0 && !flags.is_empty()).then(|| Focus {
            share: share.min(1.0),
            steps: steps.max(1),
            flags,
            recent: HashMap::new(),
            tagged: Vec::new(),
            tagged_head: 0,
            collisions: 0,
        });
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

    /// Mirrors half of the sampled rows from now on (module docs): `layout` is the
    /// observations', `perm` the scenario's [`maca_sim::Scenario::mirror_permutation`]. `None`,
    /// or a layout or permutation that does not fit the ring's rows, turns it off.
    pub fn set_mirror(&mut self, mirror: Option<(maca_sim::ObsLayout, Vec<usize>)>) {
        self.mirror = mirror.filter(|(lay, perm)| {
            let mut seen = vec![false; perm.len()];
            lay.dim == self.dim
                && perm.len() == self.n
                && perm
                    .iter()
                    .all(|&j| j < self.n && !std::mem::replace(&mut seen[j], true))
        });
    }

    /// Whether sampled rows are mirrored.
    pub fn mirrors(&self) -> bool {
        self.mirror.is_some()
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

    /// Episodes recognised as ending in a collision and transitions tagged for the focus
    /// (both 0 without it).
    pub fn collision_focus_counts(&self) -> (u64, usize) {
        self.focus
            .as_ref()
            .map_or((0, 0), |f| (f.collisions, f.tagged.len()))
    }

    /// Remembers row `k` of `c`, stored at `slot` with insertion number `seq`, for the
    /// collision focus, and tags its episode's last transitions if it ended in a collision.
    fn note_for_focus(&mut self, c: &TransitionChunk, k: usize, slot: u32, seq: u64) {
        let (n, dim, cap) = (self.n, self.dim, self.cap);
        let Some(f) = self.focus.as_mut() else {
            return;
        };
        let key = (
            c.worker_id,
            if c.envs > 0 { k % c.envs } else { usize::MAX },
        );
        let recent = f.recent.entry(key).or_default();
        if c.envs == 0 {
            // Rows of an unknown interleaving: only the row itself can be tagged.
            recent.clear();
        }
        recent.push_back((slot, seq));
        while recent.len() > f.steps {
            recent.pop_front();
        }
        let ended = c.terminated[k] || c.truncated[k];
        let senses = || {
            c.next_obs[k * n * dim..(k + 1) * n * dim]
                .chunks_exact(dim)
                .any(|o| f.flags.iter().any(|&off| o[off] > 0.5))
        };
        if c.terminated[k] && senses() {
            f.collisions += 1;
            for &entry in recent.iter() {
                if f.tagged.len() < cap {
                    f.tagged.push(entry);
                } else {
                    f.tagged[f.tagged_head] = entry;
                    f.tagged_head = (f.tagged_head + 1) % cap;
                }
            }
        }
        if ended {
            f.recent.remove(&key);
        }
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

    /// Replaces the last row of `out` by its mirror image (module docs); `scratch` is reused
    /// across the rows of a batch.
    fn mirror_last(&self, out: &mut Batch, scratch: &mut Vec<f32>) {
        let Some((lay, perm)) = &self.mirror else {
            return;
        };
        let (n, d) = (self.n, self.dim);
        let (row_obs, row_act) = (out.obs.len() - n * d, out.actions.len() - n);
        scratch.resize(n * d, 0.0);
        for obs in [&mut out.obs, &mut out.next_obs] {
            let row = &mut obs[row_obs..];
            for (i, &j) in perm.iter().enumerate() {
                let to = &mut scratch[j * d..(j + 1) * d];
                to.copy_from_slice(&row[i * d..(i + 1) * d]);
                lay.mirror_in_place(to);
            }
            row.copy_from_slice(scratch);
        }
        let actions = &mut out.actions[row_act..];
        for (i, &j) in perm.iter().enumerate() {
            scratch[j] = -actions[i];
        }
        actions.copy_from_slice(&scratch[..n]);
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
mod tests {
    use super::*;

    pub(crate) fn chunk(t: usize, n: usize, dim: usize, base: f32) -> TransitionChunk {
        TransitionChunk {
            worker_id: 1,
            policy_version: 0,
            n,
            dim,
            obs: (0..t * n * dim).map(|k| base + k as f32 * 1e-3).collect(),
            actions: vec![0.5; t * n],
            eas: vec![false; t * n],
            rewards: (0..t).map(|k| base + k as f32).collect(),
            next_obs: vec![0.25; t * n * dim],
            terminated: (0..t).map(|k| k % 2 == 0).collect(),
            truncated: vec![false; t],
            envs: 0,
        }
    }

    #[test]
    fn validation_refuses_bad_chunks() {
        let good = chunk(4, 3, 38, 0.0);
        assert!(good.validate(3, 38).is_ok());
        assert!(good.validate(2, 38).is_err());
        let mut c = good.clone();
        c.obs.pop();
        assert!(
            matches!(c.validate(3, 38), Err(maca_transport::TransportError::InvalidChunk(m)) if m.contains("obs"))
        );
        let mut c = good.clone();
        c.next_obs[5] = f32::NAN;
        assert!(c.validate(3, 38).is_err());
        let mut c = good.clone();
        c.actions[0] = 1.5;
        assert!(c.validate(3, 38).is_err());
        let mut c = good;
        c.rewards[1] = f32::INFINITY;
        assert!(c.validate(3, 38).is_err());
    }

    #[test]
    fn ring_overwrites_the_oldest() {
        let mut r = Replay::new(5, 1, 2);
        r.insert(&chunk(3, 1, 2, 0.0));
        assert_eq!(r.len(), 3);
        r.insert(&chunk(4, 1, 2, 100.0));
        assert_eq!(r.len(), 5);
        // Rewards now: slots 0,1 hold 102,103 (overwritten), 2 holds 2, 3,4 hold 100,101.
        assert_eq!(r.rewards, vec![102.0, 103.0, 2.0, 100.0, 101.0]);
        let mut rng = rand::rngs::StdRng::seed_from_u64(0);
        let mut b = Batch::default();
        r.sample_into(64, &mut rng, &mut b);
        assert_eq!(b.obs.len(), 64 * 2);
        assert!(
            b.rewards
                .iter()
                .all(|x| [102.0, 103.0, 2.0, 100.0, 101.0].contains(x))
        );
    }

    /// `steps` pool steps of `envs` environments (1 UAV, 1 value): row `t * envs + e` has
    /// observation `100 e + t`, next observation `100 e + t + 1` and reward `r(e, t)`.
    fn stream_chunk(
        worker: u64,
        envs: usize,
        t0: usize,
        steps: usize,
        r: impl Fn(usize, usize) -> f32,
        end: impl Fn(usize, usize) -> (bool, bool),
    ) -> TransitionChunk {
        let mut c = TransitionChunk {
            worker_id: worker,
            n: 1,
            dim: 1,
            envs,
            ..Default::default()
        };
        for t in t0..t0 + steps {
            for e in 0..envs {
                c.obs.push((100 * e + t) as f32);
                c.next_obs.push((100 * e + t + 1) as f32);
                c.actions.push(0.0);
                c.eas.push(false);
                c.rewards.push(r(e, t));
                let (term, trunc) = end(e, t);
                c.terminated.push(term);
                c.truncated.push(trunc);
            }
        }
        c
    }

    /// Every distinct sample, keyed by its observation: (reward, next obs, terminated,
    /// discount).
    fn samples(r: &Replay) -> std::collections::BTreeMap<i64, (f32, f32, f32, f32)> {
        let mut rng = rand::rngs::StdRng::seed_from_u64(1);
        let mut b = Batch::default();
        r.sample_into(4096, &mut rng, &mut b);
        let mut m = std::collections::BTreeMap::new();
        for k in 0..b.b {
            m.insert(
                b.obs[k] as i64,
                (b.rewards[k], b.next_obs[k], b.terminated[k], b.discount[k]),
            );
        }
        m
    }

    #[test]
    fn n_step_returns_follow_one_stream_and_stop_at_episode_ends() {
        // One stream, rewards 1, 2, 3, 4; n = 3, gamma 0.5, in chunks of 2 steps (the links
        // cross chunk boundaries).
        let mut r = Replay::new(16, 1, 1).with_n_step(3, 0.5);
        let none = |_, _| (false, false);
        r.insert(&stream_chunk(7, 1, 0, 2, |_, t| (t + 1) as f32, none));
        r.insert(&stream_chunk(7, 1, 2, 2, |_, t| (t + 1) as f32, none));
        let m = samples(&r);
        // 1 + 0.5 * 2 + 0.25 * 3, bootstrapped from obs 3 with 0.5^3.
        assert_eq!(m[&0], (2.75, 3.0, 0.0, 0.125));
        assert_eq!(m[&1], (2.0 + 1.5 + 1.0, 4.0, 0.0, 0.125));
        // The successor of the last transitions has not arrived: shorter returns.
        assert_eq!(m[&2], (3.0 + 2.0, 4.0, 0.0, 0.25));
        assert_eq!(m[&3], (4.0, 4.0, 0.0, 0.5));

        // Terminated at t = 1: no bootstrap, nothing of the next episode.
        let mut r = Replay::new(16, 1, 1).with_n_step(3, 0.5);
        r.insert(&stream_chunk(
            7,
            1,
            0,
            4,
            |_, t| (t + 1) as f32,
            |_, t| (t == 1, false),
        ));
        let m = samples(&r);
        assert_eq!(m[&0], (1.0 + 1.0, 2.0, 1.0, 0.0));
        assert_eq!(m[&1], (2.0, 2.0, 1.0, 0.0));
        // Truncated at t = 1: the return stops there and bootstraps from the cut.
        let mut r = Replay::new(16, 1, 1).with_n_step(3, 0.5);
        r.insert(&stream_chunk(
            7,
            1,
            0,
            4,
            |_, t| (t + 1) as f32,
            |_, t| (false, t == 1),
        ));
        let m = samples(&r);
        assert_eq!(m[&0], (2.0, 2.0, 0.0, 0.25));
        assert_eq!(m[&2], (3.0 + 2.0, 4.0, 0.0, 0.25));
    }

    #[test]
    fn n_step_streams_are_per_worker_and_environment() {
        // Two workers with two environments each, interleaved; environment e of worker w has
        // rewards 10 w + e at every step.
        let mut r = Replay::new(64, 1, 1).with_n_step(2, 0.5);
        let none = |_, _| (false, false);
        for t0 in [0, 2] {
            r.insert(&stream_chunk(1, 2, t0, 2, |e, _| (10 + e) as f32, none));
            r.insert(&stream_chunk(2, 2, t0, 2, |e, _| (20 + e) as f32, none));
        }
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        let mut b = Batch::default();
        r.sample_into(2048, &mut rng, &mut b);
        for k in 0..b.b {
            let (o, nx, rew) = (b.obs[k], b.next_obs[k], b.rewards[k]);
            // Never a link into another stream: the next observation is 1 or 2 steps later in
            // the same environment, and the reward is that stream's own.
            let steps = (nx - o) as i32;
            assert!(steps == 1 || steps == 2, "obs {o} -> {nx}");
            let own = (rew / if steps == 2 { 1.5 } else { 1.0 }).round() as i32;
            assert!([10, 11, 20, 21].contains(&own), "reward {rew} from {o}");
            // Workers 1 and 2 have the same observations; their rewards tell them apart.
            assert_eq!(b.discount[k], 0.5f32.powi(steps));
        }
    }

    #[test]
    fn a_predecessor_that_left_the_ring_is_not_linked() {
        // Capacity 4: stream A writes one transition, stream B fills the ring past it, then A
        // continues; the slot A's first transition had now holds B's, which must not gain a
        // link to A's second.
        let mut r = Replay::new(4, 1, 1).with_n_step(3, 0.5);
        let none = |_, _| (false, false);
        r.insert(&stream_chunk(1, 1, 0, 1, |_, _| 1.0, none));
        r.insert(&stream_chunk(2, 1, 50, 4, |_, _| 2.0, none));
        r.insert(&stream_chunk(1, 1, 1, 1, |_, _| 1.0, none));
        let m = samples(&r);
        // B's transitions at obs 51, 52, 53 (50 was overwritten by A's second): 53's chain
        // ends at the ring's newest B transition.
        assert_eq!(m[&53], (2.0, 54.0, 0.0, 0.5));
        assert_eq!(m[&52], (2.0 + 1.0, 54.0, 0.0, 0.25));
        assert_eq!(m[&1], (1.0, 2.0, 0.0, 0.5));
        assert!(!m.contains_key(&0) && !m.contains_key(&50));
    }

    /// One environment of worker 3, 1 UAV, observation `[t, flag]`: episodes of the given
    /// lengths back to back, each ending `terminated`; the last next observation of episode
    /// `e` has the obstacle flag `collided[e]`. Observations number the steps over all
    /// episodes.
    fn episodes_chunk(lengths: &[usize], collided: &[bool]) -> TransitionChunk {
        let mut c = TransitionChunk {
            worker_id: 3,
            n: 1,
            dim: 2,
            envs: 1,
            ..Default::default()
        };
        let mut t = 0;
        for (&len, &hit) in lengths.iter().zip(collided) {
            for k in 0..len {
                let last = k + 1 == len;
                c.obs.extend([t as f32, 0.0]);
                c.next_obs
                    .extend([(t + 1) as f32, if last && hit { 1.0 } else { 0.0 }]);
                c.actions.push(0.0);
                c.eas.push(false);
                c.rewards.push(1.0);
                c.terminated.push(last);
                c.truncated.push(false);
                t += 1;
            }
        }
        c
    }

    #[test]
    fn collision_focus_draws_its_share_from_the_steps_before_collisions() {
        // Episodes of 10, 6 and 10 steps (observations 0-9, 10-15, 16-25): the first and the
        // last end in a collision (the obstacle flag at offset 1 set), the middle one clears.
        let mut r = Replay::new(64, 1, 2);
        r.set_collision_focus(0.5, 3, vec![1]);
        r.insert(&episodes_chunk(&[10, 6, 10], &[true, false, true]));
        assert_eq!(r.collision_focus_counts(), (2, 6));
        let tagged = [7, 8, 9, 23, 24, 25];
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let mut b = Batch::default();
        r.sample_into(1000, &mut rng, &mut b);
        assert_eq!(b.b, 1000);
        let is_tagged = |k: usize| tagged.contains(&(b.obs[2 * k] as i32));
        // 500 focused rows plus the uniform half's 6 / 26 of 500 (115 expected).
        let n_tagged = (0..1000).filter(|&k| is_tagged(k)).count();
        assert!((560..680).contains(&n_tagged), "{n_tagged}");
        // At random positions: both halves of the batch hold their part.
        let first_half = (0..500).filter(|&k| is_tagged(k)).count();
        assert!((230..380).contains(&first_half), "{first_half}");
        // Every tagged step is drawn, the cleared episode's end only as often as uniform
        // sampling draws it (1 / 26 of 500, about 19).
        for t in tagged {
            assert!((0..1000).any(|k| b.obs[2 * k] as i32 == t), "step {t}");
        }
        let cleared_end = (0..1000).filter(|&k| b.obs[2 * k] as i32 == 15).count();
        assert!(cleared_end < 45, "{cleared_end}");
    }

    #[test]
    fn collision_focus_off_or_without_flags_samples_exactly_as_uniform() {
        let chunk = episodes_chunk(&[10, 6], &[true, false]);
        let draw = |r: &Replay| {
            let mut rng = rand::rngs::StdRng::seed_from_u64(9);
            let mut b = Batch::default();
            r.sample_into(256, &mut rng, &mut b);
            b.obs
        };
        let mut plain = Replay::new(64, 1, 2);
        plain.insert(&chunk);
        for (share, flags) in [(0.0, vec![1]), (0.5, vec![]), (0.5, vec![7])] {
            let mut r = Replay::new(64, 1, 2);
            r.set_collision_focus(share, 3, flags);
            r.insert(&chunk);
            assert_eq!(r.collision_focus_counts(), (0, 0));
            assert_eq!(draw(&r), draw(&plain));
        }
    }

    #[test]
    fn collision_focus_skips_tagged_slots_the_ring_has_overwritten() {
        // Capacity 8: a 4-step collision episode, then 8 steps of a clearing one overwrite it.
        let mut r = Replay::new(8, 1, 2);
        r.set_collision_focus(0.9, 4, vec![1]);
        r.insert(&episodes_chunk(&[4], &[true]));
        assert_eq!(r.collision_focus_counts(), (1, 4));
        r.insert(&episodes_chunk(&[8], &[false]));
        let mut rng = rand::rngs::StdRng::seed_from_u64(3);
        let mut b = Batch::default();
        r.sample_into(200, &mut rng, &mut b);
        // Every row is a transition of the ring now (the second chunk's, observations 0-7 of
        // its own numbering, next observation flag 0): none of the overwritten episode.
        assert_eq!(b.b, 200);
        assert!(b.next_obs.chunks(2).all(|o| o[1] == 0.0));
    }

    #[test]
    fn priorities_off_sample_exactly_as_before_and_slots_name_the_rows() {
        let chunk = stream_chunk(1, 1, 0, 40, |_, t| t as f32, |_, _| (false, false));
        let draw = |r: &Replay| {
            let mut rng = rand::rngs::StdRng::seed_from_u64(4);
            let mut b = Batch::default();
            r.sample_into(128, &mut rng, &mut b);
            b
        };
        let mut plain = Replay::new(64, 1, 1);
        plain.insert(&chunk);
        let mut off = Replay::new(64, 1, 1);
        off.set_priority(0.0);
        off.insert(&chunk);
        assert!(off.priorities().is_none());
        let (a, b) = (draw(&plain), draw(&off));
        assert_eq!(a.obs, b.obs);
        assert_eq!(a.slots, b.slots);
        // Slot k holds observation k (one stream, 40 rows into an empty ring).
        assert_eq!(a.slots.len(), 128);
        for (slot, obs) in a.slots.iter().zip(&a.obs) {
            assert_eq!(*slot as f32, *obs);
        }
    }

    #[test]
    fn priorities_steer_the_draws_and_new_rows_enter_at_the_largest() {
        let mut r = Replay::new(8, 1, 1);
        r.set_priority(1.0);
        r.insert(&stream_chunk(
            1,
            1,
            0,
            4,
            |_, t| t as f32,
            |_, _| (false, false),
        ));
        let p = |r: &Replay, s: usize| r.priorities().map_or(-1.0, |p| p.get(s));
        assert_eq!((p(&r, 0), p(&r, 3), p(&r, 4)), (1.0, 1.0, 0.0));
        // Errors 0.2 (floored to 1), 1, 1, 7: slot 3 is drawn 7 times in 10.
        r.update_priorities(&[0, 1, 2, 3], &[0.2, -1.0, 1.0, 7.0]);
        let mut rng = rand::rngs::StdRng::seed_from_u64(2);
        let mut b = Batch::default();
        r.sample_into(20_000, &mut rng, &mut b);
        let threes = b.slots.iter().filter(|&&s| s == 3).count() as f64 / 20_000.0;
        assert!((threes - 0.7).abs() < 0.015, "{threes}");
        assert!(b.slots.iter().all(|&s| s < 4));
        // A new row enters at 7, the largest so far; a slot past the ring's rows is ignored.
        r.insert(&stream_chunk(1, 1, 4, 1, |_, _| 0.0, |_, _| (false, false)));
        assert_eq!(p(&r, 4), 7.0);
        r.update_priorities(&[6], &[100.0]);
        assert_eq!(
            (p(&r, 6), r.priorities().map(Priorities::max)),
            (0.0, Some(7.0))
        );
        // Turned on over a filled ring: every stored row at 1.
        let mut late = Replay::new(8, 1, 1);
        late.insert(&stream_chunk(1, 1, 0, 3, |_, _| 0.0, |_, _| (false, false)));
        late.set_priority(0.4);
        assert_eq!((p(&late, 2), p(&late, 3)), (1.0, 0.0));
    }

    #[test]
    fn mirroring_reflects_and_reorders_about_half_of_the_rows() {
        // Two UAVs with the ego block only (dimension 8), swapped by the reflection.
        let lay = maca_sim::ObsLayout::new(0, 0);
        let (n, d) = (2, lay.dim);
        let mut c = chunk(6, n, d, 0.0);
        c.actions = (0..12).map(|k| k as f32 / 16.0).collect();
        let mut r = Replay::new(16, n, d);
        r.insert(&c);
        // A layout or permutation that does not fit is refused.
        r.set_mirror(Some((maca_sim::ObsLayout::new(1, 0), vec![1, 0])));
        assert!(!r.mirrors());
        r.set_mirror(Some((lay, vec![0, 0])));
        assert!(!r.mirrors());
        r.set_mirror(Some((lay, vec![1, 0])));
        assert!(r.mirrors());
        let mut rng = rand::rngs::StdRng::seed_from_u64(8);
        let mut b = Batch::default();
        r.sample_into(400, &mut rng, &mut b);
        let mirror = |o: &[f32]| {
            let mut m = o.to_vec();
            lay.mirror_in_place(&mut m);
            m
        };
        let mut mirrored = 0;
        for k in 0..400 {
            let slot = b.slots[k];
            let (obs, next) = (
                &c.obs[slot * 16..(slot + 1) * 16],
                &c.next_obs[slot * 16..(slot + 1) * 16],
            );
            let (got, got_next) = (
                &b.obs[k * 16..(k + 1) * 16],
                &b.next_obs[k * 16..(k + 1) * 16],
            );
            let act = &c.actions[slot * 2..slot * 2 + 2];
            let got_act = &b.actions[k * 2..k * 2 + 2];
            if got == obs {
                assert_eq!((got_next, got_act), (next, act));
            } else {
                mirrored += 1;
                // UAV 0's block is UAV 1's reflected, and the other way round.
                assert_eq!(&got[..8], mirror(&obs[8..]).as_slice());
                assert_eq!(&got[8..], mirror(&obs[..8]).as_slice());
                assert_eq!(&got_next[..8], mirror(&next[8..]).as_slice());
                assert_eq!(got_act, &[-act[1], -act[0]]);
            }
            assert_eq!(b.rewards[k], c.rewards[slot]);
        }
        assert!((160..240).contains(&mirrored), "{mirrored} of 400");
        r.set_mirror(None);
        assert!(!r.mirrors());
    }

    #[test]
    fn one_step_is_the_plain_transition() {
        let mut r = Replay::new(16, 1, 1);
        r.insert(&stream_chunk(
            1,
            1,
            0,
            3,
            |_, t| t as f32,
            |_, t| (t == 2, false),
        ));
        let m = samples(&r);
        assert_eq!(m[&0], (0.0, 1.0, 0.0, 0.99));
        assert_eq!(m[&2], (2.0, 3.0, 1.0, 0.0));
    }

    #[test]
    fn a_chunk_that_is_not_whole_steps_is_refused() {
        let mut c = stream_chunk(1, 2, 0, 2, |_, _| 0.0, |_, _| (false, false));
        assert!(c.validate(1, 1).is_ok());
        c.envs = 3;
        assert!(c.validate(1, 1).is_err());
    }

    use rand::SeedableRng;
}
