//! The wire form of experience (`maca.v1.ExperienceChunk`), shared by gRPC and iceoryx2.
//!
//! A chunk holds `steps` pool steps of `envs` environments with `steps + 1` observations per
//! environment (docs/architecture.md: observations T+1 x N x D): the next observation of step `t` is the
//! observation of step `t + 1`, except where an episode ended, whose last observation travels in
//! `final_obs`. That halves the bytes of a chunk against sending `obs` and `next_obs`.
//!
//! [`ChunkBuilder`] (worker side) fills a chunk from [`maca_sim::PoolStep`]s; [`decode_chunk`]
//! (learner side) checks every size, value and flag and only then expands the chunk into the
//! [`TransitionChunk`] that replay stores. The shm transport carries the same prost bytes.

use maca_proto::v1::{EpisodeSummary, ExperienceChunk};
use maca_sim::{EpisodeMetrics, PoolStep};

use crate::chunk::TransitionChunk;
use crate::error::TransportError;

/// `done` values.
const RUNNING: u8 = 0;
const TERMINATED: u8 = 1;
const TRUNCATED: u8 = 2;

fn put_f32s(out: &mut Vec<u8>, xs: &[f32]) {
    out.reserve(xs.len() * 4);
    for x in xs {
        out.extend_from_slice(&x.to_le_bytes());
    }
}

/// Reads little-endian f32s. `prost` `bytes` are not f32-aligned, so this copies.
fn get_f32s(name: &str, b: &[u8], want: usize) -> Result<Vec<f32>, TransportError> {
    if b.len() != want * 4 {
        return Err(TransportError::InvalidChunk(format!(
            "{name} has {} bytes, expected {} ({want} f32 values)",
            b.len(),
            want * 4
        )));
    }
    Ok(b.chunks_exact(4)
        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
        .collect())
}

fn check_len(name: &str, got: usize, want: usize) -> Result<(), TransportError> {
    if got == want {
        Ok(())
    } else {
        Err(TransportError::InvalidChunk(format!(
            "{name} has {got} bytes, expected {want}"
        )))
    }
}

/// Builds chunks of consecutive pool steps (worker side).
#[derive(Debug)]
pub struct ChunkBuilder {
    envs: usize,
    n: usize,
    dim: usize,
    chunk: ExperienceChunk,
    seq: u64,
}

impl ChunkBuilder {
    /// A builder for pools of `envs` environments with `n` UAVs and `dim` observation values.
    pub fn new(envs: usize, n: usize, dim: usize) -> Self {
        Self {
            envs,
            n,
            dim,
            chunk: ExperienceChunk::default(),
            seq: 0,
        }
    }

    /// Pool steps in the chunk being built.
    pub fn steps(&self) -> usize {
        self.chunk.steps as usize
    }

    /// Adds one pool step: `obs` and `actions` are what the pool acted on, `eas` where EAS
    /// replaced the policy's action, `step` what the pool returned.
    pub fn push(&mut self, obs: &[f32], actions: &[f32], eas: &[bool], step: &PoolStep<'_>) {
        let c = &mut self.chunk;
        // The first row of a chunk is what the pool acted on; every later row is the pool's
        // observation after a step.
        if c.steps == 0 {
            put_f32s(&mut c.obs, obs);
        }
        put_f32s(&mut c.actions, actions);
        c.eas.extend(eas.iter().map(|&e| u8::from(e)));
        put_f32s(&mut c.rewards, step.rewards);
        let per = self.n * self.dim;
        for k in 0..self.envs {
            let d = if step.terminated[k] {
                TERMINATED
            } else if step.truncated[k] {
                TRUNCATED
            } else {
                RUNNING
            };
            c.done.push(d);
            if d != RUNNING {
                put_f32s(&mut c.final_obs, &step.next_obs[k * per..(k + 1) * per]);
            }
        }
        put_f32s(&mut c.obs, step.obs);
        c.episodes.extend(step.finished.iter().map(summary));
        c.steps += 1;
    }

    /// The chunk built so far, tagged with `worker_id` and `policy_version`; the next
    /// [`ChunkBuilder::push`] starts a new one.
    pub fn take(&mut self, worker_id: u64, policy_version: u64) -> ExperienceChunk {
        let mut out = std::mem::take(&mut self.chunk);
        out.worker_id = worker_id;
        out.policy_version = policy_version;
        out.envs = self.envs as u32;
        out.n_uavs = self.n as u32;
        out.obs_dim = self.dim as u32;
        out.seq = self.seq;
        self.seq += 1;
        out
    }
}

fn summary(m: &EpisodeMetrics) -> EpisodeSummary {
    EpisodeSummary {
        episode_return: m.episode_return as f32,
        failed: m.failed(),
        steps: m.length,
    }
}

/// Checks a received chunk against the run's `(n, dim)` and expands it into transitions.
/// Nothing is returned unless every size, value and flag is valid.
pub fn decode_chunk(
    c: &ExperienceChunk,
    n: usize,
    dim: usize,
) -> Result<TransitionChunk, TransportError> {
    let bad = |m: String| Err(TransportError::InvalidChunk(m));
    if c.n_uavs as usize != n || c.obs_dim as usize != dim {
        return bad(format!(
            "layout {}x{} does not match the run's {n} UAVs x {dim} observation values",
            c.n_uavs, c.obs_dim
        ));
    }
    let (t, k) = (c.steps as usize, c.envs as usize);
    if t == 0 || k == 0 {
        return bad(format!("empty chunk ({t} steps x {k} envs)"));
    }
    // A chunk larger than any message limit is refused before any multiplication can wrap.
    let rows = t.checked_mul(k).filter(|r| *r <= 1 << 24).ok_or_else(|| {
        TransportError::InvalidChunk(format!("{t} steps x {k} envs is too large"))
    })?;
    let per = n * dim;
    let obs = get_f32s("obs", &c.obs, (t + 1) * k * per)?;
    let actions = get_f32s("actions", &c.actions, rows * n)?;
    let rewards = get_f32s("rewards", &c.rewards, rows)?;
    check_len("eas", c.eas.len(), rows * n)?;
    check_len("done", c.done.len(), rows)?;
    if let Some(i) = c.done.iter().position(|&d| d > TRUNCATED) {
        return bad(format!(
            "done[{i}] = {} (0 running, 1 terminated, 2 truncated)",
            c.done[i]
        ));
    }
    if let Some(i) = c.eas.iter().position(|&e| e > 1) {
        return bad(format!("eas[{i}] = {} (0 or 1)", c.eas[i]));
    }
    let finals = c.done.iter().filter(|&&d| d != RUNNING).count();
    let final_obs = get_f32s("final_obs", &c.final_obs, finals * per)?;
    let mut next_obs = Vec::with_capacity(rows * per);
    let mut f = final_obs.chunks_exact(per);
    for (r, &d) in c.done.iter().enumerate() {
        if d == RUNNING {
            next_obs.extend_from_slice(&obs[(r + k) * per..(r + k + 1) * per]);
        } else if let Some(row) = f.next() {
            next_obs.extend_from_slice(row);
        }
    }
    let mut obs = obs;
    obs.truncate(rows * per);
    let chunk = TransitionChunk {
        worker_id: c.worker_id,
        policy_version: c.policy_version,
        n,
        dim,
        obs,
        actions,
        eas: c.eas.iter().map(|&e| e == 1).collect(),
        rewards,
        next_obs,
        terminated: c.done.iter().map(|&d| d == TERMINATED).collect(),
        truncated: c.done.iter().map(|&d| d == TRUNCATED).collect(),
        envs: k,
    };
    chunk.validate(n, dim)?;
    Ok(chunk)
}

#[cfg(test)]
mod tests {
    use super::*;
    use maca_sim::{EnvPool, Scenario};
    use prost::Message;

    /// Steps a pool with constant actions, recording the transitions directly and through the
    /// wire form; both must agree exactly, across episode ends and chunk boundaries.
    #[test]
    fn chunks_round_trip_to_the_same_transitions() {
        let sc = Scenario::named("3u1o").unwrap();
        let (n, dim, envs) = (sc.n_uavs, sc.layout().dim, 3);
        let mut pool = EnvPool::new(sc, envs, 7).unwrap();
        let mut b = ChunkBuilder::new(envs, n, dim);
        let mut direct = Vec::new();
        let mut wire = Vec::new();
        let mut dones = 0;
        for step in 0..130 {
            let obs = pool.obs().to_vec();
            let a: Vec<f32> = (0..envs * n)
                .map(|i| ((i + step) % 5) as f32 * 0.4 - 0.8)
                .collect();
            let eas: Vec<bool> = (0..envs * n).map(|i| (i + step) % 7 == 0).collect();
            let s = pool.step(&a).unwrap();
            dones += s
                .terminated
                .iter()
                .chain(s.truncated)
                .filter(|&&d| d)
                .count();
            direct.push(TransitionChunk::from_pool_step(
                4,
                2,
                obs.clone(),
                a.clone(),
                eas.clone(),
                &s,
            ));
            b.push(&obs, &a, &eas, &s);
            if b.steps() == 8 {
                let c = b.take(4, 2);
                let bytes = c.encode_to_vec();
                let back = ExperienceChunk::decode(bytes.as_slice()).unwrap();
                wire.push(decode_chunk(&back, n, dim).unwrap());
            }
        }
        assert!(dones > 0, "the test must cross episode ends");
        let flat = |cs: &[TransitionChunk]| {
            let mut all = TransitionChunk::default();
            for c in cs {
                all.obs.extend_from_slice(&c.obs);
                all.next_obs.extend_from_slice(&c.next_obs);
                all.actions.extend_from_slice(&c.actions);
                all.rewards.extend_from_slice(&c.rewards);
                all.eas.extend_from_slice(&c.eas);
                all.terminated.extend_from_slice(&c.terminated);
                all.truncated.extend_from_slice(&c.truncated);
            }
            all
        };
        let (d, w) = (flat(&direct[..128]), flat(&wire));
        assert_eq!(w.rewards.len(), 128 * envs);
        assert_eq!(d, w);
    }

    fn one_chunk() -> (ExperienceChunk, usize, usize) {
        let sc = Scenario::named("2u1o").unwrap();
        let (n, dim) = (sc.n_uavs, sc.layout().dim);
        let mut pool = EnvPool::new(sc, 2, 1).unwrap();
        let mut b = ChunkBuilder::new(2, n, dim);
        for _ in 0..3 {
            let obs = pool.obs().to_vec();
            let a = vec![0.5; 2 * n];
            let s = pool.step(&a).unwrap();
            b.push(&obs, &a, &[false; 4], &s);
        }
        (b.take(1, 0), n, dim)
    }

    #[test]
    fn malformed_chunks_are_refused_with_the_reason() {
        let (good, n, dim) = one_chunk();
        assert!(decode_chunk(&good, n, dim).is_ok());
        type Damage = Box<dyn Fn(&mut ExperienceChunk)>;
        let cases: Vec<(&str, Damage)> = vec![
            ("layout", Box::new(|c| c.obs_dim += 1)),
            ("obs has", Box::new(|c| c.obs.truncate(c.obs.len() - 4))),
            ("actions has", Box::new(|c| c.actions.push(0))),
            ("eas has", Box::new(|c| c.eas.pop().map(drop).unwrap_or(()))),
            ("done[0]", Box::new(|c| c.done[0] = 9)),
            ("final_obs", Box::new(|c| c.done[0] = 1)),
            ("empty", Box::new(|c| c.steps = 0)),
            (
                "not finite",
                Box::new(|c| c.obs[0..4].copy_from_slice(&f32::NAN.to_le_bytes())),
            ),
            (
                "not in [-1, 1]",
                Box::new(|c| c.actions[0..4].copy_from_slice(&1.5f32.to_le_bytes())),
            ),
            (
                "too large",
                Box::new(|c| {
                    c.steps = u32::MAX;
                    c.envs = u32::MAX;
                }),
            ),
        ];
        for (want, f) in cases {
            let mut c = good.clone();
            f(&mut c);
            let e = decode_chunk(&c, n, dim).unwrap_err().to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
    }
}
