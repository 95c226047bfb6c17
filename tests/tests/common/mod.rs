//! Helpers shared by the real-process service tests (`service.rs`, `hardening.rs`).

#![allow(
    dead_code,
    unreachable_pub,
    clippy::unwrap_used,
    clippy::expect_used,
    clippy::panic
)]

use std::path::{Path, PathBuf};
use std::sync::Mutex;
use std::time::Duration;

use maca_proto::v1::learner_client::LearnerClient;
use maca_proto::v1::{ExperienceChunk, WorkerHello};
use maca_tests::{Proc, status, wait_for};
use serde_json::Value;

pub static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|e| e.into_inner())
}

/// What iceoryx2 and our run locks keep on this host: /dev/shm (shared memory, run locks) and
/// /tmp/iceoryx2 (node and service records), as paths with their sizes.
pub fn shm_files() -> std::collections::BTreeMap<PathBuf, u64> {
    fn walk(dir: &Path, out: &mut std::collections::BTreeMap<PathBuf, u64>) {
        let Ok(entries) = std::fs::read_dir(dir) else {
            return;
        };
        for e in entries.flatten() {
            let p = e.path();
            match e.metadata() {
                Ok(m) if m.is_dir() => walk(&p, out),
                // iceoryx2's one management record per host (16 bytes), kept by design.
                Ok(_) if p.to_string_lossy().ends_with(".global_mgmt") => {}
                Ok(m) => {
                    out.insert(p, m.len());
                }
                Err(_) => {}
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk(Path::new("/dev/shm"), &mut out);
    walk(Path::new("/tmp/iceoryx2"), &mut out);
    out
}

/// Checks that a test leaves /dev/shm and /tmp/iceoryx2 as it found them: take it after
/// `serial()` (the shared-memory tests of one binary run one at a time, and cargo runs the test
/// binaries one after another), call [`ShmHygiene::check`] once the test's processes are gone.
/// Processes the test killed with SIGKILL cannot clean up after themselves; their dead nodes
/// and run locks are removed first, as the next learner does on start.
pub struct ShmHygiene(std::collections::BTreeMap<PathBuf, u64>);

impl ShmHygiene {
    pub fn start() -> Self {
        Self(shm_files())
    }

    pub fn check(self, procs: impl FnOnce()) {
        procs();
        // A killed process's node is dead only once the kernel has released its locks, which
        // takes a moment on a loaded machine: clean up again on every look.
        let after = wait_for(Duration::from_secs(10), || {
            let _ = maca_transport::shm::cleanup_dead_nodes();
            maca_transport::shm::remove_stale_run_locks();
            let now = shm_files();
            now.keys().all(|p| self.0.contains_key(p)).then_some(now)
        });
        if after.is_none() {
            let now = shm_files();
            let left: Vec<String> = now
                .iter()
                .filter(|(p, _)| !self.0.contains_key(*p))
                .map(|(p, n)| format!("{} ({n} bytes)", p.display()))
                .collect();
            panic!("the test left {} shared-memory files: {left:?}", left.len());
        }
    }
}

/// Starts a learner on `listen` (port 0 for a fresh one); returns it and its URL.
pub fn learner(dir: &Path, listen: &str, transport: &str, extra: &[&str]) -> (Proc, String) {
    let addr_file = dir.join("addr");
    let _ = std::fs::remove_file(&addr_file);
    let run = dir.join("run");
    let mut args = vec![
        "--listen",
        listen,
        "--addr-file",
        addr_file.to_str().unwrap(),
        "--out",
        run.to_str().unwrap(),
        "--transport",
        transport,
        "--eval-every",
        "4s",
        "--checkpoint-every",
        "2s",
    ];
    args.extend_from_slice(extra);
    let n = std::fs::read_dir(dir).map(|d| d.count()).unwrap_or(0);
    let p = Proc::start("learner", &args, dir.join(format!("learner-{n}.log")));
    let addr = wait_for(Duration::from_secs(30), || {
        std::fs::read_to_string(&addr_file)
            .ok()
            .filter(|s| s.ends_with('\n'))
    })
    .unwrap_or_else(|| panic!("the learner did not start:\n{}", p.output()));
    (p, format!("http://{}", addr.trim()))
}

pub fn worker(dir: &Path, url: &str, transport: &str, host: &str) -> Proc {
    worker_with(dir, url, transport, host, &["--envs", "4"])
}

/// A worker with `extra` flags after the usual ones.
pub fn worker_with(dir: &Path, url: &str, transport: &str, host: &str, extra: &[&str]) -> Proc {
    let mut args = vec![
        "--learner",
        url,
        "--transport",
        transport,
        "--host",
        host,
        "--max-backoff",
        "500ms",
    ];
    args.extend_from_slice(extra);
    Proc::start(
        "rollout-worker",
        &args,
        dir.join(format!(
            "{host}-{}.log",
            std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_nanos())
                .unwrap_or(0)
        )),
    )
}

/// Resident memory of process `pid` in MiB (Linux), from /proc.
pub fn rss_mib(pid: u32) -> f64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    text.lines()
        .find(|l| l.starts_with("VmRSS:"))
        .and_then(|l| l.split_whitespace().nth(1))
        .and_then(|kb| kb.parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// Open file descriptors of process `pid` (Linux).
pub fn fds(pid: u32) -> usize {
    std::fs::read_dir(format!("/proc/{pid}/fd")).map_or(0, |d| d.count())
}

pub fn u(s: &Value, k: &str) -> u64 {
    s[k].as_u64().unwrap_or(0)
}

pub fn hosts(s: &Value) -> Vec<String> {
    s["workers"]
        .as_array()
        .map(|w| {
            w.iter()
                .map(|x| x["host"].as_str().unwrap_or("").to_owned())
                .collect()
        })
        .unwrap_or_default()
}

/// Waits until `pred` holds for the status; panics with the last status and the logs.
pub fn until(
    url: &str,
    what: &str,
    secs: u64,
    logs: &[&Proc],
    pred: impl Fn(&Value) -> bool,
) -> Value {
    let mut last = None;
    wait_for(Duration::from_secs(secs), || {
        let s = status(url)?;
        let ok = pred(&s);
        last = Some(s.clone());
        ok.then_some(s)
    })
    .unwrap_or_else(|| {
        let out: Vec<String> = logs.iter().map(|p| p.output()).collect();
        panic!(
            "timed out waiting for {what}; last status {last:?}\nlogs:\n{}",
            out.join("\n---\n")
        )
    })
}

pub fn tmp() -> (tempfile::TempDir, PathBuf) {
    let t = tempfile::tempdir().unwrap();
    let p = t.path().to_path_buf();
    (t, p)
}

/// Runs `f` with a gRPC client of `url` on a fresh single-threaded runtime.
pub fn with_client<T, F: Future<Output = T>>(
    url: &str,
    f: impl FnOnce(LearnerClient<tonic::transport::Channel>) -> F,
) -> T {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async { f(LearnerClient::connect(url.to_owned()).await.unwrap()).await })
}

/// A registration: the worker id and the key that goes with it.
#[derive(Debug, Clone)]
pub struct Registered {
    pub id: u64,
    pub key: String,
}

/// Sends `chunks` on one PushExperience stream with `who`'s key and returns the status code.
pub fn push(url: &str, who: &Registered, chunks: Vec<ExperienceChunk>) -> tonic::Code {
    push_with_key(url, Some(&who.key), chunks)
}

/// Sends `chunks` with the worker key `key` (or none) and returns the status code.
pub fn push_with_key(url: &str, key: Option<&str>, chunks: Vec<ExperienceChunk>) -> tonic::Code {
    let key = key.map(str::to_owned);
    with_client(url, |mut c| async move {
        let mut req = tonic::Request::new(tokio_stream_iter(chunks));
        if let Some(k) = key {
            req.metadata_mut()
                .insert("x-maca-worker-key", k.parse().unwrap());
        }
        match c.push_experience(req).await {
            Ok(_) => tonic::Code::Ok,
            Err(e) => e.code(),
        }
    })
}

pub fn tokio_stream_iter(
    chunks: Vec<ExperienceChunk>,
) -> impl tonic::codegen::tokio_stream::Stream<Item = ExperienceChunk> + Send + 'static {
    tonic::codegen::tokio_stream::iter(chunks)
}

/// Registers a test client (it never opens its weight stream, so the learner drops it after
/// 10 s).
pub fn register(url: &str) -> Registered {
    with_client(url, |mut c| async move {
        let cfg = c
            .register(WorkerHello {
                host: "test-client".into(),
                envs: 1,
                transport: "grpc".into(),
                protocol: maca_proto::PROTOCOL_VERSION,
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(cfg.worker_key.len(), 32, "a 128-bit key");
        Registered {
            id: cfg.worker_id,
            key: cfg.worker_key,
        }
    })
}

/// A valid one-step chunk of 2U1O for `worker` (every value zero, action 0).
pub fn chunk_2u1o(who: &Registered) -> ExperienceChunk {
    chunk_2u1o_tagged(who.id)
}

/// [`chunk_2u1o`] tagged with any worker id.
pub fn chunk_2u1o_tagged(worker: u64) -> ExperienceChunk {
    let sc = maca_sim::Scenario::named("2u1o").unwrap();
    let (n, dim) = (sc.n_uavs, sc.layout().dim);
    ExperienceChunk {
        worker_id: worker,
        policy_version: 0,
        envs: 1,
        steps: 1,
        n_uavs: n as u32,
        obs_dim: dim as u32,
        obs: vec![0; 2 * n * dim * 4],
        actions: vec![0; n * 4],
        eas: vec![0; n],
        rewards: vec![0; 4],
        done: vec![0],
        ..Default::default()
    }
}

/// Runs tests/py/client.py (stubs generated from proto/ by grpc_tools) against `url` with
/// `extra` flags and returns its stdout; `None` when python3 with grpcio is missing and
/// `MACA_REQUIRE_PYTHON_GRPC` is unset (CI sets it).
pub fn python_client(dir: &Path, url: &str, extra: &[&str]) -> Option<String> {
    let has = std::process::Command::new("python3")
        .args(["-c", "import grpc, grpc_tools"])
        .status()
        .is_ok_and(|s| s.success());
    if !has {
        assert!(
            std::env::var_os("MACA_REQUIRE_PYTHON_GRPC").is_none(),
            "python3 with grpcio and grpcio-tools is required (pip install grpcio grpcio-tools)"
        );
        // Straight to the process's stderr, past libtest's capture, so the skip shows in the
        // test run's output without --nocapture.
        let _ = std::io::Write::write_all(
            &mut std::io::stderr(),
            b"SKIPPED the Python gRPC client test: python3 with grpcio and grpcio-tools is not \
              installed (pip install grpcio grpcio-tools; CI requires it)\n",
        );
        return None;
    }
    // Stubs as top-level modules (`learner_pb2`): generated under the proto's own path they
    // would be a package `maca.v1`, which the installed `maca` wheel (python/) shadows.
    let proto = Path::new(env!("CARGO_MANIFEST_DIR")).join("../proto/maca/v1");
    let gen_dir = dir.join("py");
    std::fs::create_dir_all(&gen_dir).unwrap();
    let st = std::process::Command::new("python3")
        .args(["-m", "grpc_tools.protoc", "-I"])
        .arg(&proto)
        .arg(format!("--python_out={}", gen_dir.display()))
        .arg(format!("--grpc_python_out={}", gen_dir.display()))
        .arg(proto.join("learner.proto"))
        .status()
        .unwrap();
    assert!(st.success(), "protoc (grpc_tools) failed");
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("py/client.py");
    let target = url
        .trim_start_matches("http://")
        .trim_start_matches("https://");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(target)
        .args(["--protocol", &maca_proto::PROTOCOL_VERSION.to_string()])
        .args(extra)
        .env("PYTHONPATH", &gen_dir)
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "python client failed:\n{text}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(text)
}
