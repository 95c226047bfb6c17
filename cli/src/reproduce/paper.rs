//! The paper's numbers (docs/model.md, The paper's numbers): its Fig. 5 cells and its Fig. 3
//! gains, which the report prints beside ours.

use serde::Serialize;

/// The paper's Fig. 5 cell (docs/model.md, The paper's numbers): d_obs, d_v2v, failure %, energy (kJ), response time (s).
#[derive(Debug, Clone, Copy, Serialize)]
pub(super) struct PaperCell {
    pub(super) d_obs: f64,
    pub(super) d_v2v: f64,
    pub(super) failure_pct: f64,
    pub(super) energy_kj: f64,
    pub(super) response_s: f64,
    /// Printed inconsistently in the paper (see the report's notes).
    pub(super) caution: bool,
}

/// A cell the paper prints consistently.
const fn pc(
    d_obs: f64,
    d_v2v: f64,
    failure_pct: f64,
    energy_kj: f64,
    response_s: f64,
) -> PaperCell {
    PaperCell {
        d_obs,
        d_v2v,
        failure_pct,
        energy_kj,
        response_s,
        caution: false,
    }
}

/// `c`, flagged as printed inconsistently.
const fn caution(c: PaperCell) -> PaperCell {
    PaperCell { caution: true, ..c }
}

/// The paper's row for `row` ("e2coop", "shapley", "coma", "maca-no-eas", "maca-eas") in
/// `scenario` (2u1o, 3u1o, 4u2o).
pub(super) fn paper(row: &str, scenario: &str) -> Option<PaperCell> {
    let col = match scenario {
        "2u1o" => 0,
        "3u1o" => 1,
        "4u2o" => 2,
        _ => return None,
    };
    let cells: [PaperCell; 3] = match row {
        "e2coop" => [
            caution(pc(34.52, 39.93, 0.0, 1.2974, 0.3673)),
            pc(24.06, 29.20, 0.0, 1.2950, 0.4666),
            pc(21.07, 24.18, 21.0, 1.4245, 0.6272),
        ],
        "shapley" => [
            pc(47.59, 94.99, 3.0, 2.6661, 0.0065),
            pc(35.33, 55.42, 7.0, 3.0013, 0.0070),
            pc(59.82, 51.94, 7.0, 2.2731, 0.0091),
        ],
        "coma" => [
            pc(59.19, 99.83, 0.0, 2.5680, 0.0068),
            caution(pc(59.19, 99.83, 0.0, 2.5680, 0.0068)),
            pc(25.40, 44.89, 14.0, 3.9619, 0.0063),
        ],
        "maca-no-eas" => [
            caution(pc(54.67, 97.56, 0.0, 1.5658, 0.0071)),
            pc(44.14, 63.16, 2.0, 3.0953, 0.0090),
            pc(69.37, 42.51, 12.0, 2.9142, 0.0093),
        ],
        "maca-eas" => [
            caution(pc(70.25, 97.67, 0.0, 1.6050, 0.0034)),
            caution(pc(44.16, 81.58, 0.0, 2.0437, 0.0032)),
            pc(38.09, 43.46, 2.0, 2.6912, 0.0071),
        ],
        _ => return None,
    };
    Some(cells[col])
}

/// The paper's Fig. 3 gains of MACA's average reward over the other methods, per scenario.
pub(super) fn paper_gain_pct(scenario: &str) -> Option<f64> {
    match scenario {
        "2u1o" => Some(16.61),
        "3u1o" => Some(20.41),
        "4u2o" => Some(19.22),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_papers_cells_are_where_spec_b9_puts_them() {
        let p = paper("maca-no-eas", "4u2o").unwrap();
        assert_eq!((p.failure_pct, p.response_s), (12.0, 0.0093));
        assert!(paper("coma", "3u1o").unwrap().caution);
        assert!(!paper("coma", "4u2o").unwrap().caution);
        assert!(paper("maca-eas", "5u2o").is_none());
    }
}
