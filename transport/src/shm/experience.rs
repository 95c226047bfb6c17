//! Experience: workers' [`ExperienceSender`]s to the learner's [`ExperienceReceiver`].

use super::*;

/// The learner's end of the experience service: receives the payloads of all workers.
///
/// Lives on the thread that opened it (not `Send`).
pub struct ExperienceReceiver {
    sub: Subscription,
    /// Most samples one `receive` hands out (what could be queued when it starts).
    max_batch: usize,
}

impl fmt::Debug for ExperienceReceiver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExperienceReceiver")
            .field("service", &self.sub.ends.name)
            .finish_non_exhaustive()
    }
}

impl ExperienceReceiver {
    /// Opens (or creates) the experience service of a run for up to `max_workers` workers and
    /// subscribes to it. Only one receiver can be subscribed at a time: a second live learner
    /// with the same run id gets [`ShmError::Full`]; a dead one is cleaned up first.
    pub fn open(names: &ShmNames, max_workers: usize) -> Result<Self, ShmError> {
        let settings = PubSubSettings::experience(max_workers);
        let sub = Subscription::open(
            &names.experience,
            "maca-experience-rx",
            settings,
            EventSettings::experience(max_workers),
            EXPERIENCE_BUFFER,
            ANOTHER_LEARNER,
        )?;
        Ok(Self {
            sub,
            max_batch: EXPERIENCE_BUFFER * settings.max_publishers,
        })
    }

    /// Waits up to `timeout` for at least one sample, then hands every available payload to `f`;
    /// returns how many.
    ///
    /// Returns `Ok(0)` when nothing came within `timeout`. Hands out at most as many payloads as
    /// can be queued at once (16 per worker), so a steady inflow cannot keep it from returning.
    pub fn receive(
        &mut self,
        timeout: std::time::Duration,
        mut f: impl FnMut(&[u8]),
    ) -> Result<usize, ShmError> {
        let max_batch = self.max_batch;
        let n = self.sub.wait_for(timeout, |sub| {
            let mut n = 0;
            while n < max_batch {
                match sub.next()? {
                    Some(sample) => {
                        f(sample.payload());
                        n += 1;
                    }
                    None => break,
                }
            }
            Ok((n > 0).then_some(n))
        })?;
        Ok(n.unwrap_or(0))
    }
}

/// A worker's end of the experience service: sends payloads to the learner.
///
/// Lives on the thread that opened it (not `Send`).
pub struct ExperienceSender {
    publ: Publication,
    /// Deadline of the current send in nanoseconds, read by the backpressure handler.
    wait_limit: Arc<AtomicU64>,
}

impl fmt::Debug for ExperienceSender {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ExperienceSender")
            .field("service", &self.publ.ends.name)
            .finish_non_exhaustive()
    }
}

impl ExperienceSender {
    /// Opens (or creates) the experience service of a run for up to `max_workers` workers and
    /// creates this worker's publisher.
    pub fn open(names: &ShmNames, max_workers: usize) -> Result<Self, ShmError> {
        let wait_limit = Arc::new(AtomicU64::new(0));
        let publ = Publication::open(
            &names.experience,
            "maca-experience-tx",
            PubSubSettings::experience(max_workers),
            EventSettings::experience(max_workers),
            EXPERIENCE_INITIAL_MAX_SLICE_LEN,
            Some(Arc::clone(&wait_limit)),
            TOO_MANY_WORKERS,
        )?;
        Ok(Self { publ, wait_limit })
    }

    /// Sends one payload. Ok(true): delivered to the learner; Ok(false): no learner subscribed
    /// right now (payload not delivered — caller decides); Err(ShmError::Timeout..) if the
    /// learner's buffer stayed full for `timeout`.
    ///
    /// "Delivered" means queued in the learner's buffer (16 payloads per worker). Nothing is
    /// dropped silently: while that buffer is full this waits (up to `timeout`), and after a
    /// timeout the payload is reported as not delivered. A timeout also triggers
    /// [`cleanup_dead_nodes`], so that a dead learner stops blocking: later sends then return
    /// `Ok(false)` at once, until a new learner subscribes.
    ///
    /// `Ok(false)` also comes when the learner went away while this send was waiting. A learner
    /// attaches to a new worker in its first [`receive`](ExperienceReceiver::receive) after the
    /// worker opened; until then a full buffer is waited on the same way.
    pub fn send(&mut self, payload: &[u8], timeout: std::time::Duration) -> Result<bool, ShmError> {
        let deadline = Deadline::after(timeout);
        let mut pause = RETRY_PAUSE_MIN;
        loop {
            let left = deadline.left();
            let limit = u64::try_from(left.as_nanos()).unwrap_or(u64::MAX);
            self.wait_limit.store(limit, Ordering::Relaxed);
            let sample = self
                .publ
                .publisher
                .loan_slice_uninit(payload.len())
                .map_err(|e| loan_error(&self.publ.ends.name, payload.len(), e))?;
            match sample.write_from_slice(payload).send() {
                Ok(0) => {
                    if self.publ.subscribers() == 0 {
                        return Ok(false);
                    }
                    // A learner is subscribed but has not attached its end of this connection
                    // yet, and the buffer is full: iceoryx2 refuses to wait for such a reader,
                    // so wait here (waking the learner) as for a full buffer, then send again.
                    self.publ.notify();
                    if left.is_zero() {
                        return Err(self.timed_out(timeout));
                    }
                    std::thread::sleep(pause.min(left));
                    pause = (pause * 2).min(RETRY_PAUSE_MAX);
                }
                Ok(_) => {
                    self.publ.notify();
                    return Ok(true);
                }
                Err(SendError::UnableToDeliver) => return Err(self.timed_out(timeout)),
                Err(e) => return Err(self.publ.send_error(e)),
            }
        }
    }

    /// The payload was not delivered within `timeout`: clean up a dead learner, if that is why.
    fn timed_out(&self, timeout: Duration) -> ShmError {
        cleanup_best_effort();
        ShmError::Timeout {
            service: self.publ.ends.name.clone(),
            timeout,
        }
    }
}
