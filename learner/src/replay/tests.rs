//! The ring, n-step links, the collision focus, priorities and mirroring.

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
