//! Pinned digests of seeded updates on both backends: a refactor of the trainers must leave
//! every weight bit for bit where it was. A change that moves one is a decision, made by
//! updating the digest here with the reason in the commit.
//!
//! Matrix products go through gemm, which picks its kernels by the CPU's features, and a
//! different kernel may sum in another order; so the digests are pinned per kernel family.
//! On a CPU with no pinned family the test prints the digests it got and checks only that
//! two identical runs agree.

use super::*;
use crate::config::ActorUpdate;
use maca_policy::Credit;
use rand::SeedableRng;

const N: usize = 3;
const D: usize = 9;

/// The kernel family gemm uses here, or `None` where no digest is pinned.
fn kernel_family() -> Option<&'static str> {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx512f") {
            return None;
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            return Some("x86_64-avx2-fma");
        }
    }
    None
}

fn batch(rng: &mut rand::rngs::StdRng, b: usize) -> Batch {
    super::random_batch(rng, b, (N, D), 7)
}

/// FNV-1a over every weight, target and optimiser state after `updates` seeded updates, and
/// over the bits of every reported loss.
fn digest(cfg: &TrainConfig, updates: usize) -> u64 {
    let mut t = Trainer::new(cfg, N, D, Device::Cpu).unwrap();
    let mut rng = rand::rngs::StdRng::seed_from_u64(11);
    let mut losses = Vec::new();
    for _ in 0..updates {
        let l = t.update(&batch(&mut rng, cfg.batch)).unwrap();
        for v in [
            l.critic,
            l.actor,
            l.q_mean,
            l.td_abs,
            l.critic_grad_norm,
            l.actor_grad_norm,
        ] {
            losses.extend_from_slice(&v.to_le_bytes());
        }
    }
    let mut bytes = t.all_bytes().unwrap();
    bytes.extend_from_slice(&losses);
    maca_transport::fnv64(&bytes)
}

fn small(backend: Backend) -> TrainConfig {
    TrainConfig {
        actor_hidden: 32,
        critic_hidden: 24,
        batch: 16,
        lr_actor: 1e-3,
        lr_critic: 1e-3,
        backend,
        ..TrainConfig::default()
    }
}

/// The configurations pinned: (name, config).
fn cases() -> Vec<(&'static str, TrainConfig)> {
    let pg = |backend, credit| TrainConfig {
        actor_update: ActorUpdate::Pg,
        credit,
        ..small(backend)
    };
    vec![
        ("fused dpg defaults", small(Backend::Fused)),
        (
            "candle dpg, no action search",
            TrainConfig {
                actor_search: 0,
                ..small(Backend::Candle)
            },
        ),
        (
            "fused dpg, no action search",
            TrainConfig {
                actor_search: 0,
                ..small(Backend::Fused)
            },
        ),
        ("fused pg maca", pg(Backend::Fused, Credit::Maca)),
        ("candle pg coma", pg(Backend::Candle, Credit::COMA)),
    ]
}

/// (kernel family, case name, digest after 12 updates).
const PINNED: &[(&str, &str, u64)] = &[
    ("x86_64-avx2-fma", "fused dpg defaults", 0x5e1bda6ee0db3f1c),
    (
        "x86_64-avx2-fma",
        "candle dpg, no action search",
        0x24167675eaf4bee7,
    ),
    (
        "x86_64-avx2-fma",
        "fused dpg, no action search",
        0x26ee292badfd5a4b,
    ),
    ("x86_64-avx2-fma", "fused pg maca", 0x8dff1de1aa245201),
    ("x86_64-avx2-fma", "candle pg coma", 0x1c10bf3db2ac0357),
];

#[test]
fn seeded_updates_keep_their_digests() {
    let family = kernel_family();
    let mut report = Vec::new();
    for (name, cfg) in cases() {
        let d = digest(&cfg, 12);
        assert_eq!(d, digest(&cfg, 12), "{name}: two identical runs differ");
        report.push(format!("(\"x86_64-avx2-fma\", \"{name}\", 0x{d:016x}),"));
        match family.and_then(|f| PINNED.iter().find(|p| p.0 == f && p.1 == name)) {
            Some(&(_, _, want)) => {
                assert_eq!(d, want, "{name}: the seeded updates changed (0x{d:016x})")
            }
            None => eprintln!("no pinned digest for {name} on {family:?}: got 0x{d:016x}"),
        }
    }
    eprintln!("{}", report.join("\n"));
}
