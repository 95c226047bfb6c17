//! `maca status --learner URL [--follow] [--json]`: the learner's TrainingStatus.

use std::time::Duration;

use anyhow::{Result, bail};
use clap::Args;
use maca_proto::v1::{StatusRequest, TrainingStatus, WatchStatusRequest};
use serde_json::{Value, json};

/// `maca status`'s flags.
#[derive(Debug, Args)]
pub(crate) struct StatusArgs {
    /// The learner's gRPC URL.
    #[arg(long, default_value = "http://127.0.0.1:50051", env = "MACA_LEARNER")]
    pub(crate) learner: String,
    /// Keep printing the status (WatchStatus) until the learner stops.
    #[arg(long)]
    pub(crate) follow: bool,
    /// Interval of --follow.
    #[arg(long, default_value = "1s", value_parser = humantime::parse_duration)]
    pub(crate) interval: std::time::Duration,
    /// One JSON object per status on stdout.
    #[arg(long)]
    pub(crate) json: bool,
    #[command(flatten)]
    pub(crate) security: maca_transport::auth::ClientFlags,
}

/// The status as JSON (field names of the proto message).
pub(crate) fn to_json(s: &TrainingStatus) -> Value {
    let workers: Vec<Value> = s
        .workers
        .iter()
        .map(|w| {
            json!({
                "worker_id": w.worker_id, "host": w.host, "envs": w.envs,
                "transport": w.transport, "connected_s": w.connected_s,
                "last_seen_ms": w.last_seen_ms, "policy_version": w.policy_version,
                "lag": w.lag, "transitions": w.transitions, "chunks_refused": w.chunks_refused,
            })
        })
        .collect();
    let eval = s.latest_eval.as_ref().map(|e| {
        json!({"wall_s": e.wall_s, "updates": e.updates, "failure_rate": e.failure_rate,
               "mean_return": e.mean_return, "episodes": e.episodes, "q_s0": e.q_s0,
               "mc_return": e.mc_return, "final_lateral_m": e.final_lateral_m})
    });
    let losses = s.losses.as_ref().map(|l| {
        json!({"critic": l.critic, "actor": l.actor, "q_mean": l.q_mean, "td_abs": l.td_abs,
                   "critic_grad_norm": l.critic_grad_norm, "actor_grad_norm": l.actor_grad_norm,
                   "saturated": l.saturated})
    });
    let limiter = s.limiter.as_ref().map(|l| {
        json!({"inserts": l.inserts, "samples": l.samples, "inserts_blocked": l.inserts_blocked,
               "samples_blocked": l.samples_blocked, "insert_wait_s": l.insert_wait_s,
               "sample_wait_s": l.sample_wait_s})
    });
    json!({
        "run_id": s.run_id, "scenario": s.scenario, "algo": s.algo, "uptime_s": s.uptime_s,
        "state": s.state, "transport": s.transport,
        "env_steps": s.env_steps, "episodes": s.episodes,
        "transitions_ingested": s.transitions_ingested, "chunks_accepted": s.chunks_accepted,
        "chunks_refused": s.chunks_refused, "replay_size": s.replay_size,
        "updates": s.updates, "updates_per_s": s.updates_per_s,
        "transitions_per_s": s.transitions_per_s, "policy_version": s.policy_version,
        "workers": workers, "workers_lost": s.workers_lost,
        "recent_return": s.recent_return, "recent_failure_rate": s.recent_failure_rate,
        "recent_episodes": s.recent_episodes, "latest_eval": eval, "losses": losses,
        "limiter": limiter, "warning": s.warning, "updates_skipped": s.updates_skipped,
    })
}

/// The status as a table for people: the run, its learning, its workers.
fn print_table(s: &TrainingStatus) {
    print_run(s);
    print_learning(s);
    print_workers(s);
}

/// The run's identity, its counters and its warning.
fn print_run(s: &TrainingStatus) {
    println!(
        "run {} · {} · {} · {} · up {:.0} s · transport {}",
        s.run_id, s.scenario, s.algo, s.state, s.uptime_s, s.transport
    );
    println!(
        "  env steps {:>12}   episodes {:>9}   policy v{}",
        s.env_steps, s.episodes, s.policy_version
    );
    println!(
        "  transitions {:>10} ({:.0}/s)   chunks refused {}   replay {}",
        s.transitions_ingested, s.transitions_per_s, s.chunks_refused, s.replay_size
    );
    if !s.warning.is_empty() {
        println!("  WARNING: {}", s.warning);
    }
    println!(
        "  updates {:>14} ({:.1}/s){}",
        s.updates,
        s.updates_per_s,
        if s.updates_skipped > 0 {
            format!(", {} skipped (non-finite loss)", s.updates_skipped)
        } else {
            String::new()
        }
    );
}

/// The learner's last losses, the recent episodes, the latest validation and the rate limiter.
fn print_learning(s: &TrainingStatus) {
    if let Some(l) = &s.losses {
        println!(
            "  losses: critic {:.4}  actor {:.4}  mean Q {:.3}  |TD| {:.3}",
            l.critic, l.actor, l.q_mean, l.td_abs
        );
        println!(
            "  grad norms: critic {:.2}  actor {:.3}   saturated actions {:.1} %",
            l.critic_grad_norm,
            l.actor_grad_norm,
            100.0 * l.saturated
        );
    }
    println!(
        "  recent {} episodes: return {:.2}, failure {:.1} %",
        s.recent_episodes,
        s.recent_return,
        100.0 * s.recent_failure_rate
    );
    match &s.latest_eval {
        Some(e) => println!(
            "  latest eval ({} episodes, update {}): failure {:.1} %, return {:.2}; Q(s0) {:.1} vs MC return {:.1}; final lateral offset {:.1} m",
            e.episodes,
            e.updates,
            100.0 * e.failure_rate,
            e.mean_return,
            e.q_s0,
            e.mc_return,
            e.final_lateral_m
        ),
        None => println!("  latest eval: none yet"),
    }
    if let Some(l) = &s.limiter {
        println!(
            "  rate limiter: inserts blocked {} ({:.1} s), samples blocked {} ({:.1} s)",
            l.inserts_blocked, l.insert_wait_s, l.samples_blocked, l.sample_wait_s
        );
    }
}

/// How many workers are connected and lost, and a row per connected worker.
fn print_workers(s: &TrainingStatus) {
    println!(
        "  workers: {} connected, {} lost",
        s.workers.len(),
        s.workers_lost
    );
    if !s.workers.is_empty() {
        println!(
            "    {:>4}  {:<20} {:>5} {:>5} {:>9} {:>6} {:>12} {:>8}",
            "id", "host", "envs", "via", "seen ms", "lag", "transitions", "refused"
        );
        for w in &s.workers {
            println!(
                "    {:>4}  {:<20} {:>5} {:>5} {:>9.0} {:>6} {:>12} {:>8}",
                w.worker_id,
                w.host,
                w.envs,
                w.transport,
                w.last_seen_ms,
                w.lag,
                w.transitions,
                w.chunks_refused
            );
        }
    }
}

/// One status, as JSON or as the table.
fn show(args: &StatusArgs, s: &TrainingStatus) {
    if args.json {
        println!("{}", to_json(s));
    } else {
        print_table(s);
    }
}

/// `maca status`: one status, or with `--follow` every status until the learner stops.
pub(crate) fn run(args: &StatusArgs) -> Result<()> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    rt.block_on(async {
        let mut client = args.security.connect(&args.learner).await?;
        if args.follow {
            let req = WatchStatusRequest {
                interval_ms: u32::try_from(args.interval.as_millis()).unwrap_or(u32::MAX),
            };
            let mut s = client.watch_status(req).await?.into_inner();
            // On a terminal the table is redrawn in place; into a pipe or a file each update
            // follows the previous one after a blank line.
            let redraw = !args.json && std::io::IsTerminal::is_terminal(&std::io::stdout());
            while let Some(st) = s.message().await? {
                if redraw {
                    // Cursor home, clear the screen.
                    print!("\x1b[H\x1b[2J");
                } else if !args.json {
                    println!();
                }
                show(args, &st);
            }
            bail!("the learner closed the status stream (it stopped)");
        }
        let mut req = tonic::Request::new(StatusRequest {});
        req.set_timeout(Duration::from_secs(5));
        let st = client
            .get_status(req)
            .await
            .map_err(|e| anyhow::anyhow!("GetStatus: {}", e.message()))?
            .into_inner();
        show(args, &st);
        Ok(())
    })
}
