//! The target state machine against direct relnav-core calls, and each refusal with its reason.

use super::*;
use relnav_core::AnyFilter;
use relnav_wire::{Status, REASON_NAMES};

use crate::testkit::{configure, estimates, last_status, poses, statuses, FILTERS};

fn limits() -> Limits {
    Limits::default()
}

struct Harness {
    t: Target,
    limits: Limits,
    now: Instant,
    outs: Vec<Outgoing>,
    shutdown: bool,
    rejected: u64,
}

impl Harness {
    fn new(limits: Limits) -> Self {
        Self {
            t: Target::new(TargetId::new("t0").unwrap()),
            limits,
            now: Instant::now(),
            outs: Vec::new(),
            shutdown: false,
            rejected: 0,
        }
    }
    fn send(&mut self, ch: Inbound, payload: &[u8]) -> Vec<Outgoing> {
        let may_log = || true;
        let cx = Ctx { limits: &self.limits, now: self.now, end_wait: Duration::from_millis(50), may_log: &may_log };
        let fx = self.t.handle(ch, payload, &cx);
        self.shutdown |= fx.shutdown;
        self.rejected += fx.rejected;
        self.outs.extend(fx.outs.iter().cloned());
        fx.outs
    }
    fn pose(&mut self, p: &CameraPose) -> Vec<Outgoing> {
        self.send(Inbound::Pose, &p.encode())
    }
    fn control(&mut self, payload: &[u8]) -> Vec<Outgoing> {
        self.send(Inbound::Control, payload)
    }
    fn end(&mut self, run_id: u64, sent: u64, shutdown: bool) -> Vec<Outgoing> {
        self.control(&EndOfRun { target: TargetId::new("t0").unwrap(), run_id, sent, shutdown }.encode())
    }
}

/// Configure, the poses (each followed by its bad payloads), end of run: everything out.
fn run(c: &Configure, ps: &[CameraPose], bad: &[(usize, Vec<u8>)]) -> Vec<Outgoing> {
    let mut h = Harness::new(limits());
    h.control(&c.encode());
    let mut sent = 0;
    for (k, p) in ps.iter().enumerate() {
        h.pose(p);
        sent += 1;
        for (_, b) in bad.iter().filter(|(i, _)| *i == k) {
            h.send(Inbound::Pose, b);
            sent += 1;
        }
    }
    h.end(c.run_id, sent, false);
    h.outs
}

fn reason_count(s: &Status, r: Reason) -> u64 {
    s.rejected_by_reason[r.code()]
}

/// The estimates are bit for bit those of the core filters driven directly through the same
/// `process` call, for both initialisation modes; a row without an update (the initialising
/// one) is not accepted and has NIS 0.
#[test]
fn estimates_equal_direct_core_filter_calls() {
    let ps = poses(50);
    for init in [InitMode::Given, InitMode::FromFirstMeasurement] {
        let c = configure(init);
        let outs = run(&c, &ps, &[]);
        for kind in FilterKind::ALL {
            let got = estimates(&outs, kind);
            assert_eq!(got.len(), ps.len(), "{kind:?}: one estimate per pose");
            let cfg = filter_config(&c).unwrap();
            let p0 = ErrorMatrix::from_row_slice(&c.p0_12x12);
            let x0 = RigidState::from_vector(&StateVector::from_row_slice(&c.x0));
            let mut f: Option<AnyFilter> = match init {
                InitMode::Given => Some(AnyFilter::new_kind(core_kind(kind), &cfg, &x0, &p0, 0.0).unwrap()),
                InitMode::FromFirstMeasurement => None,
            };
            for (p, e) in ps.iter().zip(&got) {
                let (m, u) = measurement(p);
                let (nis, accepted) = match f.as_mut() {
                    Some(f) => {
                        let r = f.process(&m, &u).unwrap();
                        (r.nis, r.accepted)
                    }
                    None => {
                        f = Some(AnyFilter::from_measurement(core_kind(kind), &cfg, &m, &p0, Some(x0.omega_b_rad_s)).unwrap());
                        (0.0, false)
                    }
                };
                let f = f.as_ref().unwrap();
                let want_x = f.state().to_vector();
                for i in 0..13 {
                    assert_eq!(e.state[i].to_bits(), want_x[i].to_bits(), "{kind:?} seq {} state[{i}]", p.seq);
                }
                let p_want = f.covariance();
                for r in 0..12 {
                    for col in 0..12 {
                        assert_eq!(e.cov_12x12[r * 12 + col].to_bits(), p_want[(r, col)].to_bits(), "{kind:?} P[{r},{col}]");
                    }
                }
                assert_eq!((e.nis.to_bits(), e.accepted), (nis.to_bits(), accepted), "{kind:?} seq {}", p.seq);
                assert_eq!(e.initialised, init == InitMode::FromFirstMeasurement && p.seq == 0);
                assert_eq!(e.t_s, p.t_s);
            }
        }
        let s = last_status(&outs);
        assert_eq!(s.phase, RunPhase::Finished);
        assert_eq!((s.received, s.rejected, s.lost, s.missing), (50, 0, 0, 0));
    }
}

/// Through failures: poses in observer axes, five of them with a roll variance of 1e-24
/// that breaks the filters' update. The estimates are those of a relnav-core `Track` driven
/// directly (bit for bit), the failed pose is answered lost, the next one restarts the
/// filter, and the status counts both.
#[test]
fn a_failed_step_is_lost_then_restarted_as_a_direct_track_is() {
    let mut ps = poses(40);
    for p in ps.iter_mut() {
        p.cov_observer_frame = true;
        for i in 0..6 {
            p.cov_6x6[i * 7] = if i < 3 { 1e-8 } else { 1e-6 };
        }
    }
    for p in &mut ps[20..25] {
        p.cov_6x6[21] = 1e-24; // δθ_x variance: the roll about the line of sight
    }
    for init in [InitMode::Given, InitMode::FromFirstMeasurement] {
        let c = configure(init);
        let outs = run(&c, &ps, &[]);
        let mut counts = [0u64; 3];
        for kind in FilterKind::ALL {
            let got = estimates(&outs, kind);
            assert_eq!(got.len(), ps.len());
            let cfg = filter_config(&c).unwrap();
            let p0 = ErrorMatrix::from_row_slice(&c.p0_12x12);
            let x0 = RigidState::from_vector(&StateVector::from_row_slice(&c.x0));
            let start = match init {
                InitMode::Given => TrackStart::Given { state: x0, t0_s: c.t0_s },
                InitMode::FromFirstMeasurement => TrackStart::FirstMeasurement,
            };
            let mut t = Track::new(core_kind(kind), &cfg, start, &p0, x0.omega_b_rad_s).unwrap();
            for (p, e) in ps.iter().zip(&got) {
                let (m, u) = measurement(p);
                assert_eq!(m.attitude_cov_frame, CovFrame::Observer);
                let step = t.process(&m, &u).unwrap();
                assert_eq!(e.filter_lost, matches!(step, TrackStep::Lost(_)), "{kind:?} seq {}", p.seq);
                assert_eq!(e.reinitialised, step == TrackStep::Reinitialised, "{kind:?} seq {}", p.seq);
                assert!(!(e.reinitialised && e.accepted), "a restart row has no update");
                let f = t.last_filter().unwrap();
                assert_eq!(
                    e.state.map(f64::to_bits).to_vec(),
                    f.state().to_vector().iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                );
            }
            let lost: Vec<usize> = (0..got.len()).filter(|&k| got[k].filter_lost).collect();
            // The MEKF and the UKF fail on every such pose; the robust MEKF's down-weighting
            // survives some of them (which ones depends on the start), perhaps all.
            let must_fail = kind != FilterKind::Rmekf;
            assert!(lost.iter().all(|k| (20..25).contains(k)), "{kind:?}: lost at {lost:?}");
            assert!(!must_fail || !lost.is_empty(), "{kind:?}: never lost");
            for &k in &lost {
                assert!(got[k].failed && got[k + 1].reinitialised, "{kind:?}: pose {k} lost, the next restarts");
            }
            assert_eq!((t.failures(), t.reinitialisations()), (lost.len() as u64, lost.len() as u64));
            counts[slot_index(kind)] = lost.len() as u64;
        }
        let s = last_status(&outs);
        assert_eq!((s.filter_errors, s.reinitialised_mekf, s.reinitialised_ukf), (counts.iter().sum(), counts[0], counts[1]));
    }
}

/// Malformed payloads between good poses are refused and counted per reason; the good
/// poses' estimates are unchanged.
#[test]
fn bad_payloads_are_counted_and_change_nothing() {
    let ps = poses(40);
    let c = configure(InitMode::Given);
    let clean = run(&c, &ps, &[]);
    let good = ps[10].encode();
    let mut nan = ps[11];
    nan.r_m[1] = f64::NAN;
    let mut back = ps[12];
    back.seq = 13; // fresh sequence number, but the time of an earlier image
    back.t_s = ps[5].t_s;
    let mut dup = ps[12];
    dup.t_s += 0.001; // a duplicate sequence number
    let mut zero_q = ps[13];
    zero_q.q_obs_from_body = [0.0; 4];
    let mut v2 = good.clone();
    v2[2] = relnav_wire::VERSION - 1;
    let mut other_target = ps[14];
    other_target.target = TargetId::new("t1").unwrap();
    let bad: Vec<(usize, Vec<u8>)> = vec![
        (10, good[..100].to_vec()),
        (10, v2),
        (11, nan.encode()),
        (12, back.encode()),
        (12, dup.encode()),
        (13, zero_q.encode()),
        (14, other_target.encode()),
        (15, Configure::encode(&c)), // a configuration on the pose key
        (15, vec![]),
    ];
    let dirty = run(&c, &ps, &bad);
    for kind in FilterKind::ALL {
        let a = estimates(&clean, kind);
        let b = estimates(&dirty, kind);
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.state.map(f64::to_bits), y.state.map(f64::to_bits), "seq {}", x.seq);
            assert_eq!(x.cov_12x12.map(f64::to_bits), y.cov_12x12.map(f64::to_bits));
        }
    }
    let s = last_status(&dirty);
    assert_eq!(s.received, 40 + bad.len() as u64);
    assert_eq!(s.rejected, bad.len() as u64, "every bad payload counted once");
    assert_eq!((s.lost, s.missing), (0, 0));
    let by = |name: &str| s.rejected_by_reason[REASON_NAMES.iter().position(|n| *n == name).unwrap()];
    assert_eq!(by("truncated"), 2, "cut payload and the empty one");
    assert_eq!(by("unsupported_version"), 1);
    assert_eq!(by("non_finite"), 1);
    assert_eq!(by("time_or_sequence_backwards"), 2);
    assert_eq!(by("zero_quaternion"), 1);
    assert_eq!(by("bad_target"), 1);
    assert_eq!(by("unexpected_kind"), 1);
}

#[test]
fn end_of_run_waits_then_reports_missing_and_gaps() {
    let ps = poses(10);
    let c = configure(InitMode::Given);
    let mut l = limits();
    l.allow_remote_shutdown = true;
    let mut h = Harness::new(l);
    h.control(&c.encode());
    for p in ps.iter().filter(|p| p.seq != 3 && p.seq != 4) {
        h.pose(p);
    }
    // The simulator says it sent 12 payloads: 10 poses were made, 8 arrived here.
    assert!(h.end(7, 12, true).is_empty(), "waits for the 4 payloads in flight");
    assert!(h.t.poll(h.now + Duration::from_millis(10)).outs.is_empty(), "still waiting");
    assert!(!h.shutdown);
    let fx = h.t.poll(h.now + Duration::from_millis(60));
    let s = last_status(&fx.outs);
    assert_eq!((s.phase, s.received, s.lost, s.missing), (RunPhase::Finished, 8, 2, 4));
    assert!(fx.shutdown, "an allowed shutdown is honoured once the run is closed");
    // A pose after the run closed is refused as not configured.
    h.rejected = 0;
    h.pose(&ps[9]);
    assert_eq!(h.rejected, 1);
    assert!(!h.t.serving());
}

/// A pose far in the future (+2 000 s, +1e4 s, 1e12 s) is refused as `gap_too_long` before any
/// filter work and does not move the stream: the poses after it are processed as if it had
/// not come, and nothing is counted lost twice.
#[test]
fn a_far_future_pose_is_refused_cheaply_and_does_not_poison_the_stream() {
    let ps = poses(20);
    let c = configure(InitMode::Given);
    let clean = run(&c, &ps, &[]);
    let far = |seq: u64, dt: f64| CameraPose { seq, t_s: ps[9].t_s + dt, ..ps[9] }.encode();
    let t0 = Instant::now();
    let dirty = run(&c, &ps, &[(9, far(10, 2000.0)), (9, far(10, 1e4)), (9, far(10, 1e12))]);
    assert!(t0.elapsed() < Duration::from_secs(2), "the far poses cost no prediction ({:?})", t0.elapsed());
    for kind in FilterKind::ALL {
        let (a, b) = (estimates(&clean, kind), estimates(&dirty, kind));
        assert_eq!(a.len(), b.len(), "{kind:?}: the far poses are not answered");
        for (x, y) in a.iter().zip(&b) {
            assert_eq!(x.state.map(f64::to_bits), y.state.map(f64::to_bits), "seq {}", x.seq);
        }
    }
    let s = last_status(&dirty);
    assert_eq!((s.rejected, s.lost, s.filter_errors), (3, 0, 0));
    assert_eq!(reason_count(&s, Reason::GapTooLong), 3);
}

/// The compute budget: with 1 µs substeps a pose 20 ms on would cost 20 000 substeps; with a
/// budget of 10 000 it is refused, the next closer one is taken.
#[test]
fn a_pose_over_the_compute_budget_is_refused() {
    let mut c = configure(InitMode::Given);
    c.max_substep_s = 1e-6;
    let ps = poses(3);
    let mut l = limits();
    l.max_substeps_per_pose = 10_000;
    let mut h = Harness::new(l);
    h.control(&c.encode());
    // the first pose is 20 ms after t0 = 0: 20 000 substeps
    assert!(h.pose(&ps[0]).is_empty());
    let near = CameraPose { t_s: 0.005, seq: 1, ..ps[0] };
    assert_eq!(h.pose(&near).len(), FILTERS, "5 000 substeps: within the budget");
    h.end(7, 2, false);
    let s = last_status(&h.outs);
    assert_eq!((s.rejected, reason_count(&s, Reason::OverComputeBudget)), (1, 1));
}

/// Numbers beyond their physical bounds: a sequence number of 2⁶⁴−1, a torque of 1e6 N m
/// and a force of 1e4 N on a 4 kg body are refused with their own reasons; the run goes on
/// unchanged, nothing counted lost.
#[test]
fn a_huge_sequence_number_and_huge_inputs_are_refused_without_locking_the_target_out() {
    let ps = poses(30);
    let c = configure(InitMode::Given);
    let clean = run(&c, &ps, &[]);
    let huge_seq = CameraPose { seq: u64::MAX, t_s: ps[9].t_s + 1e-3, ..ps[9] };
    let torque = CameraPose { seq: 20, t_s: ps[19].t_s + 1e-3, torque_body_nm: [0.0, 0.0, 1e6], ..ps[19] };
    let force = CameraPose { seq: 21, t_s: ps[20].t_s + 1e-3, force_body_n: [1e4, 0.0, 0.0], ..ps[20] };
    let dirty = run(&c, &ps, &[(9, huge_seq.encode()), (19, torque.encode()), (20, force.encode())]);
    for kind in FilterKind::ALL {
        let (a, b) = (estimates(&clean, kind), estimates(&dirty, kind));
        assert_eq!(a.len(), b.len());
        assert!(a.iter().zip(&b).all(|(x, y)| x.state.map(f64::to_bits) == y.state.map(f64::to_bits)));
    }
    let s = last_status(&dirty);
    assert_eq!((s.rejected, s.lost, s.filter_errors), (3, 0, 0));
    assert_eq!(reason_count(&s, Reason::SequenceJump), 1);
    assert_eq!(reason_count(&s, Reason::InputOutOfRange), 2);
}

/// `lost` counts a gap once: seq 10 never sent, seq 11 refused (an image time no filter may
/// reach), then 12, 13, ...: one pose lost, not three.
#[test]
fn a_gap_before_a_refused_pose_is_counted_once() {
    let ps = poses(20);
    let c = configure(InitMode::Given);
    let mut h = Harness::new(limits());
    h.control(&c.encode());
    for p in &ps[..10] {
        h.pose(p);
    }
    h.pose(&CameraPose { t_s: 1e12, ..ps[11] });
    for p in &ps[12..] {
        h.pose(p);
    }
    h.end(7, 19, false);
    let s = last_status(&h.outs);
    assert_eq!((s.received, s.rejected, s.lost, s.missing), (19, 1, 1, 0));
}

/// Control messages: a repeat of the configuration in progress is answered and changes
/// nothing; a refused configuration is answered with its reason and the run goes on; a new
/// one closes the run in progress with its final status first; an end of run for another
/// run, or a shutdown that is not allowed, is refused and answered; a malformed one too,
/// with the run id it names.
#[test]
fn every_control_message_is_checked_and_every_refusal_answered() {
    let ps = poses(10);
    let c = configure(InitMode::Given);
    let mut h = Harness::new(limits());
    assert_eq!(last_status(&h.control(&c.encode())).phase, RunPhase::Configured);
    for p in &ps[..5] {
        h.pose(p);
    }
    // the same configuration again: answered with the counters so far, no restart
    let s = last_status(&h.control(&c.encode()));
    assert_eq!((s.phase, s.run_id, s.received), (RunPhase::Configured, 7, 5));
    // physics relnav-core refuses: answered, the run goes on
    let mut no_body = Configure { run_id: 8, ..c };
    no_body.inertia_kg_m2 = [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.03];
    let s = last_status(&h.control(&no_body.encode()));
    assert_eq!((s.phase, s.run_id, s.reason), (RunPhase::ConfigRefused, 8, Reason::ConfigRefused.code() as u8));
    // malformed (mass −1): answered with the reason and the run id it names
    let mut bytes = Configure { run_id: 9, ..c }.encode();
    let off = relnav_wire::field_offsets(relnav_wire::Kind::Configure).iter().find(|f| f.0 == "mass_kg").unwrap().1;
    bytes[off..off + 8].copy_from_slice(&(-1.0f64).to_le_bytes());
    let s = last_status(&h.control(&bytes));
    assert_eq!((s.phase, s.run_id, s.reason), (RunPhase::ConfigRefused, 9, Reason::OutOfRangeOrEnum.code() as u8));
    // an end of run for another run (with the shutdown flag), and a shutdown not allowed
    let s = last_status(&h.end(6, 0, true));
    assert_eq!((s.phase, s.run_id, s.reason), (RunPhase::Refused, 6, Reason::WrongRunId.code() as u8));
    assert!(!h.shutdown);
    for p in &ps[5..] {
        assert_eq!(h.pose(p).len(), FILTERS, "the run goes on");
    }
    let outs = h.end(7, 10, true);
    let st = statuses(&outs);
    assert_eq!((st[0].phase, st[0].reason), (RunPhase::Refused, Reason::ShutdownNotAllowed.code() as u8));
    assert_eq!((st[1].phase, st[1].received, st[1].lost), (RunPhase::Finished, 10, 0));
    assert!(!h.shutdown, "no shutdown without --allow-remote-shutdown");
    assert_eq!(st[1].rejected, 4, "two refused configurations, the wrong end of run, the shutdown");
    // a new configuration while a run is in progress: the old one's final status first
    let mut h = Harness::new(limits());
    h.control(&c.encode());
    h.pose(&ps[0]);
    let outs = h.control(&Configure { run_id: 11, ..c }.encode());
    let st = statuses(&outs);
    assert_eq!((st[0].phase, st[0].run_id, st[0].received), (RunPhase::Finished, 7, 1));
    assert_eq!((st[1].phase, st[1].run_id), (RunPhase::Configured, 11));
    // garbage on the control key: answered as refused, run id 0
    let s = last_status(&h.control(&[1, 2, 3]));
    assert_eq!((s.phase, s.run_id, s.reason), (RunPhase::Refused, 0, Reason::Truncated.code() as u8));
}

// --- late poses (issue 18) ---------------------------------------------------------------

/// The arrival order of 60 images: neighbours swapped in every triple, and image 30 five
/// places late; the poses resequenced in that order (the sequence counts messages sent).
fn late_stream(n: usize) -> (Vec<CameraPose>, Vec<usize>) {
    let ps = poses(n);
    let mut order: Vec<usize> = (0..n).collect();
    for k in (0..n - 1).step_by(3) {
        order.swap(k, k + 1);
    }
    let i = order.iter().position(|&k| k == 30).unwrap();
    let moved = order.remove(i);
    order.insert(i + 5, moved);
    let sent = order.iter().enumerate().map(|(seq, &k)| CameraPose { seq: seq as u64, ..ps[k] }).collect();
    (sent, order)
}

fn with_history(history_len: u16) -> Configure {
    Configure { history_len, ..configure(InitMode::FromFirstMeasurement) }
}

/// Late poses through a run with a history of 16: every pose is answered at the newest image
/// time (flagged late when it was late), each late one is followed by revisions of the image
/// times it changed, and the last word on every image time (state, covariance, NIS, flags)
/// is bit for bit the in-order run's; the status counts no refusal.
#[test]
fn late_poses_give_the_in_order_estimates_at_every_image_time() {
    let n = 60;
    let inorder = run(&with_history(0), &poses(n), &[]);
    let (sent, order) = late_stream(n);
    let late = run(&with_history(16), &sent, &[]);
    let s = last_status(&late);
    assert_eq!((s.received, s.rejected, s.lost, s.filter_errors), (n as u64, 0, 0, 0), "{s:?}");
    for kind in FilterKind::ALL {
        let want = estimates(&inorder, kind);
        let got = estimates(&late, kind);
        let answers: Vec<&Estimate> = got.iter().filter(|e| !e.revision).collect();
        assert_eq!(answers.iter().map(|e| e.seq).collect::<Vec<_>>(), (0..n as u64).collect::<Vec<_>>(), "one answer per pose");
        let mut newest = f64::NEG_INFINITY;
        for (e, &k) in answers.iter().zip(&order) {
            newest = newest.max(poses(n)[k].t_s);
            assert_eq!(e.t_s, newest, "{kind:?}: the answer is at the newest image time");
            assert_eq!(e.late, poses(n)[k].t_s < newest, "{kind:?}: late flag of image {k}");
        }
        let revisions = got.iter().filter(|e| e.revision).count();
        assert!(revisions >= 20, "{kind:?}: {revisions} revisions");
        // the last estimate of each image time, answer or revision
        let mut last: std::collections::BTreeMap<u64, &Estimate> = Default::default();
        for e in &got {
            last.insert(e.t_s.to_bits(), e);
        }
        assert_eq!(last.len(), n);
        for w in &want {
            let e = last[&w.t_s.to_bits()];
            assert_eq!(e.state.map(f64::to_bits), w.state.map(f64::to_bits), "{kind:?} t = {}", w.t_s);
            assert_eq!(e.cov_12x12.map(f64::to_bits), w.cov_12x12.map(f64::to_bits), "{kind:?} t = {}", w.t_s);
            assert_eq!((e.nis.to_bits(), e.accepted, e.initialised), (w.nis.to_bits(), w.accepted, w.initialised));
            // a revision names the pose of that image (its sequence number as sent)
            if e.revision {
                assert_eq!(sent[e.seq as usize].t_s, e.t_s);
            }
        }
    }
}

/// A hostile peer on a run with a history of 4: a pose older than the history is refused
/// (`older_than_history`, counted, not answered) and changes nothing; a replayed sequence
/// number is refused as before; a far-future time is refused and enters no history, so a
/// late pose after it is still taken; a history longer than `--max-history-len` is refused
/// at configure time; with no history a late pose is refused as time going backwards.
#[test]
fn late_poses_are_bounded_by_the_history_and_the_stream_checks() {
    let ps = poses(12);
    let mut h = Harness::new(limits());
    h.control(&with_history(4).encode());
    for p in &ps[..10] {
        assert_eq!(h.pose(p).len(), FILTERS);
    }
    let mut too_old = ps[3];
    too_old.seq = 10;
    assert!(h.pose(&too_old).is_empty(), "older than the history: no answer");
    let mut replay = ps[8];
    replay.seq = 9;
    assert!(h.pose(&replay).is_empty(), "replayed sequence number");
    let far = CameraPose { seq: 11, t_s: 1e6, ..ps[9] };
    assert!(h.pose(&far).is_empty(), "far future");
    let mut late = ps[8]; // within the history (images 6..9 held): taken, image 9 redone
    late.seq = 12;
    let outs = h.pose(&late);
    assert_eq!(outs.len(), FILTERS * 3, "an answer and two revisions (images 8 and 9) per filter");
    let mut next = ps[10];
    next.seq = 13;
    assert_eq!(h.pose(&next).len(), FILTERS);
    h.end(7, 15, false);
    let s = last_status(&h.outs);
    assert_eq!(reason_count(&s, Reason::OlderThanHistory), 1);
    assert_eq!(reason_count(&s, Reason::TimeOrSequenceBackwards), 1);
    assert_eq!(reason_count(&s, Reason::GapTooLong), 1);
    assert_eq!((s.rejected, s.received, s.filter_errors), (3, 15, 0));
    assert_eq!(REASON_NAMES[Reason::OlderThanHistory.code()], "older_than_history");

    // the configure's history_len against --max-history-len
    let mut l = limits();
    l.max_history_len = 8;
    let mut h = Harness::new(l);
    let outs = h.control(&Configure { run_id: 8, ..with_history(9) }.encode());
    let st = statuses(&outs)[0];
    assert_eq!((st.phase, st.reason as usize), (RunPhase::ConfigRefused, Reason::OutOfRangeOrEnum.code()));
    assert_eq!(statuses(&h.control(&Configure { run_id: 9, ..with_history(8) }.encode()))[0].phase, RunPhase::Configured);

    // no history: a late pose is time going backwards, as before
    let mut h = Harness::new(limits());
    h.control(&with_history(0).encode());
    h.pose(&ps[1]);
    assert!(h.pose(&CameraPose { seq: 1, ..ps[0] }).is_empty());
    h.end(7, 2, false);
    assert_eq!(reason_count(&last_status(&h.outs), Reason::TimeOrSequenceBackwards), 1);
}

/// The cost of a late pose is bounded by the compute budget: with 1 ms substeps (20 per
/// image) and a budget of 100, a pose 3 images late (~60 substeps + 3 redone) is taken, one
/// 8 images late (~160) is refused `over_compute_budget` though the history holds it.
#[test]
fn a_late_pose_that_would_cost_more_than_the_budget_is_refused() {
    let ps = poses(20);
    let mut c = with_history(32);
    c.max_substep_s = 1e-3;
    let mut l = limits();
    l.max_substeps_per_pose = 100;
    let mut h = Harness::new(l);
    h.control(&c.encode());
    for p in &ps[..15] {
        assert_eq!(h.pose(p).len(), FILTERS);
    }
    let near = CameraPose { seq: 15, t_s: 0.5 * (ps[11].t_s + ps[12].t_s), ..ps[11] };
    assert_eq!(h.pose(&near).len(), FILTERS * 5, "3 images redone: an answer and 4 revisions");
    let far = CameraPose { seq: 16, t_s: 0.5 * (ps[6].t_s + ps[7].t_s), ..ps[6] };
    assert!(h.pose(&far).is_empty());
    h.end(7, 17, false);
    let s = last_status(&h.outs);
    assert_eq!((s.rejected, reason_count(&s, Reason::OverComputeBudget)), (1, 1));
}

/// The memory a history holds (`limits::HISTORY_LEN_CAP`'s doc): one entry per filter holds
/// a copy of its track, under 5 KiB.
#[test]
fn a_history_entry_is_a_few_kib() {
    let per_track = std::mem::size_of::<Track>();
    assert!(per_track < 5 * 1024, "{per_track} bytes per track");
}
