//! `maca export`: a trained actor as one standalone safetensors file, or an ONNX model.
//!
//! The file holds only the actor (`l1`, `l2`, `out`: weight `[out, in]` and bias, f32) and,
//! in the safetensors header's metadata, what a reader needs to use it without this tool: the
//! architecture, the observation layout and the full scenario it was trained on. PyTorch loads
//! the tensors as the state dict of three `nn.Linear`s (python/examples/torch_actor.py).
//! `--format onnx` writes the same weights as an ONNX graph (the `onnx` module) with the same
//! metadata as the model's `metadata_props`.

mod onnx;

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Args, ValueEnum};
use maca_sim::rollout::Policy;
use prost::Message;
use serde::Serialize;

/// `maca export`'s flags.
#[derive(Debug, Args)]
pub(crate) struct ExportArgs {
    /// Checkpoint to export: a run directory (runs/NAME, its latest checkpoint), its best/ or
    /// checkpoint/, or one step-*.
    #[arg(long)]
    pub(crate) checkpoint: PathBuf,
    /// The file to write (replaced atomically when it exists).
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// What to write.
    #[arg(long, value_enum, default_value_t = ExportFormat::Safetensors)]
    pub(crate) format: ExportFormat,
    /// Print what was written as JSON on stdout.
    #[arg(long)]
    pub(crate) json: bool,
}

/// The file `maca export` writes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum ExportFormat {
    /// The actor's tensors and metadata (safetensors), for PyTorch or numpy.
    Safetensors,
    /// An ONNX model (IR 8, opset 13: Gemm, Relu, Tanh; obs [batch, obs_dim] -> action
    /// [batch, 1]), the same metadata as model properties.
    Onnx,
}

/// Format tag in the metadata; bump `FORMAT_VERSION` when the tensors' meaning changes.
const FORMAT: &str = "maca-actor";
const FORMAT_VERSION: &str = "1";

#[derive(Debug, Serialize)]
struct Exported<'a> {
    out: String,
    source: String,
    format: &'static str,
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
    let (bytes, format) = match args.format {
        ExportFormat::Safetensors => (actor.to_safetensors(metadata)?, "safetensors"),
        ExportFormat::Onnx => {
            let sorted: BTreeMap<String, String> = metadata.into_iter().collect();
            (onnx::actor_model(actor, &sorted).encode_to_vec(), "onnx")
        }
    };
    maca_learner::driver::write_atomically(&args.out, |f| f.write_all(&bytes))?;
    let report = Exported {
        out: args.out.display().to_string(),
        source: args.checkpoint.display().to_string(),
        format,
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
            "wrote {} ({} bytes, {}): the {} actor of {} ({} -> {} -> {} -> 1, tanh)",
            report.out,
            report.bytes,
            report.format,
            report.method,
            report.scenario,
            report.obs_dim,
            report.hidden,
            report.hidden
        );
        match args.format {
            ExportFormat::Safetensors => {
                println!("  load it in PyTorch: python/examples/torch_actor.py");
            }
            ExportFormat::Onnx => println!(
                "  run it with onnxruntime: InferenceSession(path).run(None, {{\"obs\": obs}}) \
                 (obs float32 [batch, {}])",
                report.obs_dim
            ),
        }
    }
    Ok(())
}
