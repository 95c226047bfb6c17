//! Checkpoints: every network as safetensors plus JSON metadata, written atomically.
//!
//! Layout under a run's `checkpoint/` directory:
//! ```text
//! checkpoint/
//!   LATEST                     name of the newest complete checkpoint (replaced atomically)
//!   step-0000012000/
//!     model.safetensors        actor, critic, target actor, target critic
//!     meta.json                versions, counters, limiter cursor, seeds, config, checksum
//! ```
//! A checkpoint is written into a hidden temporary directory, synced, then renamed into
//! place; `LATEST` is written the same way afterwards. A crash at any point leaves the previous
//! checkpoint intact and `LATEST` naming a complete one. Loading verifies the model's length and
//! checksum against the metadata, and falls back to the newest valid checkpoint when the one
//! `LATEST` names is damaged. The newest [`KEEP`] checkpoints are kept.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use maca_sim::{ObsLayout, Scenario};
use serde::{Deserialize, Serialize};

use crate::config::TrainConfig;
use crate::core::CoreCounters;
use crate::error::LearnerError;

/// Format version of `meta.json`. 2: the training config gained the TD3 fields (twin critics,
/// critic architecture, ...) whose defaults differ from what format-1 runs trained with, so a
/// format-1 checkpoint cannot be rebuilt faithfully and is refused.
pub const FORMAT: u32 = 2;
/// Checkpoints kept on disk.
pub const KEEP: usize = 3;
const MODEL: &str = "model.safetensors";
const META: &str = "meta.json";
const LATEST: &str = "LATEST";

/// Everything but the weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// [`FORMAT`].
    pub format: u32,
    /// The scenario trained on.
    pub scenario: Scenario,
    /// Its observation layout.
    pub layout: ObsLayout,
    /// The training configuration (seeds included).
    pub config: TrainConfig,
    /// Updates, policy version, transitions, limiter cursor.
    pub counters: CoreCounters,
    /// Environment steps taken by the acting side.
    pub env_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Seed the next environment episode gets (acting side).
    pub next_env_seed: u64,
    /// Training wall time so far, seconds (summed over resumes).
    pub wall_s: f64,
    /// Length of `model.safetensors` in bytes.
    pub model_bytes: u64,
    /// FNV-1a 64 checksum of `model.safetensors`.
    pub model_fnv64: u64,
    /// The validation score of these weights, for `best/` (so that a resumed run replaces its
    /// best policy only with a better one).
    #[serde(default)]
    pub validation: Option<ValidationScore>,
}

/// A validation result stored with a checkpoint.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ValidationScore {
    /// Failure rate on the validation seeds.
    pub failure_rate: f64,
    /// Mean return on the validation seeds.
    pub mean_return: f64,
}

/// Removes what interrupted saves leave under `root` (`.tmp-step-*` folders, `.LATEST.tmp-*`
/// files). Call only while no other process writes there (the run folder is locked).
/// Returns how many were removed.
pub fn remove_stale_tmp(root: &Path) -> usize {
    let mut removed = 0;
    for entry in fs::read_dir(root).into_iter().flatten().flatten() {
        let name = entry.file_name();
        let name = name.to_string_lossy();
        if !(name.starts_with(".tmp-") || name.starts_with(&format!(".{LATEST}.tmp-"))) {
            continue;
        }
        let p = entry.path();
        let gone = if p.is_dir() {
            fs::remove_dir_all(&p)
        } else {
            fs::remove_file(&p)
        };
        match gone {
            Ok(()) => removed += 1,
            Err(e) => tracing::warn!("cannot remove {}: {e}", p.display()),
        }
    }
    removed
}

pub use maca_transport::fnv64;

fn err(path: &Path, reason: impl Into<String>) -> LearnerError {
    LearnerError::Checkpoint {
        path: path.display().to_string(),
        reason: reason.into(),
    }
}

fn write_synced(path: &Path, bytes: &[u8]) -> Result<(), LearnerError> {
    let mut f = fs::File::create(path).map_err(|e| err(path, e.to_string()))?;
    f.write_all(bytes).map_err(|e| err(path, e.to_string()))?;
    f.sync_all().map_err(|e| err(path, e.to_string()))
}

/// Writes a checkpoint of `weights` (from `Trainer::all_bytes`) under `root`; returns its
/// directory. `meta.model_bytes` and `meta.model_fnv64` are filled in here.
pub fn save(root: &Path, meta: &CheckpointMeta, weights: &[u8]) -> Result<PathBuf, LearnerError> {
    fs::create_dir_all(root).map_err(|e| err(root, format!("cannot create: {e}")))?;
    let name = format!("step-{:010}", meta.counters.updates);
    let final_dir = root.join(&name);
    let tmp = root.join(format!(".tmp-{name}-{}", std::process::id()));
    if tmp.exists() {
        fs::remove_dir_all(&tmp).map_err(|e| err(&tmp, e.to_string()))?;
    }
    fs::create_dir_all(&tmp).map_err(|e| err(&tmp, e.to_string()))?;
    let meta = CheckpointMeta {
        model_bytes: weights.len() as u64,
        model_fnv64: fnv64(weights),
        ..meta.clone()
    };
    let json = serde_json::to_vec_pretty(&meta).map_err(|e| err(&tmp, e.to_string()))?;
    write_synced(&tmp.join(MODEL), weights)?;
    write_synced(&tmp.join(META), &json)?;
    if final_dir.exists() {
        fs::remove_dir_all(&final_dir).map_err(|e| err(&final_dir, e.to_string()))?;
    }
    fs::rename(&tmp, &final_dir).map_err(|e| err(&final_dir, e.to_string()))?;
    let latest_tmp = root.join(format!(".{LATEST}.tmp-{}", std::process::id()));
    write_synced(&latest_tmp, name.as_bytes())?;
    fs::rename(&latest_tmp, root.join(LATEST)).map_err(|e| err(root, e.to_string()))?;
    if let Ok(dir) = fs::File::open(root) {
        let _ = dir.sync_all();
    }
    prune(root)?;
    Ok(final_dir)
}

fn step_dirs(root: &Path) -> Vec<PathBuf> {
    let mut dirs: Vec<PathBuf> = fs::read_dir(root)
        .into_iter()
        .flatten()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.is_dir()
                && p.file_name()
                    .and_then(|n| n.to_str())
                    .is_some_and(|n| n.starts_with("step-"))
        })
        .collect();
    dirs.sort();
    dirs
}

fn prune(root: &Path) -> Result<(), LearnerError> {
    let dirs = step_dirs(root);
    if dirs.len() > KEEP {
        for d in &dirs[..dirs.len() - KEEP] {
            fs::remove_dir_all(d).map_err(|e| err(d, e.to_string()))?;
        }
    }
    Ok(())
}

/// Reads and verifies one checkpoint directory (`step-*`).
pub fn load_dir(dir: &Path) -> Result<(CheckpointMeta, Vec<u8>), LearnerError> {
    let meta_path = dir.join(META);
    let text = fs::read(&meta_path).map_err(|e| err(&meta_path, format!("cannot read: {e}")))?;
    let corrupt = |e: String| err(&meta_path, format!("corrupted or truncated metadata: {e}"));
    let mut value: serde_json::Value =
        serde_json::from_slice(&text).map_err(|e| corrupt(e.to_string()))?;
    // Checkpoints written before `[experimental]` have its keys at the top of `config`.
    if let Some(cfg) = value
        .get_mut("config")
        .and_then(serde_json::Value::as_object_mut)
    {
        crate::config::lift_legacy_keys(cfg).map_err(|e| corrupt(e.to_string()))?;
    }
    let meta: CheckpointMeta = serde_json::from_value(value).map_err(|e| corrupt(e.to_string()))?;
    if meta.format != FORMAT {
        return Err(err(
            &meta_path,
            format!(
                "format {} is not supported (expected {FORMAT}){}",
                meta.format,
                if meta.format < FORMAT {
                    "; it was written by an older maca whose networks differ: train anew"
                } else {
                    "; it was written by a newer maca"
                }
            ),
        ));
    }
    meta.scenario
        .validate()
        .map_err(|e| err(&meta_path, e.to_string()))?;
    meta.config
        .validate()
        .map_err(|e| err(&meta_path, e.to_string()))?;
    if meta.layout != meta.scenario.layout() {
        return Err(err(&meta_path, "layout does not match its scenario"));
    }
    let model_path = dir.join(MODEL);
    let weights =
        fs::read(&model_path).map_err(|e| err(&model_path, format!("cannot read: {e}")))?;
    if weights.len() as u64 != meta.model_bytes {
        return Err(err(
            &model_path,
            format!(
                "truncated: {} bytes, the metadata says {}",
                weights.len(),
                meta.model_bytes
            ),
        ));
    }
    if fnv64(&weights) != meta.model_fnv64 {
        return Err(err(&model_path, "corrupted: checksum mismatch"));
    }
    Ok((meta, weights))
}

/// A checkpoint that loaded, and the damaged ones skipped on the way to it.
#[derive(Debug)]
pub struct Loaded {
    /// The metadata.
    pub meta: CheckpointMeta,
    /// `model.safetensors`.
    pub weights: Vec<u8>,
    /// Its directory.
    pub dir: PathBuf,
    /// Newer checkpoints that were damaged, with the reason.
    pub skipped: Vec<String>,
}

/// Finds the newest valid checkpoint for `path`: a run directory (with `checkpoint/`), a
/// `checkpoint/` directory, or one `step-*` directory.
pub fn load_latest(path: &Path) -> Result<Loaded, LearnerError> {
    if path.join(META).is_file() {
        let (meta, weights) = load_dir(path)?;
        return Ok(Loaded {
            meta,
            weights,
            dir: path.to_path_buf(),
            skipped: Vec::new(),
        });
    }
    let root = if path.join("checkpoint").is_dir() {
        path.join("checkpoint")
    } else {
        path.to_path_buf()
    };
    if !root.is_dir() {
        return Err(err(
            path,
            "no such checkpoint directory (give a run directory such as runs/NAME)",
        ));
    }
    let mut candidates: Vec<PathBuf> = step_dirs(&root).into_iter().rev().collect();
    if let Ok(name) = fs::read_to_string(root.join(LATEST)) {
        let named = root.join(name.trim());
        candidates.retain(|c| c != &named);
        candidates.insert(0, named);
    }
    let mut skipped = Vec::new();
    for dir in candidates {
        match load_dir(&dir) {
            Ok((meta, weights)) => {
                return Ok(Loaded {
                    meta,
                    weights,
                    dir,
                    skipped,
                });
            }
            Err(e) => skipped.push(e.to_string()),
        }
    }
    if skipped.is_empty() {
        Err(err(&root, "holds no checkpoint"))
    } else {
        Err(err(
            &root,
            format!("no valid checkpoint: {}", skipped.join("; ")),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::core::LearnerCore;

    fn meta(core: &LearnerCore, sc: &Scenario) -> CheckpointMeta {
        CheckpointMeta {
            format: FORMAT,
            scenario: sc.clone(),
            layout: sc.layout(),
            config: core.config().clone(),
            counters: core.counters(),
            env_steps: 1234,
            episodes: 7,
            next_env_seed: 99,
            wall_s: 1.5,
            model_bytes: 0,
            model_fnv64: 0,
            validation: None,
        }
    }

    fn small() -> TrainConfig {
        TrainConfig {
            actor_hidden: 16,
            critic_hidden: 16,
            ..TrainConfig::default()
        }
    }

    #[test]
    fn round_trip_restores_identical_weights_and_counters() {
        let dir = tempfile::tempdir().unwrap();
        let sc = Scenario::named("3u1o").unwrap();
        let core = LearnerCore::new(small(), 3, 38).unwrap();
        let w = core.trainer().all_bytes().unwrap();
        let m = meta(&core, &sc);
        save(dir.path(), &m, &w).unwrap();
        let l = load_latest(dir.path()).unwrap();
        assert_eq!(l.weights, w);
        assert_eq!(
            (l.meta.env_steps, l.meta.episodes, l.meta.next_env_seed),
            (1234, 7, 99)
        );
        assert_eq!(l.meta.counters, m.counters);
        let mut other = LearnerCore::new(TrainConfig { seed: 5, ..small() }, 3, 38).unwrap();
        other.restore(&l.weights, l.meta.counters).unwrap();
        assert_eq!(other.trainer().all_bytes().unwrap(), w);
        assert_eq!(other.counters().updates, m.counters.updates);
    }

    #[test]
    fn damaged_checkpoints_are_detected_and_skipped() {
        let dir = tempfile::tempdir().unwrap();
        let sc = Scenario::named("3u1o").unwrap();
        let core = LearnerCore::new(small(), 3, 38).unwrap();
        let w = core.trainer().all_bytes().unwrap();
        let mut m = meta(&core, &sc);
        let first = save(dir.path(), &m, &w).unwrap();
        m.counters.updates = 10;
        let second = save(dir.path(), &m, &w).unwrap();
        // Truncate the newest model: loading falls back to the older one and says why.
        let model = second.join(MODEL);
        let bytes = fs::read(&model).unwrap();
        fs::write(&model, &bytes[..bytes.len() / 2]).unwrap();
        let l = load_latest(dir.path()).unwrap();
        assert_eq!(l.dir, first);
        assert!(l.skipped[0].contains("truncated"), "{:?}", l.skipped);
        // Flip a byte in the older one too: nothing valid is left.
        let model = first.join(MODEL);
        let mut bytes = fs::read(&model).unwrap();
        bytes[100] ^= 0xff;
        fs::write(&model, &bytes).unwrap();
        let e = load_latest(dir.path()).unwrap_err().to_string();
        assert!(e.contains("checksum") && e.contains("truncated"), "{e}");
        // Garbage metadata.
        fs::write(second.join(META), b"{not json").unwrap();
        assert!(
            load_dir(&second)
                .unwrap_err()
                .to_string()
                .contains("corrupted")
        );
    }

    #[test]
    fn only_the_newest_are_kept() {
        let dir = tempfile::tempdir().unwrap();
        let sc = Scenario::named("2u1o").unwrap();
        let core = LearnerCore::new(small(), 2, 38).unwrap();
        let w = core.trainer().all_bytes().unwrap();
        let mut m = meta(&core, &sc);
        for u in 0..5 {
            m.counters.updates = u;
            save(dir.path(), &m, &w).unwrap();
        }
        assert_eq!(step_dirs(dir.path()).len(), KEEP);
        assert_eq!(load_latest(dir.path()).unwrap().meta.counters.updates, 4);
    }
}
