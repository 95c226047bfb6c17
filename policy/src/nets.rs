//! The networks of docs/model.md, Networks in candle: the shared actor and the centralized critic.
//!
//! Actor: `o_i -> 256 -> 256 (ReLU) -> tanh`, one set of weights for every UAV.
//! Critic `Q(s, a)`: agent slots `j = 1..n_max`, each observation slot `[p_j, o_j]` and action
//! slot `[q_j, a_j]`; observation branch `Dense(32, ReLU)`, action branch `Dense(32, ReLU)`,
//! concatenated, then `256 -> 256 (ReLU) -> 1`. Presence flags let a counterfactual remove an
//! agent (MACA's null agent: `p_i = q_i = 0`, `o_i = 0`, `a_i = 0`) or only its action
//! (Shapley's default action: `q_i = 0`, `a_i = 0`), and pad smaller swarms to `n_max` slots.
//!
//! Two critic architectures share that input encoding ([`CriticArch`]): `paper` (the two
//! 32-unit branches above) and `mlp`, the textbook MADDPG/MATD3 critic: the whole encoded input
//! (every slot's flags, observation and action) straight into the first 256-unit layer, then
//! `256 -> 1`. On 3U1O the paper's observation branch squeezes 3 x 39 inputs through 32 ReLUs;
//! BENCHMARKS.md ("Training quality") measures both.

use candle_core::{D, DType, Device, Module, Result, Tensor};
use candle_nn::{Init, Linear, VarBuilder, VarMap};
use serde::{Deserialize, Serialize};

/// The critic's first layer (see the module documentation).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CriticArch {
    /// Observation branch `Dense(32)` and action branch `Dense(32)`, concatenated, then
    /// `256 -> 256 -> 1` (docs/model.md, Networks, the paper's).
    Paper,
    /// The encoded joint observation and action into `Dense(hidden)`, then `hidden -> 1`
    /// (textbook MADDPG/MATD3).
    #[default]
    Mlp,
}

impl CriticArch {
    /// The name in configs and reports.
    pub fn name(self) -> &'static str {
        match self {
            CriticArch::Paper => "paper",
            CriticArch::Mlp => "mlp",
        }
    }
}

/// Sizes of the networks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetConfig {
    /// Observation dimension of one UAV.
    pub obs_dim: usize,
    /// Agent slots of the critic (the scenario's N unless the critic is shared across sizes).
    pub n_max: usize,
    /// Width of the actor's two hidden layers.
    pub actor_hidden: usize,
    /// Width of each critic input branch.
    pub critic_branch: usize,
    /// Width of the critic's two hidden layers.
    pub critic_hidden: usize,
    /// The critic's first layer.
    #[serde(default)]
    pub critic_arch: CriticArch,
}

impl NetConfig {
    /// The paper's sizes for `obs_dim` and `n_max`.
    pub fn paper(obs_dim: usize, n_max: usize) -> Self {
        Self {
            obs_dim,
            n_max,
            actor_hidden: 256,
            critic_branch: 32,
            critic_hidden: 256,
            critic_arch: CriticArch::Paper,
        }
    }
}

fn linear(
    in_dim: usize,
    out_dim: usize,
    vb: VarBuilder,
    small_init: Option<f64>,
) -> Result<Linear> {
    match small_init {
        None => candle_nn::linear(in_dim, out_dim, vb),
        Some(lim) => {
            let init = Init::Uniform { lo: -lim, up: lim };
            let w = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
            let b = vb.get_with_hints(out_dim, "bias", init)?;
            Ok(Linear::new(w, Some(b)))
        }
    }
}

/// The shared actor: observation to mean action in [-1, 1].
#[derive(Debug, Clone)]
pub struct Actor {
    l1: Linear,
    l2: Linear,
    out: Linear,
}

/// Names of the actor's tensors in safetensors, in layer order.
pub const ACTOR_TENSORS: [&str; 6] = [
    "l1.weight",
    "l1.bias",
    "l2.weight",
    "l2.bias",
    "out.weight",
    "out.bias",
];

impl Actor {
    /// Builds (or loads, depending on `vb`) the actor. The output layer starts small
    /// (U(+-3e-3)) so the first policy flies nearly straight.
    pub fn new(cfg: &NetConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            l1: linear(cfg.obs_dim, cfg.actor_hidden, vb.pp("l1"), None)?,
            l2: linear(cfg.actor_hidden, cfg.actor_hidden, vb.pp("l2"), None)?,
            out: linear(cfg.actor_hidden, 1, vb.pp("out"), Some(3e-3))?,
        })
    }

    /// Mean actions for observations `[rows, obs_dim]`, shape `[rows]`.
    pub fn forward(&self, obs: &Tensor) -> Result<Tensor> {
        let h = self.l1.forward(obs)?.relu()?;
        let h = self.l2.forward(&h)?.relu()?;
        self.out.forward(&h)?.tanh()?.squeeze(D::Minus1)
    }
}

/// The critic's input layer(s).
#[derive(Debug, Clone)]
enum CriticInput {
    /// The paper's two branches.
    Branches { obs: Linear, act: Linear },
    /// The whole encoded input goes straight into `h1`.
    Dense,
}

/// The centralized critic.
#[derive(Debug, Clone)]
pub struct Critic {
    input: CriticInput,
    h1: Linear,
    h2: Linear,
    out: Linear,
    n_max: usize,
    obs_dim: usize,
}

impl Critic {
    /// Builds (or loads) the critic.
    pub fn new(cfg: &NetConfig, vb: VarBuilder) -> Result<Self> {
        let obs_in = cfg.n_max * (cfg.obs_dim + 1);
        let act_in = cfg.n_max * 2;
        let (input, h1) = match cfg.critic_arch {
            CriticArch::Paper => (
                CriticInput::Branches {
                    obs: linear(obs_in, cfg.critic_branch, vb.pp("obs"), None)?,
                    act: linear(act_in, cfg.critic_branch, vb.pp("act"), None)?,
                },
                linear(2 * cfg.critic_branch, cfg.critic_hidden, vb.pp("h1"), None)?,
            ),
            // Input -> hidden (named h1) -> hidden (h2) -> 1: two hidden layers, as the
            // paper's trunk, without the 64-unit bottleneck in front of them.
            CriticArch::Mlp => (
                CriticInput::Dense,
                linear(obs_in + act_in, cfg.critic_hidden, vb.pp("h1"), None)?,
            ),
        };
        Ok(Self {
            input,
            h1,
            h2: linear(cfg.critic_hidden, cfg.critic_hidden, vb.pp("h2"), None)?,
            out: linear(cfg.critic_hidden, 1, vb.pp("out"), Some(3e-3))?,
            n_max: cfg.n_max,
            obs_dim: cfg.obs_dim,
        })
    }

    /// A copy whose weights are detached from the autograd graph: gradients flow through it to
    /// its inputs (the actions) but no weight gradients are computed, which the actor update
    /// does not need (about a third of its backward pass).
    pub fn detached(&self) -> Self {
        let d = |l: &Linear| Linear::new(l.weight().detach(), l.bias().map(Tensor::detach));
        Self {
            input: match &self.input {
                CriticInput::Branches { obs, act } => CriticInput::Branches {
                    obs: d(obs),
                    act: d(act),
                },
                CriticInput::Dense => CriticInput::Dense,
            },
            h1: d(&self.h1),
            h2: d(&self.h2),
            out: d(&self.out),
            n_max: self.n_max,
            obs_dim: self.obs_dim,
        }
    }

    /// `Q` for joint observations `obs [rows, n, D]` with presence flags `p [rows, n]`, joint
    /// actions `a [rows, n]` with flags `q [rows, n]`; `n <= n_max` (missing slots are padded
    /// as absent). Returns `[rows]`.
    pub fn q(&self, obs: &Tensor, p: &Tensor, a: &Tensor, q: &Tensor) -> Result<Tensor> {
        let (rows, n, d) = obs.dims3()?;
        if d != self.obs_dim || n > self.n_max {
            return Err(candle_core::Error::Msg(format!(
                "critic input has {n} agents of dimension {d}, the critic takes at most {} of \
                 dimension {}",
                self.n_max, self.obs_dim
            )));
        }
        let p3 = p.unsqueeze(2)?;
        let mut obs_in = Tensor::cat(&[&p3, &obs.broadcast_mul(&p3)?], 2)?;
        let mut act_in = Tensor::stack(&[q, &(a * q)?], 2)?;
        if n < self.n_max {
            obs_in = obs_in.pad_with_zeros(1, 0, self.n_max - n)?;
            act_in = act_in.pad_with_zeros(1, 0, self.n_max - n)?;
        }
        let obs_in = obs_in.reshape((rows, self.n_max * (d + 1)))?;
        let act_in = act_in.reshape((rows, self.n_max * 2))?;
        let h = match &self.input {
            CriticInput::Branches { obs, act } => {
                let zo = obs.forward(&obs_in)?.relu()?;
                let za = act.forward(&act_in)?.relu()?;
                self.h1.forward(&Tensor::cat(&[&zo, &za], 1)?)?.relu()?
            }
            CriticInput::Dense => self
                .h1
                .forward(&Tensor::cat(&[&obs_in, &act_in], 1)?)?
                .relu()?,
        };
        let h = self.h2.forward(&h)?.relu()?;
        self.out.forward(&h)?.squeeze(D::Minus1)
    }
}

/// A network with its variables: the `VarMap` owns the weights that optimisers update and that
/// are saved and loaded.
pub struct Owned<N> {
    /// The network.
    pub net: N,
    /// Its variables.
    pub vars: VarMap,
}

impl<N: std::fmt::Debug> std::fmt::Debug for Owned<N> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Owned")
            .field("net", &self.net)
            .finish_non_exhaustive()
    }
}

/// Builds a fresh actor on `device`, initialised from `seed` (see [`init_seeded`]).
pub fn new_actor(cfg: &NetConfig, device: &Device, seed: u64) -> Result<Owned<Actor>> {
    let vars = VarMap::new();
    let net = Actor::new(cfg, VarBuilder::from_varmap(&vars, DType::F32, device))?;
    init_seeded(&vars, seed)?;
    Ok(Owned { net, vars })
}

/// Builds a fresh critic on `device`, initialised from `seed`.
pub fn new_critic(cfg: &NetConfig, device: &Device, seed: u64) -> Result<Owned<Critic>> {
    let vars = VarMap::new();
    let net = Critic::new(cfg, VarBuilder::from_varmap(&vars, DType::F32, device))?;
    init_seeded(&vars, seed)?;
    Ok(Owned { net, vars })
}

/// Re-initialises every variable from `seed`, so a training run is reproducible (candle's CPU
/// random generator cannot be seeded). PyTorch's `Linear` default: weights and biases uniform
/// in +-1/sqrt(fan_in); output layers (`out.*`) uniform in +-3e-3 so the first actions and
/// values are near zero.
pub fn init_seeded(vars: &VarMap, seed: u64) -> Result<()> {
    use rand::{Rng, SeedableRng};
    let data = vars
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let fan_in = |name: &str| -> usize {
        let w = name.replace(".bias", ".weight");
        data.get(&w)
            .and_then(|v| v.dims().get(1).copied())
            .unwrap_or(1)
    };
    for (k, name) in names.iter().enumerate() {
        let var = &data[*name];
        let bound = if name.starts_with("out.") {
            3e-3
        } else {
            1.0 / (fan_in(name) as f64).sqrt()
        };
        let mut rng =
            maca_sim::rng::SeedRng::seed_from_u64(maca_sim::rng::derive_seed(&[seed, k as u64]));
        let n = var.elem_count();
        let values: Vec<f32> = (0..n)
            .map(|_| rng.random_range(-bound..=bound) as f32)
            .collect();
        var.set(&Tensor::from_vec(values, var.shape(), var.device())?)?;
    }
    Ok(())
}

/// Copies every variable of `src` into `dst` (same names): a hard target update.
pub fn copy_vars(dst: &VarMap, src: &VarMap) -> Result<()> {
    let src = src
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
    let dst = dst
        .data()
        .lock()
        .map_err(|_| candle_core::Error::Msg("poisoned".into()))?;
    for (name, var) in dst.iter() {
        let s = src
            .get(name)
            .ok_or_else(|| candle_core::Error::Msg(format!("missing variable {name}")))?;
        var.set(s.as_tensor())?;
    }
    Ok(())
}
