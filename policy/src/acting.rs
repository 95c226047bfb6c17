//! What the acting side (a rollout worker, or the acting thread of `maca train`) needs of a
//! run's training configuration: the exploration schedule, the actor's update rule (it decides
//! the noise) and the network sizes. The learner's `TrainConfig` holds these fields under the
//! same names, so a worker reads them from the registration's config JSON without knowing the
//! rest of it (the learner's tests check that both readings agree).

use maca_sim::Scenario;
use serde::{Deserialize, Serialize};

use crate::nets::{CriticArch, NetConfig};

/// How the actor is updated from the critic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActorUpdate {
    /// Score function (paper Eq. 3): fresh Gaussian joint actions from the current policy,
    /// `-mean(sum_i log pi(a_i|o_i) * stopgrad(A_i))`.
    Pg,
    /// Deterministic gradient through the critic (the authors' code): maximise
    /// `sum_i A_i` evaluated at `a = mu(o)`.
    Dpg,
}

impl ActorUpdate {
    /// Both names, as configs and flags write them.
    pub const NAMES: [&'static str; 2] = ["pg", "dpg"];

    /// The name in configs, flags and reports.
    pub fn name(self) -> &'static str {
        match self {
            ActorUpdate::Pg => "pg",
            ActorUpdate::Dpg => "dpg",
        }
    }
}

impl std::fmt::Display for ActorUpdate {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for ActorUpdate {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "pg" => Ok(ActorUpdate::Pg),
            "dpg" => Ok(ActorUpdate::Dpg),
            _ => Err(format!("unknown actor update '{s}': pg or dpg")),
        }
    }
}

/// How the acting side explores.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExploreKind {
    /// TD3: uniform random actions for `warmup_steps`, then Gaussian noise of `sigma` on every
    /// action (`dpg`).
    #[default]
    Gaussian,
    /// The paper's: with probability epsilon (linear from `eps_start` to `eps_end` over
    /// `eps_steps`) add Gaussian noise of `sigma` (`dpg`).
    Epsilon,
}

/// Exploration of the acting side.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExploreConfig {
    /// Gaussian after a uniform warm-up (TD3), or epsilon-noise (the paper's).
    pub kind: ExploreKind,
    /// Environment (swarm) steps of uniform random actions at the start of a run (both
    /// kinds, and `pg`).
    pub warmup_steps: u64,
    /// Probability of adding noise at the start (`dpg`, `epsilon`).
    pub eps_start: f64,
    /// Probability after the schedule (`dpg`).
    pub eps_end: f64,
    /// Environment steps of the linear schedule.
    pub eps_steps: u64,
    /// Standard deviation of the added noise (`dpg`).
    pub sigma: f64,
    /// Step-to-step correlation rho of each UAV's noise, in [0, 1): 0 draws fresh noise
    /// every step (TD3's); rho > 0 is an AR(1) (discretised Ornstein-Uhlenbeck) process
    /// `n <- rho n + sqrt(1 - rho^2) sigma eps` with the same stationary sigma, whose pushes
    /// last about 1 / (1 - rho) steps (a sustained turn instead of a jitter).
    pub correlation: f64,
}

impl Default for ExploreConfig {
    fn default() -> Self {
        Self {
            kind: ExploreKind::Gaussian,
            warmup_steps: 10_000,
            eps_start: 1.0,
            eps_end: 0.1,
            eps_steps: 50_000,
            sigma: 0.1,
            correlation: 0.0,
        }
    }
}

impl ExploreConfig {
    /// Noise probability after `env_steps` environment steps (1 for `gaussian`).
    pub fn epsilon(&self, env_steps: u64) -> f64 {
        if self.kind == ExploreKind::Gaussian {
            return 1.0;
        }
        let f = (env_steps as f64 / self.eps_steps.max(1) as f64).min(1.0);
        self.eps_start + (self.eps_end - self.eps_start) * f
    }

    /// The next value of a UAV's noise `n` given a standard normal draw `e`: the AR(1) step
    /// `correlation * n + sqrt(1 - correlation^2) * sigma * e`, whose stationary standard
    /// deviation is `sigma` (with `correlation = 0`, simply `sigma * e`).
    pub fn next_noise(&self, n: f64, e: f64) -> f64 {
        let rho = self.correlation;
        rho * n + (1.0 - rho * rho).sqrt() * self.sigma * e
    }
}

/// The acting side's part of a training configuration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ActingConfig {
    /// The run's master seed (the exploration noise of each worker derives from it).
    pub seed: u64,
    /// Actor update rule: `pg` acts with Gaussian noise of `pg_sigma`, `dpg` explores by
    /// `explore`.
    pub actor_update: ActorUpdate,
    /// Exploration of `dpg`.
    pub explore: ExploreConfig,
    /// Standard deviation of the Gaussian policy (`pg`).
    pub pg_sigma: f64,
    /// Filter the behaviour policy's actions with EAS.
    pub eas_in_training: bool,
    /// Width of the actor's hidden layers.
    pub actor_hidden: usize,
    /// Width of the critic's hidden layers.
    pub critic_hidden: usize,
    /// Critic architecture.
    pub critic_arch: CriticArch,
}

impl ActingConfig {
    /// The networks of a run with this configuration on `scenario`.
    pub fn net_config(&self, scenario: &Scenario) -> NetConfig {
        NetConfig {
            actor_hidden: self.actor_hidden,
            critic_hidden: self.critic_hidden,
            critic_arch: self.critic_arch,
            ..NetConfig::paper(scenario.layout().dim, scenario.n_uavs)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn correlated_noise_keeps_sigma_and_lasts() {
        let white = ExploreConfig::default();
        assert_eq!(
            white.next_noise(0.7, 2.0),
            0.2,
            "rho 0: sigma * e, the past forgotten"
        );
        let cfg = ExploreConfig {
            correlation: 0.9,
            sigma: 0.2,
            ..ExploreConfig::default()
        };
        // By hand: 0.9 * 0.1 + sqrt(0.19) * 0.2 * 1.0.
        assert!((cfg.next_noise(0.1, 1.0) - (0.09 + 0.19f64.sqrt() * 0.2)).abs() < 1e-12);
        // Empirically: stationary std sigma, lag-1 autocorrelation rho.
        let mut state = 0x2545_f491_4f6c_dd1du64;
        let mut normal = move || {
            // Box-Muller on a xorshift stream (deterministic).
            let mut u = || {
                state ^= state << 13;
                state ^= state >> 7;
                state ^= state << 17;
                (state >> 11) as f64 / (1u64 << 53) as f64
            };
            let (a, b) = (u().max(1e-300), u());
            (-2.0 * a.ln()).sqrt() * (std::f64::consts::TAU * b).cos()
        };
        let (mut n, mut xs) = (0.0, Vec::new());
        for k in 0..200_000 {
            n = cfg.next_noise(n, normal());
            if k >= 1000 {
                xs.push(n);
            }
        }
        let var = xs.iter().map(|x| x * x).sum::<f64>() / xs.len() as f64;
        let lag1 = xs.windows(2).map(|w| w[0] * w[1]).sum::<f64>() / (xs.len() - 1) as f64;
        assert!((var.sqrt() - 0.2).abs() < 0.01, "std {}", var.sqrt());
        assert!(
            (lag1 / var - 0.9).abs() < 0.01,
            "autocorrelation {}",
            lag1 / var
        );
    }
}
