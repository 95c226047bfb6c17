//! The distributed service as real processes: `learner` and `rollout-worker` binaries on
//! port 0 (gRPC) and iceoryx2, killed with SIGKILL and restarted; `maca status` reads them.
//!
//! The tests share the machine's two cores and iceoryx2's global state, so they run one at a
//! time (a lock), and every learner gets a run directory (and so a run id) of its own.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::time::{Duration, Instant};

use common::*;
use maca_tests::{Proc, status, wait_for};
use serde_json::Value;

#[test]
fn grpc_workers_train_survive_sigkill_and_malformed_chunks_are_refused() {
    let _g = serial();
    let (_t, dir) = tmp();
    let (mut l, url) = learner(&dir, "127.0.0.1:0", "grpc", &["--scenario", "2u1o"]);
    let w1 = worker(&dir, &url, "grpc", "w1");
    let mut w2 = worker(&dir, &url, "grpc", "w2");
    let s = until(&url, "2 workers training", 90, &[&l, &w1, &w2], |s| {
        hosts(s).len() == 2 && u(s, "updates") > 0 && u(s, "transitions_ingested") > 0
    });
    assert_eq!(s["scenario"], "2u1o");
    assert_eq!(s["transport"], "grpc");
    let v = u(&s, "policy_version");
    until(&url, "the policy version to advance", 60, &[&l], |s| {
        u(s, "policy_version") > v
    });

    // A worker killed with SIGKILL is dropped from the status; training goes on.
    w2.kill();
    let s = until(&url, "the killed worker to be dropped", 10, &[&l], |s| {
        hosts(s) == ["w1"] && u(s, "workers_lost") >= 1
    });
    let updates = u(&s, "updates");
    until(&url, "training to go on with one worker", 60, &[&l], |s| {
        u(s, "updates") > updates
    });
    // A restarted worker rejoins within 2 s.
    let t = Instant::now();
    let w3 = worker(&dir, &url, "grpc", "w3");
    until(
        &url,
        "the restarted worker to rejoin",
        10,
        &[&l, &w3],
        |s| hosts(s).contains(&"w3".to_owned()),
    );
    let rejoin = t.elapsed();
    eprintln!("restarted worker rejoined after {rejoin:?}");
    assert!(
        rejoin <= Duration::from_secs(2),
        "rejoined after {rejoin:?}"
    );

    // Malformed chunks are refused with INVALID_ARGUMENT, counted, and the run continues.
    let refused0 = u(&status(&url).unwrap(), "chunks_refused");
    let me = register(&url);
    // Without the key from Register, or under another worker's id: refused.
    assert_eq!(
        push_with_key(&url, None, vec![chunk_2u1o(&me)]),
        tonic::Code::PermissionDenied
    );
    assert_eq!(
        push_with_key(
            &url,
            Some("0123456789abcdef0123456789abcdef"),
            vec![chunk_2u1o(&me)]
        ),
        tonic::Code::PermissionDenied
    );
    assert_eq!(
        push(&url, &me, vec![chunk_2u1o_tagged(9_999)]),
        tonic::Code::PermissionDenied
    );
    let mut short = chunk_2u1o(&me);
    short.obs.truncate(8);
    assert_eq!(push(&url, &me, vec![short]), tonic::Code::InvalidArgument);
    let mut nan = chunk_2u1o(&me);
    nan.rewards = f32::NAN.to_le_bytes().to_vec();
    assert_eq!(push(&url, &me, vec![nan]), tonic::Code::InvalidArgument);
    let mut future = chunk_2u1o(&me);
    future.policy_version = u64::MAX;
    assert_eq!(push(&url, &me, vec![future]), tonic::Code::InvalidArgument);
    // A valid chunk from the registered client is accepted.
    assert_eq!(push(&url, &me, vec![chunk_2u1o(&me)]), tonic::Code::Ok);
    let s = status(&url).unwrap();
    assert_eq!(u(&s, "chunks_refused"), refused0 + 4, "{s}");
    let updates = u(&s, "updates");
    until(
        &url,
        "training to go on after the refusals",
        60,
        &[&l],
        |s| u(s, "updates") > updates,
    );

    // SIGTERM: a final checkpoint and eval.json, exit 0.
    let code = l
        .terminate(Duration::from_secs(120))
        .expect("learner exits");
    assert!(code.success(), "{code:?}\n{}", l.output());
    let run = dir.join("run");
    assert!(run.join("checkpoint").join("LATEST").is_file());
    let eval: Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("eval.json")).unwrap()).unwrap();
    assert_eq!(eval["episodes"], 100);
    drop((w1, w3));
}

#[test]
fn shm_workers_reconnect_to_a_learner_restarted_with_resume_after_sigkill() {
    let _g = serial();
    let shm = ShmHygiene::start();
    let (_t, dir) = tmp();
    let (mut l, url) = learner(&dir, "127.0.0.1:0", "shm", &["--scenario", "2u1o"]);
    let w1 = worker(&dir, &url, "shm", "s1");
    let w2 = worker(&dir, &url, "shm", "s2");
    let s = until(&url, "2 shm workers training", 90, &[&l, &w1, &w2], |s| {
        hosts(s).len() == 2 && u(s, "updates") > 0
    });
    assert_eq!(s["transport"], "shm");
    let v = u(&s, "policy_version");
    until(&url, "the policy version to advance", 60, &[&l], |s| {
        u(s, "policy_version") > v
    });
    let latest = dir.join("run").join("checkpoint").join("LATEST");
    wait_for(Duration::from_secs(30), || latest.is_file().then_some(()))
        .expect("a checkpoint within 30 s");
    // SIGKILL leaves the learner's iceoryx2 nodes and ports behind; the next learner (same
    // run id, same port) must clean them up and the workers must come back by themselves.
    l.kill();
    let port = url.rsplit(':').next().unwrap().to_owned();
    let listen = format!("127.0.0.1:{port}");
    let meta_updates = {
        let name = std::fs::read_to_string(&latest).unwrap();
        let meta: Value = serde_json::from_str(
            &std::fs::read_to_string(
                dir.join("run/checkpoint")
                    .join(name.trim())
                    .join("meta.json"),
            )
            .unwrap(),
        )
        .unwrap();
        meta["counters"]["updates"].as_u64().unwrap()
    };
    let (l2, url2) = learner(&dir, &listen, "shm", &["--resume"]);
    assert_eq!(url2, url);
    let s = until(
        &url,
        "both workers back on the resumed learner",
        60,
        &[&l2, &w1, &w2],
        |s| {
            hosts(s).len() == 2
                && u(s, "updates") > meta_updates
                && u(s, "transitions_ingested") > 0
        },
    );
    assert_eq!(
        s["scenario"], "2u1o",
        "the scenario comes from the checkpoint"
    );
    shm.check(|| drop((w1, w2, l2)));
}

#[test]
fn maca_train_starts_a_learner_and_local_workers_and_remote_ones_may_join() {
    let _g = serial();
    let shm = ShmHygiene::start();
    let (_t, dir) = tmp();
    let run = dir.join("run");
    let mut train = Proc::start(
        "maca",
        &[
            "train",
            "--scenario",
            "2u1o",
            "--workers",
            "2",
            "--transport",
            "shm",
            "--envs",
            "4",
            "--steps",
            "16000",
            "--eval-every",
            "3s",
            "--quiet",
            "--out",
            run.to_str().unwrap(),
        ],
        dir.join("train.log"),
    );
    let addr = wait_for(Duration::from_secs(30), || {
        std::fs::read_to_string(run.join("learner.addr"))
            .ok()
            .filter(|s| s.ends_with('\n'))
    })
    .unwrap_or_else(|| panic!("no learner.addr:\n{}", train.output()));
    let url = format!("http://{}", addr.trim());
    // A worker from elsewhere joins the same run over gRPC.
    let remote = worker(&dir, &url, "grpc", "remote");
    let s = until(
        &url,
        "2 local shm workers and 1 remote gRPC worker",
        60,
        &[&train, &remote],
        |s| {
            let h = hosts(s);
            ["local-0", "local-1", "remote"]
                .iter()
                .all(|x| h.contains(&(*x).to_owned()))
        },
    );
    let transports: Vec<&str> = s["workers"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w["transport"].as_str().unwrap())
        .collect();
    assert!(
        transports.contains(&"shm") && transports.contains(&"grpc"),
        "{s}"
    );
    // A local worker that dies is restarted by `maca train` and rejoins under a new id.
    let id_of = |s: &Value, host: &str| {
        s["workers"]
            .as_array()
            .and_then(|w| w.iter().find(|x| x["host"] == host))
            .and_then(|x| x["worker_id"].as_u64())
    };
    let old_id = id_of(&s, "local-0").unwrap();
    let pgrep = std::process::Command::new("pgrep")
        .args([
            "-P",
            &train.child.id().to_string(),
            "-f",
            "--",
            "--host local-0",
        ])
        .output()
        .unwrap();
    let pids = String::from_utf8_lossy(&pgrep.stdout).to_string();
    let pid = pids.split_whitespace().next().expect("local-0's pid");
    std::process::Command::new("kill")
        .args(["-KILL", pid])
        .status()
        .unwrap();
    until(
        &url,
        "local-0 restarted under a new id",
        30,
        &[&train],
        |s| id_of(s, "local-0").is_some_and(|id| id != old_id) && u(s, "workers_lost") >= 1,
    );
    let end = Instant::now() + Duration::from_secs(180);
    let code = loop {
        if let Ok(Some(c)) = train.child.try_wait() {
            break c;
        }
        assert!(
            Instant::now() < end,
            "maca train did not stop:\n{}",
            train.output()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(code.success(), "{code:?}\n{}", train.output());
    assert!(train.output().contains("step limit"), "{}", train.output());
    for f in ["config.toml", "metrics.csv", "eval.json", "learner.addr"] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    assert!(run.join("checkpoint").join("LATEST").is_file());
    // The local workers are stopped before the learner goes: none of them reports losing it.
    assert!(
        !train.output().contains("lost the learner"),
        "{}",
        train.output()
    );
    shm.check(|| drop((remote, train)));
}

/// A gRPC client in another language (Python, grpcio), built only from `proto/`, reads the
/// status and is refused when it sends garbage. Needs `pip install grpcio grpcio-tools`
/// (`.ci/run` installs them and sets MACA_REQUIRE_PYTHON_GRPC=1, which makes a missing
/// package a failure instead of a skip).
#[test]
fn a_python_client_built_from_the_proto_reads_status_and_is_refused_garbage() {
    let _g = serial();
    let (_t, dir) = tmp();
    let (l, url) = learner(&dir, "127.0.0.1:0", "grpc", &["--scenario", "3u1o"]);
    let Some(text) = python_client(&dir, &url, &[]) else {
        return;
    };
    assert!(
        text.contains("status without token: OK"),
        "{text}\n{}",
        l.output()
    );
    assert!(text.contains("scenario=3u1o"), "{text}");
    assert!(text.contains("garbage: INVALID_ARGUMENT"), "{text}");
    assert!(text.contains("other worker: PERMISSION_DENIED"), "{text}");
    assert!(text.contains("no key: PERMISSION_DENIED"), "{text}");
    assert!(text.contains("own chunk: OK"), "{text}");
    let s = status(&url).unwrap();
    assert!(u(&s, "chunks_refused") >= 2, "{s}");
}
