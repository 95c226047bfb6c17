//! `--eas` and `--eas-horizon`, the flags that pick the emergency avoidance scheme of
//! `maca eval`, `maca rollout` and `maca baseline e2coop` (docs/model.md, Emergency
//! avoidance): off, or one of its readings, written into the scenario the episodes run in.

use anyhow::{Result, bail};
use clap::{Args, ValueEnum};
use maca_sim::Scenario;
use maca_sim::scenario::{DEFAULT_EAS_HORIZON, EasReading, HorizonTurn, MAX_EAS_HORIZON};

/// Whether EAS filters the actions, and in which reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum EasChoice {
    /// No EAS.
    Off,
    /// EAS in the scenario's reading: `paper` unless its `[eas] reading` says otherwise.
    On,
    /// The paper's text (Eq. 7-8): one-step look-ahead, 20 draws from N(a, 1).
    Paper,
    /// The authors' prototype as described: 30 m threshold, +-90 deg over 19 headings,
    /// nearest obstacle only.
    Authors,
    /// Ours: an --eas-horizon-step look-ahead over neighbours and obstacles at constant
    /// velocity.
    Horizon,
}

/// The EAS flags of a command that flies episodes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Args)]
pub struct EasFlags {
    /// Filter the actions with the emergency avoidance scheme (EAS): off, or a reading: paper
    /// (the paper's Eq. 7-8; `on` is today's alias: the scenario's reading, paper unless its
    /// [eas] reading says otherwise), authors (their prototype as described) or horizon (an
    /// H-step look-ahead).
    #[arg(long = "eas", value_enum, default_value_t = EasChoice::Off)]
    pub choice: EasChoice,
    /// Look-ahead of --eas horizon, in steps (1..=20) [default: 3, or the scenario's].
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=i64::from(MAX_EAS_HORIZON)))]
    pub eas_horizon: Option<u32>,
}

impl EasFlags {
    /// Whether EAS runs.
    pub fn is_on(&self) -> bool {
        self.choice != EasChoice::Off
    }

    /// `scenario` with the reading (and horizon) these flags ask for; refuses
    /// `--eas-horizon` without the `horizon` reading. `off` leaves the scenario as it is.
    pub fn apply(&self, scenario: &Scenario) -> Result<Scenario> {
        let mut sc = scenario.clone();
        let reading = match self.choice {
            EasChoice::Off | EasChoice::On => sc.eas.reading,
            EasChoice::Paper => EasReading::Paper,
            EasChoice::Authors => EasReading::Authors,
            EasChoice::Horizon => EasReading::Horizon,
        };
        if let Some(h) = self.eas_horizon {
            if !self.is_on() || reading != EasReading::Horizon {
                bail!(
                    "--eas-horizon {h} needs --eas horizon (the look-ahead is the horizon \
                     reading's; --eas {} runs {})",
                    self.choice_name(),
                    if self.is_on() {
                        reading.name()
                    } else {
                        "no EAS"
                    }
                );
            }
            sc.eas.horizon = h;
        }
        if self.is_on() && reading != EasReading::Horizon {
            // The horizon settings belong to the horizon reading only.
            sc.eas.horizon = DEFAULT_EAS_HORIZON;
            sc.eas.horizon_turn = HorizonTurn::First;
        }
        sc.eas.reading = reading;
        sc.validate()
            .map_err(|e| anyhow::anyhow!("--eas {}: {e}", self.choice_name()))?;
        Ok(sc)
    }

    /// The reading that runs in `scenario` (after [`EasFlags::apply`]), `None` when off.
    pub fn reading(&self, scenario: &Scenario) -> Option<EasReading> {
        self.is_on().then_some(scenario.eas.reading)
    }

    fn choice_name(&self) -> String {
        self.choice
            .to_possible_value()
            .map_or_else(String::new, |v| v.get_name().to_owned())
    }
}

/// How reports name the EAS that ran: `off`, `paper`, `authors` or `horizon (H = 3)`.
pub fn describe(reading: Option<EasReading>, scenario: &Scenario) -> String {
    match reading {
        None => "off".to_owned(),
        Some(EasReading::Horizon) => format!("horizon (H = {})", scenario.eas.horizon),
        Some(r) => r.name().to_owned(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Wrap {
        #[command(flatten)]
        eas: EasFlags,
    }

    fn parse(args: &[&str]) -> Result<EasFlags, clap::Error> {
        Wrap::try_parse_from(std::iter::once("x").chain(args.iter().copied())).map(|w| w.eas)
    }

    #[test]
    fn every_reading_lands_in_the_scenario() {
        let base = Scenario::default();
        let off = parse(&[]).unwrap();
        assert!(!off.is_on());
        assert_eq!(off.apply(&base).unwrap(), base);
        assert_eq!(off.reading(&base), None);
        for (flag, want) in [
            ("on", EasReading::Paper),
            ("paper", EasReading::Paper),
            ("authors", EasReading::Authors),
            ("horizon", EasReading::Horizon),
        ] {
            let f = parse(&["--eas", flag]).unwrap();
            let sc = f.apply(&base).unwrap();
            assert_eq!(f.reading(&sc), Some(want), "{flag}");
            assert_eq!(sc.eas.horizon, DEFAULT_EAS_HORIZON);
        }
        let f = parse(&["--eas", "horizon", "--eas-horizon", "5"]).unwrap();
        let sc = f.apply(&base).unwrap();
        assert_eq!(describe(f.reading(&sc), &sc), "horizon (H = 5)");
        // `on` keeps a scenario's own reading; `paper` overrides it and its horizon.
        let on = parse(&["--eas", "on"]).unwrap().apply(&sc).unwrap();
        assert_eq!((on.eas.reading, on.eas.horizon), (EasReading::Horizon, 5));
        let paper = parse(&["--eas", "paper"]).unwrap().apply(&sc).unwrap();
        assert_eq!(paper.eas, Scenario::default().eas);
    }

    #[test]
    fn impossible_combinations_are_refused() {
        for bad in ["0", "21"] {
            let e = parse(&["--eas", "horizon", "--eas-horizon", bad])
                .err()
                .unwrap()
                .to_string();
            assert!(e.contains("--eas-horizon") && e.contains("1..=20"), "{e}");
        }
        for choice in ["off", "paper", "authors", "on"] {
            let f = parse(&["--eas", choice, "--eas-horizon", "4"]).unwrap();
            let e = f.apply(&Scenario::default()).unwrap_err().to_string();
            assert!(e.contains("needs --eas horizon"), "{choice}: {e}");
        }
        assert!(parse(&["--eas", "sideways"]).is_err());
    }
}
