//! Weights: the learner's [`PolicyPublisher`] to each worker's [`PolicyReceiver`].

use super::*;

/// The learner's end of the policy service: publishes the newest policy weights to all workers.
///
/// Lives on the thread that opened it (not `Send`).
pub struct PolicyPublisher {
    publ: Publication,
    /// Number of subscribers seen by the last `update_connections`.
    subscribers: usize,
}

impl fmt::Debug for PolicyPublisher {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyPublisher")
            .field("service", &self.publ.ends.name)
            .finish_non_exhaustive()
    }
}

impl PolicyPublisher {
    /// Opens (or creates) the policy service of a run for up to `max_workers` workers and
    /// creates the learner's publisher. Only one publisher can exist at a time: a second live
    /// learner with the same run id gets [`ShmError::Full`]; a dead one is cleaned up first.
    pub fn open(names: &ShmNames, max_workers: usize) -> Result<Self, ShmError> {
        let publ = Publication::open(
            &names.policy,
            "maca-policy-tx",
            PubSubSettings::policy(max_workers),
            EventSettings::policy(max_workers),
            POLICY_INITIAL_MAX_SLICE_LEN,
            None,
            ANOTHER_LEARNER,
        )?;
        let subscribers = publ.subscribers();
        Ok(Self { publ, subscribers })
    }

    /// Publishes `payload` as the newest weights: every subscribed worker gets it (replacing
    /// weights it has not read yet), and workers that subscribe later get it from the history.
    pub fn publish(&mut self, payload: &[u8]) -> Result<(), ShmError> {
        self.publish_with(payload.len(), |buf| buf.copy_from_slice(payload))
    }

    /// Like [`publish`](Self::publish), but `write` fills the `len` bytes of the sample in
    /// shared memory itself (an encoder writes straight into it: one copy fewer).
    pub fn publish_with(
        &mut self,
        len: usize,
        write: impl FnOnce(&mut [u8]),
    ) -> Result<(), ShmError> {
        let mut sample = self
            .publ
            .publisher
            .loan_slice(len)
            .map_err(|e| loan_error(&self.publ.ends.name, len, e))?;
        write(sample.payload_mut());
        sample.send().map_err(|e| self.publ.send_error(e))?;
        self.subscribers = self.publ.subscribers();
        self.publ.notify();
        Ok(())
    }

    /// Connects workers that subscribed since the last call or publish and hands them the
    /// newest weights from the history (waking them).
    ///
    /// iceoryx2 delivers history only from the publisher's side, when it updates its
    /// connections: without this call a late-joining worker gets weights at the next
    /// [`publish`](Self::publish). Call it regularly from the learner's loop; it is cheap when
    /// nothing changed.
    pub fn update_connections(&mut self) -> Result<(), ShmError> {
        self.publ
            .publisher
            .update_connections()
            .map_err(|e| self.publ.send_error(e))?;
        let now = self.publ.subscribers();
        if now > self.subscribers {
            self.publ.notify();
        }
        self.subscribers = now;
        Ok(())
    }
}

/// A worker's end of the policy service: receives the newest policy weights.
///
/// Lives on the thread that opened it (not `Send`).
pub struct PolicyReceiver {
    sub: Subscription,
}

impl fmt::Debug for PolicyReceiver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyReceiver")
            .field("service", &self.sub.ends.name)
            .finish_non_exhaustive()
    }
}

impl PolicyReceiver {
    /// Opens (or creates) the policy service of a run for up to `max_workers` workers and
    /// subscribes to it, asking for the newest published weights (history 1).
    pub fn open(names: &ShmNames, max_workers: usize) -> Result<Self, ShmError> {
        let sub = Subscription::open(
            &names.policy,
            "maca-policy-rx",
            PubSubSettings::policy(max_workers),
            EventSettings::policy(max_workers),
            POLICY_BUFFER,
            TOO_MANY_WORKERS,
        )?;
        Ok(Self { sub })
    }

    /// The newest payload published since the last call (older ones are skipped), without waiting.
    pub fn latest(&mut self) -> Result<Option<Vec<u8>>, ShmError> {
        self.latest_with(<[u8]>::to_vec)
    }

    /// Like [`latest`](Self::latest), but hands the payload to `read` where it lies in shared
    /// memory (a decoder reads it in place: one copy fewer).
    pub fn latest_with<R>(&mut self, read: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, ShmError> {
        Self::newest(&self.sub, read)
    }

    fn newest<R>(sub: &Subscription, read: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, ShmError> {
        let mut newest = None;
        while let Some(sample) = sub.next()? {
            newest = Some(sample);
        }
        Ok(newest.map(|sample| read(sample.payload())))
    }

    /// Like `latest`, but waits up to `timeout` for one.
    pub fn wait(&mut self, timeout: std::time::Duration) -> Result<Option<Vec<u8>>, ShmError> {
        self.wait_with(timeout, <[u8]>::to_vec)
    }

    /// Like [`latest_with`](Self::latest_with), but waits up to `timeout` for one.
    pub fn wait_with<R>(
        &mut self,
        timeout: std::time::Duration,
        read: impl FnOnce(&[u8]) -> R,
    ) -> Result<Option<R>, ShmError> {
        let mut read = Some(read);
        self.sub.wait_for(timeout, |sub| {
            let mut got = None;
            let newest = Self::newest(sub, |b| {
                if let Some(f) = read.take() {
                    got = Some(f(b));
                }
            })?;
            Ok(newest.and(got))
        })
    }
}
