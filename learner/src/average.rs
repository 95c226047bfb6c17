//! `actor_average`: the policy a run deploys as an exponential moving average of the training
//! actor's weights (docs/training.md "Averaging the actor").
//!
//! At 4U2O the validated failure rate of the training actor moves by 8-10 points from one
//! evaluation to the next, while the weights move little: a handful of the 100 episodes are
//! decided by tenths of a metre. An average over the last few thousand updates is a policy of
//! the same quality without the latest updates' jitter (weight averaging, as in stochastic
//! weight averaging; Nikishin et al. 2018 for reinforcement learning). The workers keep acting
//! with the training actor, so exploration and the critic's data are unchanged.

use maca_policy::PlainActor;

use crate::error::LearnerError;

/// The average takes in the training actor every this many updates.
pub const AVERAGE_EVERY: u64 = 8;

/// Prefix of the averaged actor's tensors in a checkpoint.
pub const AVERAGE_PREFIX: &str = "actor_avg.";

/// An exponential moving average of actor weights over about `horizon` updates.
#[derive(Debug, Clone)]
pub struct ActorAverage {
    horizon: u64,
    blends: u64,
    actor: Option<PlainActor>,
}

impl ActorAverage {
    /// An empty average over about `horizon` updates (`horizon >= AVERAGE_EVERY`).
    pub fn new(horizon: u64) -> Self {
        Self {
            horizon: horizon.max(AVERAGE_EVERY),
            blends: 0,
            actor: None,
        }
    }

    /// The weight of the next blend: `1 / k` for the k-th (a plain mean of what it has seen)
    /// until that falls below `AVERAGE_EVERY / horizon`, then that constant (an exponential
    /// average whose weights fall by 1/e over `horizon` updates).
    pub fn next_weight(&self) -> f32 {
        let mean = 1.0 / (self.blends + 1) as f64;
        mean.max(AVERAGE_EVERY as f64 / self.horizon as f64) as f32
    }

    /// Takes in the training actor's current weights.
    pub fn absorb(&mut self, current: &PlainActor) -> Result<(), LearnerError> {
        let w = self.next_weight();
        match &mut self.actor {
            Some(avg) => avg.blend_towards(current, w)?,
            None => self.actor = Some(current.clone()),
        }
        self.blends += 1;
        Ok(())
    }

    /// The averaged weights (none before the first blend).
    pub fn actor(&self) -> Option<&PlainActor> {
        self.actor.as_ref()
    }

    /// Starts from `actor` as a settled average (a resumed run): the next blends use the
    /// constant weight.
    pub fn restore(&mut self, actor: PlainActor) {
        self.blends = self.horizon / AVERAGE_EVERY;
        self.actor = Some(actor);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use maca_policy::{NetConfig, weights};

    /// A 1-input, width-1 actor whose every weight is `x`.
    fn constant(x: f32) -> PlainActor {
        let net = NetConfig {
            actor_hidden: 1,
            ..NetConfig::paper(1, 1)
        };
        let v = [x];
        let t = |n: &str| {
            (
                n.to_owned(),
                maca_policy::fused::io::StateTensor::f32(&v, vec![1]),
            )
        };
        let bytes = maca_policy::fused::io::serialize(
            maca_policy::nets::ACTOR_TENSORS
                .iter()
                .map(|&n| t(n))
                .collect(),
        );
        weights::plain_actor_from_bytes(&net, &bytes.unwrap()).unwrap()
    }

    #[test]
    fn a_mean_first_then_an_exponential_average() {
        // horizon 32 = 4 blends: weights 1, 1/2, 1/3, 1/4, then 1/4 for ever.
        let mut avg = ActorAverage::new(32);
        for x in [4.0, 8.0, 0.0] {
            avg.absorb(&constant(x)).unwrap();
        }
        // The mean of 4, 8, 0.
        assert_eq!(avg.actor().unwrap(), &constant(4.0));
        avg.absorb(&constant(8.0)).unwrap(); // 4 + (8 - 4) / 4 = 5 (= the mean of four)
        assert_eq!(avg.actor().unwrap(), &constant(5.0));
        assert_eq!(avg.next_weight(), 0.25);
        avg.absorb(&constant(1.0)).unwrap(); // 5 + (1 - 5) / 4 = 4
        assert_eq!(avg.actor().unwrap(), &constant(4.0));
    }

    #[test]
    fn the_horizon_is_0_or_16_and_more() {
        for h in [1, 8, 15, 100_000_001] {
            let c = crate::TrainConfig {
                actor_average: h,
                ..crate::TrainConfig::default()
            };
            let e = c.validate().unwrap_err().to_string();
            assert!(e.contains("actor_average") && e.contains("16..="), "{e}");
        }
        for h in [0, 16, 10_000] {
            let c = crate::TrainConfig {
                actor_average: h,
                ..crate::TrainConfig::default()
            };
            assert!(c.validate().is_ok(), "{h}");
        }
    }

    #[test]
    fn a_restored_average_blends_at_the_constant_weight() {
        let mut avg = ActorAverage::new(64);
        assert!(avg.actor().is_none());
        assert_eq!(avg.next_weight(), 1.0);
        avg.restore(constant(2.0));
        assert_eq!(avg.next_weight(), 0.125);
        avg.absorb(&constant(10.0)).unwrap(); // 2 + 8 / 8
        assert_eq!(avg.actor().unwrap(), &constant(3.0));
        // An actor of another size is refused and changes nothing.
        assert!(avg.absorb(&wide_actor()).is_err());
        assert_eq!(avg.actor().unwrap(), &constant(3.0));
    }

    fn wide_actor() -> PlainActor {
        let net = NetConfig {
            actor_hidden: 2,
            ..NetConfig::paper(1, 1)
        };
        let a = maca_policy::nets::new_actor(&net, &candle_core::Device::Cpu, 1).unwrap();
        let bytes = weights::to_bytes(&[("", &a.vars)]).unwrap();
        weights::plain_actor_from_bytes(&net, &bytes).unwrap()
    }
}
