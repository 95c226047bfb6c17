//! [`Scenario::validate`]: the fields checked section by section, in a fixed order (the first
//! bad field is the one reported), then the spawn geometry.

use super::{
    EasConfig, EnergyModel, Formation, MAX_ENTITIES, ObstacleSpawn, OnCollision, RewardConfig,
    Safety, Scenario, Sensing, Sides,
};
use crate::error::ScenarioError;

/// The error for `field`, saying why it is invalid.
fn bad(field: &str, reason: String) -> Result<(), ScenarioError> {
    Err(ScenarioError::Invalid {
        field: field.to_owned(),
        reason,
    })
}

/// `v` must be a finite number > 0.
fn positive(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        bad(field, format!("must be a finite number > 0, got {v}"))
    }
}

/// `v` must be a finite number >= 0.
fn non_negative(field: &str, v: f64) -> Result<(), ScenarioError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        bad(field, format!("must be a finite number >= 0, got {v}"))
    }
}

/// Both coordinates of `v` must be finite.
fn finite2(field: &str, v: [f64; 2]) -> Result<(), ScenarioError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        bad(field, format!("must be two finite numbers, got {v:?}"))
    }
}

impl Scenario {
    /// Checks every field; the error names the field and says what would be valid.
    pub fn validate(&self) -> Result<(), ScenarioError> {
        self.check_top_level()?;
        self.obstacles.check()?;
        self.safety.check()?;
        self.sensing.check()?;
        self.reward.check()?;
        self.energy.check()?;
        self.eas.check()?;
        self.check_formation()?;
        self.check_sizes()?;
        self.check_spawn_separation()
    }

    /// A size range (`swarm_sizes`) is the `swarm-lo..hi` family's: `2 <= lo < hi = n_uavs`,
    /// a lattice formation and collisions that remove UAVs (a removed slot is how a smaller
    /// swarm fits the `hi` slots).
    fn check_sizes(&self) -> Result<(), ScenarioError> {
        let Some([lo, hi]) = self.swarm_sizes else {
            return Ok(());
        };
        if !(2..hi).contains(&lo) || hi != self.n_uavs {
            return bad(
                "swarm_sizes",
                format!(
                    "must be [lo, hi] with 2 <= lo < hi = n_uavs ({}), got [{lo}, {hi}]",
                    self.n_uavs
                ),
            );
        }
        if !matches!(self.formation, Formation::Grid { .. })
            || self.on_collision != OnCollision::RemoveUav
        {
            return bad(
                "swarm_sizes",
                "a size range needs formation.kind = \"grid\" and on_collision = \
                 \"remove_uav\" (the swarm-N family's; use a swarm-lo..hi preset)"
                    .to_owned(),
            );
        }
        Ok(())
    }

    /// The top-level fields: counts, arena, time step, motion, spawn circle, episode length.
    fn check_top_level(&self) -> Result<(), ScenarioError> {
        if self.n_uavs == 0 || self.n_uavs > MAX_ENTITIES {
            return bad(
                "n_uavs",
                format!("must be in 1..={MAX_ENTITIES}, got {}", self.n_uavs),
            );
        }
        if self.n_obstacles == 0 || self.n_obstacles > MAX_ENTITIES {
            return bad(
                "n_obstacles",
                format!("must be in 1..={MAX_ENTITIES}, got {}", self.n_obstacles),
            );
        }
        positive("arena_width", self.arena_width)?;
        positive("arena_height", self.arena_height)?;
        positive("dt", self.dt)?;
        positive("uav_speed", self.uav_speed)?;
        if !(self.yaw_max_deg.is_finite() && self.yaw_max_deg > 0.0 && self.yaw_max_deg <= 180.0) {
            return bad(
                "yaw_max_deg",
                format!("must be in (0, 180], got {}", self.yaw_max_deg),
            );
        }
        finite2("spawn_center", self.spawn_center)?;
        non_negative("spawn_radius", self.spawn_radius)?;
        if self.max_steps == 0 {
            return bad("max_steps", "must be at least 1".to_owned());
        }
        Ok(())
    }

    /// The formation's own parameters: a lattice spacing must be a finite number > 0.
    fn check_formation(&self) -> Result<(), ScenarioError> {
        match self.formation {
            Formation::Circle => Ok(()),
            Formation::Grid { spacing } => positive("formation.spacing", spacing),
        }
    }

    /// A swarm that spawns already in collision (UAVs closer than d_v2v, or an obstacle spawn
    /// point within d_obs of a UAV) cannot describe an avoidance episode.
    fn check_spawn_separation(&self) -> Result<(), ScenarioError> {
        let pts = self.spawn_points();
        if let Formation::Grid { spacing } = self.formation {
            if self.n_uavs >= 2 && spacing <= self.safety.d_v2v {
                return bad(
                    "formation.spacing",
                    format!(
                        "lattice neighbours {spacing} m apart are within safety.d_v2v = {} m, \
                         so the swarm spawns in collision; use a spacing above {} m",
                        self.safety.d_v2v, self.safety.d_v2v
                    ),
                );
            }
        } else if self.n_uavs >= 2 {
            let spacing =
                2.0 * self.spawn_radius * (std::f64::consts::PI / self.n_uavs as f64).sin();
            if spacing <= self.safety.d_v2v {
                return Err(ScenarioError::Invalid {
                    field: "spawn_radius".to_owned(),
                    reason: format!(
                        "{} UAVs on a circle of radius {} m are {spacing:.2} m apart, within \
                         safety.d_v2v = {} m, so the swarm spawns in collision; raise \
                         spawn_radius above {:.2} m",
                        self.n_uavs,
                        self.spawn_radius,
                        self.safety.d_v2v,
                        self.safety.d_v2v
                            / (2.0 * (std::f64::consts::PI / self.n_uavs as f64).sin())
                    ),
                });
            }
        }
        let o = &self.obstacles;
        let mut sides: Vec<(&str, [f64; 2], usize)> = vec![("obstacles.right", o.right, 1)];
        if o.sides == Sides::Any {
            sides.push(("obstacles.top", o.top, 0));
            sides.push(("obstacles.bottom", o.bottom, 0));
        }
        for (field, base, axis) in sides {
            for p in &pts {
                // Closest point of the jitter segment to the UAV's spawn point.
                let mut q = base;
                q[axis] = p[axis].clamp(base[axis] - o.jitter, base[axis] + o.jitter);
                let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt();
                if d <= self.safety.d_obs {
                    return Err(ScenarioError::Invalid {
                        field: field.to_owned(),
                        reason: format!(
                            "an obstacle may spawn {d:.2} m from the UAV spawned at \
                             ({:.1}, {:.1}), within safety.d_obs = {} m: move the spawn point \
                             or shrink obstacles.jitter",
                            p[0], p[1], self.safety.d_obs
                        ),
                    });
                }
            }
        }
        Ok(())
    }
}

impl ObstacleSpawn {
    /// The `obstacles` section: speed, spawn points, jitter and pairing probability.
    fn check(&self) -> Result<(), ScenarioError> {
        positive("obstacles.speed", self.speed)?;
        finite2("obstacles.right", self.right)?;
        finite2("obstacles.top", self.top)?;
        finite2("obstacles.bottom", self.bottom)?;
        non_negative("obstacles.jitter", self.jitter)?;
        if !(self.pair_prob.is_finite() && (0.0..=1.0).contains(&self.pair_prob)) {
            return bad(
                "obstacles.pair_prob",
                format!("must be a probability in [0, 1], got {}", self.pair_prob),
            );
        }
        Ok(())
    }
}

impl Safety {
    /// The `safety` section: both safeguard distances.
    fn check(&self) -> Result<(), ScenarioError> {
        non_negative("safety.d_obs", self.d_obs)?;
        non_negative("safety.d_v2v", self.d_v2v)
    }
}

impl Sensing {
    /// The `sensing` section: radius and observation slots.
    fn check(&self) -> Result<(), ScenarioError> {
        positive("sensing.radius", self.radius)?;
        if self.k_neighbors > MAX_ENTITIES || self.k_obstacles > MAX_ENTITIES {
            return bad(
                "sensing.k_neighbors/k_obstacles",
                format!("must be at most {MAX_ENTITIES}"),
            );
        }
        Ok(())
    }
}

impl RewardConfig {
    /// The `reward` section: D_max and the collision penalty.
    fn check(&self) -> Result<(), ScenarioError> {
        positive("reward.d_max", self.d_max)?;
        non_negative("reward.collision_penalty", self.collision_penalty)
    }
}

impl EnergyModel {
    /// The `energy` section: every constant of the power model.
    fn check(&self) -> Result<(), ScenarioError> {
        positive("energy.mass_kg", self.mass_kg)?;
        non_negative("energy.gravity", self.gravity)?;
        positive("energy.air_density", self.air_density)?;
        positive("energy.rotor_area_m2", self.rotor_area_m2)?;
        positive("energy.figure_of_merit", self.figure_of_merit)?;
        non_negative("energy.drag_area_m2", self.drag_area_m2)?;
        non_negative("energy.comm_power_w", self.comm_power_w)
    }
}

impl EasConfig {
    /// The `eas` section: candidate count, spread and duplicate tolerance.
    fn check(&self) -> Result<(), ScenarioError> {
        if self.samples == 0 || self.samples > 10_000 {
            return bad(
                "eas.samples",
                format!("must be in 1..=10000, got {}", self.samples),
            );
        }
        positive("eas.sigma", self.sigma)?;
        non_negative("eas.dedup_tol", self.dedup_tol)?;
        self.check_reading()
    }
}
