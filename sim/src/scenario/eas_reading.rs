//! Which reading of the emergency avoidance scheme a scenario's UAVs run (`[eas] reading`,
//! docs/model.md, Emergency avoidance), and how the `horizon` reading flies a candidate.

use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;

use super::EasConfig;

/// The look-ahead of the `horizon` reading when none is given, in steps.
pub const DEFAULT_EAS_HORIZON: u32 = 3;

/// The longest look-ahead accepted, in steps: 20 steps of 5 m cover 100 m, past the
/// sensing radius, where a constant-velocity prediction says nothing any more.
pub const MAX_EAS_HORIZON: u32 = 20;

/// Which reading of EAS each UAV runs on its proposed action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EasReading {
    /// The paper's text (Eq. 7-8): a one-step look-ahead over every sensed neighbour and
    /// obstacle, `samples` draws from N(a, sigma^2), the feasible draw nearest to `a`.
    #[default]
    Paper,
    /// The authors' prototype as its description reads: an emergency only when the nearest
    /// sensed obstacle is within 30 m, then turns of up to +-90 deg over a 19-heading grid,
    /// neighbours ignored.
    Authors,
    /// Ours: a look-ahead of `horizon` steps over neighbours and obstacles at constant
    /// velocity, over a grid and the paper's draws.
    Horizon,
}

impl EasReading {
    /// Every reading's name, in the order of the variants.
    pub const NAMES: [&'static str; 3] = ["paper", "authors", "horizon"];

    /// The reading's name (`paper`, `authors` or `horizon`), as TOML and the CLI write it.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Authors => "authors",
            Self::Horizon => "horizon",
        }
    }

    /// The reading named `name` (case-insensitive), if any.
    pub fn by_name(name: &str) -> Option<Self> {
        match name.to_ascii_lowercase().as_str() {
            "paper" => Some(Self::Paper),
            "authors" => Some(Self::Authors),
            "horizon" => Some(Self::Horizon),
            _ => None,
        }
    }

    /// Whether this is the default reading (`paper`): then TOML and traces leave it out.
    pub fn is_paper(&self) -> bool {
        *self == Self::Paper
    }
}

impl std::fmt::Display for EasReading {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How the `horizon` reading flies a candidate action over its look-ahead.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum HorizonTurn {
    /// The candidate's turn once, then straight on for the remaining steps (the default:
    /// measured against `hold` in BENCHMARKS.md "EAS readings").
    #[default]
    First,
    /// The candidate's turn on every step of the look-ahead (a steady arc).
    Hold,
}

impl HorizonTurn {
    /// Whether this is the default (`first`): then TOML and traces leave it out.
    pub fn is_first(&self) -> bool {
        *self == Self::First
    }
}

/// Whether `h` is the default look-ahead: then TOML and traces leave it out.
pub(super) fn is_default_horizon(h: &u32) -> bool {
    *h == DEFAULT_EAS_HORIZON
}

/// The default look-ahead, for serde.
pub(super) fn default_horizon() -> u32 {
    DEFAULT_EAS_HORIZON
}

impl EasConfig {
    /// The reading's own settings: a horizon in 1..=20, and the horizon settings only with
    /// the `horizon` reading (anywhere else they would be silently ignored).
    pub(super) fn check_reading(&self) -> Result<(), ScenarioError> {
        if self.horizon == 0 || self.horizon > MAX_EAS_HORIZON {
            return Err(ScenarioError::Invalid {
                field: "eas.horizon".to_owned(),
                reason: format!(
                    "must be in 1..={MAX_EAS_HORIZON} steps, got {}",
                    self.horizon
                ),
            });
        }
        let tuned = !is_default_horizon(&self.horizon) || !self.horizon_turn.is_first();
        if tuned && self.reading != EasReading::Horizon {
            return Err(ScenarioError::Invalid {
                field: "eas.horizon".to_owned(),
                reason: format!(
                    "eas.horizon and eas.horizon_turn are read only by eas.reading = \"horizon\", \
                     not by \"{}\"",
                    self.reading
                ),
            });
        }
        Ok(())
    }
}
