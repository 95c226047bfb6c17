//! Loss-adjusted prioritised replay (LAP; Fujimoto, Meger and Precup, "An Equivalence between
//! Loss Functions and Non-Uniform Sampling in Experience Replay", NeurIPS 2020), `lap_alpha`.
//!
//! Each stored transition has a priority `p = max(|delta|, 1)^alpha`, where `delta` is its
//! latest TD error (the larger of the twin critics'); a batch row is drawn with probability
//! `p / sum(p)`. New transitions enter with the largest priority given so far, so every one
//! is seen soon after it arrives. With the floor of 1, transitions the critic already fits to
//! within one reward unit are drawn uniformly among themselves; the critic's loss becomes a
//! Huber loss of threshold 1 (quadratic below, linear above), which is what lets LAP drop the
//! importance-sampling weights of the original prioritised replay: for an error above 1 the
//! expected gradient is `p sign(delta)` instead of the squared loss's `delta`.
//!
//! Why here: at 4U2O what decides a run is a few steps of one episode in six (two obstacles
//! that make a wall, docs/training.md "Where a policy fails"); uniform replay shows the critic
//! those states as rarely as they occur, while their TD errors (a collision ends the episode,
//! so its bootstrap drops from ~100 to 0) are the largest in the ring.

use rand::Rng;

/// The priority floor: TD errors below it count as 1 (and the Huber loss is quadratic there).
pub const MIN_ERROR: f64 = 1.0;

/// A binary sum tree over a fixed number of leaves: set a leaf's weight, read the total, and
/// find the leaf in which a running sum crosses a value, each in `O(log leaves)`.
#[derive(Debug, Clone)]
pub struct SumTree {
    /// Leaves, rounded up to a power of two.
    size: usize,
    /// `nodes[1]` is the root, `nodes[k]` = `nodes[2k] + nodes[2k + 1]`, leaves at
    /// `size..2 size`.
    nodes: Vec<f64>,
}

impl SumTree {
    /// `leaves` leaves of weight 0.
    pub fn new(leaves: usize) -> Self {
        let size = leaves.max(1).next_power_of_two();
        Self {
            size,
            nodes: vec![0.0; 2 * size],
        }
    }

    /// Sum of every weight.
    pub fn total(&self) -> f64 {
        self.nodes[1]
    }

    /// The weight of leaf `i` (0 past the end).
    pub fn get(&self, i: usize) -> f64 {
        self.nodes.get(self.size + i).copied().unwrap_or(0.0)
    }

    /// Sets leaf `i` (ignored past the end) to `w` and recomputes its ancestors from their
    /// children, so no rounding error accumulates over many updates.
    pub fn set(&mut self, i: usize, w: f64) {
        if i >= self.size {
            return;
        }
        let mut k = self.size + i;
        self.nodes[k] = w;
        while k > 1 {
            k /= 2;
            self.nodes[k] = self.nodes[2 * k] + self.nodes[2 * k + 1];
        }
    }

    /// The leaf `i` with `sum(w_0..w_i) <= u < sum(w_0..=w_i)` for `u` in `[0, total)`. Where
    /// rounding would step into a subtree of weight 0 it stays in the other one, so the leaf
    /// found has a positive weight whenever the total is positive.
    pub fn find(&self, mut u: f64) -> usize {
        let mut k = 1;
        while k < self.size {
            let left = self.nodes[2 * k];
            if (u < left && left > 0.0) || self.nodes[2 * k + 1] <= 0.0 {
                k *= 2;
            } else {
                u -= left;
                k = 2 * k + 1;
            }
        }
        k - self.size
    }
}

/// The priorities of a replay ring's slots.
#[derive(Debug, Clone)]
pub struct Priorities {
    alpha: f64,
    tree: SumTree,
    /// The largest priority given so far (what a new transition gets).
    max: f64,
}

impl Priorities {
    /// Priorities for `capacity` slots with exponent `alpha` (in (0, 1]); every slot starts at
    /// weight 0 (empty).
    pub fn new(capacity: usize, alpha: f64) -> Self {
        Self {
            alpha,
            tree: SumTree::new(capacity),
            max: 1.0,
        }
    }

    /// `max(|error|, 1)^alpha`.
    pub fn priority(&self, error: f32) -> f64 {
        f64::from(error.abs()).max(MIN_ERROR).powf(self.alpha)
    }

    /// A transition was written to `slot`: it gets the largest priority so far.
    pub fn inserted(&mut self, slot: usize) {
        self.tree.set(slot, self.max);
    }

    /// `slot`'s transition was trained on with TD error `error` (a non-finite one is
    /// ignored: the slot keeps its priority).
    pub fn update(&mut self, slot: usize, error: f32) {
        if !error.is_finite() {
            return;
        }
        let p = self.priority(error);
        self.tree.set(slot, p);
        self.max = self.max.max(p);
    }

    /// A slot drawn with probability proportional to its priority, or `None` when every
    /// priority is 0.
    pub fn draw<R: Rng + ?Sized>(&self, rng: &mut R) -> Option<usize> {
        let total = self.tree.total();
        (total > 0.0).then(|| self.tree.find(rng.random::<f64>() * total))
    }

    /// The priority of `slot`.
    pub fn get(&self, slot: usize) -> f64 {
        self.tree.get(slot)
    }

    /// The largest priority given so far.
    pub fn max(&self) -> f64 {
        self.max
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn the_tree_sums_and_finds_by_hand() {
        // Five leaves (eight in the tree): 1, 0, 2, 3, 4; total 10.
        let mut t = SumTree::new(5);
        for (i, w) in [1.0, 0.0, 2.0, 3.0, 4.0].into_iter().enumerate() {
            t.set(i, w);
        }
        assert_eq!(t.total(), 10.0);
        // Prefix sums 0 | 1 | 1 | 3 | 6 | 10: u in [0,1) -> 0, [1,3) -> 2, [3,6) -> 3, [6,10) -> 4.
        for (u, leaf) in [
            (0.0, 0),
            (0.999, 0),
            (1.0, 2),
            (2.5, 2),
            (3.0, 3),
            (5.9, 3),
            (6.0, 4),
            (9.99, 4),
        ] {
            assert_eq!(t.find(u), leaf, "u = {u}");
        }
        // Rounding past the end stays on a leaf of positive weight.
        assert_eq!(t.find(10.0), 4);
        assert_eq!(t.find(1e9), 4);
        // Changing a leaf changes the total exactly.
        t.set(4, 0.5);
        assert_eq!(t.total(), 6.5);
        assert_eq!(t.get(4), 0.5);
        assert_eq!(t.get(7), 0.0);
        assert_eq!(t.get(100), 0.0);
        t.set(100, 5.0);
        assert_eq!(t.total(), 6.5);
    }

    #[test]
    fn the_priority_is_the_floored_error_to_the_alpha() {
        let p = Priorities::new(4, 0.5);
        assert_eq!(p.priority(0.3), 1.0);
        assert_eq!(p.priority(-0.3), 1.0);
        assert_eq!(p.priority(4.0), 2.0);
        assert_eq!(p.priority(-9.0), 3.0);
    }

    #[test]
    fn new_slots_get_the_largest_priority_and_draws_follow_the_weights() {
        let mut p = Priorities::new(3, 1.0);
        assert!(p.draw(&mut rand::rngs::StdRng::seed_from_u64(0)).is_none());
        for s in 0..3 {
            p.inserted(s);
        }
        assert_eq!((p.get(0), p.get(1), p.get(2)), (1.0, 1.0, 1.0));
        // Errors 0.5, 3, 6 -> priorities 1, 3, 6 -> probabilities 0.1, 0.3, 0.6.
        for (s, e) in [(0, 0.5), (1, 3.0), (2, -6.0)] {
            p.update(s, e);
        }
        assert_eq!(p.max(), 6.0);
        p.update(1, f32::NAN);
        assert_eq!(p.get(1), 3.0);
        let mut rng = rand::rngs::StdRng::seed_from_u64(7);
        let mut counts = [0usize; 3];
        let draws = 100_000;
        for _ in 0..draws {
            counts[p.draw(&mut rng).unwrap_or(99)] += 1;
        }
        for (c, want) in counts.iter().zip([0.1, 0.3, 0.6]) {
            let f = *c as f64 / draws as f64;
            // Binomial sd at most 0.0016.
            assert!((f - want).abs() < 0.01, "{counts:?}");
        }
        // A slot written again starts at the largest priority given so far.
        p.inserted(0);
        assert_eq!(p.get(0), 6.0);
    }
}
