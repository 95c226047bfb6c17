//! The fused update's scratch buffers, grown to the largest batch seen and reused.

use maca_policy::fused::{Activations, Deltas};

/// Buffers of one update, grown to the largest batch seen and reused.
#[derive(Debug, Default)]
pub(super) struct Workspace {
    /// Critic input at `(obs, actions)`, `[b, critic input]`.
    pub(super) x: Vec<f32>,
    /// Critic input at `(next_obs, target actions)`.
    pub(super) x_next: Vec<f32>,
    /// Target actions, then the greedy actions `mu(o)`, `[b n]`.
    pub(super) act: Vec<f32>,
    pub(super) noise: Vec<f32>,
    pub(super) y: Vec<f32>,
    pub(super) q: Vec<f32>,
    pub(super) dq: Vec<f32>,
    pub(super) actor: Activations,
    pub(super) critic: Activations,
    pub(super) critic2: Activations,
    pub(super) deltas: Deltas,
    pub(super) g_actor: Vec<f32>,
    pub(super) g_critic: Vec<f32>,
    pub(super) g_critic2: Vec<f32>,
    /// First-layer pre-activations of the critic at the replayed actions, `[b, hidden]`.
    pub(super) base: Vec<f32>,
    /// The critic's first-layer weight columns of each agent's action, `[n, hidden]`.
    pub(super) cols: Vec<f32>,
    pub(super) dmu: Vec<f32>,
    /// `actor_search`: the critic at the searched actions, and per row the best value and
    /// action found.
    pub(super) search: Activations,
    pub(super) best_q: Vec<f32>,
    pub(super) best_a: Vec<f32>,
    /// `critic_dropout`: the agent each batch row trains without (`n` = none), `[b]`.
    pub(super) drop: Vec<usize>,
    /// `lap_alpha`: each row's TD error of the last critic step, the larger of the twin
    /// critics' `|q - y|`, `[b]` (empty when it is off).
    pub(super) td_rows: Vec<f32>,
}

pub(super) fn grow(v: &mut Vec<f32>, len: usize) {
    if v.len() < len {
        v.resize(len, 0.0);
    }
}
