//! Scenarios: every parameter of MACAEnv in one serde value (docs/model.md, Environment).
//!
//! A scenario comes from a name (`2u1o`, `3u1o`, `4u2o`, any `<N>u<M>o`) or from a TOML file
//! in which every field is optional and defaults to the paper preset. [`Scenario::validate`]
//! rejects values that cannot describe a physical episode (negative speeds, a swarm that spawns
//! already in collision, ...) with an error that names the offending field.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::ScenarioError;
use crate::layout::ObsLayout;

mod eas_reading;
mod formation;
mod swarm;
mod validate;

pub use eas_reading::{DEFAULT_EAS_HORIZON, EasReading, HorizonTurn, MAX_EAS_HORIZON};
pub use formation::{Formation, grid_shape};
use swarm::parse_size;
pub use swarm::{SWARM_COLLISION_PENALTY, SWARM_MIN_UAVS, SWARM_SPACING, swarm_obstacle_count};

/// Which sides of the arena obstacles may enter from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Sides {
    /// Only the right side (the paper's experiments).
    Right,
    /// Right, top or bottom, drawn uniformly per obstacle.
    Any,
}

/// Where a freshly spawned obstacle points.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Aim {
    /// Straight across the arena: 180 deg from the right, -90 from the top, +90 from the bottom.
    Straight,
    /// Towards the centroid of the swarm at spawn time.
    Swarm,
    /// On an intercept course with one UAV drawn uniformly from the swarm: aimed at the point
    /// where that UAV will be, given the obstacle's constant velocity and the UAV flying its
    /// planned path (+x at `uav_speed`) from its spawn point; at the UAV's spawn point when no
    /// such point exists (a UAV that flies away faster than the obstacle can follow).
    Intercept,
}

/// What a collision does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnCollision {
    /// The first collision ends the episode (the paper's scenes).
    #[default]
    EndEpisode,
    /// Every UAV in a collision is removed: it stops, is no longer sensed, collides with
    /// nothing, and its observation row is all zeros. The episode goes on until every obstacle
    /// has left, every UAV is removed, or `max_steps` (the `swarm-N` family's rule).
    RemoveUav,
}

impl OnCollision {
    /// Whether this is the default (`end_episode`), left out of the serialised scenario.
    pub fn is_end_episode(&self) -> bool {
        matches!(self, OnCollision::EndEpisode)
    }
}

/// How many obstacles an episode has.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObstacleCount {
    /// Always `n_obstacles` (default).
    Fixed,
    /// Uniform in `1..=n_obstacles` per episode (the authors' C0 code).
    Random,
}

/// How collisions are judged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionCheck {
    /// Distances at the end point of each step (the paper's and the code's check).
    Endpoints,
    /// Minimum distance along the straight segments flown during the step. Catches two
    /// UAVs that pass through each other between two end points (closing speed 10 m/step
    /// exceeds 2 d_v2v).
    Swept,
}

/// Which deviation from the pre-planned path the reward and the observation measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Deviation {
    /// Distance to the pre-planned position at time t, (x0 + v t, y0) (paper Eq. 1).
    TimeIndexed,
    /// Lateral offset |y - y0| only (the authors' code).
    Lateral,
}

/// Obstacle spawning.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObstacleSpawn {
    /// Obstacle speed in m/s (constant).
    pub speed: f64,
    /// Sides obstacles enter from.
    pub sides: Sides,
    /// Heading at spawn.
    pub aim: Aim,
    /// Fixed count or random count per episode.
    pub count: ObstacleCount,
    /// Spawn point on the right side; y is jittered.
    pub right: [f64; 2],
    /// Spawn point on the top side; x is jittered.
    pub top: [f64; 2],
    /// Spawn point on the bottom side; x is jittered.
    pub bottom: [f64; 2],
    /// Half-width of the uniform jitter along the side, in metres (the paper's U[-50, 50]).
    pub jitter: f64,
    /// Probability that an episode's obstacles after the first spawn on the first one's side
    /// within `2 d_obs` of it along the side (clamped to the jitter), so their safeguard bands
    /// overlap into a wall. 0 (the default) draws every obstacle independently. A training
    /// option: walls are one episode in six of 4U2O, and the hardest (docs/training.md).
    pub pair_prob: f64,
}

impl Default for ObstacleSpawn {
    fn default() -> Self {
        Self {
            speed: 5.0,
            sides: Sides::Right,
            aim: Aim::Straight,
            count: ObstacleCount::Fixed,
            right: [250.0, 150.0],
            top: [150.0, 250.0],
            bottom: [150.0, 50.0],
            jitter: 50.0,
            pair_prob: 0.0,
        }
    }
}

/// Safeguard distances and how they are checked.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Safety {
    /// UAV-obstacle safeguard distance d_obs in metres; a distance <= d_obs is a collision.
    pub d_obs: f64,
    /// UAV-UAV safeguard distance d_v2v in metres; a distance <= d_v2v is a collision.
    pub d_v2v: f64,
    /// End points only, or swept segments.
    pub check: CollisionCheck,
}

impl Default for Safety {
    fn default() -> Self {
        Self {
            d_obs: 20.0,
            d_v2v: 5.0,
            check: CollisionCheck::Endpoints,
        }
    }
}

/// What each UAV senses (the observation layout follows from it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Sensing {
    /// Radius of the all-round sensing disc in metres.
    pub radius: f64,
    /// Neighbour slots in the observation (nearest first).
    pub k_neighbors: usize,
    /// Obstacle slots in the observation (nearest first).
    pub k_obstacles: usize,
    /// Once any UAV has seen an obstacle every UAV observes it at any range (the authors'
    /// implicit communication, off in the paper preset).
    pub share_detections: bool,
    /// Whether the ego block holds the UAV's position in the arena (`x / W`, `y / H`; the
    /// default, the paper's). `false` writes the arena's centre (0.5, 0.5) instead, so a
    /// policy can only act on what it senses around it: the same observation for the same
    /// local situation at every arena size (the `swarm-N` arenas grow with N). Left out of a
    /// serialised scenario while `true`.
    #[serde(skip_serializing_if = "is_true")]
    pub ego_position: bool,
}

/// `skip_serializing_if` of a field whose default is `true`.
fn is_true(v: &bool) -> bool {
    *v
}

impl Default for Sensing {
    fn default() -> Self {
        Self {
            radius: 50.0,
            k_neighbors: 3,
            k_obstacles: 2,
            share_detections: false,
            ego_position: true,
        }
    }
}

/// Reward (Eq. 1) parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RewardConfig {
    /// D_max in metres: normalises the deviation term (and the deviation in the observation).
    pub d_max: f64,
    /// C: subtracted from the global reward on a collision step (0 in the paper's experiments).
    /// With `on_collision = "remove_uav"` it is per UAV instead: each UAV removed by a
    /// collision in a step earns `-C` for that step (in place of its Eq. 1 term).
    pub collision_penalty: f64,
    /// Time-indexed (paper) or lateral (code) deviation.
    pub deviation: Deviation,
}

impl Default for RewardConfig {
    fn default() -> Self {
        Self {
            d_max: 150.0,
            collision_penalty: 0.0,
            deviation: Deviation::TimeIndexed,
        }
    }
}

/// The energy model of docs/model.md, Energy model (ours: the E2Coop paper's formula is not public).
///
/// P_t = (m |(a_x, a_y, g)|)^1.5 / (FM sqrt(2 rho A)) + 0.5 rho CdS |v|^3 + P_comm.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EnergyModel {
    /// Vehicle mass m in kg.
    pub mass_kg: f64,
    /// Gravity g in m/s^2.
    pub gravity: f64,
    /// Air density rho in kg/m^3.
    pub air_density: f64,
    /// Total rotor disc area A in m^2 (4 x 10-inch rotors).
    pub rotor_area_m2: f64,
    /// Rotor figure of merit FM.
    pub figure_of_merit: f64,
    /// Drag area C_D S in m^2.
    pub drag_area_m2: f64,
    /// Communication power in W: 0 for MACA (no communication), 2 W for E2Coop.
    pub comm_power_w: f64,
}

impl Default for EnergyModel {
    fn default() -> Self {
        Self {
            mass_kg: 1.0,
            gravity: 9.81,
            air_density: 1.225,
            rotor_area_m2: 0.203,
            figure_of_merit: 0.7,
            drag_area_m2: 0.02,
            comm_power_w: 0.0,
        }
    }
}

/// Parameters of the emergency avoidance scheme (docs/model.md, Emergency avoidance).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EasConfig {
    /// Candidates drawn when the proposed action is infeasible (K_exe).
    pub samples: usize,
    /// Standard deviation sigma_exe of the candidates around the proposed action.
    pub sigma: f64,
    /// Candidates closer than this are duplicates.
    pub dedup_tol: f64,
    /// Which reading of EAS runs: `paper` (default), `authors` or `horizon`.
    #[serde(skip_serializing_if = "EasReading::is_paper")]
    pub reading: EasReading,
    /// Look-ahead of the `horizon` reading, in steps (1..=20, default 3).
    #[serde(
        default = "eas_reading::default_horizon",
        skip_serializing_if = "eas_reading::is_default_horizon"
    )]
    pub horizon: u32,
    /// How the `horizon` reading flies a candidate over its look-ahead.
    #[serde(skip_serializing_if = "HorizonTurn::is_first")]
    pub horizon_turn: HorizonTurn,
}

impl Default for EasConfig {
    fn default() -> Self {
        Self {
            samples: 20,
            sigma: 1.0,
            dedup_tol: 1e-6,
            reading: EasReading::Paper,
            horizon: DEFAULT_EAS_HORIZON,
            horizon_turn: HorizonTurn::First,
        }
    }
}

/// Every parameter of one MACAEnv configuration.
///
/// The defaults are the paper's preset for 3U1O; [`Scenario::named`] builds the other
/// named scenarios. Serialises to TOML and JSON, so it travels in traces, checkpoints and the
/// worker registration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Scenario {
    /// Label used in reports (`3u1o`, or the name given in a TOML file; a file without one
    /// gets `<N>u<M>o`).
    #[serde(default)]
    pub name: String,
    /// Swarm size N.
    pub n_uavs: usize,
    /// Obstacle count M (the maximum when `obstacles.count = "random"`).
    pub n_obstacles: usize,
    /// Arena width in metres (x from 0 to width). Used to normalise x and to decide when an
    /// obstacle has left.
    pub arena_width: f64,
    /// Arena height in metres (y from 0 to height).
    pub arena_height: f64,
    /// Time step in seconds.
    pub dt: f64,
    /// UAV speed in m/s (constant; also the velocity scale of the observation).
    pub uav_speed: f64,
    /// Yaw change for |a| = 1, in degrees (a in [-1, 1] turns by a * yaw_max_deg).
    pub yaw_max_deg: f64,
    /// Centre of the spawn circle (or of the lattice, with `formation.kind = "grid"`).
    pub spawn_center: [f64; 2],
    /// Radius r of the spawn circle.
    pub spawn_radius: f64,
    /// How the swarm is placed at spawn: the paper's circle (default) or a lattice.
    #[serde(default, skip_serializing_if = "Formation::is_circle")]
    pub formation: Formation,
    /// What a collision does: end the episode (default, the paper's) or remove the UAVs in it.
    #[serde(default, skip_serializing_if = "OnCollision::is_end_episode")]
    pub on_collision: OnCollision,
    /// `[lo, hi]`: every episode draws its swarm size uniformly from `lo..=hi` and builds the
    /// `swarm-n` scene's geometry for it (`swarm-lo..hi`, [`Scenario::swarm_range`]); the
    /// scene keeps `n_uavs = hi` slots and the slots past `n` start removed. Left out (`None`,
    /// the default): every episode has `n_uavs` UAVs.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub swarm_sizes: Option<[usize; 2]>,
    /// Episode truncation, in steps.
    pub max_steps: u32,
    /// Obstacle spawning.
    pub obstacles: ObstacleSpawn,
    /// Safeguard distances.
    pub safety: Safety,
    /// Sensing and observation slots.
    pub sensing: Sensing,
    /// Reward parameters.
    pub reward: RewardConfig,
    /// Energy model.
    pub energy: EnergyModel,
    /// EAS parameters.
    pub eas: EasConfig,
}

impl Default for Scenario {
    fn default() -> Self {
        Self {
            name: "3u1o".to_owned(),
            n_uavs: 3,
            n_obstacles: 1,
            arena_width: 300.0,
            arena_height: 300.0,
            dt: 1.0,
            uav_speed: 5.0,
            yaw_max_deg: 45.0,
            spawn_center: [50.0, 150.0],
            spawn_radius: 50.0,
            formation: Formation::Circle,
            on_collision: OnCollision::EndEpisode,
            swarm_sizes: None,
            max_steps: 100,
            obstacles: ObstacleSpawn::default(),
            safety: Safety::default(),
            sensing: Sensing::default(),
            reward: RewardConfig::default(),
            energy: EnergyModel::default(),
            eas: EasConfig::default(),
        }
    }
}

/// Largest swarm or obstacle count accepted: four times the largest swarm of the `swarm-N`
/// family we benchmark (1024), small enough that a typo (`30000u1o`) is caught. Large swarms
/// step through a spatial grid (O(N) per step), so only memory for the observations grows.
pub const MAX_ENTITIES: usize = 4096;

impl Scenario {
    /// The scenario named `<N>u<M>o` (case-insensitive), e.g. `3u1o` or `8u4o`, or
    /// `swarm-N` (the scalable family, [`Scenario::swarm`]).
    ///
    /// Swarms of up to 4 UAVs with up to 2 obstacles use K_n = 3, K_o = 2 (dimension 38);
    /// larger ones K_n = K_o = 4 (dimension 56), as docs/model.md, Observations, explains.
    pub fn named(name: &str) -> Result<Self, ScenarioError> {
        let unknown = || ScenarioError::UnknownName {
            name: name.to_owned(),
        };
        let lower = name.trim().to_ascii_lowercase();
        if let Some(n) = lower.strip_prefix("swarm-") {
            if let Some((lo, hi)) = n.split_once("..") {
                return Self::swarm_range(
                    parse_size(lo).ok_or_else(unknown)?,
                    parse_size(hi).ok_or_else(unknown)?,
                );
            }
            return Self::swarm(parse_size(n).ok_or_else(unknown)?);
        }
        let rest = lower.strip_suffix('o').ok_or_else(unknown)?;
        let (n, m) = rest.split_once('u').ok_or_else(unknown)?;
        let all_digits = |s: &str| !s.is_empty() && s.bytes().all(|b| b.is_ascii_digit());
        if !all_digits(n) || !all_digits(m) {
            return Err(unknown());
        }
        let n_uavs: usize = n.parse().map_err(|_| unknown())?;
        let n_obstacles: usize = m.parse().map_err(|_| unknown())?;
        let (k_neighbors, k_obstacles) = if n_uavs <= 4 && n_obstacles <= 2 {
            (3, 2)
        } else {
            (4, 4)
        };
        let scenario = Self {
            name: lower.clone(),
            n_uavs,
            n_obstacles,
            sensing: Sensing {
                k_neighbors,
                k_obstacles,
                ..Sensing::default()
            },
            ..Self::default()
        };
        scenario.validate()?;
        Ok(scenario)
    }

    /// Parses a TOML document; missing fields take the paper preset's values, unknown fields
    /// are errors. A missing `name` becomes `<N>u<M>o`.
    pub fn from_toml_str(text: &str) -> Result<Self, ScenarioError> {
        let mut scenario: Self = toml::from_str(text).map_err(|e| ScenarioError::Toml {
            message: e.to_string(),
        })?;
        if scenario.name.trim().is_empty() {
            scenario.name = format!("{}u{}o", scenario.n_uavs, scenario.n_obstacles);
        }
        scenario.validate()?;
        Ok(scenario)
    }

    /// Reads a TOML scenario file.
    pub fn from_toml_file(path: &Path) -> Result<Self, ScenarioError> {
        let text = std::fs::read_to_string(path).map_err(|e| ScenarioError::Io {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        Self::from_toml_str(&text).map_err(|e| match e {
            ScenarioError::Toml { message } => ScenarioError::Toml {
                message: format!("{}: {message}", path.display()),
            },
            other => other,
        })
    }

    /// A name (`3u1o`) or a path to a `.toml` file, as the CLI's `--scenario` takes it.
    pub fn resolve(arg: &str) -> Result<Self, ScenarioError> {
        let path = Path::new(arg);
        if arg.ends_with(".toml") || arg.contains('/') || path.is_file() {
            Self::from_toml_file(path)
        } else {
            Self::named(arg)
        }
    }

    /// The scenario as a TOML document (every field written out).
    pub fn to_toml_string(&self) -> String {
        // Serialising plain data with string keys cannot fail.
        toml::to_string(self).unwrap_or_default()
    }

    /// The observation layout this scenario produces.
    pub fn layout(&self) -> ObsLayout {
        ObsLayout::new(self.sensing.k_neighbors, self.sensing.k_obstacles)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 2], b: [f64; 2]) -> bool {
        (a[0] - b[0]).abs() < 1e-9 && (a[1] - b[1]).abs() < 1e-9
    }

    #[test]
    fn spawn_points_match_hand_computed_values() {
        // N = 2: angles -90, 90 -> (50, 100), (50, 200).
        let p = Scenario::named("2u1o").unwrap().spawn_points();
        assert!(
            close(p[0], [50.0, 100.0]) && close(p[1], [50.0, 200.0]),
            "{p:?}"
        );
        // N = 3: angles -90, 30, 150 -> (50, 100), (50 + 25 sqrt 3, 175), (50 - 25 sqrt 3, 175).
        let p = Scenario::named("3u1o").unwrap().spawn_points();
        let h = 25.0 * 3f64.sqrt();
        assert!(close(p[0], [50.0, 100.0]), "{p:?}");
        assert!(close(p[1], [50.0 + h, 175.0]), "{p:?}");
        assert!(close(p[2], [50.0 - h, 175.0]), "{p:?}");
        // N = 4: angles -90, 0, 90, 180 -> (50, 100), (100, 150), (50, 200), (0, 150).
        let p = Scenario::named("4u2o").unwrap().spawn_points();
        let want = [[50.0, 100.0], [100.0, 150.0], [50.0, 200.0], [0.0, 150.0]];
        for (a, b) in p.iter().zip(want) {
            assert!(close(*a, b), "{p:?}");
        }
    }

    #[test]
    fn mirror_permutations_of_the_named_scenarios() {
        // 2U1O: (50, 100) <-> (50, 200). 4U2O: the same pair, (100, 150) and (0, 150) fixed.
        assert_eq!(
            Scenario::named("2u1o").unwrap().mirror_permutation(),
            Some(vec![1, 0])
        );
        assert_eq!(
            Scenario::named("4u2o").unwrap().mirror_permutation(),
            Some(vec![2, 1, 0, 3])
        );
        // 3U1O's triangle (50, 100), (93.3, 175), (6.7, 175) mirrors to one that points up.
        assert_eq!(Scenario::named("3u1o").unwrap().mirror_permutation(), None);
        // Off the midline: the swarm, or the obstacles' spawn point.
        let mut s = Scenario::named("4u2o").unwrap();
        s.spawn_center[1] = 140.0;
        assert_eq!(s.mirror_permutation(), None);
        let mut s = Scenario::named("4u2o").unwrap();
        s.obstacles.right[1] = 160.0;
        assert_eq!(s.mirror_permutation(), None);
        let mut s = Scenario::named("4u2o").unwrap();
        s.obstacles.sides = Sides::Any;
        assert_eq!(s.mirror_permutation(), Some(vec![2, 1, 0, 3]));
        s.obstacles.top[1] = 240.0;
        assert_eq!(s.mirror_permutation(), None);
    }

    #[test]
    fn names_parse_and_pick_the_layout() {
        let s = Scenario::named("4U2O").unwrap();
        assert_eq!((s.n_uavs, s.n_obstacles, s.layout().dim), (4, 2, 38));
        let s = Scenario::named("8u4o").unwrap();
        assert_eq!((s.n_uavs, s.n_obstacles, s.layout().dim), (8, 4, 56));
        for bad in ["", "3u", "u1o", "3x1o", "3u1", "-3u1o", "3u1o2", "three"] {
            assert!(
                matches!(Scenario::named(bad), Err(ScenarioError::UnknownName { .. })),
                "{bad}"
            );
        }
        assert!(matches!(
            Scenario::named("0u1o"),
            Err(ScenarioError::Invalid { field, .. }) if field == "n_uavs"
        ));
    }

    #[test]
    fn toml_round_trip_and_defaults() {
        let s = Scenario::named("4u2o").unwrap();
        let back = Scenario::from_toml_str(&s.to_toml_string()).unwrap();
        assert_eq!(s, back);
        let s = Scenario::from_toml_str("n_uavs = 2\n[obstacles]\nsides = \"any\"\n").unwrap();
        assert_eq!(s.name, "2u1o");
        assert_eq!(s.obstacles.sides, Sides::Any);
        assert_eq!(s.obstacles.speed, 5.0);
    }

    #[test]
    fn bad_toml_names_the_field() {
        let e = Scenario::from_toml_str("uav_speed = -5.0").unwrap_err();
        assert!(e.to_string().contains("uav_speed"), "{e}");
        let e = Scenario::from_toml_str("[obstacles]\nspeed = -1.0").unwrap_err();
        assert!(e.to_string().contains("obstacles.speed"), "{e}");
        let e = Scenario::from_toml_str("uav_sped = 5.0").unwrap_err();
        assert!(e.to_string().contains("uav_sped"), "{e}");
        let e = Scenario::from_toml_str("n_uavs = [").unwrap_err();
        assert!(matches!(e, ScenarioError::Toml { .. }), "{e}");
        let e = Scenario::from_toml_str("uav_speed = \"fast\"").unwrap_err();
        assert!(e.to_string().contains("uav_speed"), "{e}");
    }

    #[test]
    fn spawning_in_collision_is_refused() {
        // 3 UAVs on a 2 m circle are 3.46 m apart, within d_v2v = 5 m.
        let e = Scenario::from_toml_str("spawn_radius = 2.0").unwrap_err();
        assert!(e.to_string().contains("spawn_radius"), "{e}");
        // An obstacle spawn point on top of the swarm.
        let e = Scenario::from_toml_str("[obstacles]\nright = [60.0, 110.0]").unwrap_err();
        assert!(e.to_string().contains("obstacles.right"), "{e}");
    }
}
