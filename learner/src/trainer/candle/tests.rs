//! The candle trainer's updates: losses by hand, credit methods, TD3 pieces, checkpoints.

use super::*;
use maca_policy::Credit;
use rand::SeedableRng;
use rand::rngs::StdRng;

/// A batch of `b` copies of one transition whose bootstrap weight is `discount` (what
/// replay computes, `gamma^m (1 - terminated)`; 0 = terminal).
fn batch(b: usize, n: usize, d: usize, discount: f32, reward: f32) -> Batch {
    Batch {
        b,
        obs: vec![0.1; b * n * d],
        actions: vec![0.0; b * n],
        rewards: vec![reward; b],
        next_obs: vec![0.1; b * n * d],
        terminated: vec![if discount == 0.0 { 1.0 } else { 0.0 }; b],
        discount: vec![discount; b],
        slots: Vec::new(),
    }
}

#[test]
fn td_target_bootstraps_with_the_batch_discount() {
    // On a constant state with reward 1 the critic converges to y = 1 + w Q', a fixed point
    // 1 / (1 - w), where w is the batch's bootstrap weight: 0 for a terminal transition
    // (y = 1), gamma = 0.5 for a one-step one that bootstraps (2; a truncated transition is
    // one, replay's tests check that), 0.25 for a 2-step return (4 / 3).
    let cfg = crate::trainer::constant_transition_config();
    for (discount, want) in [(0.0, 1.0), (0.5, 2.0), (0.25, 4.0 / 3.0)] {
        let mut t = CandleTrainer::new(&cfg, 2, 4, Device::Cpu).unwrap();
        let mut l = Losses::default();
        let b = batch(8, 2, 4, discount, 1.0);
        for _ in 0..1500 {
            l = t.update(&b).unwrap();
        }
        assert!(
            (l.q_mean - want).abs() < 0.1,
            "bootstrap weight {discount}: Q = {}",
            l.q_mean
        );
    }
}

#[test]
fn a_non_finite_loss_stops_with_a_clear_error() {
    let cfg = TrainConfig {
        actor_hidden: 8,
        critic_hidden: 8,
        batch: 4,
        ..TrainConfig {
            actor_search: 0,
            ..TrainConfig::default()
        }
    };
    let mut t = CandleTrainer::new(&cfg, 2, 4, Device::Cpu).unwrap();
    let before = t.all_bytes().unwrap();
    // (Q - y)^2 with y ~ 3e38 overflows f32.
    let err = t.update(&batch(4, 2, 4, 0.99, 3e38)).unwrap_err();
    assert!(
        matches!(
            err,
            LearnerError::NonFinite {
                what: "critic loss",
                ..
            }
        ),
        "{err}"
    );
    assert!(err.to_string().contains("last good checkpoint"));
    assert_eq!(t.all_bytes().unwrap(), before, "no step was taken");
    assert_eq!(t.updates(), 0);
}

#[test]
fn checkpoint_buffer_round_trip_and_mismatch() {
    let cfg = TrainConfig {
        actor_hidden: 16,
        critic_hidden: 16,
        ..TrainConfig {
            actor_search: 0,
            ..TrainConfig::default()
        }
    };
    let a = CandleTrainer::new(&cfg, 3, 38, Device::Cpu).unwrap();
    let bytes = a.all_bytes().unwrap();
    let mut b = CandleTrainer::new(
        &TrainConfig {
            seed: 9,
            ..cfg.clone()
        },
        3,
        38,
        Device::Cpu,
    )
    .unwrap();
    assert_ne!(b.all_bytes().unwrap(), bytes);
    b.load_all_bytes(&bytes).unwrap();
    assert_eq!(b.all_bytes().unwrap(), bytes);
    let mut other = CandleTrainer::new(&cfg, 4, 38, Device::Cpu).unwrap();
    let before = other.all_bytes().unwrap();
    let err = other.load_all_bytes(&bytes).unwrap_err();
    assert!(err.to_string().contains("another scenario"), "{err}");
    assert_eq!(other.all_bytes().unwrap(), before);
    assert!(other.load_all_bytes(&bytes[..100]).is_err());
}

/// The actor gradient of `sum_i A_i(s, a^(i))` computed from the credit method's explicit
/// advantages, agent i's term moving only through a_i (the others replayed).
fn explicit_dpg_gradient(
    t: &CandleTrainer,
    credit: &Credit,
    obs: &Tensor,
    act: &Tensor,
) -> Vec<f32> {
    let (b, n, d) = obs.dims3().unwrap();
    let critic = t.critic.net.detached();
    let mu = t
        .actor
        .net
        .forward(&obs.reshape((b * n, d)).unwrap())
        .unwrap()
        .reshape((b, n))
        .unwrap();
    let mut rng = StdRng::seed_from_u64(5);
    let mut total: Option<Tensor> = None;
    for i in 0..n {
        let mask: Vec<f32> = (0..b * n)
            .map(|k| if k % n == i { 1.0 } else { 0.0 })
            .collect();
        let m = Tensor::from_vec(mask, (b, n), &Device::Cpu).unwrap();
        let a_i = ((act * (1.0 - &m).unwrap()).unwrap() + (&mu * &m).unwrap()).unwrap();
        let (adv, _) = advantages(credit, &critic, obs, &a_i, None, &mut rng).unwrap();
        let term = adv.narrow(1, i, 1).unwrap().mean_all().unwrap();
        total = Some(match total {
            None => term,
            Some(x) => (x + term).unwrap(),
        });
    }
    let loss = total.unwrap().neg().unwrap();
    flat_grads(t, &loss)
}

fn flat_grads(t: &CandleTrainer, loss: &Tensor) -> Vec<f32> {
    let g = loss.backward().unwrap();
    let mut out = Vec::new();
    let data = t.actor.vars.data().lock().unwrap();
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in names {
        let v = g.get(&data[name]).unwrap();
        out.extend(v.flatten_all().unwrap().to_vec1::<f32>().unwrap());
    }
    out
}

#[test]
fn dpg_gradient_is_the_same_for_every_credit() {
    // docs/model.md, Credit assignment: in `dpg` agent i's term moves only through a_i, so a baseline that does not
    // depend on a_i (MACA's null agent, COMA's samples around the detached a_i, none) adds
    // nothing: the explicit advantages' gradient equals the plain critic gradient that
    // `dpg_loss` computes, for every method.
    let cfg = TrainConfig {
        actor_hidden: 8,
        critic_hidden: 8,
        batch: 4,
        ..TrainConfig {
            actor_search: 0,
            ..TrainConfig::default()
        }
    };
    let t = CandleTrainer::new(&cfg, 3, 6, Device::Cpu).unwrap();
    let mut rng = StdRng::seed_from_u64(3);
    let obs_v: Vec<f32> = (0..4 * 3 * 6)
        .map(|_| maca_sim::rng::standard_normal(&mut rng) as f32)
        .collect();
    let act_v: Vec<f32> = (0..4 * 3)
        .map(|_| (0.5 * maca_sim::rng::standard_normal(&mut rng)).clamp(-1.0, 1.0) as f32)
        .collect();
    let obs = Tensor::from_vec(obs_v, (4, 3, 6), &Device::Cpu).unwrap();
    let act = Tensor::from_vec(act_v, (4, 3), &Device::Cpu).unwrap();
    let mu = t
        .actor
        .net
        .forward(&obs.reshape((12, 6)).unwrap())
        .unwrap()
        .reshape((4, 3))
        .unwrap();
    let ours = dpg_loss(&t.critic.net.detached(), &obs, &mu, &act, DpgOthers::Replay).unwrap();
    let ours = flat_grads(&t, &ours);
    assert!(ours.iter().any(|g| g.abs() > 1e-7), "a gradient to compare");
    for name in ["maca", "coma", "none"] {
        let credit = Credit::by_name(name).unwrap();
        let theirs = explicit_dpg_gradient(&t, &credit, &obs, &act);
        assert_eq!(ours.len(), theirs.len());
        let scale = ours.iter().map(|g| g.abs()).fold(0.0f32, f32::max);
        for (x, y) in ours.iter().zip(&theirs) {
            assert!((x - y).abs() <= 1e-4 * scale, "{name}: {x} vs {y}");
        }
    }
    // Both choices of the others' actions move the actor.
    let pol = dpg_loss(&t.critic.net.detached(), &obs, &mu, &act, DpgOthers::Policy).unwrap();
    assert!(flat_grads(&t, &pol).iter().any(|g| g.abs() > 1e-7));
}

#[test]
fn twin_critics_round_trip_through_checkpoints() {
    let cfg = TrainConfig {
        actor_hidden: 8,
        critic_hidden: 8,
        batch: 4,
        ..TrainConfig {
            actor_search: 0,
            ..TrainConfig::default()
        }
    };
    let mut a = CandleTrainer::new(&cfg, 3, 38, Device::Cpu).unwrap();
    a.update(&batch(4, 3, 38, 0.99, 1.0)).unwrap();
    let bytes = a.all_bytes().unwrap();
    let tensors = weights::from_bytes(&bytes, &Device::Cpu).unwrap();
    assert!(tensors.keys().any(|k| k.starts_with("critic2.")));
    let mut b = CandleTrainer::new(
        &TrainConfig {
            seed: 4,
            ..cfg.clone()
        },
        3,
        38,
        Device::Cpu,
    )
    .unwrap();
    b.load_all_bytes(&bytes).unwrap();
    assert_eq!(b.all_bytes().unwrap(), bytes);
    // A single-critic checkpoint lacks critic2 and is refused by a twin trainer.
    let single = CandleTrainer::new(
        &TrainConfig {
            twin_critics: false,
            ..cfg
        },
        3,
        38,
        Device::Cpu,
    )
    .unwrap();
    assert!(b.load_all_bytes(&single.all_bytes().unwrap()).is_err());
}

#[test]
fn every_credit_and_mode_runs_an_update() {
    for credit in ["maca", "coma", "shapley", "none"] {
        for mode in [ActorUpdate::Pg, ActorUpdate::Dpg] {
            let cfg = TrainConfig {
                credit: Credit::by_name(credit).unwrap(),
                actor_update: mode,
                batch: 4,
                actor_hidden: 8,
                critic_hidden: 8,
                ..TrainConfig {
                    actor_search: 0,
                    ..TrainConfig::default()
                }
            };
            let mut t = CandleTrainer::new(&cfg, 3, 38, Device::Cpu).unwrap();
            let l = t.update(&batch(4, 3, 38, 0.99, 1.0)).unwrap();
            assert!(
                l.critic.is_finite() && l.actor.is_finite(),
                "{credit} {mode:?}"
            );
            assert_eq!(t.updates(), 1);
        }
    }
}
