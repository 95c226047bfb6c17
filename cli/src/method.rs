//! The methods `maca reproduce` compares (`--methods`): their names and how each one trains.
//! Its own file so that the flags (`args.rs`) and `reproduce/` both import it without
//! importing each other.

use clap::ValueEnum;
use maca_learner::ActorUpdate;
use maca_policy::Credit;
use serde::{Deserialize, Serialize};

/// A method of the comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum Method {
    /// MACA's null-agent counterfactual baseline, trained with --actor-update (default pg).
    Maca,
    /// COMA's sampled counterfactual baseline (K = 10), same update.
    Coma,
    /// Shapley-value credit, same update.
    Shapley,
    /// No baseline (the control), same update.
    None,
    /// Deterministic policy gradient through the critic (MATD3; `maca train`'s default). In
    /// dpg every credit method gives the same actor gradient, so it is one column.
    Dpg,
    /// The E2Coop planner (APF + PSO, full preset); it does not learn.
    E2coop,
}

impl Method {
    /// The name in flags, directories and reports.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Method::Maca => "maca",
            Method::Coma => "coma",
            Method::Shapley => "shapley",
            Method::None => "none",
            Method::Dpg => "dpg",
            Method::E2coop => "e2coop",
        }
    }

    /// Credit and actor update of a learned method (`None` for E2Coop).
    pub(crate) fn training(self, update: ActorUpdate) -> Option<(Credit, ActorUpdate)> {
        match self {
            Method::Maca => Some((Credit::Maca, update)),
            Method::Coma => Some((Credit::COMA, update)),
            Method::Shapley => Some((Credit::SHAPLEY, update)),
            Method::None => Some((Credit::None, update)),
            Method::Dpg => Some((Credit::Maca, ActorUpdate::Dpg)),
            Method::E2coop => None,
        }
    }
}
