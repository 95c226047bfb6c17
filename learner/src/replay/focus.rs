//! Collision focus (`experimental.collision_focus`, off by default): the ring also remembers the slots of
//! the last few transitions of every episode that ended in a collision, and a fixed share of
//! each batch is drawn from them (the rest uniformly). The chunk carries no outcome, so a
//! collision is recognised as an episode that terminates while some UAV senses an obstacle in
//! its next observation: a cleared episode ends with every obstacle outside the arena, far
//! beyond the 50 m sensing range of UAVs that fly inside it (with `share_detections` on, every
//! termination would count).
//!

use std::collections::{HashMap, VecDeque};

use super::{Replay, TransitionChunk};

/// What [`Replay::set_collision_focus`] keeps.
#[derive(Debug, Clone)]
pub(super) struct Focus {
    /// Share of each batch drawn from the tagged slots.
    pub(super) share: f64,
    /// Transitions before (and including) a collision that are tagged.
    pub(super) steps: usize,
    /// Offsets of the obstacle slots' presence flags in one UAV's observation.
    pub(super) flags: Vec<usize>,
    /// Per stream: the current episode's last `steps` transitions (slot, insertion number).
    pub(super) recent: HashMap<(u64, usize), VecDeque<(u32, u64)>>,
    /// Tagged transitions, a ring of at most the replay's capacity (slot, insertion number);
    /// an entry whose slot was overwritten since is skipped.
    pub(super) tagged: Vec<(u32, u64)>,
    pub(super) tagged_head: usize,
    /// Episodes that ended in a collision.
    pub(super) collisions: u64,
}

impl Replay {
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

    /// Episodes recognised as ending in a collision and transitions tagged for the focus
    /// (both 0 without it).
    pub fn collision_focus_counts(&self) -> (u64, usize) {
        self.focus
            .as_ref()
            .map_or((0, 0), |f| (f.collisions, f.tagged.len()))
    }

    /// Remembers row `k` of `c`, stored at `slot` with insertion number `seq`, for the
    /// collision focus, and tags its episode's last transitions if it ended in a collision.
    pub(super) fn note_for_focus(&mut self, c: &TransitionChunk, k: usize, slot: u32, seq: u64) {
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
}
