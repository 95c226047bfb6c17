//! The observation layout: which value sits where in a UAV's observation vector (docs/model.md, Observations).
//!
//! Ego block (8): `x/W, y/H, cos psi, sin psi, planned direction (2), (x - x_plan)/D_max,
//! (y - y_plan)/D_max`; then `k_neighbors` neighbour slots and `k_obstacles` obstacle slots,
//! nearest first, each `[present, dx/R, dy/R, vx/v, vy/v, d/R]`, empty slots all zero.
//! The layout is a serde value so a learner can refuse a worker whose layout differs.

use serde::{Deserialize, Serialize};

/// Values in the ego block.
pub const EGO_DIM: usize = 8;
/// Values in one neighbour or obstacle slot.
pub const SLOT_DIM: usize = 6;
/// Ego value that tells an alive UAV (1, the planned direction's x part) from one a collision
/// removed in a scene that removes UAVs (`on_collision = "remove_uav"`; its whole row is 0).
pub const ALIVE_INDEX: usize = 4;
/// Version of the layout definition; bump it when the meaning of any value changes.
pub const LAYOUT_VERSION: u32 = 1;

/// UAV i's share of one step's reward (Eq. 1), `cos(heading error) - |a_i| - deviation / D_max`,
/// read back from its ego block after the step (`cos psi` at offset 2, the deviation from the
/// planned slot over D_max at offsets 6 and 7; the x part is 0 in `lateral` mode) and the action
/// it took. The step's reward is the sum of the shares minus the collision penalty when a
/// collision happened (tested against `MacaEnv::step`). A learner uses it to take one UAV's
/// term out of a replayed reward.
pub fn reward_share(ego: &[f32; EGO_DIM], action: f32) -> f32 {
    ego[2] - action.abs() - ego[6].hypot(ego[7])
}

/// Whether the observation row `row` is an alive UAV's (its [`ALIVE_INDEX`] value is not 0; a
/// removed UAV's row is all zeros, and a row too short to hold the ego block is not alive).
pub fn is_alive(row: &[f32]) -> bool {
    row.get(ALIVE_INDEX).is_some_and(|&v| v != 0.0)
}

/// UAV i's own reward for one step in a scene that removes UAVs (`on_collision =
/// "remove_uav"`), recomputed from its observation rows before (`obs`) and after (`next`) the
/// step and the action it took: `None` when it had been removed before the step (alive flag
/// [`ALIVE_INDEX`] 0: it has no reward to learn from), `-collision_penalty` when the step
/// removed it, else its [`reward_share`]. In such a scene the step's reward is the sum of these
/// over the UAVs (tested against `MacaEnv::step`); the per-UAV critic trains on them.
pub fn agent_reward(obs: &[f32], next: &[f32], action: f32, collision_penalty: f64) -> Option<f32> {
    if obs.len() < EGO_DIM || next.len() < EGO_DIM || !is_alive(obs) {
        return None;
    }
    if !is_alive(next) {
        return Some(-collision_penalty as f32);
    }
    let mut ego = [0.0; EGO_DIM];
    ego.copy_from_slice(&next[..EGO_DIM]);
    Some(reward_share(&ego, action))
}

/// Shape of one UAV's observation vector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub struct ObsLayout {
    /// Version of the layout definition ([`LAYOUT_VERSION`]).
    pub version: u32,
    /// Values in the ego block.
    pub ego: usize,
    /// Neighbour slots.
    pub k_neighbors: usize,
    /// Obstacle slots.
    pub k_obstacles: usize,
    /// Values per slot.
    pub slot: usize,
    /// Total dimension.
    pub dim: usize,
}

impl ObsLayout {
    /// The layout with `k_neighbors` and `k_obstacles` slots.
    pub fn new(k_neighbors: usize, k_obstacles: usize) -> Self {
        Self {
            version: LAYOUT_VERSION,
            ego: EGO_DIM,
            k_neighbors,
            k_obstacles,
            slot: SLOT_DIM,
            dim: EGO_DIM + SLOT_DIM * (k_neighbors + k_obstacles),
        }
    }

    /// Offset of neighbour slot `k` in the vector.
    pub fn neighbor_offset(&self, k: usize) -> usize {
        self.ego + self.slot * k
    }

    /// Offset of obstacle slot `k` in the vector.
    pub fn obstacle_offset(&self, k: usize) -> usize {
        self.ego + self.slot * (self.k_neighbors + k)
    }

    /// Reflects one UAV's observation in place across the arena's horizontal midline
    /// (`y -> H - y`): `y/H` becomes `1 - y/H`, and every lateral component changes sign
    /// (`sin psi`, the planned direction's, the deviation's, each slot's `dy` and `vy`).
    /// Presence flags, distances and every `x` component are unchanged. Paired with negated
    /// actions (a turn to the left becomes one to the right) and, for the joint observation,
    /// the UAVs permuted by [`crate::Scenario::mirror_permutation`], this maps a transition of
    /// a mirror-symmetric scenario to the transition of its mirror image (tested against the
    /// environment). A vector shorter than [`ObsLayout::dim`] is left as it is.
    pub fn mirror_in_place(&self, obs: &mut [f32]) {
        if obs.len() < self.dim || self.ego < EGO_DIM || self.slot < SLOT_DIM {
            return;
        }
        obs[1] = 1.0 - obs[1];
        for k in [3, 5, 7] {
            obs[k] = -obs[k];
        }
        for k in 0..self.k_neighbors + self.k_obstacles {
            let off = self.ego + self.slot * k;
            obs[off + 2] = -obs[off + 2];
            obs[off + 4] = -obs[off + 4];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirroring_an_observation_by_hand() {
        // One neighbour slot and one obstacle slot: dimension 8 + 12 = 20.
        let lay = ObsLayout::new(1, 1);
        let mut o: Vec<f32> = (0..20).map(|k| k as f32 * 0.125).collect();
        lay.mirror_in_place(&mut o);
        let mut want: Vec<f32> = (0..20).map(|k| k as f32 * 0.125).collect();
        want[1] = 1.0 - 0.125;
        for k in [3, 5, 7, 8 + 2, 8 + 4, 14 + 2, 14 + 4] {
            want[k] = -want[k];
        }
        assert_eq!(o, want);
        // Twice is the identity (y/H = 0.125 is exact in binary).
        lay.mirror_in_place(&mut o);
        assert_eq!(o, (0..20).map(|k| k as f32 * 0.125).collect::<Vec<_>>());
        // Too short: untouched.
        let mut short = vec![0.5f32; 10];
        lay.mirror_in_place(&mut short);
        assert_eq!(short, vec![0.5f32; 10]);
    }

    #[test]
    fn agent_reward_by_hand() {
        let mut alive = [0.0f32; 10];
        alive[ALIVE_INDEX] = 1.0;
        let mut next = alive;
        next[2] = 0.8;
        next[6] = 0.3;
        next[7] = 0.4;
        // 0.8 - |-0.5| - hypot(0.3, 0.4) = -0.2.
        let r = agent_reward(&alive, &next, -0.5, 10.0).unwrap();
        assert!((r + 0.2).abs() < 1e-6, "{r}");
        let removed = [0.0f32; 10];
        assert_eq!(agent_reward(&alive, &removed, 0.3, 10.0), Some(-10.0));
        assert_eq!(agent_reward(&removed, &removed, 0.3, 10.0), None);
        assert_eq!(agent_reward(&alive[..4], &next, 0.0, 1.0), None);
    }
}
