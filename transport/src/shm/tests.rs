use super::*;
use std::io::{BufRead, BufReader};
use std::process::{Command, Stdio};
use std::sync::atomic::AtomicUsize;
use std::sync::{Barrier, mpsc};

const WORKERS: usize = 4;

/// A run id no other test (or test process) uses.
fn unique_names(tag: &str) -> ShmNames {
    static COUNTER: AtomicUsize = AtomicUsize::new(0);
    let n = COUNTER.fetch_add(1, Ordering::Relaxed);
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    ShmNames::for_run(&format!("test-{tag}-{}-{n}-{nanos}", std::process::id()))
}

#[test]
fn a_run_id_is_locked_once_per_host() {
    let id = format!("lock-test-{}", std::process::id());
    let first = RunLock::acquire(&id).unwrap();
    let again = RunLock::acquire(&id).unwrap_err();
    assert!(again.to_string().contains("already served"), "{again}");
    assert!(RunLock::acquire(&format!("{id}-other")).is_ok());
    let path = first.path().to_path_buf();
    drop(first);
    assert!(!path.exists(), "a stopped learner leaves no lock file");
    let third = RunLock::acquire(&id).unwrap();
    // A lock file nobody holds (a learner killed with SIGKILL) is removed; a held one stays.
    let stale = RunLock::dir().join(format!("maca-run-stale-{}.lock", std::process::id()));
    std::fs::write(&stale, b"1 gone\n").unwrap();
    assert!(remove_stale_run_locks() >= 1);
    assert!(!stale.exists());
    assert!(third.path().exists());
    drop(third);
}

/// Payload `seq` of sender `sender`: a header, then words derived from both and the offset.
fn payload(sender: u8, seq: u32, len: usize) -> Vec<u8> {
    let mut v = vec![0u8; len.max(5)];
    v[0] = sender;
    v[1..5].copy_from_slice(&seq.to_le_bytes());
    let key = (u64::from(sender) << 32 | u64::from(seq)).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    for (i, word) in v[5..].chunks_mut(8).enumerate() {
        let x = key ^ (i as u64).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        word.copy_from_slice(&x.to_le_bytes()[..word.len()]);
    }
    v
}

fn header(p: &[u8]) -> (u8, u32) {
    (p[0], u32::from_le_bytes([p[1], p[2], p[3], p[4]]))
}

#[test]
fn names_for_run() {
    let names = ShmNames::for_run("r1");
    assert_eq!(names.experience, "maca/r1/experience");
    assert_eq!(names.policy, "maca/r1/policy");
    assert_eq!(ready_name(&names.policy), "maca/r1/policy/ready");
}

#[test]
fn experience_two_senders_arrive_intact_and_in_order() {
    const PER_SENDER: u32 = 200;
    // Includes sizes above the initial max slice length, which grow the pools.
    const SIZES: [usize; 7] = [5, 100, 4096, 65_536, 70_000, 300_000, 1_500_000];
    let names = unique_names("exp");
    let barrier = Arc::new(Barrier::new(3));
    // Dropping a sender unlinks its shared memory: senders wait for the receiver to finish.
    let done = Arc::new(Barrier::new(3));

    let receiver = {
        let (names, barrier, done) = (names.clone(), Arc::clone(&barrier), Arc::clone(&done));
        std::thread::spawn(move || {
            let mut rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
            barrier.wait();
            let mut next = [0u32; 2];
            let mut total = 0usize;
            let deadline = Instant::now() + Duration::from_secs(20);
            while total < 2 * PER_SENDER as usize {
                assert!(Instant::now() < deadline, "only {total} payloads arrived");
                total += rx
                    .receive(Duration::from_millis(200), |p| {
                        let (sender, seq) = header(p);
                        assert_eq!(seq, next[sender as usize], "sender {sender} out of order");
                        let len = SIZES[seq as usize % SIZES.len()];
                        assert_eq!(p, payload(sender, seq, len).as_slice());
                        next[sender as usize] += 1;
                    })
                    .unwrap();
            }
            assert_eq!(rx.receive(Duration::from_millis(50), |_| {}).unwrap(), 0);
            done.wait();
            next
        })
    };
    let senders: Vec<_> = (0..2u8)
        .map(|sender| {
            let (names, barrier, done) = (names.clone(), Arc::clone(&barrier), Arc::clone(&done));
            std::thread::spawn(move || {
                barrier.wait();
                let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
                for seq in 0..PER_SENDER {
                    let p = payload(sender, seq, SIZES[seq as usize % SIZES.len()]);
                    assert!(
                        tx.send(&p, Duration::from_secs(10)).unwrap(),
                        "not delivered"
                    );
                }
                done.wait();
            })
        })
        .collect();
    for s in senders {
        s.join().unwrap();
    }
    assert_eq!(receiver.join().unwrap(), [PER_SENDER; 2]);
}

#[test]
fn policy_late_joiner_gets_newest_then_updates() {
    let names = unique_names("pol");
    let mut publisher = PolicyPublisher::open(&names, WORKERS).unwrap();
    for v in 1..=5u8 {
        publisher.publish(&vec![v; 300_000]).unwrap();
    }
    let mut rx = PolicyReceiver::open(&names, WORKERS).unwrap();
    // History is handed over by the publisher when it updates its connections.
    publisher.update_connections().unwrap();
    assert_eq!(
        rx.wait(Duration::from_secs(2)).unwrap(),
        Some(vec![5; 300_000])
    );
    assert_eq!(rx.latest().unwrap(), None);

    publisher.publish(&[6; 10]).unwrap();
    assert_eq!(rx.wait(Duration::from_secs(2)).unwrap(), Some(vec![6; 10]));

    // Older unread weights are skipped; larger payloads than the initial slice work too.
    publisher.publish(&[7; 10]).unwrap();
    publisher.publish(&vec![8; 700_000]).unwrap();
    assert_eq!(rx.latest().unwrap(), Some(vec![8; 700_000]));
    assert_eq!(rx.wait(Duration::from_millis(50)).unwrap(), None);
}

#[test]
fn policy_wait_wakes_on_publish_from_another_thread() {
    let names = unique_names("polwake");
    let (ready_tx, ready_rx) = mpsc::channel();
    let worker = {
        let names = names.clone();
        std::thread::spawn(move || {
            let mut rx = PolicyReceiver::open(&names, WORKERS).unwrap();
            ready_tx.send(()).unwrap();
            let start = Instant::now();
            let got = rx.wait(Duration::from_secs(5)).unwrap();
            (got, start.elapsed())
        })
    };
    ready_rx.recv().unwrap();
    let mut publisher = PolicyPublisher::open(&names, WORKERS).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    publisher.publish(b"weights").unwrap();
    let (got, waited) = worker.join().unwrap();
    assert_eq!(got.as_deref(), Some(&b"weights"[..]));
    assert!(
        waited < Duration::from_secs(2),
        "woke only after {waited:?}"
    );
}

#[test]
fn send_without_receiver_is_not_delivered() {
    let names = unique_names("norx");
    let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
    let start = Instant::now();
    assert!(!tx.send(b"lost?", Duration::from_secs(5)).unwrap());
    assert!(start.elapsed() < Duration::from_secs(1));
    // Once a learner subscribes, sends are delivered.
    let mut rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
    assert!(tx.send(b"hello", Duration::from_secs(5)).unwrap());
    let mut got = Vec::new();
    assert_eq!(
        rx.receive(Duration::from_secs(2), |p| got.push(p.to_vec()))
            .unwrap(),
        1
    );
    assert_eq!(got, vec![b"hello".to_vec()]);
}

#[test]
fn send_times_out_when_learner_buffer_stays_full() {
    let names = unique_names("full");
    let mut rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
    let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
    // The learner reads once (which attaches it to the worker's connection), then stops.
    assert!(
        tx.send(&payload(0, 0, 100), Duration::from_secs(1))
            .unwrap()
    );
    assert_eq!(rx.receive(Duration::from_secs(1), |_| {}).unwrap(), 1);
    for seq in 1..=EXPERIENCE_BUFFER as u32 {
        assert!(
            tx.send(&payload(0, seq, 100), Duration::from_secs(1))
                .unwrap()
        );
    }
    let start = Instant::now();
    let err = tx
        .send(&payload(0, 999, 100), Duration::from_millis(200))
        .unwrap_err();
    let waited = start.elapsed();
    assert!(matches!(err, ShmError::Timeout { .. }), "{err}");
    assert!(
        waited >= Duration::from_millis(200),
        "gave up after {waited:?}"
    );
    assert!(
        waited < Duration::from_secs(2),
        "gave up only after {waited:?}"
    );
    // The timed-out payload was not delivered; the queued ones are intact.
    let mut seqs = Vec::new();
    rx.receive(Duration::from_secs(1), |p| seqs.push(header(p).1))
        .unwrap();
    assert_eq!(seqs, (1..=EXPERIENCE_BUFFER as u32).collect::<Vec<_>>());
    // With room again, sending works.
    assert!(
        tx.send(&payload(0, 1000, 100), Duration::from_secs(1))
            .unwrap()
    );
    let mut seqs = Vec::new();
    rx.receive(Duration::from_secs(1), |p| seqs.push(header(p).1))
        .unwrap();
    assert_eq!(seqs, vec![1000]);
}

#[test]
fn send_times_out_when_learner_never_reads() {
    let names = unique_names("neverread");
    let _rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
    let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
    // The learner never attaches to this worker; its buffer still takes 16 payloads.
    for seq in 0..EXPERIENCE_BUFFER as u32 {
        assert!(
            tx.send(&payload(0, seq, 100), Duration::from_secs(1))
                .unwrap()
        );
    }
    let start = Instant::now();
    let err = tx
        .send(&payload(0, 99, 100), Duration::from_millis(100))
        .unwrap_err();
    let waited = start.elapsed();
    assert!(matches!(err, ShmError::Timeout { .. }), "{err}");
    assert!(
        waited >= Duration::from_millis(100),
        "gave up after {waited:?}"
    );
    assert!(
        waited < Duration::from_secs(2),
        "gave up only after {waited:?}"
    );
}

#[test]
fn second_learner_is_refused() {
    let names = unique_names("twolearners");
    let _rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
    let err = ExperienceReceiver::open(&names, WORKERS).unwrap_err();
    assert!(
        matches!(
            err,
            ShmError::Full {
                what: "subscriber",
                ..
            }
        ),
        "{err}"
    );
    let _publisher = PolicyPublisher::open(&names, WORKERS).unwrap();
    let err = PolicyPublisher::open(&names, WORKERS).unwrap_err();
    assert!(
        matches!(
            err,
            ShmError::Full {
                what: "publisher",
                ..
            }
        ),
        "{err}"
    );
}

#[test]
fn larger_max_workers_than_the_service_is_incompatible() {
    let names = unique_names("compat");
    let _rx = ExperienceReceiver::open(&names, 2).unwrap();
    let err = ExperienceSender::open(&names, 64).unwrap_err();
    assert!(matches!(err, ShmError::Incompatible { .. }), "{err}");
}

/// Env var that makes [`child_learner`] run (in a child process of the kill test).
const CHILD_RUN_ENV: &str = "MACA_SHM_TEST_CHILD_RUN";

/// Not a test of its own: the learner process that `killed_learner_...` spawns and kills.
/// It reads one payload (which attaches it to the worker's connection), then stops reading.
#[test]
#[ignore = "run only as a child process of killed_learner_is_replaced_without_blocking_workers"]
fn child_learner() {
    let Ok(run) = std::env::var(CHILD_RUN_ENV) else {
        return;
    };
    let mut rx = ExperienceReceiver::open(&ShmNames::for_run(&run), WORKERS).unwrap();
    println!("CHILD-READY");
    let got = rx.receive(Duration::from_secs(10), |_| {}).unwrap();
    println!("CHILD-GOT-{got}");
    // Bounded, in case the parent died without killing us.
    std::thread::sleep(Duration::from_secs(10));
}

#[test]
fn killed_learner_is_replaced_without_blocking_workers() {
    let run = format!("test-kill-{}", std::process::id());
    let names = ShmNames::for_run(&run);
    let test_path = module_path!().split_once("::").map_or("", |(_, rest)| rest);
    let mut child = Command::new(std::env::current_exe().unwrap())
        .args([
            &format!("{test_path}::child_learner"),
            "--exact",
            "--ignored",
            "--nocapture",
        ])
        .env(CHILD_RUN_ENV, &run)
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(child.stdout.take().unwrap()).lines();
    let mut wait_for = |what: &str| {
        assert!(
            lines.any(|l| l.unwrap().contains(what)),
            "child learner did not print {what}"
        );
    };
    wait_for("CHILD-READY");

    // The worker's first payload reaches the child learner; then the child stops reading,
    // the worker fills its buffer and blocks on it.
    let (go_tx, go_rx) = mpsc::channel::<()>();
    let (step_tx, step_rx) = mpsc::channel::<()>();
    let (result_tx, result_rx) = mpsc::channel();
    let worker = {
        let names = names.clone();
        std::thread::spawn(move || {
            let mut tx = ExperienceSender::open(&names, WORKERS).unwrap();
            assert!(
                tx.send(&payload(1, 0, 1000), Duration::from_secs(1))
                    .unwrap()
            );
            go_rx.recv().unwrap();
            for seq in 1..=EXPERIENCE_BUFFER as u32 {
                assert!(
                    tx.send(&payload(1, seq, 1000), Duration::from_secs(1))
                        .unwrap()
                );
            }
            step_tx.send(()).unwrap();
            go_rx.recv().unwrap();
            let start = Instant::now();
            let blocked = tx.send(&payload(1, 100, 1000), Duration::from_secs(5));
            let waited = start.elapsed();
            go_rx.recv().unwrap();
            let after = tx.send(&payload(1, 101, 1000), Duration::from_secs(5));
            result_tx
                .send((blocked.unwrap(), waited, after.unwrap()))
                .unwrap();
            // Dropping the sender unlinks its shared memory: keep it until the learner read.
            go_rx.recv().unwrap();
        })
    };
    wait_for("CHILD-GOT-1");
    go_tx.send(()).unwrap();
    step_rx.recv().unwrap();
    child.kill().unwrap();
    child.wait().unwrap();
    go_tx.send(()).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    // The restarted learner cleans up the dead one, which releases the blocked worker.
    let mut rx = ExperienceReceiver::open(&names, WORKERS).unwrap();
    go_tx.send(()).unwrap();
    let (blocked, waited, after) = result_rx.recv().unwrap();
    assert!(
        waited < Duration::from_secs(4),
        "worker stayed blocked for {waited:?}"
    );
    assert!(after, "the new learner did not get the next payload");
    let mut seqs = Vec::new();
    rx.receive(Duration::from_secs(2), |p| seqs.push(header(p).1))
        .unwrap();
    go_tx.send(()).unwrap();
    worker.join().unwrap();
    // The blocked payload either counts as not delivered, or (when the new learner
    // subscribed before the worker looked again) went to the new learner: never both.
    let expected = if blocked { vec![100, 101] } else { vec![101] };
    assert_eq!(seqs, expected);
}

#[test]
fn cleanup_dead_nodes_runs() {
    // Nothing of ours is dead here; it must just succeed.
    cleanup_dead_nodes().unwrap();
}
