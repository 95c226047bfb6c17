//! Energy model of docs/model.md, Energy model (our own model: the E2Coop paper's formula is not public).
//!
//! Per UAV and step:
//! `P_t = (m |(a_x, a_y, g)|)^1.5 / (FM sqrt(2 rho A)) + 0.5 rho CdS |v|^3 + P_comm`,
//! with `a_t = (v_t - v_{t-1}) / dt`: actuator-disc momentum theory for the rotors (thrust
//! balances weight plus the turn's centripetal demand) and parasitic drag. About 64 W in level
//! flight at 5 m/s, about 11 % more for a 45 deg/s turn.

use nalgebra::Vector2;

use crate::scenario::EnergyModel;

/// [`EnergyModel`] with its constants folded, for the per-step hot path.
#[derive(Debug, Clone, Copy)]
pub struct EnergyMeter {
    /// m^1.5 / (FM sqrt(2 rho A)).
    induced: f64,
    /// 0.5 rho CdS.
    drag: f64,
    mass: f64,
    gravity: f64,
    comm: f64,
}

impl EnergyMeter {
    /// Folds the model's constants.
    pub fn new(model: &EnergyModel) -> Self {
        Self {
            induced: 1.0
                / (model.figure_of_merit * (2.0 * model.air_density * model.rotor_area_m2).sqrt()),
            drag: 0.5 * model.air_density * model.drag_area_m2,
            mass: model.mass_kg,
            gravity: model.gravity,
            comm: model.comm_power_w,
        }
    }

    /// Power in W while flying at `vel` after flying at `prev_vel` one step of `dt` earlier.
    #[inline]
    pub fn power_w(&self, prev_vel: Vector2<f64>, vel: Vector2<f64>, dt: f64) -> f64 {
        self.power_at_speed_w(prev_vel, vel, vel.norm(), dt)
    }

    /// [`Self::power_w`] when `|vel| = speed` is known (the simulator's constant speed).
    #[inline]
    pub fn power_at_speed_w(
        &self,
        prev_vel: Vector2<f64>,
        vel: Vector2<f64>,
        speed: f64,
        dt: f64,
    ) -> f64 {
        let acc = (vel - prev_vel) / dt;
        let thrust = self.mass * (acc.norm_squared() + self.gravity * self.gravity).sqrt();
        thrust * thrust.sqrt() * self.induced + self.drag * speed * speed * speed + self.comm
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn level_flight_and_turn_match_hand_computed_values() {
        let m = EnergyMeter::new(&EnergyModel::default());
        let v = Vector2::new(5.0, 0.0);
        // 9.81^1.5 / (0.7 sqrt(2 * 1.225 * 0.203)) + 0.5 * 1.225 * 0.02 * 125
        // = 30.7258 / 0.493661 + 1.53125 = 62.2408 + 1.5313 = 63.772 W.
        let level = m.power_w(v, v, 1.0);
        assert!((level - 63.772).abs() < 1e-2, "{level}");
        // A 45 deg turn in one second: |dv| = 2 * 5 * sin(22.5 deg) = 3.82683 m/s^2,
        // |(a, g)| = 10.52994, ^1.5 = 34.1699, / 0.493661 = 69.217, + 1.531 = 70.748 W.
        let turned = Vector2::new(
            5.0 * 45f64.to_radians().cos(),
            5.0 * 45f64.to_radians().sin(),
        );
        let turn = m.power_w(v, turned, 1.0);
        assert!((turn - 70.748).abs() < 1e-2, "{turn}");
        assert!((turn / level - 1.109).abs() < 1e-3, "{}", turn / level);
        // Communication power adds on top.
        let e2 = EnergyMeter::new(&EnergyModel {
            comm_power_w: 2.0,
            ..EnergyModel::default()
        });
        assert!((e2.power_w(v, v, 1.0) - level - 2.0).abs() < 1e-12);
    }
}
