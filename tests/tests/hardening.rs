//! The learner service under hostile or unlucky conditions, as real processes: each test
//! reproduces a break a hostile test of the release binaries found (issue 10) and checks that
//! the learner now refuses, recovers or keeps going.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::time::{Duration, Instant};

use common::*;
use maca_proto::v1::{EpisodeSummary, PolicyRequest, StatusRequest, WorkerHello};
use maca_tests::{Proc, status, wait_for};
use serde_json::Value;

/// A worker whose chunks (300 envs x 4 steps = 1,200 transitions) exceed what the old rate
/// limiter could ever admit: updates stopped at 114 for good. Now training goes on.
#[test]
fn a_worker_with_300_envs_does_not_freeze_the_learner() {
    let _g = serial();
    let (_t, dir) = tmp();
    let (l, url) = learner(&dir, "127.0.0.1:0", "grpc", &["--scenario", "2u1o"]);
    let w = worker_with(&dir, &url, "grpc", "big", &["--envs", "300"]);
    until(&url, "updates past the old freeze", 240, &[&l, &w], |s| {
        u(s, "updates") > 1_000
    });
}

/// A finite but absurd reward (1e19 overflowed the critic's loss and killed the learner; 1e6
/// poisoned Q), observations out of range and fake episode summaries are refused per chunk;
/// the learner keeps training and its reported return stays physical.
#[test]
fn absurd_values_are_refused_and_the_learner_keeps_training() {
    let _g = serial();
    let (_t, dir) = tmp();
    let maddr = dir.join("metrics-addr");
    let (mut l, url) = learner(
        &dir,
        "127.0.0.1:0",
        "grpc",
        &[
            "--scenario",
            "2u1o",
            "--metrics-listen",
            "127.0.0.1:0",
            "--metrics-addr-file",
            maddr.to_str().unwrap(),
        ],
    );
    let w = worker(&dir, &url, "grpc", "w");
    until(&url, "training", 120, &[&l, &w], |s| u(s, "updates") > 0);
    let key = register(&url);
    let refused0 = u(&status(&url).unwrap(), "chunks_refused");
    for r in [1e19f32, -1e19, 1e6, 40.0] {
        let mut c = chunk_2u1o(&key);
        c.rewards = r.to_le_bytes().to_vec();
        assert_eq!(
            push(&url, &key, vec![c]),
            tonic::Code::InvalidArgument,
            "reward {r}"
        );
    }
    let mut c = chunk_2u1o(&key);
    c.obs[4..8].copy_from_slice(&1e6f32.to_le_bytes());
    assert_eq!(push(&url, &key, vec![c]), tonic::Code::InvalidArgument);
    // A presence flag that is neither 0 nor 1.
    let mut c = chunk_2u1o(&key);
    c.obs[8 * 4..9 * 4].copy_from_slice(&0.5f32.to_le_bytes());
    assert_eq!(push(&url, &key, vec![c]), tonic::Code::InvalidArgument);
    // Fake summaries: an impossible return, and a summary with no episode end.
    let mut c = chunk_2u1o(&key);
    c.done = vec![2];
    c.final_obs = vec![0; 2 * 38 * 4];
    c.episodes = vec![EpisodeSummary {
        episode_return: 1e30,
        failed: false,
        steps: 100,
    }];
    assert_eq!(
        push(&url, &key, vec![c.clone()]),
        tonic::Code::InvalidArgument
    );
    c.done = vec![0];
    c.final_obs.clear();
    c.episodes[0].episode_return = 10.0;
    assert_eq!(push(&url, &key, vec![c]), tonic::Code::InvalidArgument);
    let s = status(&url).unwrap();
    assert_eq!(u(&s, "chunks_refused"), refused0 + 8, "{s}");
    let updates = u(&s, "updates");
    let s = until(&url, "training to go on", 60, &[&l], |s| {
        u(s, "updates") > updates + 50
    });
    // The refusals by reason, and the training counters, on /metrics for Prometheus.
    let maddr = std::fs::read_to_string(&maddr).unwrap().trim().to_owned();
    let text = wait_for(Duration::from_secs(10), || {
        let t = http_get(&maddr, "/metrics");
        t.contains("maca_chunks_refused_total{reason=\"out_of_bounds\"} 6")
            .then_some(t)
    })
    .unwrap_or_else(|| panic!("metrics: {}", http_get(&maddr, "/metrics")));
    assert!(
        text.contains("maca_chunks_refused_total{reason=\"episode_summary\"} 2"),
        "{text}"
    );
    assert!(text.contains("maca_worker_policy_lag{worker="), "{text}");
    assert!(text.contains("# TYPE maca_updates_total counter"), "{text}");
    assert!(http_get(&maddr, "/other").starts_with("HTTP/1.1 404"));
    let ret = s["recent_return"].as_f64().unwrap();
    assert!(ret.abs() < 1_000.0, "recent return {ret}");
    assert!(
        s["losses"]["q_mean"].as_f64().unwrap().abs() < 1_000.0,
        "{s}"
    );
    let code = l
        .terminate(Duration::from_secs(120))
        .expect("learner exits");
    assert!(code.success(), "{code:?}\n{}", l.output());
    assert!(dir.join("run").join("eval.json").is_file());
    drop(w);
}

/// 19,000 connections that never speak (the test process may hold 20,000 descriptors), 1 MiB
/// host names and a thousand weight streams nobody reads: a normal worker still joins, trains
/// and the learner checkpoints; descriptors and memory stay bounded.
#[test]
fn silent_sockets_long_names_and_unread_streams_do_not_starve_a_worker() {
    let _g = serial();
    let (_t, dir) = tmp();
    let (l, url) = learner(
        &dir,
        "127.0.0.1:0",
        "grpc",
        &[
            "--scenario",
            "2u1o",
            "--max-connections",
            "128",
            "--handshake-timeout",
            "2s",
        ],
    );
    let pid = l.child.id();
    let addr = url.trim_start_matches("http://").to_owned();
    let mut silent = Vec::new();
    for _ in 0..19_000 {
        match std::net::TcpStream::connect_timeout(&addr.parse().unwrap(), Duration::from_secs(2)) {
            Ok(s) => silent.push(s),
            Err(_) => break,
        }
    }
    eprintln!(
        "{} silent connections open; learner fds {}",
        silent.len(),
        fds(pid)
    );
    assert!(silent.len() > 10_000, "only {} connections", silent.len());
    assert!(fds(pid) < 1_000, "learner holds {} descriptors", fds(pid));
    // The 128 that were let in hold their slots until their 2 s handshake deadline; then the
    // slots are free again (the rest were closed as they came).
    std::thread::sleep(Duration::from_secs(3));

    // Long names are refused before they reach the status message.
    let long = "h".repeat(1 << 20);
    let code = with_client(&url, |mut c| async move {
        c.register(WorkerHello {
            host: long,
            envs: 1,
            protocol: maca_proto::PROTOCOL_VERSION,
            ..Default::default()
        })
        .await
        .map(|_| ())
        .unwrap_err()
        .code()
    });
    assert_eq!(code, tonic::Code::InvalidArgument);

    // A thousand weight streams, never read: all but a few observer slots are refused.
    let opened = with_client(&url, |c| async move {
        let mut held = Vec::new();
        let mut refused = 0;
        for _ in 0..1_000 {
            let mut c = c.clone();
            match c
                .subscribe_policy(PolicyRequest {
                    worker_id: 0,
                    after_version: 0,
                    weights: true,
                })
                .await
            {
                Ok(s) => held.push(s),
                Err(e) => {
                    assert_eq!(e.code(), tonic::Code::ResourceExhausted);
                    refused += 1;
                }
            }
        }
        // The status still fits a default client's 4 MiB limit.
        let st = c.clone().get_status(StatusRequest {}).await.unwrap();
        assert!(st.into_inner().workers.is_empty());
        (held.len(), refused)
    });
    eprintln!("weight streams: {} held, {} refused", opened.0, opened.1);
    assert!(opened.0 <= 16 && opened.1 >= 984, "{opened:?}");

    // A real worker joins despite the silent sockets (their deadline frees the slots).
    let w = worker(&dir, &url, "grpc", "real");
    let s = until(&url, "the real worker to train", 120, &[&l, &w], |s| {
        hosts(s) == ["real"] && u(s, "updates") > 100
    });
    assert!(
        wait_for(Duration::from_secs(30), || {
            dir.join("run")
                .join("checkpoint")
                .join("LATEST")
                .is_file()
                .then_some(())
        })
        .is_some()
    );
    let rss = rss_mib(pid);
    eprintln!("learner RSS {rss:.0} MiB, fds {}", fds(pid));
    assert!(rss < 300.0, "learner RSS {rss} MiB");
    assert!(fds(pid) < 1_000);
    drop((silent, w, s));
}

/// Two shm runs whose folders share a final name (runs/A/same, runs/B/same) get services of
/// their own; a second learner on a live run id is refused with a message.
#[test]
fn same_named_shm_runs_are_isolated_and_a_live_run_id_is_refused() {
    let _g = serial();
    let shm = ShmHygiene::start();
    let (_t, dir) = tmp();
    let start = |sub: &str, extra: &[&str]| {
        let d = dir.join(sub);
        std::fs::create_dir_all(&d).unwrap();
        let addr_file = d.join("addr");
        let out = d.join("same");
        let mut args = vec![
            "--listen",
            "127.0.0.1:0",
            "--addr-file",
            addr_file.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--transport",
            "shm",
            "--scenario",
            "2u1o",
        ];
        args.extend_from_slice(extra);
        let args: Vec<String> = args.iter().map(|s| (*s).to_owned()).collect();
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let p = Proc::start("learner", &args, d.join("learner.log"));
        (p, addr_file)
    };
    let url_of = |p: &Proc, f: &std::path::Path| {
        let a = wait_for(Duration::from_secs(30), || {
            std::fs::read_to_string(f)
                .ok()
                .filter(|s| s.ends_with('\n'))
        })
        .unwrap_or_else(|| panic!("learner did not start:\n{}", p.output()));
        format!("http://{}", a.trim())
    };
    let (la, fa) = start("A", &[]);
    let (lb, fb) = start("B", &[]);
    let (ua, ub) = (url_of(&la, &fa), url_of(&lb, &fb));
    let wa = worker(&dir, &ua, "shm", "wa");
    let wb = worker(&dir, &ub, "shm", "wb");
    let sa = until(&ua, "run A to train", 120, &[&la, &wa], |s| {
        u(s, "updates") > 0
    });
    let sb = until(&ub, "run B to train", 120, &[&lb, &wb], |s| {
        u(s, "updates") > 0
    });
    assert_ne!(sa["run_id"], sb["run_id"]);
    assert_eq!(hosts(&sa), ["wa"]);
    assert_eq!(hosts(&sb), ["wb"]);
    // Each run's experience is its own worker's: every accepted transition came from it.
    let a_w = &sa["workers"][0];
    assert!(u(a_w, "transitions") > 0);

    // A third learner naming run A's id is refused at once, with the reason.
    let run_id = sa["run_id"].as_str().unwrap().to_owned();
    let (mut lc, _) = start("C", &["--run-id", &run_id]);
    let code = wait_for(Duration::from_secs(30), || {
        lc.child.try_wait().ok().flatten()
    })
    .expect("the third learner exits");
    assert!(!code.success());
    let log = lc.output();
    assert!(log.contains("already served"), "{log}");
    shm.check(|| drop((la, lb, wa, wb, lc)));
}

/// `--resume` keeps best/ and its score unless a better policy comes, and removes what
/// interrupted saves left.
#[test]
fn resume_keeps_best_and_removes_unfinished_checkpoints() {
    let _g = serial();
    let (_t, dir) = tmp();
    let run = dir.join("run");
    let args = |extra: &[&str]| {
        let mut a = vec![
            "train",
            "--scenario",
            "2u1o",
            "--out",
            run.to_str().unwrap(),
            "--quiet",
            "--eval-every",
            "2s",
            "--checkpoint-every",
            "2s",
            "--steps",
        ];
        a.extend_from_slice(extra);
        a.iter().map(|s| (*s).to_owned()).collect::<Vec<String>>()
    };
    let first = args(&["12000"]);
    let first: Vec<&str> = first.iter().map(String::as_str).collect();
    maca_tests::maca_ok(&first);
    let best = run.join("best");
    let latest = std::fs::read_to_string(best.join("LATEST")).unwrap();
    let evals = |p: &std::path::Path| {
        std::fs::read_to_string(p.join("metrics.csv"))
            .unwrap()
            .lines()
            .count()
    };
    let evals_before = evals(&run);
    // A score no policy can beat, as if the first run had found a perfect one.
    let meta_path = best.join(latest.trim()).join("meta.json");
    let mut meta: Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).unwrap()).unwrap();
    assert!(meta["validation"]["failure_rate"].is_number(), "{meta}");
    meta["validation"] = serde_json::json!({"failure_rate": 0.0, "mean_return": 1e9});
    std::fs::write(&meta_path, serde_json::to_vec(&meta).unwrap()).unwrap();
    // What a crash in the middle of a save leaves.
    let stale = run.join("checkpoint").join(".tmp-step-0000000042-99999");
    std::fs::create_dir_all(&stale).unwrap();
    std::fs::write(stale.join("model.safetensors"), b"half").unwrap();

    let second = args(&["24000", "--resume"]);
    let second: Vec<&str> = second.iter().map(String::as_str).collect();
    maca_tests::maca_ok(&second);
    assert!(!stale.exists(), "the unfinished checkpoint is removed");
    assert!(
        evals(&run) > evals_before + 1,
        "the resumed run evaluated (and could have replaced best/)"
    );
    assert_eq!(
        std::fs::read_to_string(best.join("LATEST")).unwrap(),
        latest,
        "best/ was replaced by a policy that is not better"
    );
    let leftovers: Vec<_> = std::fs::read_dir(run.join("checkpoint"))
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with('.'))
        .collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
}

/// When checkpoints cannot be written (here the checkpoint folder is replaced by a file, as a
/// full disk would refuse the writes) the learner warns in its status and trains on; once
/// writing works again checkpoints resume and the warning clears.
#[test]
fn a_failing_checkpoint_write_pauses_checkpoints_and_training_goes_on() {
    let _g = serial();
    let (_t, dir) = tmp();
    let (mut l, url) = learner(&dir, "127.0.0.1:0", "grpc", &["--scenario", "2u1o"]);
    let w = worker(&dir, &url, "grpc", "w");
    let ck = dir.join("run").join("checkpoint");
    until(&url, "a first checkpoint", 120, &[&l, &w], |_| {
        ck.join("LATEST").is_file()
    });
    std::fs::rename(&ck, dir.join("moved")).unwrap();
    std::fs::write(&ck, b"not a folder").unwrap();
    let s = until(&url, "the warning", 60, &[&l], |s| {
        s["warning"]
            .as_str()
            .is_some_and(|w| w.contains("checkpoints paused"))
    });
    let updates = u(&s, "updates");
    until(&url, "training to go on", 60, &[&l], |s| {
        u(s, "updates") > updates + 100
    });
    std::fs::remove_file(&ck).unwrap();
    let t = Instant::now();
    until(&url, "the warning to clear", 60, &[&l], |s| {
        s["warning"].as_str() == Some("")
    });
    assert!(ck.join("LATEST").is_file(), "checkpoints resumed");
    eprintln!("checkpoints resumed after {:?}", t.elapsed());
    let code = l
        .terminate(Duration::from_secs(120))
        .expect("learner exits");
    assert!(code.success(), "{code:?}\n{}", l.output());
    drop(w);
}

/// TLS with a run token: the worker and `maca status` get in with the CA and the token; a
/// client without the token is refused on every RPC, and so is a plaintext one; the Python
/// client built from proto/ connects with them and is refused without. With
/// `--tls-client-ca` a client certificate is required too.
#[test]
fn tls_and_a_token_admit_workers_and_status_and_refuse_everyone_else() {
    let _g = serial();
    let (_t, dir) = tmp();
    let sec = dir.join("secrets");
    let out = maca_tests::maca_ok(&["certs", "--out", sec.to_str().unwrap()]);
    assert!(out.contains("127.0.0.1"), "{out}");
    let f = |n: &str| sec.join(n).to_str().unwrap().to_owned();
    let (ca, cert, key, token) = (f("ca.pem"), f("learner.pem"), f("learner.key"), f("token"));
    // The secrets are the owner's only.
    use std::os::unix::fs::PermissionsExt;
    let mode = std::fs::metadata(&token).unwrap().permissions().mode();
    assert_eq!(mode & 0o077, 0, "token mode {mode:o}");
    // Running `maca certs` again does not overwrite them.
    assert!(
        !maca_tests::maca(&["certs", "--out", sec.to_str().unwrap()])
            .status
            .success()
    );

    let tls_learner = |d: &std::path::Path, more: &[&str]| {
        let mut args = vec!["--scenario", "2u1o", "--tls-cert", &cert, "--tls-key", &key];
        args.extend_from_slice(more);
        let (l, plain_url) = learner(d, "127.0.0.1:0", "grpc", &args);
        let url = plain_url.replace("http://", "https://");
        (l, plain_url, url)
    };
    let (l, plain_url, url) = tls_learner(&dir, &["--token-file", &token]);
    let creds = ["--tls-ca", ca.as_str(), "--token-file", token.as_str()];
    let w = worker_with(&dir, &url, "grpc", "tls-worker", &creds);
    let s = wait_for(Duration::from_secs(120), || {
        maca_tests::status_with(&url, &creds).filter(|s| u(s, "updates") > 0)
    })
    .unwrap_or_else(|| panic!("no training over TLS:\n{}\n{}", l.output(), w.output()));
    assert_eq!(hosts(&s), ["tls-worker"]);

    // maca status: without the token, and in plaintext, refused with a reason.
    let no_token = maca_tests::maca(&["status", "--learner", &url, "--tls-ca", &ca]);
    assert!(!no_token.status.success());
    let e = String::from_utf8_lossy(&no_token.stderr);
    assert!(e.contains("token"), "{e}");
    assert!(maca_tests::status(&plain_url).is_none());

    // Every RPC of a client with TLS but no token is UNAUTHENTICATED.
    let pem = std::fs::read(&ca).unwrap();
    let codes = {
        let url = url.clone();
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let tls = tonic::transport::ClientTlsConfig::new()
                .ca_certificate(tonic::transport::Certificate::from_pem(pem));
            let ch = tonic::transport::Endpoint::from_shared(url)
                .unwrap()
                .tls_config(tls)
                .unwrap()
                .connect()
                .await
                .unwrap();
            let mut c = maca_proto::v1::learner_client::LearnerClient::new(ch);
            let hello = WorkerHello {
                host: "intruder".into(),
                envs: 1,
                protocol: maca_proto::PROTOCOL_VERSION,
                ..Default::default()
            };
            vec![
                c.register(hello).await.map(|_| ()).unwrap_err().code(),
                c.get_status(StatusRequest {})
                    .await
                    .map(|_| ())
                    .unwrap_err()
                    .code(),
                c.watch_status(maca_proto::v1::WatchStatusRequest { interval_ms: 100 })
                    .await
                    .map(|_| ())
                    .unwrap_err()
                    .code(),
                c.subscribe_policy(PolicyRequest {
                    worker_id: 0,
                    after_version: 0,
                    weights: true,
                })
                .await
                .map(|_| ())
                .unwrap_err()
                .code(),
                c.push_experience(tokio_stream_iter(vec![chunk_2u1o_tagged(1)]))
                    .await
                    .map(|_| ())
                    .unwrap_err()
                    .code(),
            ]
        })
    };
    assert!(
        codes.iter().all(|c| *c == tonic::Code::Unauthenticated),
        "{codes:?}"
    );

    // The Python client from proto/: refused without the token, served with it.
    if let Some(text) = python_client(&dir, &url, &["--ca", &ca, "--token", &token]) {
        assert!(
            text.contains("status without token: UNAUTHENTICATED"),
            "{text}"
        );
        assert!(text.contains("scenario=2u1o"), "{text}");
        assert!(text.contains("no key: PERMISSION_DENIED"), "{text}");
    }
    drop((l, w));

    // Mutual TLS: a client certificate signed by the CA is required (a run folder of its own).
    let mdir = dir.join("mtls");
    std::fs::create_dir_all(&mdir).unwrap();
    let (l, _, url) = tls_learner(&mdir, &["--tls-client-ca", &ca]);
    assert!(maca_tests::status_with(&url, &["--tls-ca", &ca]).is_none());
    let (ccert, ckey) = (f("client.pem"), f("client.key"));
    let mutual = [
        "--tls-ca",
        ca.as_str(),
        "--tls-cert",
        &ccert,
        "--tls-key",
        &ckey,
    ];
    let w = worker_with(&mdir, &url, "grpc", "mtls-worker", &mutual);
    wait_for(Duration::from_secs(120), || {
        maca_tests::status_with(&url, &mutual).filter(|s| u(s, "updates") > 0)
    })
    .unwrap_or_else(|| {
        panic!(
            "no training over mutual TLS:\n{}\n{}",
            l.output(),
            w.output()
        )
    });
    drop((l, w));
}

/// A plain HTTP/1.1 GET of `path` from `addr`; the whole response as text.
fn http_get(addr: &str, path: &str) -> String {
    use std::io::{Read, Write};
    let Ok(mut s) = std::net::TcpStream::connect(addr) else {
        return String::new();
    };
    let _ = s.set_read_timeout(Some(Duration::from_secs(5)));
    let _ = write!(s, "GET {path} HTTP/1.1\r\nHost: {addr}\r\n\r\n");
    let mut out = String::new();
    let _ = s.read_to_string(&mut out);
    out
}
