//! The configuration's checks and its readings by the acting side.

use super::*;

/// A worker reads its part of the config from the JSON the learner sends at registration
/// (`WorkerConfig.train_config_json`): both readings must agree, field for field.
#[test]
fn the_acting_side_reads_its_part_of_the_config_json() {
    let cfg = TrainConfig {
        seed: 9,
        actor_update: ActorUpdate::Pg,
        explore: ExploreConfig {
            kind: ExploreKind::Epsilon,
            warmup_steps: 123,
            sigma: 0.25,
            correlation: 0.5,
            ..ExploreConfig::default()
        },
        pg_sigma: 0.3,
        eas_in_training: true,
        actor_hidden: 32,
        critic_hidden: 48,
        critic_arch: CriticArch::Paper,
        ..TrainConfig::default()
    };
    let json = serde_json::to_string(&cfg).unwrap_or_default();
    let acting: Result<ActingConfig, _> = serde_json::from_str(&json);
    assert_eq!(acting.ok(), Some(ActingConfig::from(&cfg)));
}

#[test]
fn the_collision_focus_must_be_a_share_and_its_steps_bounded() {
    for bad in [-0.1, 1.0, f64::INFINITY, f64::NAN] {
        let cfg = TrainConfig {
            experimental: crate::config::Experimental {
                collision_focus: bad,
                ..crate::config::Experimental::default()
            },
            ..TrainConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("collision_focus") && e.contains("[0, 1)"), "{e}");
    }
    for bad in [0, 101] {
        let cfg = TrainConfig {
            experimental: crate::config::Experimental {
                collision_focus: 0.25,
                collision_focus_steps: bad,
                ..crate::config::Experimental::default()
            },
            ..TrainConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(
            e.contains("collision_focus_steps") && e.contains("1..=100"),
            "{e}"
        );
    }
    let cfg = TrainConfig {
        experimental: crate::config::Experimental {
            collision_focus: 0.25,
            collision_focus_steps: 100,
            ..crate::config::Experimental::default()
        },
        ..TrainConfig::default()
    };
    assert!(cfg.validate().is_ok());
}

#[test]
fn the_lap_exponent_must_be_in_the_unit_interval() {
    for bad in [-0.1, 1.5, f64::INFINITY, f64::NAN] {
        let cfg = TrainConfig {
            experimental: crate::config::Experimental {
                lap_alpha: bad,
                ..crate::config::Experimental::default()
            },
            ..TrainConfig::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("lap_alpha") && e.contains("[0, 1]"), "{e}");
    }
    for good in [0.0, 0.4, 1.0] {
        let cfg = TrainConfig {
            experimental: crate::config::Experimental {
                lap_alpha: good,
                ..crate::config::Experimental::default()
            },
            ..TrainConfig::default()
        };
        assert!(cfg.validate().is_ok(), "{good}");
    }
}

#[test]
fn the_noise_correlation_must_be_in_the_unit_interval() {
    for bad in [-0.1, 1.0, 1.5, f64::NAN] {
        let mut cfg = TrainConfig::default();
        cfg.explore.correlation = bad;
        let e = cfg.validate().unwrap_err().to_string();
        assert!(
            e.contains("explore.correlation") && e.contains("[0, 1)"),
            "{e}"
        );
    }
    let mut cfg = TrainConfig::default();
    cfg.explore.correlation = 0.9;
    assert!(cfg.validate().is_ok());
}

#[test]
fn pg_centre_needs_two_samples_per_state() {
    let cfg = |pg_samples, pg_centre| TrainConfig {
        actor_update: ActorUpdate::Pg,
        pg_samples,
        pg_centre,
        ..TrainConfig::default()
    };
    let e = cfg(1, true).validate().unwrap_err().to_string();
    assert!(
        e.contains("pg_centre") && e.contains("pg_samples >= 2"),
        "{e}"
    );
    assert!(cfg(1, false).validate().is_ok());
    assert!(cfg(2, true).validate().is_ok());
    for bad in [0, 65] {
        let e = cfg(bad, false).validate().unwrap_err().to_string();
        assert!(e.contains("pg_samples") && e.contains("1..=64"), "{e}");
    }
    // The key parses in TOML; unknown keys are refused.
    let c: TrainConfig = toml::from_str("pg_centre = true").unwrap();
    assert!(c.pg_centre);
    assert!(toml::from_str::<TrainConfig>("pg_center = true").is_err());
}

/// `--set` reaches a key the serialised value leaves out while it has its default (here
/// `scenario.sensing.ego_position`, written only when false), and a misspelt one is still
/// refused with the table's keys; the neighbourhood critic is refused without positions.
#[test]
fn set_reaches_fields_left_out_at_their_default_and_refuses_typos() {
    let mut sc = maca_sim::Scenario::named("swarm-8").unwrap();
    Setting::parse("scenario.sensing.ego_position=false")
        .unwrap()
        .apply_to(&mut sc)
        .unwrap();
    assert!(!sc.sensing.ego_position);
    let e = Setting::parse("scenario.sensing.ego_positon=false")
        .unwrap()
        .apply_to(&mut sc)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("unknown key 'ego_positon'") && e.contains("radius"),
        "{e}"
    );
    assert!(
        !sc.sensing.ego_position,
        "a refused setting changes nothing"
    );
    let e = Setting::parse("scenario.sensing.nothere.x=1")
        .unwrap()
        .apply_to(&mut sc)
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown key 'nothere'"), "{e}");
    let mut cfg = TrainConfig {
        critic_neighbors: 2,
        ..TrainConfig::default()
    };
    let e = cfg.resolve_for(&sc).unwrap_err().to_string();
    assert!(
        e.contains("critic_neighbors") && e.contains("ego_position"),
        "{e}"
    );
}
