//! `/metrics` for Prometheus: the learner's counters in the text exposition format.
//!
//! The values come from the same snapshot `maca status` shows, copied into a
//! `metrics-exporter-prometheus` recorder once a second (a recorder of this run, not a global
//! one, so several runs in one process do not share series). A tiny HTTP/1.1 responder serves
//! `GET /metrics` on `--metrics-listen`; anything else gets 404. It holds at most 16
//! connections, each for at most 5 s, and reads at most 8 KiB of request.
//!
//! Series (all prefixed `maca_`): `env_steps_total`, `episodes_total`,
//! `transitions_ingested_total`, `chunks_accepted_total`, `chunks_refused_total{reason}`,
//! `updates_total`, `updates_skipped_total`, `updates_per_second`, `transitions_per_second`,
//! `replay_size`, `policy_version`, `workers`, `workers_lost_total`,
//! `worker_policy_lag{worker,host}`, `worker_transitions_total{worker,host}`,
//! `limiter_inserts_blocked_total`, `limiter_samples_blocked_total`,
//! `limiter_insert_wait_seconds_total`, `limiter_sample_wait_seconds_total`,
//! `connections_accepted_total`, `connections_closed_total{reason="full"|"handshake_timeout"}`,
//! `eval_failure_rate`, `eval_return`, `recent_return`, `recent_failure_rate`, `warning` (1
//! while the status carries a warning).

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use maca_proto::v1::TrainingStatus;
use metrics::{Recorder, counter, gauge};
use metrics_exporter_prometheus::{PrometheusBuilder, PrometheusHandle, PrometheusRecorder};
use metrics_util::MetricKindMask;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpListener;
use tokio::sync::Semaphore;
use tokio_util::sync::CancellationToken;

use crate::Refusal;
use crate::guard::ConnectionStats;

/// The learner's metrics recorder and its rendering handle.
#[derive(Debug)]
pub struct Exporter {
    recorder: PrometheusRecorder,
    handle: PrometheusHandle,
}

impl Default for Exporter {
    fn default() -> Self {
        Self::new()
    }
}

impl Exporter {
    /// A recorder whose per-worker series vanish 30 s after their worker left.
    pub fn new() -> Self {
        let recorder = PrometheusBuilder::new()
            .idle_timeout(MetricKindMask::GAUGE, Some(Duration::from_secs(30)))
            .build_recorder();
        let handle = recorder.handle();
        Self { recorder, handle }
    }

    /// The current exposition text.
    pub fn render(&self) -> String {
        self.handle.run_upkeep();
        self.handle.render()
    }

    /// Copies one status snapshot into the series.
    pub fn update(
        &self,
        s: &TrainingStatus,
        refusals: &[(Refusal, u64)],
        connections: Option<&ConnectionStats>,
    ) {
        let rec: &dyn Recorder = &self.recorder;
        metrics::with_local_recorder(rec, || {
            counter!("maca_env_steps_total").absolute(s.env_steps);
            counter!("maca_episodes_total").absolute(s.episodes);
            counter!("maca_transitions_ingested_total").absolute(s.transitions_ingested);
            counter!("maca_chunks_accepted_total").absolute(s.chunks_accepted);
            for (r, n) in refusals {
                counter!("maca_chunks_refused_total", "reason" => r.label()).absolute(*n);
            }
            counter!("maca_updates_total").absolute(s.updates);
            counter!("maca_updates_skipped_total").absolute(s.updates_skipped);
            gauge!("maca_updates_per_second").set(s.updates_per_s);
            gauge!("maca_transitions_per_second").set(s.transitions_per_s);
            gauge!("maca_replay_size").set(s.replay_size as f64);
            gauge!("maca_policy_version").set(s.policy_version as f64);
            gauge!("maca_workers").set(s.workers.len() as f64);
            counter!("maca_workers_lost_total").absolute(s.workers_lost);
            for w in &s.workers {
                let (id, host) = (w.worker_id.to_string(), w.host.clone());
                gauge!("maca_worker_policy_lag", "worker" => id.clone(), "host" => host.clone())
                    .set(w.lag as f64);
                gauge!("maca_worker_transitions_total", "worker" => id, "host" => host)
                    .set(w.transitions as f64);
            }
            if let Some(l) = &s.limiter {
                counter!("maca_limiter_inserts_blocked_total").absolute(l.inserts_blocked);
                counter!("maca_limiter_samples_blocked_total").absolute(l.samples_blocked);
                gauge!("maca_limiter_insert_wait_seconds_total").set(l.insert_wait_s);
                gauge!("maca_limiter_sample_wait_seconds_total").set(l.sample_wait_s);
            }
            if let Some(c) = connections {
                counter!("maca_connections_accepted_total")
                    .absolute(c.accepted.load(Ordering::Relaxed));
                counter!("maca_connections_closed_total", "reason" => "full")
                    .absolute(c.refused_full.load(Ordering::Relaxed));
                counter!("maca_connections_closed_total", "reason" => "handshake_timeout")
                    .absolute(c.timed_out.load(Ordering::Relaxed));
            }
            if let Some(e) = &s.latest_eval {
                gauge!("maca_eval_failure_rate").set(e.failure_rate);
                gauge!("maca_eval_return").set(e.mean_return);
            }
            gauge!("maca_recent_return").set(s.recent_return);
            gauge!("maca_recent_failure_rate").set(s.recent_failure_rate);
            gauge!("maca_warning").set(if s.warning.is_empty() { 0.0 } else { 1.0 });
        });
    }
}

/// Serves `GET /metrics` from `exporter` on `listener` until `shutdown` is cancelled (or the
/// task is dropped).
pub async fn serve(listener: TcpListener, exporter: Arc<Exporter>, shutdown: CancellationToken) {
    let slots = Arc::new(Semaphore::new(16));
    loop {
        let accepted = tokio::select! {
            a = listener.accept() => a,
            () = shutdown.cancelled() => break,
        };
        let Ok((mut sock, _)) = accepted else {
            tokio::time::sleep(Duration::from_millis(100)).await;
            continue;
        };
        let Ok(permit) = Arc::clone(&slots).try_acquire_owned() else {
            continue;
        };
        let exporter = Arc::clone(&exporter);
        tokio::spawn(async move {
            let _permit = permit;
            let mut buf = vec![0u8; 8 << 10];
            let mut got = 0;
            let read = tokio::time::timeout(Duration::from_secs(5), async {
                while got < buf.len() {
                    let n = sock.read(&mut buf[got..]).await?;
                    if n == 0 {
                        break;
                    }
                    got += n;
                    if buf[..got].windows(4).any(|w| w == b"\r\n\r\n") {
                        break;
                    }
                }
                Ok::<(), std::io::Error>(())
            })
            .await;
            if !matches!(read, Ok(Ok(()))) {
                return;
            }
            let head = String::from_utf8_lossy(&buf[..got]);
            let (status, ctype, body) =
                if head.starts_with("GET /metrics ") || head.starts_with("GET /metrics?") {
                    (
                        "200 OK",
                        "text/plain; version=0.0.4; charset=utf-8",
                        exporter.render(),
                    )
                } else {
                    (
                        "404 Not Found",
                        "text/plain; charset=utf-8",
                        "only GET /metrics is served here\n".to_owned(),
                    )
                };
            let reply = format!(
                "HTTP/1.1 {status}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}",
                body.len()
            );
            let _ = tokio::time::timeout(Duration::from_secs(5), sock.write_all(reply.as_bytes()))
                .await;
        });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_snapshot_becomes_series() {
        let e = Exporter::new();
        let s = TrainingStatus {
            env_steps: 1234,
            updates: 56,
            workers: vec![maca_proto::v1::WorkerStatus {
                worker_id: 3,
                host: "w3".into(),
                lag: 7,
                ..Default::default()
            }],
            ..Default::default()
        };
        e.update(&s, &[(Refusal::OutOfBounds, 2)], None);
        let text = e.render();
        assert!(text.contains("maca_env_steps_total 1234"), "{text}");
        assert!(text.contains("maca_updates_total 56"), "{text}");
        assert!(
            text.contains("maca_chunks_refused_total{reason=\"out_of_bounds\"} 2"),
            "{text}"
        );
        assert!(
            text.contains("maca_worker_policy_lag{worker=\"3\",host=\"w3\"} 7"),
            "{text}"
        );
    }
}
