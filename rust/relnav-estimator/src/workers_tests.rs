//! The dispatcher with a recording outlet: isolation between targets, admission, slots and
//! queues bounded, timers.

use super::*;
use relnav_wire::{CameraPose, Configure, EndOfRun, InitMode, RunPhase};

use crate::outlet::Outgoing;
use crate::testkit::{configure, configure_for, poses, poses_for, statuses, FILTERS};

/// Everything published, with the time it went out.
#[derive(Default)]
struct Recorder {
    out: Mutex<Vec<(Instant, bool, Outgoing)>>,
}

struct RecTarget(Arc<Recorder>);

impl TargetOutlet for RecTarget {
    fn publish(&mut self, outs: Vec<Outgoing>) {
        let now = Instant::now();
        lock(&self.0.out).extend(outs.into_iter().map(|o| (now, false, o)));
    }
}

struct RecOutlets(Arc<Recorder>);

impl Outlets for RecOutlets {
    fn for_target(&self, _target: TargetId) -> Box<dyn TargetOutlet> {
        Box::new(RecTarget(self.0.clone()))
    }
    fn transient(&self, outs: Vec<Outgoing>) {
        let now = Instant::now();
        lock(&self.0.out).extend(outs.into_iter().map(|o| (now, true, o)));
    }
}

fn settings(max_targets: usize) -> Settings {
    Settings {
        max_targets,
        end_wait: Duration::from_millis(50),
        state_timeout: None,
        linger: Duration::ZERO,
        warnings_per_s: 10,
        answers_per_s: 0,
        workers: 2,
        limits: Limits::default(),
    }
}

fn start(s: Settings) -> (Dispatcher, Arc<Recorder>) {
    let rec = Arc::new(Recorder::default());
    (Dispatcher::start(s, Arc::new(RecOutlets(rec.clone())), Box::new(|| {})), rec)
}

fn outs_of(rec: &Recorder, target: &str) -> Vec<Outgoing> {
    lock(&rec.out).iter().filter(|(_, _, o)| o.target.as_str() == target).map(|(_, _, o)| o.clone()).collect()
}

fn wait_for(what: &str, mut pred: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(20);
    while !pred() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

fn end(target: &str, run_id: u64, sent: u64) -> Vec<u8> {
    EndOfRun { target: TargetId::new(target).unwrap(), run_id, sent, shutdown: false }.encode()
}

/// Target B's poses each cost tens of ms of filter work (2 000 substeps of each of the three
/// filters); target A's poses, sent while B's queue is full of them, are all answered well
/// before B's are: another worker serves A, and the receiving side never waits.
#[test]
fn a_slow_target_does_not_delay_another() {
    let (d, rec) = start(settings(8));
    let mut cb = configure_for("b", 2);
    cb.max_substep_s = 1e-5; // 20 ms between poses: 2 000 substeps each
    d.submit(Inbound::Control, "b", &cb.encode());
    d.submit(Inbound::Control, "t0", &configure(InitMode::Given).encode());
    wait_for("both configured", || statuses(&outs_of(&rec, "b")).len() == 1 && statuses(&outs_of(&rec, "t0")).len() == 1);
    let t0 = Instant::now();
    for p in poses_for("b", 40) {
        d.submit(Inbound::Pose, "b", &p.encode());
    }
    let submitted_b = t0.elapsed();
    for p in poses(40) {
        d.submit(Inbound::Pose, "t0", &p.encode());
    }
    let submitted = t0.elapsed();
    wait_for("A's estimates", || outs_of(&rec, "t0").len() == 1 + 40 * FILTERS);
    let a_done = t0.elapsed();
    wait_for("B's estimates", || outs_of(&rec, "b").len() == 1 + 40 * FILTERS);
    let b_done = t0.elapsed();
    assert!(
        submitted_b < Duration::from_millis(200),
        "queueing B's poses took {submitted_b:?}: the receiving side did filter work"
    );
    assert!(submitted < Duration::from_millis(300));
    assert!(a_done * 3 < b_done, "A done after {a_done:?}, B after {b_done:?}: A waited for B");
    d.finish(Duration::from_secs(5));
}

/// Junk for many new target ids (garbage, unconfigured poses, end-of-runs, configurations of
/// other targets) takes no slot; a real configuration then gets one even with one slot.
#[test]
fn only_a_valid_configuration_takes_a_slot() {
    let (d, rec) = start(settings(1));
    let p = poses(1)[0];
    for i in 0..1100 {
        let name = format!("junk{i}");
        d.submit(Inbound::Pose, &name, &[1, 2, 3]);
        d.submit(Inbound::Control, &name, &[9; 100]);
        d.submit(Inbound::Pose, &name, &CameraPose { target: TargetId::new(&name).unwrap(), ..p }.encode());
        d.submit(Inbound::Control, &name, &end(&name, 1, 0));
        d.submit(Inbound::Control, &name, &configure_for("other", 1).encode()); // target differs from the key
    }
    assert_eq!(d.target_count(), 0, "junk took a slot");
    let t = d.totals();
    assert_eq!((t.unserved, t.rejected, t.refused_targets), (5500, 5500, 0));
    d.submit(Inbound::Control, "t0", &configure(InitMode::Given).encode());
    wait_for("configured", || statuses(&outs_of(&rec, "t0")).first().is_some_and(|s| s.phase == RunPhase::Configured));
    // every junk control payload was answered, once, without keeping a publisher
    let answers = lock(&rec.out).iter().filter(|(_, transient, o)| *transient && o.target.as_str().starts_with("junk")).count();
    assert_eq!(answers, 3300);
    // a second target finds the only slot taken: refused, answered, counted
    d.submit(Inbound::Control, "t1", &configure_for("t1", 3).encode());
    let s = statuses(&outs_of(&rec, "t1"));
    assert_eq!((s.len(), s[0].phase, s[0].reason), (1, RunPhase::ConfigRefused, Reason::TooManyTargets.code() as u8));
    assert_eq!(d.totals().refused_targets, 1);
    d.finish(Duration::from_secs(5));
}

/// A target whose run ends is no longer served: its slot is free for the next, and its late
/// payloads are refused as unserved.
#[test]
fn a_finished_run_frees_its_slot() {
    let (d, rec) = start(settings(1));
    d.submit(Inbound::Control, "t0", &configure(InitMode::Given).encode());
    for p in poses(5) {
        d.submit(Inbound::Pose, "t0", &p.encode());
    }
    d.submit(Inbound::Control, "t0", &end("t0", 7, 5));
    wait_for("the final status", || statuses(&outs_of(&rec, "t0")).iter().any(|s| s.phase == RunPhase::Finished));
    wait_for("the slot freed", || d.target_count() == 0);
    d.submit(Inbound::Control, "t1", &configure_for("t1", 3).encode());
    wait_for("t1 configured", || statuses(&outs_of(&rec, "t1")).first().is_some_and(|s| s.phase == RunPhase::Configured));
    let before = d.totals().unserved;
    d.submit(Inbound::Pose, "t0", &poses(6)[5].encode());
    assert_eq!(d.totals().unserved, before + 1);
    d.finish(Duration::from_secs(5));
}

/// A target's queue is bounded: poses beyond `queue_per_target` while its worker is busy are
/// refused (`queue_full`) and counted in its run, and the run still closes with exact counters.
#[test]
fn a_full_queue_refuses_and_counts() {
    let mut s = settings(4);
    s.workers = 1;
    s.limits.queue_per_target = 8;
    let (d, rec) = start(s);
    let mut c = configure(InitMode::Given);
    c.max_substep_s = 1e-5; // each pose ~10 ms of work: the queue fills
    d.submit(Inbound::Control, "t0", &c.encode());
    for p in poses(100) {
        d.submit(Inbound::Pose, "t0", &p.encode());
    }
    let full = d.totals().queue_full;
    assert!(full > 50, "only {full} refused");
    d.submit(Inbound::Control, "t0", &end("t0", 7, 100));
    wait_for("the final status", || statuses(&outs_of(&rec, "t0")).iter().any(|s| s.phase == RunPhase::Finished));
    let st = *statuses(&outs_of(&rec, "t0")).last().unwrap();
    assert_eq!((st.received, st.missing), (100, 0));
    // the end-of-run itself may meet the full queue on a slow machine (the run then closes on
    // its timer): compare with every refusal counted, not only the poses'
    let all = d.totals().queue_full;
    assert!(all == full || all == full + 1, "{all} refused in all, {full} of them poses");
    assert_eq!(st.rejected_by_reason[Reason::QueueFull.code()], all);
    assert_eq!(st.rejected, all);
    d.finish(Duration::from_secs(5));
}

/// With a linger time, a target whose run ended keeps its slot that long (a new run of it
/// is served even when every other slot is taken), then frees it.
#[test]
fn a_finished_target_lingers_then_frees_its_slot() {
    let mut s = settings(2);
    s.linger = Duration::from_millis(400);
    let (d, rec) = start(s);
    d.submit(Inbound::Control, "t0", &configure(InitMode::Given).encode());
    d.submit(Inbound::Control, "t0", &end("t0", 7, 0));
    wait_for("t0 finished", || statuses(&outs_of(&rec, "t0")).iter().any(|s| s.phase == RunPhase::Finished));
    d.submit(Inbound::Control, "t1", &configure_for("t1", 3).encode());
    d.submit(Inbound::Control, "t2", &configure_for("t2", 4).encode()); // no slot: t0 lingers
    wait_for("t2 refused", || !statuses(&outs_of(&rec, "t2")).is_empty());
    assert_eq!(statuses(&outs_of(&rec, "t2"))[0].phase, RunPhase::ConfigRefused);
    d.submit(Inbound::Control, "t0", &Configure { run_id: 8, ..configure(InitMode::Given) }.encode());
    wait_for("t0's second run", || statuses(&outs_of(&rec, "t0")).iter().any(|s| s.run_id == 8));
    d.submit(Inbound::Control, "t0", &end("t0", 8, 0));
    wait_for("t0 retired after lingering", || d.target_count() == 1);
    d.finish(Duration::from_secs(5));
}

/// A payload longer than any message is counted in its target's run without being queued.
#[test]
fn a_payload_too_large_is_counted_unread() {
    let (d, rec) = start(settings(4));
    d.submit(Inbound::Control, "t0", &configure(InitMode::Given).encode());
    d.too_large(Inbound::Pose, "t0", 50 << 20);
    d.too_large(Inbound::Control, "nobody", 2000);
    let ps = poses(3);
    for p in &ps {
        d.submit(Inbound::Pose, "t0", &p.encode());
    }
    d.submit(Inbound::Control, "t0", &end("t0", 7, 4));
    wait_for("the final status", || statuses(&outs_of(&rec, "t0")).iter().any(|s| s.phase == RunPhase::Finished));
    let st = *statuses(&outs_of(&rec, "t0")).last().unwrap();
    assert_eq!((st.received, st.rejected, st.rejected_by_reason[Reason::TooLarge.code()]), (4, 1, 1));
    assert_eq!(d.totals().too_large, 2);
    d.finish(Duration::from_secs(5));
}

/// A silent target is closed (final status out) and no longer served after the state
/// timeout; the end-of-run wait closes a run whose last poses never came.
#[test]
fn timers_close_silent_targets_and_overdue_runs() {
    let mut s = settings(4);
    s.state_timeout = Some(Duration::from_millis(300));
    let (d, rec) = start(s);
    d.submit(Inbound::Control, "t0", &configure(InitMode::Given).encode());
    d.submit(Inbound::Control, "t1", &configure_for("t1", 3).encode());
    for p in poses(4) {
        d.submit(Inbound::Pose, "t0", &p.encode());
    }
    d.submit(Inbound::Control, "t0", &end("t0", 7, 6)); // 6 announced, 4 sent: the wait runs out
    wait_for("t0's final status", || statuses(&outs_of(&rec, "t0")).iter().any(|s| s.phase == RunPhase::Finished));
    let st = *statuses(&outs_of(&rec, "t0")).last().unwrap();
    assert_eq!((st.received, st.missing), (4, 2));
    wait_for("t1 expired", || statuses(&outs_of(&rec, "t1")).iter().any(|s| s.phase == RunPhase::Finished));
    wait_for("both retired", || d.target_count() == 0);
    assert_eq!(d.totals().expired_targets, 1);
    d.finish(Duration::from_secs(5));
}

/// The process exit closes every run with its final status; an allowed shutdown request is
/// reported once.
#[test]
fn finish_closes_every_run_and_shutdown_is_signalled() {
    let mut s = settings(4);
    s.limits.allow_remote_shutdown = true;
    let rec = Arc::new(Recorder::default());
    let calls = Arc::new(AtomicUsize::new(0));
    let c2 = calls.clone();
    let d = Dispatcher::start(
        s,
        Arc::new(RecOutlets(rec.clone())),
        Box::new(move || {
            c2.fetch_add(1, Ordering::SeqCst);
        }),
    );
    d.submit(Inbound::Control, "t0", &configure(InitMode::Given).encode());
    d.submit(Inbound::Control, "t1", &configure_for("t1", 3).encode());
    d.submit(
        Inbound::Control,
        "t1",
        &EndOfRun { target: TargetId::new("t1").unwrap(), run_id: 3, sent: 0, shutdown: true }.encode(),
    );
    wait_for("the shutdown request", || d.shutdown_requested());
    assert_eq!(calls.load(Ordering::SeqCst), 1);
    let totals = d.finish(Duration::from_secs(5));
    assert!(statuses(&outs_of(&rec, "t0")).iter().any(|s| s.phase == RunPhase::Finished), "t0 closed at the exit");
    assert_eq!(totals.received, 3);
}

/// A flood of new target ids with valid configurations fills the slots and no more; the
/// warnings it causes stay within the log budget.
#[test]
fn a_flood_of_configurations_is_bounded_and_counted() {
    let (d, _rec) = start(settings(8));
    let n = 5_000u64;
    for i in 0..n {
        let name = format!("flood{i}");
        d.submit(Inbound::Control, &name, &configure_for(&name, 1).encode());
    }
    let t = d.totals();
    assert_eq!(d.target_count(), 8, "no more targets than the limit are served");
    assert_eq!(t.refused_targets, n - 8);
    assert!(t.warnings_suppressed >= n - 8 - 30, "only {} warnings suppressed", t.warnings_suppressed);
    d.finish(Duration::from_secs(5));
}

/// A flood of late poses (issue 18): target B, with a history of 64, sends 50 poses in order
/// and then 10 that are each older than all of them, so that every one makes the three
/// filters redo the 50 (100 substeps each, tens of ms of work per late pose); target A's 40
/// in-order poses, sent after B's flood, are all answered well before B's are (another
/// worker serves A), and B's flood is answered in full.
#[test]
fn a_flood_of_late_poses_does_not_delay_another_target() {
    use crate::testkit::estimates;
    use relnav_wire::FilterKind;

    let (d, rec) = start(settings(8));
    let mut cb = Configure { history_len: 64, ..configure_for("b", 2) };
    cb.init = InitMode::FromFirstMeasurement;
    cb.max_substep_s = 2e-4; // 20 ms between poses: 100 substeps each
    d.submit(Inbound::Control, "b", &cb.encode());
    d.submit(Inbound::Control, "t0", &configure(InitMode::Given).encode());
    wait_for("both configured", || statuses(&outs_of(&rec, "b")).len() == 1 && statuses(&outs_of(&rec, "t0")).len() == 1);
    let b_poses = poses_for("b", 50);
    let t0 = Instant::now();
    for p in &b_poses {
        d.submit(Inbound::Pose, "b", &p.encode());
    }
    for k in 0..10u64 {
        // between the first image and the second: everything after it is filtered again
        let late = CameraPose { seq: 50 + k, t_s: b_poses[0].t_s + 1e-3 * (k + 1) as f64, ..b_poses[1] };
        d.submit(Inbound::Pose, "b", &late.encode());
    }
    for p in poses(40) {
        d.submit(Inbound::Pose, "t0", &p.encode());
    }
    let submitted = t0.elapsed();
    wait_for("A's estimates", || outs_of(&rec, "t0").len() == 1 + 40 * FILTERS);
    let a_done = t0.elapsed();
    let answers = |kind| estimates(&outs_of(&rec, "b"), kind).iter().filter(|e| !e.revision).count();
    wait_for("B's answers", || FilterKind::ALL.iter().all(|k| answers(*k) == 60));
    let b_done = t0.elapsed();
    let b = outs_of(&rec, "b");
    for kind in FilterKind::ALL {
        let es = estimates(&b, kind);
        let late = es.iter().filter(|e| e.late).count();
        assert_eq!(late, 10, "{kind:?}: every late pose answered as late");
        assert!(es.iter().filter(|e| e.revision).count() >= 10 * 50, "{kind:?}: each late pose revised the images after it");
    }
    assert!(submitted < Duration::from_millis(300), "queueing took {submitted:?}: the receiving side did filter work");
    assert!(a_done * 3 < b_done, "A done after {a_done:?}, B after {b_done:?}: A waited for B's late poses");
    d.finish(Duration::from_secs(5));
}
