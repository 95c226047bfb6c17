//! Builders shared by the unit tests of the environment and of the planners.

use nalgebra::Vector2;

use crate::env::{MacaEnv, ObstacleState, UavState};
use crate::scenario::Scenario;

/// A UAV at `(x, y)` flying at 5 m/s with heading `heading_deg`, started where it is.
pub(crate) fn uav(x: f64, y: f64, heading_deg: f64) -> UavState {
    let h = heading_deg.to_radians();
    let pos = Vector2::new(x, y);
    UavState {
        pos,
        heading: h,
        vel: Vector2::new(h.cos(), h.sin()) * 5.0,
        start: pos,
    }
}

/// An undetected obstacle at `(x, y)` with velocity `(vx, vy)`.
pub(crate) fn obstacle(x: f64, y: f64, vx: f64, vy: f64) -> ObstacleState {
    ObstacleState {
        pos: Vector2::new(x, y),
        vel: Vector2::new(vx, vy),
        detected: false,
    }
}

/// A fresh environment of the named scenario.
#[allow(clippy::unwrap_used)]
pub(crate) fn env(name: &str) -> MacaEnv {
    MacaEnv::new(Scenario::named(name).unwrap()).unwrap()
}
