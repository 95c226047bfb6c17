//! The fused backend's own options: the action search, the experimental critic dropout and
//! prioritised replay's Huber loss, update threads.

use super::*;

#[test]
fn critic_dropout_removes_a_slot_and_its_reward_share() {
    // Every row drops an agent (0.99 of 16 rounds to 16). After the first update (no actor
    // step yet), ws.act holds the target actions: rebuild each row's target by hand.
    let dropping = TrainConfig {
        experimental: crate::config::Experimental {
            critic_dropout: 0.99,
            ..crate::config::Experimental::default()
        },
        ..cfg()
    };
    let mut t = FusedTrainer::new(&dropping, N, D).unwrap();
    let target = (t.target_critic.clone(), t.twin.as_ref().unwrap().1.clone());
    let mut rng = StdRng::seed_from_u64(8);
    let batch = random_batch(&mut rng, dropping.batch);
    t.update(&batch).unwrap();
    let (b, width) = (batch.b, t.critic_net.input());
    let drop = t.ws.drop[..b].to_vec();
    assert!(drop.iter().all(|&j| j < N), "{drop:?}");
    assert!(
        drop.iter().any(|&j| j != drop[0]),
        "random agents: {drop:?}"
    );
    let next_a = t.ws.act[..b * N].to_vec();
    let mut x = Vec::new();
    encode_joint(&batch.next_obs, &next_a, b, N, D, &mut x);
    let mut acts = Activations::default();
    for s in 0..b {
        let j = drop[s];
        let row = &mut x[s * width..(s + 1) * width];
        row[j * (D + 1)..(j + 1) * (D + 1)].fill(0.0);
        row[N * (D + 1) + 2 * j..N * (D + 1) + 2 * j + 2].fill(0.0);
        // The replayed input of the critic step lost the same slot.
        let xr = &t.ws.x[s * width..(s + 1) * width];
        assert!(xr[j * (D + 1)..(j + 1) * (D + 1)].iter().all(|v| *v == 0.0));
        assert_eq!(xr[(j + 1) % N * (D + 1)], 1.0, "another agent is present");
    }
    t.critic_net.forward(&target.0, &x, b, &mut acts);
    let q1 = acts.out()[..b].to_vec();
    t.critic_net.forward(&target.1, &x, b, &mut acts);
    for s in 0..b {
        let j = drop[s];
        let ego = &batch.next_obs[(s * N + j) * D..(s * N + j) * D + 8];
        let share = ego[2] - batch.actions[s * N + j].abs() - ego[6].hypot(ego[7]);
        let want = batch.rewards[s] - share + batch.discount[s] * q1[s].min(acts.out()[s]);
        assert!(
            (t.ws.y[s] - want).abs() < 1e-5,
            "row {s}: {} vs {want}",
            t.ws.y[s]
        );
    }
    // Off: no row drops an agent and no draw is made (the same first update as without it).
    let mut off = FusedTrainer::new(&cfg(), N, D).unwrap();
    off.update(&random_batch(&mut rng, 16)).unwrap();
    assert!(off.ws.drop[..16].iter().all(|&j| j == N));
}

#[test]
fn critic_dropout_range_and_where_it_is_refused() {
    let with = |p: f64| TrainConfig {
        experimental: crate::config::Experimental {
            critic_dropout: p,
            ..crate::config::Experimental::default()
        },
        ..cfg()
    };
    for bad in [-0.1, 1.0, f64::NAN] {
        let e = with(bad).validate().unwrap_err().to_string();
        assert!(e.contains("critic_dropout") && e.contains("[0, 1)"), "{e}");
    }
    let e = TrainConfig {
        n_step: 3,
        ..with(0.25)
    }
    .validate()
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("critic_dropout") && e.contains("n_step = 1"),
        "{e}"
    );
    // candle does not have it: refused by name, whichever way candle was chosen.
    for cfg in [
        TrainConfig {
            backend: Backend::Candle,
            ..with(0.25)
        },
        TrainConfig {
            actor_update: ActorUpdate::Pg,
            credit: Credit::COMA,
            ..with(0.25)
        },
    ] {
        let e = Trainer::new(&cfg, N, D, Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains("critic_dropout") && e.contains("fused"), "{e}");
    }
    let pg = TrainConfig {
        actor_update: ActorUpdate::Pg,
        ..with(0.25)
    };
    assert_eq!(
        Trainer::new(&pg, N, D, Device::Cpu).unwrap().backend(),
        Backend::Fused
    );
    let e = FusedTrainer::new(&with(0.25), N, 5)
        .unwrap_err()
        .to_string();
    assert!(e.contains("ego block"), "{e}");
}

#[test]
fn secant_search_by_hand() {
    // b = 1, n = 3, grid {-1, 0, 1}; rows i * b + s, grid rows (c * n + i) * b + s.
    let mu = [0.5, -0.2, 0.3];
    let q_mu = [10.0, 5.0, 7.0];
    let q_grid = [
        12.0, 4.0, 6.0, // a = -1
        11.0, 6.0, 6.5, // a = 0
        9.0, 5.5, 6.9, // a = 1
    ];
    let (mut best_q, mut best_a) = ([0.0; 3], [0.0; 3]);
    let mut dmu = [0.25; 3];
    let moved = secant_search(
        &q_mu,
        &q_grid,
        3,
        1,
        3,
        &mu,
        &mut best_q,
        &mut best_a,
        &mut dmu,
    );
    assert_eq!(moved, 2);
    assert_eq!((best_q, best_a), ([12.0, 6.0, 7.0], [-1.0, 0.0, 0.3]));
    // Agent 0: -(12 - 10) / (-1 - 0.5) = 4/3; agent 1: -(6 - 5) / (0 + 0.2) = -5; agent 2
    // keeps its local gradient (no grid action beats mu).
    close("dmu", &dmu, &[4.0 / 3.0, -5.0, 0.25], 1e-6, 1e-6);
    assert_eq!(grid_action(0, 5), -1.0);
    assert_eq!(grid_action(2, 5), 0.0);
    assert_eq!(grid_action(4, 5), 1.0);
}

/// The searched values are the first critic's full forward pass at the joint actions with
/// one slot replaced (not only the first-layer shortcut), and the search changes the
/// actor's gradient only where a grid action is better.
#[test]
fn actor_search_agrees_with_full_critic_passes() {
    let k = 5;
    let cfg = TrainConfig {
        actor_search: k,
        ..cfg()
    };
    let mut t = FusedTrainer::new(&cfg, N, D).unwrap();
    let mut rng = StdRng::seed_from_u64(7);
    let batch = random_batch(&mut rng, 16);
    let b = batch.b;
    // Larger critic outputs, so the values differ visibly across actions.
    let out = t.critic_net.tensors()[4].range.clone();
    for w in &mut t.critic[out] {
        *w *= 30.0;
    }
    let (_, _, share) = t.actor_gradient(&batch).unwrap();
    let mu: Vec<f32> = t.ws.act[..b * N].to_vec();
    let (best_q, best_a) = (t.ws.best_q[..N * b].to_vec(), t.ws.best_a[..N * b].to_vec());
    let q_at = |s: usize, i: usize, a: f32| -> f32 {
        let mut acts = batch.actions[s * N..(s + 1) * N].to_vec();
        acts[i] = a;
        let mut x = Vec::new();
        encode_joint(
            &batch.obs[s * N * D..(s + 1) * N * D],
            &acts,
            1,
            N,
            D,
            &mut x,
        );
        let mut act = Activations::default();
        t.critic_net.forward(&t.critic, &x, 1, &mut act);
        act.out()[0]
    };
    let mut moved = 0;
    for i in 0..N {
        for s in 0..b {
            let m = mu[s * N + i];
            let (mut bq, mut ba) = (q_at(s, i, m), m);
            for c in 0..k {
                let a = grid_action(c, k);
                let q = q_at(s, i, a);
                if q > bq && (a - m).abs() > 1e-3 {
                    (bq, ba) = (q, a);
                }
            }
            let r = i * b + s;
            assert!((best_q[r] - bq).abs() <= 1e-4 * bq.abs().max(1.0), "{r}");
            assert_eq!(best_a[r], ba, "row {r}");
            moved += usize::from(ba != m);
        }
    }
    assert!(moved > 0 && moved < N * b, "moved {moved} of {}", N * b);
    assert_eq!(share, moved as f32 / (N * b) as f32);
    // Without the search the same trainer's gradient differs (some rows moved).
    let g_search = t.ws.g_actor[..t.actor_net.len()].to_vec();
    t.common.cfg.actor_search = 0;
    let (_, _, none) = t.actor_gradient(&batch).unwrap();
    assert_eq!(none, 0.0);
    assert_ne!(g_search, t.ws.g_actor[..t.actor_net.len()].to_vec());
}

#[test]
fn actor_search_range_and_where_it_is_refused() {
    for k in [1, 34] {
        let c = TrainConfig {
            actor_search: k,
            ..TrainConfig::default()
        };
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("actor_search") && e.contains("2..=33"), "{e}");
    }
    let on = TrainConfig {
        actor_search: 3,
        ..TrainConfig::default()
    };
    assert!(on.validate().is_ok());
    // candle does not compute it: refused by name, not run as another algorithm.
    let candle = TrainConfig {
        backend: Backend::Candle,
        ..on.clone()
    };
    let e = candle.validate().unwrap_err().to_string();
    assert!(e.contains("actor_search") && e.contains("candle"), "{e}");
    let e = Trainer::new(&candle, N, D, Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(e.contains("actor_search"), "{e}");
    // auto with the paper critic falls to candle: the search is refused there too.
    let paper = TrainConfig {
        critic_arch: maca_policy::CriticArch::Paper,
        ..on.clone()
    };
    let e = paper.validate().unwrap_err().to_string();
    assert!(e.contains("actor_search") && e.contains("auto"), "{e}");
    // The search belongs to dpg: a pg config keeps the default search on either backend.
    for backend in [Backend::Candle, Backend::Fused] {
        let pg = TrainConfig {
            actor_update: ActorUpdate::Pg,
            backend,
            ..TrainConfig::default()
        };
        assert!(pg.validate().is_ok(), "{backend}");
    }
    // dpg with the policy's others: neither backend searches, so it is refused.
    let policy = TrainConfig {
        dpg_others: DpgOthers::Policy,
        ..on
    };
    let e = policy.validate().unwrap_err().to_string();
    assert!(
        e.contains("actor_search") && e.contains("dpg_others"),
        "{e}"
    );
}

#[test]
fn huber_gradient_by_hand() {
    // Errors q - y: 0.5, -0.25, 3, -2 -> clamped 0.5, -0.25, 1, -1, over b = 4.
    let (q, y) = ([1.5f32, 0.0, 5.0, -1.0], [1.0f32, 0.25, 2.0, 1.0]);
    let mut dq = [0.0f32; 4];
    huber_grad(&q, &y, &mut dq);
    assert_eq!(dq, [0.125, -0.0625, 0.25, -0.25]);
    mse_grad(&q, &y, &mut dq);
    assert_eq!(dq, [0.25, -0.125, 1.5, -1.0]);
}

#[test]
fn lap_reports_each_rows_td_error_and_candle_refuses_it() {
    let mut rng = StdRng::seed_from_u64(5);
    let batch = random_batch(&mut rng, 16);
    // One critic: the rows' errors average to the reported mean |q - y|.
    let single = TrainConfig {
        experimental: crate::config::Experimental {
            lap_alpha: 0.4,
            ..crate::config::Experimental::default()
        },
        twin_critics: false,
        ..cfg()
    };
    let mut t = FusedTrainer::new(&single, N, D).unwrap();
    let l = t.update(&batch).unwrap();
    let e = t.td_errors().unwrap_or_default().to_vec();
    assert_eq!(e.len(), 16);
    let mean = e.iter().sum::<f32>() / 16.0;
    assert!((mean - l.td_abs).abs() < 1e-5, "{mean} vs {}", l.td_abs);
    // Twins: each row's error is the larger of the two, so never below the first critic's.
    let twin = TrainConfig {
        experimental: crate::config::Experimental {
            lap_alpha: 0.4,
            ..crate::config::Experimental::default()
        },
        ..cfg()
    };
    let mut t = FusedTrainer::new(&twin, N, D).unwrap();
    let l = t.update(&batch).unwrap();
    let e = t.td_errors().unwrap_or_default().to_vec();
    let mean = e.iter().sum::<f32>() / 16.0;
    assert!(mean >= l.td_abs - 1e-6 && e.iter().all(|x| x.is_finite() && *x >= 0.0));
    assert!(
        mean > l.td_abs,
        "the second critic never larger: {mean} vs {}",
        l.td_abs
    );
    // Off: no errors, and the trainer says so.
    let mut off = Trainer::new(&cfg(), N, D, Device::Cpu).unwrap();
    off.update(&batch).unwrap();
    assert!(off.td_errors().is_none());
    let e = Trainer::new(
        &TrainConfig {
            backend: Backend::Candle,
            ..twin
        },
        N,
        D,
        Device::Cpu,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("lap_alpha") && e.contains("fused"), "{e}");
}

#[test]
fn lap_below_the_threshold_has_half_the_squared_losss_gradient() {
    // With every |q - y| < 1 the Huber loss is e^2 / 2: through the real backward pass its
    // critic gradient is exactly half the squared loss's (a power of two scales every
    // product exactly). Far above it the rows weigh by the sign of their error, not its size:
    // a gradient in another direction.
    let mut rng = StdRng::seed_from_u64(6);
    let mut batch = random_batch(&mut rng, 16);
    for r in &mut batch.rewards {
        *r *= 0.05;
    }
    let base = TrainConfig {
        target_noise: 0.0,
        ..cfg()
    };
    let lap_cfg = TrainConfig {
        experimental: crate::config::Experimental {
            lap_alpha: 1.0,
            ..crate::config::Experimental::default()
        },
        ..base.clone()
    };
    let grads = |batch: &Batch| {
        let mut plain = FusedTrainer::new(&base, N, D).unwrap();
        let mut lap = FusedTrainer::new(&lap_cfg, N, D).unwrap();
        plain.update(batch).unwrap();
        lap.update(batch).unwrap();
        let len = plain.critic_net.len();
        let largest = lap
            .td_errors()
            .unwrap_or_default()
            .iter()
            .fold(0.0f32, |m, e| m.max(*e));
        (
            largest,
            plain.ws.g_critic[..len].to_vec(),
            lap.ws.g_critic[..len].to_vec(),
        )
    };
    let (largest, plain, lap) = grads(&batch);
    assert!(largest < 1.0, "errors not below the threshold: {largest}");
    assert!(plain.iter().any(|g| *g != 0.0));
    for (k, (p, l)) in plain.iter().zip(&lap).enumerate() {
        assert_eq!(*l, 0.5 * p, "gradient element {k}");
    }
    for r in &mut batch.rewards {
        *r *= 2000.0;
    }
    let (largest, plain, lap) = grads(&batch);
    assert!(largest > 10.0, "{largest}");
    // Cosine between the two gradients: clearly below 1.
    let dot = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| f64::from(x * y)).sum::<f64>();
    let cos = dot(&plain, &lap) / (dot(&plain, &plain) * dot(&lap, &lap)).sqrt();
    // (0.65 for this batch.)
    assert!(
        cos < 0.95,
        "the Huber gradient points where the squared loss's does: {cos}"
    );
    assert!(lap.iter().all(|g| g.is_finite()));
}

#[test]
fn update_threads_train_the_same_bits() {
    // Products large enough to be split (batch 64, 64-wide layers, the action search's rows),
    // in dpg with the search and in pg: two threads and one give the same weights, moments
    // and losses, bit for bit.
    for actor_update in [ActorUpdate::Dpg, ActorUpdate::Pg] {
        let base = TrainConfig {
            actor_hidden: 64,
            critic_hidden: 64,
            batch: 64,
            lr_actor: 1e-3,
            lr_critic: 1e-3,
            actor_update,
            ..TrainConfig::default()
        };
        let run = |threads: usize| {
            let cfg = TrainConfig {
                update_threads: threads,
                ..base.clone()
            };
            let mut t = FusedTrainer::new(&cfg, N, D).unwrap();
            let mut rng = StdRng::seed_from_u64(5);
            let mut losses = Vec::new();
            for _ in 0..6 {
                let l = t.update(&random_batch(&mut rng, 64)).unwrap();
                losses.push((l.critic.to_bits(), l.actor.to_bits(), l.q_mean.to_bits()));
            }
            (t.all_bytes().unwrap(), losses)
        };
        let (one, two) = (run(1), run(2));
        assert!(one.0 == two.0, "{actor_update:?}: the weights differ");
        assert_eq!(one.1, two.1, "{actor_update:?}: the losses differ");
    }
    // The range, and candle refuses more than one by name.
    for bad in [0, 65] {
        let e = TrainConfig {
            update_threads: bad,
            ..TrainConfig::default()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("update_threads") && e.contains("1..=64"), "{e}");
    }
    let cfg = TrainConfig {
        update_threads: 2,
        ..cfg()
    };
    let e = CandleTrainer::new(&cfg, N, D, Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("update_threads") && e.contains("update_threads = 1"),
        "{e}"
    );
}
