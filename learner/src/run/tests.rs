//! Config files, `--set` and run ids.

use super::{RunRequest, build_config, check_eas_reading, default_run_id, read_config_file};
use crate::config::TrainConfig;
use crate::config::TrainOverrides;

/// `--config` takes examples/train.toml (every default) and a run's own config.toml.
#[test]
fn config_files_round_trip() {
    let example = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../examples/train.toml");
    let (cfg, scenario) = read_config_file(&example).unwrap();
    assert_eq!(
        cfg,
        TrainConfig::default(),
        "examples/train.toml drifted from the defaults"
    );
    assert!(scenario.is_none());

    let dir = std::env::temp_dir().join(format!("maca-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let train = TrainConfig {
        batch: 256,
        seed: 7,
        ..TrainConfig::default()
    };
    let run = super::RunConfig {
        scenario: maca_sim::Scenario::named("2u1o").unwrap(),
        train: train.clone(),
        envs: 8,
    };
    let path = dir.join("config.toml");
    std::fs::write(&path, toml::to_string(&run).unwrap()).unwrap();
    let (back, scenario) = read_config_file(&path).unwrap();
    assert_eq!(back, train);
    assert_eq!(scenario.map(|s| s.name), Some("2u1o".to_owned()));

    std::fs::write(&path, "batch = 64\nbtach = 3\n").unwrap();
    let err = read_config_file(&path).unwrap_err().to_string();
    assert!(
        err.contains("btach") && err.contains("examples/train.toml"),
        "{err}"
    );
    // A nested table may name only what it changes; the rest keeps its defaults.
    std::fs::write(
        &path,
        "[limiter]\nsamples_per_insert = 4.0\n[explore]\nsigma = 0.2\n",
    )
    .unwrap();
    let (partial, _) = read_config_file(&path).unwrap();
    let mut want = TrainConfig::default();
    want.limiter.samples_per_insert = 4.0;
    want.explore.sigma = 0.2;
    assert_eq!(partial, want);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn same_named_folders_get_different_run_ids() {
    let root = std::env::temp_dir().join(format!("maca-runid-{}", std::process::id()));
    let (a, b) = (root.join("A").join("same"), root.join("B").join("same"));
    std::fs::create_dir_all(&a).unwrap();
    std::fs::create_dir_all(&b).unwrap();
    let (ia, ib) = (default_run_id(&a), default_run_id(&b));
    assert!(
        ia.starts_with("same-") && ib.starts_with("same-"),
        "{ia} {ib}"
    );
    assert_ne!(ia, ib);
    // Stable for the same folder, however it is spelled.
    let other_spelling = root.join("B").join("..").join("A").join("same");
    assert_eq!(ia, default_run_id(&other_spelling));
    let _ = std::fs::remove_dir_all(root);
}

fn request(set: &[&str]) -> RunRequest {
    RunRequest {
        train: TrainOverrides {
            set: set.iter().map(|s| (*s).to_owned()).collect(),
            ..TrainOverrides::default()
        },
        ..RunRequest::default()
    }
}

/// `--set` reaches every kind of key, after the named flags, and round-trips through the
/// run's config.toml.
#[test]
fn set_entries_apply_over_the_named_flags_and_round_trip() {
    let mut req = request(&[
        "train.batch=128",
        "train.explore.sigma=0.2",
        "train.experimental.lap_alpha=0.4",
        "train.credit=coma",
        "train.lr_actor=3e-4",
        "train.backend=fused",
        "train.actor_search=0",
    ]);
    req.train.batch = Some(32);
    req.train.seed = Some(9);
    let cfg = build_config(&req, None).unwrap();
    assert_eq!(cfg.batch, 128, "--set comes after --batch");
    assert_eq!(cfg.seed, 9);
    assert_eq!(cfg.explore.sigma, 0.2);
    assert_eq!(cfg.experimental.lap_alpha, 0.4);
    assert_eq!(cfg.credit, maca_policy::Credit::COMA);
    assert_eq!(cfg.lr_actor, 3e-4);
    assert_eq!(cfg.backend, crate::Backend::Fused);
    let run = super::RunConfig {
        scenario: maca_sim::Scenario::named("3u1o").unwrap(),
        train: cfg.clone(),
        envs: 16,
    };
    let text = toml::to_string(&run).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("config.toml");
    std::fs::write(&path, text).unwrap();
    assert_eq!(read_config_file(&path).unwrap().0, cfg);
}

/// Unknown sections and keys, ill-typed and out-of-range values are refused by name.
#[test]
fn bad_set_entries_are_refused_by_name() {
    for (set, want) in [
        ("train.btach=3", &["btach", "batch"][..]),
        ("train.batch=many", &["train.batch", "invalid type"][..]),
        ("train.batch=1.5", &["train.batch"][..]),
        ("train.batch=0", &["batch", "1..=65536"][..]),
        ("train.explore.sgima=1", &["sgima", "sigma"][..]),
        ("train.batch.x=1", &["train.batch", "not a table"][..]),
        ("trian.batch=3", &["trian", "train and scenario"][..]),
        ("batch=3", &["SECTION.KEY"][..]),
        ("train.batch", &["SECTION.KEY=VALUE"][..]),
        ("train.credit=comma", &["comma"][..]),
        (
            "train.experimental.lap_alpha=2",
            &["lap_alpha", "[0, 1]"][..],
        ),
    ] {
        let e = build_config(&request(&[set]), None)
            .unwrap_err()
            .to_string();
        for w in want {
            assert!(e.contains(w), "--set {set}: '{e}' lacks '{w}'");
        }
    }
}

/// A config written before `[experimental]` (its keys at the top) still reads; a key given
/// both ways is refused.
#[test]
fn legacy_experimental_keys_still_read() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("old.toml");
    std::fs::write(&path, "batch = 32\nlap_alpha = 0.4\nmirror = true\n").unwrap();
    let (cfg, _) = read_config_file(&path).unwrap();
    assert_eq!((cfg.batch, cfg.experimental.lap_alpha), (32, 0.4));
    assert!(cfg.experimental.mirror);
    std::fs::write(&path, "lap_alpha = 0.4\n[experimental]\nlap_alpha = 0.2\n").unwrap();
    let e = read_config_file(&path).unwrap_err().to_string();
    assert!(e.contains("lap_alpha") && e.contains("twice"), "{e}");
    // A run's config.toml of that time, [train] with the old keys.
    let run = super::RunConfig {
        scenario: maca_sim::Scenario::named("2u1o").unwrap(),
        train: TrainConfig::default(),
        envs: 4,
    };
    let mut table: toml::Table = toml::from_str(&toml::to_string(&run).unwrap()).unwrap();
    let train = table
        .get_mut("train")
        .and_then(toml::Value::as_table_mut)
        .unwrap();
    train.remove("experimental");
    train.insert("collision_focus".to_owned(), toml::Value::Float(0.25));
    std::fs::write(&path, toml::to_string(&table).unwrap()).unwrap();
    let (cfg, scenario) = read_config_file(&path).unwrap();
    assert_eq!(cfg.experimental.collision_focus, 0.25);
    assert_eq!(scenario.map(|s| s.name), Some("2u1o".to_owned()));
}

/// EAS in training serves the paper and horizon readings and refuses the authors' (its
/// emergency turns leave [-1, 1]); without EAS in training any reading is fine.
#[test]
fn training_eas_refuses_the_authors_reading() {
    use maca_sim::scenario::EasReading;
    let mut cfg = TrainConfig {
        eas_in_training: true,
        ..TrainConfig::default()
    };
    let mut sc = maca_sim::Scenario::default();
    for (reading, ok) in [
        (EasReading::Paper, true),
        (EasReading::Horizon, true),
        (EasReading::Authors, false),
    ] {
        sc.eas.reading = reading;
        let got = check_eas_reading(&cfg, &sc);
        assert_eq!(got.is_ok(), ok, "{reading}: {got:?}");
        if let Err(e) = got {
            assert!(e.to_string().contains("authors"), "{e}");
        }
    }
    cfg.eas_in_training = false;
    assert!(check_eas_reading(&cfg, &sc).is_ok());
}
