//! Mirroring (`experimental.mirror`, off by default): in a scenario that the reflection `y -> H - y` maps
//! onto itself ([`maca_sim::Scenario::mirror_permutation`]), each sampled row is, with
//! probability 1/2, replaced by its mirror image: every UAV's observation reflected
//! ([`maca_sim::ObsLayout::mirror_in_place`]), its action negated, the UAVs reordered by the
//! permutation; reward, discount and episode end unchanged. That is a transition the
//! scenario produces as often as the original, so the critic and the actor see twice the
//! situations for the same environment steps, and an escape learned one way round is shown
//! the other way round too.
//!

use super::{Batch, Replay};

impl Replay {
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

    /// Replaces the last row of `out` by its mirror image (module docs); `scratch` is reused
    /// across the rows of a batch.
    pub(super) fn mirror_last(&self, out: &mut Batch, scratch: &mut Vec<f32>) {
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
}
