//! The fused backend against the candle one (every gradient, twenty updates, checkpoints
//! across backends), bad input, and the action search by hand.

use super::actor::{grid_action, secant_search};
use super::*;
use crate::Backend;
use crate::config::ActorUpdate;
use crate::config::DpgOthers;
use crate::trainer::{CandleTrainer, Trainer, dpg_loss};
use candle_core::Tensor;
use candle_nn::VarMap;
use maca_policy::Credit;
use maca_policy::nets::{Actor, Critic, Owned};
use rand::SeedableRng;
use rand::rngs::StdRng;

const N: usize = 3;
const D: usize = 9;

fn cfg() -> TrainConfig {
    TrainConfig {
        actor_hidden: 32,
        critic_hidden: 24,
        batch: 16,
        // Larger steps than the defaults, so 20 updates move the weights visibly.
        lr_actor: 1e-3,
        lr_critic: 1e-3,
        // candle has no action search: the comparisons are of the textbook update (the
        // search has its own tests below).
        actor_search: 0,
        ..TrainConfig::default()
    }
}

fn random_batch(rng: &mut StdRng, b: usize) -> Batch {
    crate::trainer::random_batch(rng, b, (N, D), 5)
}

/// `a` and `b` agree within `rel` of the larger of |b| and a tenth of b's largest value
/// (or within `abs`).
fn close(what: &str, a: &[f32], b: &[f32], rel: f32, abs: f32) {
    assert_eq!(a.len(), b.len(), "{what}");
    let scale = b.iter().fold(0.0f32, |m, x| m.max(x.abs()));
    for (k, (x, y)) in a.iter().zip(b).enumerate() {
        let tol = (rel * y.abs().max(0.1 * scale)).max(abs);
        assert!((x - y).abs() <= tol, "{what}[{k}]: {x} vs {y}");
    }
}

/// Every tensor of two checkpoint buffers: the same names and shapes, values within `rel`.
fn same_tensors(a: &[u8], b: &[u8], rel: f32) {
    let (ta, tb) = (io::parse(a).unwrap(), io::parse(b).unwrap());
    let mut names: Vec<&String> = ta.keys().collect();
    names.sort();
    let mut other: Vec<&String> = tb.keys().collect();
    other.sort();
    assert_eq!(names, other);
    for name in names {
        let (x, y) = (&ta[name], &tb[name]);
        assert_eq!(x.shape(), y.shape(), "{name}");
        if let (Some(p), Some(q)) = (x.scalar_f64(), y.scalar_f64())
            && name.ends_with(".t")
        {
            assert_eq!(p, q, "{name}");
            continue;
        }
        let len = x.shape().iter().product();
        let (mut u, mut v) = (vec![0.0; len], vec![0.0; len]);
        x.read_f32_into(name, len, &mut u).unwrap();
        y.read_f32_into(name, len, &mut v).unwrap();
        close(name, &u, &v, rel, 1e-7);
    }
}

fn scale_out(vars: &VarMap, k: f64) {
    let data = vars.data().lock().unwrap();
    for (name, v) in data.iter() {
        if name.starts_with("out.") {
            v.set(&(v.as_tensor() * k).unwrap()).unwrap();
        }
    }
}

/// candle's actor gradient of `dpg_loss` and the fused one, on an actor and critic whose
/// output layers are scaled up (so the gradients are far from 0).
fn dpg_gradients(others: DpgOthers) -> (Vec<f32>, Vec<f32>, f32, f32) {
    let cfg = TrainConfig {
        dpg_others: others,
        ..cfg()
    };
    let mut fused = FusedTrainer::new(&cfg, N, D).unwrap();
    let net = fused.common.net;
    let dev = Device::Cpu;
    let actor: Owned<Actor> = new_actor(&net, &dev, 11).unwrap();
    let critic: Owned<Critic> = new_critic(&net, &dev, 12).unwrap();
    scale_out(&actor.vars, 200.0);
    scale_out(&critic.vars, 200.0);
    fused.actor = fused.actor_net.from_varmap(&actor.vars).unwrap();
    fused.critic = fused.critic_net.from_varmap(&critic.vars).unwrap();
    let mut rng = StdRng::seed_from_u64(21);
    let batch = random_batch(&mut rng, 13);
    let b = batch.b;
    let obs = Tensor::from_slice(&batch.obs, (b, N, D), &dev).unwrap();
    let act = Tensor::from_slice(&batch.actions, (b, N), &dev).unwrap();
    let mu = actor
        .net
        .forward(&obs.reshape((b * N, D)).unwrap())
        .unwrap()
        .reshape((b, N))
        .unwrap();
    let loss = dpg_loss(&critic.net.detached(), &obs, &mu, &act, others).unwrap();
    let their_loss: f32 = loss.to_scalar().unwrap();
    let grads = loss.backward().unwrap();
    let data = actor.vars.data().lock().unwrap();
    let mut theirs = vec![0.0; fused.actor_net.len()];
    for t in fused.actor_net.tensors() {
        let g: Vec<f32> = grads
            .get(&data[&t.name])
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        theirs[t.range.clone()].copy_from_slice(&g);
    }
    let (our_loss, _, _) = fused.actor_gradient(&batch).unwrap();
    let ours = fused.ws.g_actor[..fused.actor_net.len()].to_vec();
    (ours, theirs, our_loss, their_loss)
}

#[test]
fn dpg_actor_gradients_match_candle() {
    for others in [DpgOthers::Replay, DpgOthers::Policy] {
        let (ours, theirs, l1, l2) = dpg_gradients(others);
        assert!(
            (l1 - l2).abs() <= 1e-4 * l2.abs().max(1e-2),
            "{others:?}: {l1} vs {l2}"
        );
        assert!(
            theirs.iter().any(|g| g.abs() > 1e-3),
            "{others:?}: a gradient"
        );
        close(&format!("{others:?}"), &ours, &theirs, 1e-4, 1e-5);
    }
}

fn twenty_updates(cfg: &TrainConfig) {
    let mut fused = FusedTrainer::new(cfg, N, D).unwrap();
    let mut candle = CandleTrainer::new(cfg, N, D, Device::Cpu).unwrap();
    assert_eq!(
        fused.all_bytes().unwrap(),
        candle.all_bytes().unwrap(),
        "the same initial weights"
    );
    let mut rng = StdRng::seed_from_u64(5);
    for k in 0..20 {
        let batch = random_batch(&mut rng, cfg.batch);
        let (a, b) = (
            fused.update(&batch).unwrap(),
            candle.update(&batch).unwrap(),
        );
        let fields = |l: &Losses| {
            [
                l.critic,
                l.actor,
                l.q_mean,
                l.td_abs,
                l.critic_grad_norm,
                l.actor_grad_norm,
                l.saturated,
                l.adv_std,
            ]
        };
        close(
            &format!("losses of update {k}"),
            &fields(&a),
            &fields(&b),
            1e-3,
            1e-6,
        );
    }
    same_tensors(
        &fused.all_bytes().unwrap(),
        &candle.all_bytes().unwrap(),
        1e-3,
    );
    assert_eq!(fused.updates(), 20);
}

#[test]
fn twenty_updates_match_candle_with_the_defaults() {
    // Twin critics, target noise, replayed others, actor every second update.
    twenty_updates(&cfg());
}

#[test]
fn twenty_updates_match_candle_single_critic_policy_others_clipped_scaled() {
    twenty_updates(&TrainConfig {
        twin_critics: false,
        dpg_others: DpgOthers::Policy,
        grad_clip: 0.5,
        reward_scale: 0.1,
        actor_every: 1,
        target_noise: 0.0,
        ..cfg()
    });
}

#[test]
fn twenty_pg_updates_match_candle_for_maca_and_none() {
    // The score-function update: sampled rows and MACA's null-agent rows built from the
    // replayed first layer, against candle's full critic passes.
    for (credit, centre) in [
        (Credit::Maca, true),
        (Credit::Maca, false),
        (Credit::None, true),
    ] {
        twenty_updates(&TrainConfig {
            actor_update: ActorUpdate::Pg,
            credit,
            pg_centre: centre,
            pg_samples: 3,
            pg_sigma: 0.3,
            ..cfg()
        });
    }
    // Without normalisation the advantages keep their scale (and MACA's rows their values).
    twenty_updates(&TrainConfig {
        actor_update: ActorUpdate::Pg,
        pg_normalize: false,
        actor_every: 1,
        ..cfg()
    });
}

#[test]
fn pg_reports_the_spread_its_normalisation_divides_by() {
    // Centred per state, the advantages have mean 0 over the batch, so normalising them only
    // divides by their standard deviation (plus the 1e-6 that guards a zero spread): the
    // normalised run's actor gradient times that is the unnormalised run's gradient (same
    // seeds, same batch).
    for credit in [Credit::Maca, Credit::None] {
        let run = |normalize: bool| {
            let c = TrainConfig {
                actor_update: ActorUpdate::Pg,
                credit,
                pg_normalize: normalize,
                actor_every: 1,
                ..cfg()
            };
            let mut t = FusedTrainer::new(&c, N, D).unwrap();
            let batch = random_batch(&mut StdRng::seed_from_u64(5), c.batch);
            let l = t.update(&batch).unwrap();
            (t.ws.g_actor[..t.actor_net.len()].to_vec(), l.adv_std)
        };
        let ((g_norm, s_norm), (g_raw, s_raw)) = (run(true), run(false));
        assert!(s_norm > 0.0 && s_norm == s_raw, "{s_norm} {s_raw}");
        let scale = g_raw.iter().map(|g| g.abs()).fold(0.0f32, f32::max);
        for (n, r) in g_norm.iter().zip(&g_raw) {
            assert!(
                (n * (s_norm + 1e-6) - r).abs() <= 1e-4 * scale,
                "{n} x {s_norm} vs {r}"
            );
        }
    }
    // dpg has no advantages.
    let mut t = FusedTrainer::new(
        &TrainConfig {
            actor_every: 1,
            ..cfg()
        },
        N,
        D,
    )
    .unwrap();
    let batch = random_batch(&mut StdRng::seed_from_u64(5), cfg().batch);
    assert_eq!(t.update(&batch).unwrap().adv_std, 0.0);
}

#[test]
fn checkpoints_load_across_backends() {
    let cfg = cfg();
    let mut rng = StdRng::seed_from_u64(6);
    let batches: Vec<Batch> = (0..3).map(|_| random_batch(&mut rng, 16)).collect();
    let obs = batches[0].obs.clone();
    // Fused -> candle.
    let mut fused = FusedTrainer::new(&cfg, N, D).unwrap();
    for b in &batches {
        fused.update(b).unwrap();
    }
    let bytes = fused.all_bytes().unwrap();
    let mut candle = CandleTrainer::new(
        &TrainConfig {
            seed: 3,
            ..cfg.clone()
        },
        N,
        D,
        Device::Cpu,
    )
    .unwrap();
    assert!(candle.load_all_bytes(&bytes).unwrap());
    assert_eq!(candle.all_bytes().unwrap(), bytes);
    assert_eq!(candle.actor_bytes().unwrap(), fused.actor_bytes().unwrap());
    let (qf, qc) = (
        fused.q_greedy(&obs, 16).unwrap(),
        candle.q_greedy(&obs, 16).unwrap(),
    );
    close("q_greedy", &qf, &qc, 1e-4, 1e-6);
    // Candle -> fused.
    for b in &batches {
        candle.update(b).unwrap();
    }
    let bytes = candle.all_bytes().unwrap();
    let mut other = FusedTrainer::new(&cfg, N, D).unwrap();
    assert!(other.load_all_bytes(&bytes).unwrap());
    assert_eq!(other.all_bytes().unwrap(), bytes);
    assert_eq!(other.actor_bytes().unwrap(), candle.actor_bytes().unwrap());
    // The plain actor the workers build gives the same actions.
    let plain = maca_policy::weights::plain_actor_from_bytes(
        &other.net_config(),
        &other.actor_bytes().unwrap(),
    )
    .unwrap();
    // The flat buffer read straight into a plain actor is the same actor.
    assert_eq!(other.plain_actor().unwrap(), plain);
    let mut scratch = maca_policy::plain::Scratch::default();
    let mut acts = Activations::default();
    other
        .actor_net
        .forward(&other.actor, &obs, 16 * N, &mut acts);
    for (row, u) in obs.chunks(D).zip(acts.out()) {
        assert!((plain.forward(row, &mut scratch) - u.tanh()).abs() < 1e-5);
    }
}

#[test]
fn bad_checkpoints_and_batches_change_nothing() {
    let cfg = cfg();
    let mut t = FusedTrainer::new(&cfg, N, D).unwrap();
    let before = t.all_bytes().unwrap();
    // Another scenario's checkpoint, a truncated one, a single-critic one.
    let other = FusedTrainer::new(&cfg, N + 1, D)
        .unwrap()
        .all_bytes()
        .unwrap();
    let err = t.load_all_bytes(&other).unwrap_err();
    assert!(err.to_string().contains("another scenario"), "{err}");
    assert!(t.load_all_bytes(&before[..100]).is_err());
    let single = TrainConfig {
        twin_critics: false,
        ..cfg.clone()
    };
    let single = FusedTrainer::new(&single, N, D)
        .unwrap()
        .all_bytes()
        .unwrap();
    assert!(t.load_all_bytes(&single).is_err());
    // A checkpoint whose optimiser state is misshapen.
    let mut tensors = candle_core::safetensors::load_buffer(&before, &Device::Cpu).unwrap();
    tensors.insert(
        "adam_critic.m.critic.h1.bias".into(),
        Tensor::zeros(3, candle_core::DType::F32, &Device::Cpu).unwrap(),
    );
    let buf = maca_policy::weights::to_bytes_with(&[], tensors.into_iter().collect()).unwrap();
    assert!(t.load_all_bytes(&buf).is_err());
    assert_eq!(t.all_bytes().unwrap(), before);
    // Malformed batches and a non-finite loss: errors, no step.
    let mut rng = StdRng::seed_from_u64(1);
    let mut bad = random_batch(&mut rng, 4);
    bad.actions.pop();
    assert!(t.update(&bad).is_err());
    let mut empty = random_batch(&mut rng, 1);
    empty.b = 0;
    assert!(t.update(&empty).is_err());
    let mut huge = random_batch(&mut rng, 4);
    huge.rewards = vec![3e38; 4];
    let err = t.update(&huge).unwrap_err();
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
    assert!(t.q_greedy(&[0.0; 5], 1).is_err());
    assert_eq!(t.all_bytes().unwrap(), before);
    assert_eq!(t.updates(), 0);
}

#[test]
fn the_backend_is_chosen_by_the_config() {
    let pick = |cfg: TrainConfig| Trainer::new(&cfg, N, D, Device::Cpu).map(|t| t.backend());
    assert_eq!(pick(cfg()).unwrap(), Backend::Fused);
    let pg = TrainConfig {
        actor_update: ActorUpdate::Pg,
        ..cfg()
    };
    assert_eq!(
        pick(pg.clone()).unwrap(),
        Backend::Fused,
        "pg with maca credit"
    );
    let pg = TrainConfig {
        credit: Credit::COMA,
        ..pg
    };
    assert_eq!(
        pick(pg.clone()).unwrap(),
        Backend::Candle,
        "pg with coma credit"
    );
    let paper = TrainConfig {
        critic_arch: maca_policy::CriticArch::Paper,
        ..cfg()
    };
    assert_eq!(pick(paper).unwrap(), Backend::Candle);
    let candle = TrainConfig {
        backend: Backend::Candle,
        ..cfg()
    };
    assert_eq!(pick(candle).unwrap(), Backend::Candle);
    let err = pick(TrainConfig {
        backend: Backend::Fused,
        ..pg
    })
    .unwrap_err()
    .to_string();
    assert!(
        err.contains("backend") && err.contains("pg") && err.contains("candle"),
        "{err}"
    );
    // The config key parses in TOML.
    let c: TrainConfig = toml::from_str("backend = \"candle\"").unwrap();
    assert_eq!(c.backend, Backend::Candle);
}

#[test]
fn td_target_converges_on_a_constant_transition() {
    // The fixed point 1 / (1 - w) of y = 1 + w Q' (the candle trainer's test, fused).
    let cfg = crate::trainer::constant_transition_config();
    for (w, want) in [(0.0f32, 1.0f32), (0.5, 2.0)] {
        let mut t = FusedTrainer::new(&cfg, 2, 4).unwrap();
        let b = Batch {
            b: 8,
            obs: vec![0.1; 64],
            actions: vec![0.0; 16],
            rewards: vec![1.0; 8],
            next_obs: vec![0.1; 64],
            terminated: vec![if w == 0.0 { 1.0 } else { 0.0 }; 8],
            discount: vec![w; 8],
            slots: Vec::new(),
        };
        let mut l = Losses::default();
        for _ in 0..1500 {
            l = t.update(&b).unwrap();
        }
        assert!((l.q_mean - want).abs() < 0.1, "w {w}: Q = {}", l.q_mean);
    }
}

#[test]
fn lr_anneal_to_range_and_the_scale_of_both_rates() {
    for to in [0.0, -0.5, 1.5, f64::NAN] {
        let c = TrainConfig {
            lr_anneal_to: to,
            ..TrainConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("lr_anneal_to") && e.contains("(0, 1]"), "{e}");
    }
    let c = cfg();
    let mut t = FusedTrainer::new(&c, N, D).unwrap();
    t.set_lr_scale(0.25);
    assert_eq!(t.opt_actor.lr(), c.lr_actor * 0.25);
    assert_eq!(t.opt_critic.lr(), c.lr_critic * 0.25);
    t.set_lr_scale(1.0);
    assert_eq!(t.opt_actor.lr(), c.lr_actor);
}

mod options;
