//! The service's refusals without a socket: Register's checks and [`State::accept`]'s, called
//! directly on a [`State`] the way the RPC handlers and the shm reader call them.

use std::sync::atomic::AtomicU64;
use std::sync::mpsc::{Receiver, sync_channel};
use std::sync::{Arc, Mutex};

use maca_learner::TrainConfig;
use maca_learner::driver::Experience;
use maca_proto::v1::learner_server::Learner;
use maca_proto::v1::{
    EpisodeSummary as PbEpisode, ExperienceChunk, PolicyUpdate, TrainingState,
    Transport as PbTransport, WorkerHello,
};
use maca_sim::Scenario;
use tokio::sync::watch;
use tonic::{Code, Request};

use crate::{LearnerService, Refusal, SEED_BLOCK, ServiceOptions, State, Wiring};

struct Fixture {
    state: Arc<State>,
    svc: LearnerService,
    _rx: Receiver<Experience>,
    _policy: watch::Sender<Arc<PolicyUpdate>>,
}

fn fixture(shm: bool, max_workers: usize) -> Fixture {
    let scenario = Scenario::named("2u1o").unwrap();
    let mut opts = ServiceOptions::local(
        "127.0.0.1:0".parse().unwrap(),
        std::path::Path::new("/nonexistent/run"),
        shm,
    );
    opts.run_id = "run-a".to_owned();
    opts.max_workers = max_workers;
    let (policy_tx, policy) = watch::channel(Arc::new(PolicyUpdate {
        version: 3,
        ..Default::default()
    }));
    let (tx, rx) = sync_channel(4);
    let state = Arc::new(
        State::new(
            &opts,
            scenario,
            &TrainConfig::default(),
            Wiring {
                driver: Arc::new(Mutex::new(Default::default())),
                next_env_seed: Arc::new(AtomicU64::new(1000)),
                policy,
                shutdown: Default::default(),
                tx,
            },
        )
        .unwrap(),
    );
    Fixture {
        svc: LearnerService::new(Arc::clone(&state)),
        state,
        _rx: rx,
        _policy: policy_tx,
    }
}

fn hello() -> WorkerHello {
    WorkerHello {
        host: "h".into(),
        envs: 2,
        transport_kind: PbTransport::Grpc.into(),
        protocol: maca_proto::PROTOCOL_VERSION,
        ..Default::default()
    }
}

fn register(f: &Fixture, h: WorkerHello) -> Result<maca_proto::v1::WorkerConfig, tonic::Status> {
    let rt = tokio::runtime::Builder::new_current_thread()
        .build()
        .unwrap();
    rt.block_on(f.svc.register(Request::new(h)))
        .map(|r| r.into_inner())
}

/// A valid one-step 2U1O chunk (zeros, action 0) of `worker`.
fn chunk(worker: u64) -> ExperienceChunk {
    let (n, dim) = (2, Scenario::named("2u1o").unwrap().layout().dim);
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

fn refused(f: &Fixture, r: Refusal) -> u64 {
    f.state.refusals.counts()[r as usize].1
}

#[test]
fn register_admits_a_good_hello_with_its_own_key_and_seed_block() {
    let f = fixture(false, 4);
    let a = register(&f, hello()).unwrap();
    let b = register(&f, hello()).unwrap();
    assert_eq!((a.worker_id, b.worker_id), (1, 2));
    assert_eq!(
        (a.first_env_seed, b.first_env_seed),
        (1000, 1000 + SEED_BLOCK)
    );
    assert_eq!(a.worker_key.len(), 32);
    assert_ne!(a.worker_key, b.worker_key);
    assert_eq!(
        (a.run_id.as_str(), a.scenario_name.as_str()),
        ("run-a", "2u1o")
    );
    assert_eq!(a.policy_version, 3);
    assert!(
        a.shm_experience_service.is_empty(),
        "a gRPC worker gets no shm names"
    );
    let acting: maca_policy::acting::ActingConfig =
        serde_json::from_str(&a.train_config_json).unwrap();
    assert_eq!(acting.seed, 0);
}

#[test]
fn register_refuses_each_bad_field_and_admits_nobody() {
    let f = fixture(false, 4);
    let long = "x".repeat(crate::MAX_NAME_BYTES + 1);
    let mut other_layout = crate::layout_to_pb(&Scenario::named("2u1o").unwrap().layout());
    other_layout.k_obstacles += 1;
    other_layout.dim += other_layout.slot;
    let cases: Vec<(WorkerHello, Code, &str)> = vec![
        (
            WorkerHello {
                host: long.clone(),
                ..hello()
            },
            Code::InvalidArgument,
            "host is 256 bytes",
        ),
        (
            WorkerHello {
                run_id: long,
                ..hello()
            },
            Code::InvalidArgument,
            "run_id",
        ),
        (
            WorkerHello {
                protocol: 999,
                ..hello()
            },
            Code::FailedPrecondition,
            "protocol 999",
        ),
        // A worker of the protocol before the transport enum: refused by number.
        (
            WorkerHello {
                protocol: 2,
                ..hello()
            },
            Code::FailedPrecondition,
            "protocol 2 is not spoken here (the learner speaks 3)",
        ),
        (
            WorkerHello {
                run_id: "run-b".into(),
                ..hello()
            },
            Code::FailedPrecondition,
            "not 'run-b'",
        ),
        (
            WorkerHello {
                scenario: "3u1o".into(),
                ..hello()
            },
            Code::FailedPrecondition,
            "--scenario 2u1o",
        ),
        (
            WorkerHello {
                layout: Some(other_layout),
                ..hello()
            },
            Code::FailedPrecondition,
            "layout mismatch",
        ),
        (
            WorkerHello { envs: 0, ..hello() },
            Code::InvalidArgument,
            "1..=4096",
        ),
        (
            WorkerHello {
                envs: 4097,
                ..hello()
            },
            Code::InvalidArgument,
            "got 4097",
        ),
        (
            WorkerHello {
                transport_kind: PbTransport::Shm.into(),
                ..hello()
            },
            Code::FailedPrecondition,
            "does not serve shared memory",
        ),
        (
            WorkerHello {
                transport_kind: 7,
                ..hello()
            },
            Code::InvalidArgument,
            "unknown transport_kind 7",
        ),
        // Clients built from an older .proto name the transport as text.
        (
            WorkerHello {
                transport: "shm".into(),
                transport_kind: 0,
                ..hello()
            },
            Code::FailedPrecondition,
            "does not serve shared memory",
        ),
        (
            WorkerHello {
                transport: "udp".into(),
                transport_kind: 0,
                ..hello()
            },
            Code::InvalidArgument,
            "unknown transport 'udp'",
        ),
    ];
    for (h, code, says) in cases {
        let e = register(&f, h).unwrap_err();
        assert_eq!(e.code(), code, "{}", e.message());
        assert!(
            e.message().contains(says),
            "{} (wanted {says})",
            e.message()
        );
    }
    assert_eq!(f.state.status().workers.len(), 0);
}

#[test]
fn register_stops_at_max_workers_and_shm_is_offered_where_served() {
    let f = fixture(true, 2);
    let shm = register(
        &f,
        WorkerHello {
            transport_kind: PbTransport::Shm.into(),
            ..hello()
        },
    )
    .unwrap();
    assert!(!shm.shm_experience_service.is_empty() && !shm.shm_policy_service.is_empty());
    register(&f, hello()).unwrap();
    let e = register(&f, hello()).unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    assert!(e.message().contains("--max-workers"), "{}", e.message());
    let s = f.state.status();
    let transports: Vec<&str> = s.workers.iter().map(|w| w.transport.as_str()).collect();
    assert_eq!(transports, ["shm", "grpc"]);
    assert_eq!(s.transport, "shm");
    // The same as enums; a text hello ("grpc", an older client) is a gRPC worker too.
    let kinds: Vec<PbTransport> = s.workers.iter().map(|w| w.transport_kind()).collect();
    assert_eq!(kinds, [PbTransport::Shm, PbTransport::Grpc]);
    assert_eq!(s.transport_kind(), PbTransport::Shm);
    assert_eq!(s.state, "waiting for data");
    assert_eq!(s.training_state(), TrainingState::WaitingForData);
    let f = fixture(true, 2);
    let text = WorkerHello {
        transport: "grpc".into(),
        transport_kind: 0,
        ..hello()
    };
    register(&f, text).unwrap();
    assert_eq!(
        f.state.status().workers[0].transport_kind(),
        PbTransport::Grpc
    );
}

#[test]
fn accept_refuses_and_counts_each_bad_chunk_keeping_nothing() {
    let f = fixture(false, 4);
    let id = register(&f, hello()).unwrap().worker_id;
    // Unknown worker.
    let e = f.state.accept(&chunk(99)).unwrap_err();
    assert!(e.message().contains("unknown worker 99"), "{}", e.message());
    assert_eq!(refused(&f, Refusal::UnknownWorker), 1);
    // A policy version the learner never published (it is at 3).
    let c = ExperienceChunk {
        policy_version: 4,
        ..chunk(id)
    };
    assert!(f.state.accept(&c).unwrap_err().message().contains("newer"));
    assert_eq!(refused(&f, Refusal::PolicyVersion), 1);
    // Sizes that do not add up.
    let c = ExperienceChunk {
        actions: vec![0; 4],
        ..chunk(id)
    };
    f.state.accept(&c).unwrap_err();
    assert_eq!(refused(&f, Refusal::Malformed), 1);
    // A reward no 2U1O step can produce (finite, absurd).
    let c = ExperienceChunk {
        rewards: 1e9f32.to_le_bytes().to_vec(),
        ..chunk(id)
    };
    f.state.accept(&c).unwrap_err();
    assert_eq!(refused(&f, Refusal::OutOfBounds), 1);
    // An episode summary without an episode end.
    let c = ExperienceChunk {
        episodes: vec![PbEpisode {
            episode_return: 1.0,
            steps: 5,
            ..Default::default()
        }],
        ..chunk(id)
    };
    assert!(
        f.state
            .accept(&c)
            .unwrap_err()
            .message()
            .contains("episode summaries")
    );
    assert_eq!(refused(&f, Refusal::Summary), 1);
    assert_eq!(f.state.refusals.total(), 5);
    let s = f.state.status();
    assert_eq!((s.chunks_accepted, s.workers[0].transitions), (0, 0));
    assert_eq!(
        s.workers[0].chunks_refused, 4,
        "the unknown worker's chunk is nobody's"
    );
    // And a good one passes, counted for its worker.
    let e = f.state.accept(&chunk(id)).unwrap();
    assert_eq!(e.chunk.len(), 1);
    let s = f.state.status();
    assert_eq!((s.chunks_accepted, s.workers[0].transitions), (1, 1));
}
