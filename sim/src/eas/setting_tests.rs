//! The `[eas] reading` setting: TOML in and out, its refusals, and the wider action range of
//! the `authors` reading in the environment and the pool.

use crate::env::MacaEnv;
use crate::error::SimError;
use crate::pool::EnvPool;
use crate::scenario::{EasReading, HorizonTurn, Scenario};

#[test]
fn defaults_stay_out_of_toml_and_set_values_round_trip() {
    let sc = Scenario::default();
    let text = sc.to_toml_string();
    for key in ["reading", "horizon", "horizon_turn"] {
        assert!(
            !text.contains(key),
            "{key} written with its default:\n{text}"
        );
    }
    let mut sc = Scenario::default();
    sc.eas.reading = EasReading::Horizon;
    sc.eas.horizon = 5;
    sc.eas.horizon_turn = HorizonTurn::Hold;
    let text = sc.to_toml_string();
    assert!(text.contains("reading = \"horizon\"") && text.contains("horizon = 5"));
    assert_eq!(Scenario::from_toml_str(&text).unwrap(), sc);
    let named: Vec<_> = EasReading::NAMES
        .iter()
        .map(|n| EasReading::by_name(n).unwrap().name())
        .collect();
    assert_eq!(named, EasReading::NAMES);
    assert_eq!(EasReading::by_name("Authors"), Some(EasReading::Authors));
    assert_eq!(EasReading::by_name("on"), None);
}

#[test]
fn impossible_settings_are_refused_by_name() {
    let refused = |f: &dyn Fn(&mut Scenario)| {
        let mut sc = Scenario::default();
        f(&mut sc);
        sc.validate().unwrap_err().to_string()
    };
    for h in [0, 21] {
        let e = refused(&|sc| {
            sc.eas.reading = EasReading::Horizon;
            sc.eas.horizon = h;
        });
        assert!(e.contains("eas.horizon") && e.contains("1..=20"), "{e}");
    }
    let e = refused(&|sc| sc.eas.horizon = 5);
    assert!(
        e.contains("eas.reading = \"horizon\"") && e.contains("paper"),
        "{e}"
    );
    let e = refused(&|sc| {
        sc.eas.reading = EasReading::Authors;
        sc.eas.horizon_turn = HorizonTurn::Hold;
    });
    assert!(e.contains("authors"), "{e}");
    let bad = "[eas]\nreading = \"sideways\"\n";
    assert!(Scenario::from_toml_str(bad).is_err());
}

#[test]
fn the_authors_reading_may_execute_emergency_turns() {
    // 80 deg is 1.778 with the 45 deg limit: executable under `authors` only.
    let turn = [80.0f32 / 45.0, 0.0, 0.0];
    let mut paper = MacaEnv::new(Scenario::default()).unwrap();
    paper.reset(0);
    let err = paper.step(&turn).unwrap_err();
    assert!(
        matches!(err, SimError::InvalidAction { agent: 0, .. }),
        "{err}"
    );
    let mut sc = Scenario::default();
    sc.eas.reading = EasReading::Authors;
    let mut authors = MacaEnv::new(sc.clone()).unwrap();
    authors.reset(0);
    authors.step(&turn).unwrap();
    let err = authors.step(&[2.5, 0.0, 0.0]).unwrap_err();
    assert!(err.to_string().contains("[-2, 2]"), "{err}");
    let mut pool = EnvPool::new(sc, 2, 0).unwrap();
    pool.step(&[turn, turn].concat()).unwrap();
    let mut pool = EnvPool::new(Scenario::default(), 2, 0).unwrap();
    assert!(pool.step(&[turn, turn].concat()).is_err());
}
