//! `maca export`: a trained actor as one standalone safetensors file.
//!
//! The file holds only the actor (`l1`, `l2`, `out`: weight `[out, in]` and bias, f32) and,
//! in the safetensors header's metadata, what a reader needs to use it without this tool: the
//! architecture, the observation layout and the full scenario it was trained on. PyTorch loads
//! the tensors as the state dict of three `nn.Linear`s (python/examples/torch_actor.py).

use std::collections::HashMap;
use std::io::Write;

use anyhow::{Context, Result};
use maca_sim::rollout::Policy;
use serde::Serialize;

use crate::args::ExportArgs;

/// Format tag in the metadata; bump `FORMAT_VERSION` when the tensors' meaning changes.
const FORMAT: &str = "maca-actor";
const FORMAT_VERSION: &str = "1";

#[derive(Debug, Serialize)]
struct Exported<'a> {
    out: String,
    source: String,
    scenario: &'a str,
    method: &'a str,
    obs_dim: usize,
    hidden: usize,
    bytes: usize,
}

pub(crate) fn run(args: &ExportArgs) -> Result<()> {
    let (scenario, policy) = maca_learner::driver::load_checkpoint_policy(&args.checkpoint)
        .with_context(|| format!("loading the checkpoint {}", args.checkpoint.display()))?;
    let actor = policy.actor();
    let layout = scenario.layout();
    let metadata = HashMap::from([
        ("format".to_owned(), FORMAT.to_owned()),
        ("format_version".to_owned(), FORMAT_VERSION.to_owned()),
        (
            "architecture".to_owned(),
            "l1: Linear(obs_dim, hidden), ReLU; l2: Linear(hidden, hidden), ReLU; \
             out: Linear(hidden, 1), tanh"
                .to_owned(),
        ),
        ("obs_dim".to_owned(), actor.obs_dim().to_string()),
        ("hidden".to_owned(), actor.hidden().to_string()),
        ("method".to_owned(), policy.name().to_owned()),
        ("scenario_name".to_owned(), scenario.name.clone()),
        ("scenario".to_owned(), serde_json::to_string(&scenario)?),
        ("layout".to_owned(), serde_json::to_string(&layout)?),
        ("source".to_owned(), args.checkpoint.display().to_string()),
    ]);
    let bytes = actor.to_safetensors(metadata)?;
    maca_learner::driver::write_atomically(&args.out, |f| f.write_all(&bytes))?;
    let report = Exported {
        out: args.out.display().to_string(),
        source: args.checkpoint.display().to_string(),
        scenario: &scenario.name,
        method: policy.name(),
        obs_dim: actor.obs_dim(),
        hidden: actor.hidden(),
        bytes: bytes.len(),
    };
    if args.json {
        println!("{}", serde_json::to_string(&report)?);
    } else {
        println!(
            "wrote {} ({} bytes): the {} actor of {} ({} -> {} -> {} -> 1, tanh)",
            report.out,
            report.bytes,
            report.method,
            report.scenario,
            report.obs_dim,
            report.hidden,
            report.hidden
        );
        println!("  load it in PyTorch: python/examples/torch_actor.py");
    }
    Ok(())
}
