//! One target's state machine, free of I/O: its payloads in (in arrival order, from the one
//! worker serving it), encoded estimates and statuses out.
//!
//! A target is served from its first valid `Configure` (admission, `admission.rs`) until
//! its run ends and nothing waits for it. Each camera pose goes through, in this order (the
//! first check that fails is the reason given; docs/wire.md, "Which reason wins"):
//!
//! 1. decode (`relnav_wire::decode`: header, fields, quaternion, covariance and its bounds),
//!    kind, the target named inside equal to the key's, a run in progress;
//! 2. the sequence check (duplicate, reordered, a jump past `max_seq_skip`); a pose that
//!    passes counts the numbers it skips as lost, once, whatever happens to it next;
//! 3. the thruster inputs against the configured body (|F|/m, |τ|/I_min);
//! 4. the time check (not before the last accepted pose, at most `max_gap_s` after it; with
//!    a late-pose history, a pose at or before the newest passes as *late*);
//! 5. a late pose: within the history (else `older_than_history`);
//! 6. the compute budget (the substeps the prediction needs, `max_substeps_per_pose`; for a
//!    late pose those from its insertion point to the newest image plus one per pose
//!    filtered again);
//! 7. each configured filter's relnav-core [`Track::process`] (the one time-handling code
//!    path, shared with the in-process `relnav.run_filter`), or with a history its
//!    [`LateTrack::process`] (buffer and re-filter, the in-process `relnav.run_filter_late`),
//!    and one estimate per filter: at the newest image time; after a late pose also one
//!    *revision* per image time it changed (the late one and each after it), so that the
//!    last word on every image time is the in-order estimate (docs/wire.md, "Late poses").
//!
//! A refused pose is counted (per run, per reason), logged (within the log budget) and
//! dropped; it never moves the stream, so the next good pose is judged against the last
//! good one. Control messages: a `Configure` equal to the one running is answered again (it
//! is repeated until answered); another one that relnav-core accepts closes the run in
//! progress (its final status first) and starts a new one; a refused one is answered with
//! the reason and changes nothing. An `EndOfRun` for the run in progress closes it once
//! every pose it announces is in (or a wait runs out); one for another run, or asking for a
//! shutdown this estimator does not allow, is refused and answered.

use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Quaternion, Vector3};
use relnav_core::filter::late::{LateError, LateTrack};
use relnav_core::TrackStep;
use relnav_core::{filter::substeps, CovFrame, Filter, FilterConfig, FilterError, FilterKind as CoreKind, Matrix6, StudentT};
use relnav_core::{ErrorMatrix, Inputs, MeanPropagation, Measurement, RigidBody, RigidState, StateVector, Track, TrackStart};
use relnav_core::{OutlierMixture, RmekfNoise};
use relnav_wire::MeanPropagation as WireMean;
use relnav_wire::RmekfNoise as WireNoise;
use relnav_wire::{
    decode, CameraPose, Configure, EndOfRun, Estimate, FilterKind, InitMode, Message, Reason, RunPhase, Status, StreamValidator,
    TargetId, WireError, REASON_COUNT,
};
use tracing::{info, warn};

use crate::limits::Limits;
use crate::outlet::{Inbound, OutChannel, Outgoing};
use crate::refusal::Refusal;

/// Per-run counters (reset by a new run).
#[derive(Debug, Clone, Copy, Default)]
pub struct Counters {
    received: u64,
    rejected: u64,
    lost: u64,
    filter_errors: u64,
    gated: [u64; 3],
    reinitialised: [u64; 3],
    by_reason: [u64; REASON_COUNT],
}

/// What drives one filter: relnav-core's [`Track`] (lost on a failed step, restarted from
/// the next pose; poses in time order), the same wrapper `relnav.run_filter` drives, or with a
/// late-pose history the [`LateTrack`] around it (`relnav.run_filter_late`).
#[derive(Debug, Clone)]
enum Engine {
    InOrder(Track),
    Late(LateTrack),
}

impl Engine {
    /// The track at the newest image time.
    fn current(&self) -> &Track {
        match self {
            Self::InOrder(t) => t,
            Self::Late(l) => l.current(),
        }
    }
}

/// One filter of a run.
#[derive(Debug, Clone)]
struct Slot {
    kind: FilterKind,
    engine: Engine,
}

/// The flags of one estimate (`relnav_wire::Estimate`).
#[derive(Debug, Clone, Copy, Default)]
struct Flags {
    accepted: bool,
    initialised: bool,
    failed: bool,
    reinitialised: bool,
    lost: bool,
    revision: bool,
    late: bool,
}

/// The flags and NIS one filter step earns (its estimate's; lost set by the caller, from
/// the track the estimate is taken from).
fn step_flags(step: &TrackStep) -> (Flags, f64) {
    let mut flags = Flags::default();
    let mut nis = 0.0;
    match step {
        TrackStep::Updated(r) => (flags.accepted, nis) = (r.accepted, r.nis),
        // no update on these rows: not accepted, NIS 0 (as run_filter: false, NaN)
        TrackStep::Initialised => flags.initialised = true,
        TrackStep::Reinitialised => flags.reinitialised = true,
        TrackStep::Lost(_) => flags.failed = true,
    }
    (flags, nis)
}

/// A configured run.
#[derive(Debug, Clone)]
struct Run {
    run_id: u64,
    /// The configuration's bytes: a repeat of exactly these is answered, not restarted.
    configure: Vec<u8>,
    slots: Vec<Slot>,
    validator: StreamValidator,
    /// The body the thruster inputs are checked against: mass (kg), smallest principal
    /// moment of inertia (kg m²).
    mass_kg: f64,
    inertia_min_kg_m2: f64,
    max_substep_s: f64,
    /// An `EndOfRun` waiting for poses still in flight, with its deadline.
    ending: Option<(EndOfRun, Instant)>,
}

/// What handling one payload (or a timer) did, beyond the messages it made.
#[derive(Debug, Default)]
pub struct Effects {
    /// Messages to publish, in order.
    pub outs: Vec<Outgoing>,
    /// Payloads refused (for the process totals).
    pub rejected: u64,
    /// Estimates made.
    pub estimates: u64,
    /// An authorised end of run asked the process to exit (its run is closed).
    pub shutdown: bool,
}

/// The run's counters an estimate carries.
#[derive(Debug, Clone, Copy)]
struct EstimateCounts {
    received: u64,
    rejected: u64,
    lost: u64,
    gated: u64,
}

impl Effects {
    /// One estimate of `kind` from `track` (its newest filter; nothing if it never started),
    /// answering pose `seq` at image time `t_s` (the time a lost row carries).
    #[allow(clippy::too_many_arguments)]
    fn push_estimate(
        &mut self,
        target: TargetId,
        kind: FilterKind,
        track: &Track,
        flags: Flags,
        nis: f64,
        (seq, t_s): (u64, f64),
        c: EstimateCounts,
        compute_ns: u64,
    ) {
        // A filter that has never started has no estimate yet: nothing to send. A lost one
        // sends its last valid estimate, flagged lost (no estimate: NaN to a reader).
        let Some(f) = track.last_filter() else { return };
        let x = f.state().to_vector();
        let p = f.covariance();
        let mut cov_12x12 = [0.0; 144];
        for r in 0..12 {
            for col in 0..12 {
                cov_12x12[r * 12 + col] = p[(r, col)];
            }
        }
        let mut state = [0.0; 13];
        state.copy_from_slice(x.as_slice());
        let e = Estimate {
            target,
            filter: kind,
            accepted: flags.accepted,
            initialised: flags.initialised,
            failed: flags.failed,
            reinitialised: flags.reinitialised,
            filter_lost: flags.lost,
            revision: flags.revision,
            late: flags.late,
            seq,
            t_s: if flags.lost { t_s } else { f.time_s() },
            state,
            cov_12x12,
            nis,
            received: c.received,
            rejected: c.rejected,
            lost: c.lost,
            gated: c.gated,
            compute_ns,
        };
        self.estimates += 1;
        self.outs.push(Outgoing { target, channel: OutChannel::Estimate(kind), bytes: e.encode() });
    }
}

/// What the state machine needs from its surroundings.
pub struct Ctx<'a> {
    /// The bounds.
    pub limits: &'a Limits,
    /// Now.
    pub now: Instant,
    /// Longest wait after an end of run for poses in flight.
    pub end_wait: Duration,
    /// May a warning be logged now (the shared log budget)?
    pub may_log: &'a dyn Fn() -> bool,
}

fn core_kind(k: FilterKind) -> CoreKind {
    match k {
        FilterKind::Mekf => CoreKind::Mekf,
        FilterKind::Ukf => CoreKind::Ukf,
        FilterKind::Rmekf => CoreKind::Rmekf,
    }
}

fn slot_index(k: FilterKind) -> usize {
    match k {
        FilterKind::Mekf => 0,
        FilterKind::Ukf => 1,
        FilterKind::Rmekf => 2,
    }
}

/// The filter configuration a `Configure` describes (relnav-core validates it).
pub fn filter_config(c: &Configure) -> Result<FilterConfig, FilterError> {
    let body = RigidBody::new(c.mass_kg, Matrix3::from_row_slice(&c.inertia_kg_m2))?;
    let gate = if c.gate_probability > 0.0 { Some(c.gate_probability) } else { None };
    let mean = match c.mean_propagation {
        WireMean::Rk4 => MeanPropagation::Rk4,
        WireMean::FirstOrder => MeanPropagation::FirstOrder,
    };
    FilterConfig::new(body, Matrix3::from_row_slice(&c.force_psd_n2_s), Matrix3::from_row_slice(&c.torque_psd_n2m2_s))?
        .with_gate(gate)?
        .with_max_dt(c.max_substep_s)?
        .with_mean_propagation(mean)
        .with_student_t(StudentT {
            dof: c.rmekf_dof,
            r_is_covariance: c.rmekf_r_is_covariance,
            max_iterations: u32::from(c.rmekf_max_iterations),
            tolerance: c.rmekf_tolerance,
        })?
        .with_rmekf_noise(match c.rmekf_noise {
            WireNoise::StudentT => RmekfNoise::StudentT,
            WireNoise::Mixture => {
                RmekfNoise::Mixture(OutlierMixture { rate: c.rmekf_outlier_rate, factor: c.rmekf_outlier_factor })
            }
        })
}

/// The measurement and inputs a pose carries, as relnav-core takes them.
pub fn measurement(p: &CameraPose) -> (Measurement, Inputs) {
    let q = p.q_obs_from_body;
    let m = Measurement {
        t_s: p.t_s,
        r_m: Vector3::from(p.r_m),
        q_obs_from_body: Quaternion::new(q[0], q[1], q[2], q[3]),
        cov: Matrix6::from_row_slice(&p.cov_6x6),
        attitude_cov_frame: if p.cov_observer_frame { CovFrame::Observer } else { CovFrame::Body },
    };
    (m, Inputs::body(Vector3::from(p.force_body_n), Vector3::from(p.torque_body_nm)))
}

fn build_run(c: &Configure, configure: &[u8], limits: &Limits) -> Result<Run, Refusal> {
    let history_len = usize::from(c.history_len);
    if history_len > limits.max_history_len {
        return Err(Refusal::HistoryTooLong { history_len: c.history_len, max: limits.max_history_len });
    }
    let config = filter_config(c).map_err(Refusal::ConfigRefused)?;
    let p0 = ErrorMatrix::from_row_slice(&c.p0_12x12);
    let x0 = RigidState::from_vector(&StateVector::from_row_slice(&c.x0));
    let (start, t0) = match c.init {
        InitMode::Given => (TrackStart::Given { state: x0, t0_s: c.t0_s }, Some(c.t0_s)),
        InitMode::FromFirstMeasurement => (TrackStart::FirstMeasurement, None),
    };
    let mut slots = Vec::new();
    for kind in FilterKind::ALL.into_iter().filter(|k| c.runs(*k)) {
        // (re)starts from a pose take the rate x0[10..13] in both modes
        let track = Track::new(core_kind(kind), &config, start, &p0, x0.omega_b_rad_s).map_err(Refusal::ConfigRefused)?;
        let engine = if history_len == 0 {
            Engine::InOrder(track)
        } else {
            let late = LateTrack::new(track, history_len).map_err(|e| match e {
                LateError::Filter(e) => Refusal::ConfigRefused(e),
                other => Refusal::OlderThanHistory(other), // (capacity ≥ 1: not reached)
            })?;
            Engine::Late(late)
        };
        slots.push(Slot { kind, engine });
    }
    let validator = StreamValidator::with_limits(limits.stream(), t0);
    // the smallest principal moment: the axis a torque spins up fastest
    let inertia_min_kg_m2 = config.body.inertia_kg_m2().symmetric_eigenvalues().min();
    Ok(Run {
        run_id: c.run_id,
        configure: configure.to_vec(),
        slots,
        validator: if history_len == 0 { validator } else { validator.taking_late() },
        mass_kg: c.mass_kg,
        inertia_min_kg_m2,
        max_substep_s: c.max_substep_s,
        ending: None,
    })
}

/// A status with the run's counters.
fn status_of(target: TargetId, run_id: u64, phase: RunPhase, c: &Counters, missing: u64) -> Status {
    let mut s = Status::new(target, run_id, phase);
    s.received = c.received;
    s.rejected = c.rejected;
    s.lost = c.lost;
    s.missing = missing;
    s.gated_mekf = c.gated[0];
    s.gated_ukf = c.gated[1];
    s.filter_errors = c.filter_errors;
    s.reinitialised_mekf = c.reinitialised[0];
    s.reinitialised_ukf = c.reinitialised[1];
    s.rejected_by_reason = c.by_reason;
    s
}

/// The run id a control payload names, read even if the rest of it is malformed: the
/// bytes 40..48 of a payload whose header says configure or end of run; 0 otherwise.
pub fn run_id_of(payload: &[u8]) -> u64 {
    let named = payload.len() >= 48 && payload[..2] == relnav_wire::MAGIC && matches!(payload[3], 3 | 4);
    if named {
        u64::from_le_bytes(payload[40..48].try_into().unwrap_or([0; 8]))
    } else {
        0
    }
}

/// The answer to a refused control payload: `config_refused` if it was (or looks like) a
/// configuration, `refused` otherwise; the reason's code in the status, counters zero.
pub fn refusal_answer(target: TargetId, payload: &[u8], refusal: &Refusal) -> Outgoing {
    let configure = payload.len() >= 4 && payload[..2] == relnav_wire::MAGIC && payload[3] == 3;
    let phase = if configure { RunPhase::ConfigRefused } else { RunPhase::Refused };
    let mut s = Status::new(target, run_id_of(payload), phase);
    s.reason = refusal.reason().code() as u8;
    Outgoing { target, channel: OutChannel::Status, bytes: s.encode() }
}

/// Decode a control payload that must be a `Configure` or an `EndOfRun` for `target`.
pub fn control_message(target: TargetId, payload: &[u8]) -> Result<Message, Refusal> {
    let msg = decode(payload)?;
    if !matches!(msg, Message::Configure(_) | Message::EndOfRun(_)) {
        return Err(WireError::UnexpectedKind { expected: "configure or end_of_run", got: msg.kind().name() }.into());
    }
    if msg.target() != target {
        return Err(WireError::BadTarget { reason: "message target differs from the key's" }.into());
    }
    Ok(msg)
}

/// One served target (module doc).
#[derive(Debug)]
pub struct Target {
    name: TargetId,
    run: Option<Run>,
    counters: Counters,
}

impl Target {
    /// A target not yet configured.
    pub fn new(name: TargetId) -> Self {
        Self { name, run: None, counters: Counters::default() }
    }

    /// Whether a run is in progress.
    pub fn serving(&self) -> bool {
        self.run.is_some()
    }

    /// When the end-of-run wait of the run in progress runs out, if one is waiting.
    pub fn deadline(&self) -> Option<Instant> {
        self.run.as_ref().and_then(|r| r.ending.as_ref()).map(|(_, d)| *d)
    }

    /// Handle one payload that arrived on `channel` for this target's key.
    pub fn handle(&mut self, channel: Inbound, payload: &[u8], cx: &Ctx<'_>) -> Effects {
        let mut fx = Effects::default();
        match channel {
            Inbound::Pose => self.on_pose(payload, cx, &mut fx),
            Inbound::Control => self.on_control(payload, cx, &mut fx),
        }
        fx
    }

    /// Count a refusal made before the payload reached the state machine (too large, no
    /// room in the queue).
    pub fn note_refused(&mut self, channel: Inbound, reason: Reason) {
        if self.run.is_some() {
            if channel == Inbound::Pose {
                self.counters.received += 1;
            }
            self.count(reason);
        }
    }

    /// Close the run if its end of run has seen every payload it announced (after a refusal
    /// counted outside the state machine).
    pub fn poll_complete(&mut self) -> Effects {
        let mut fx = Effects::default();
        self.maybe_finish(&mut fx);
        fx
    }

    /// Close the run if its end-of-run wait ran out by `now`.
    pub fn poll(&mut self, now: Instant) -> Effects {
        let mut fx = Effects::default();
        if self.deadline().is_some_and(|d| now >= d) {
            self.finish(&mut fx);
        }
        fx
    }

    /// Close the run now (the state timeout, the process's exit), final status out.
    pub fn close(&mut self) -> Effects {
        let mut fx = Effects::default();
        self.finish(&mut fx);
        fx
    }

    fn count(&mut self, reason: Reason) {
        self.counters.rejected += 1;
        self.counters.by_reason[reason.code()] += 1;
    }

    fn reject(&mut self, what: &str, r: &Refusal, cx: &Ctx<'_>, fx: &mut Effects) {
        fx.rejected += 1;
        if self.run.is_some() {
            self.count(r.reason());
        }
        if (cx.may_log)() {
            warn!(target = %self.name, reason = r.reason().name(), "rejected {what}: {r}");
        }
    }

    fn answer(&self, payload: &[u8], r: &Refusal, fx: &mut Effects) {
        fx.outs.push(refusal_answer(self.name, payload, r));
    }

    fn on_pose(&mut self, payload: &[u8], cx: &Ctx<'_>, fx: &mut Effects) {
        if self.run.is_some() {
            self.counters.received += 1;
        }
        let pose = match self.check_pose(payload, cx) {
            Ok(p) => p,
            Err(r) => return self.reject("pose", &r, cx, fx),
        };
        let Some(run) = self.run.as_mut() else { return };
        let st = &mut self.counters;
        let (m, u) = measurement(&pose);
        let mut used = false;
        for slot in run.slots.iter_mut() {
            let i = slot_index(slot.kind);
            let t0 = Instant::now();
            let (result, refiltered, settled) = match &mut slot.engine {
                Engine::InOrder(track) => (track.process(&m, &u).map_err(LateError::Filter), 0, None),
                Engine::Late(late) => match late.process(&m, &u, pose.seq) {
                    Ok((step, settled)) => (Ok(step.step), step.refiltered, settled),
                    Err(e) => (Err(e), 0, None),
                },
            };
            let compute_ns = t0.elapsed().as_nanos() as u64;
            used |= result.is_ok();
            let (mut flags, nis) = match &result {
                Ok(step) => step_flags(step),
                Err(_) => (Flags { failed: true, ..Flags::default() }, 0.0),
            };
            match &result {
                Ok(TrackStep::Updated(r)) if !r.accepted => st.gated[i] += 1,
                Ok(TrackStep::Reinitialised) => st.reinitialised[i] += 1,
                Ok(TrackStep::Lost(e)) => {
                    st.filter_errors += 1;
                    if (cx.may_log)() {
                        warn!(target = %self.name, filter = slot.kind.name(), seq = pose.seq, "filter lost, restarts from the next pose: {e}");
                    }
                }
                Err(e) => {
                    st.filter_errors += 1;
                    if (cx.may_log)() {
                        warn!(target = %self.name, filter = slot.kind.name(), seq = pose.seq, "pose refused by the filter, estimate unchanged: {e}");
                    }
                }
                Ok(_) => {}
            }
            let current = slot.engine.current();
            flags.lost = current.is_lost();
            flags.late = refiltered > 0;
            let counts = EstimateCounts { received: st.received, rejected: st.rejected, lost: st.lost, gated: st.gated[i] };
            // the estimate at the newest image time (a late pose's own image time comes below)
            let newest_s = run.validator.last().map_or(pose.t_s, |(_, t)| t.max(pose.t_s));
            fx.push_estimate(self.name, slot.kind, current, flags, nis, (pose.seq, newest_s), counts, compute_ns);
            let Engine::Late(late) = &slot.engine else { continue };
            if refiltered == 0 {
                continue;
            }
            // revisions: the late image (unless it left the history at once: then `settled`)
            // and every image after it, oldest first, each as filtered again
            let own = settled.as_ref().filter(|s| s.tag == pose.seq).map(|s| (s.tag, s.t_s, &s.step, &s.after));
            for (tag, t_s, step, after) in own.into_iter().chain(late.newest(refiltered + 1)) {
                let (mut flags, nis) = step_flags(step);
                flags.lost = after.is_lost();
                flags.revision = true;
                fx.push_estimate(self.name, slot.kind, after, flags, nis, (tag, t_s), counts, 0);
            }
        }
        if used {
            // a pose no filter could use (e.g. before a given start's t0) leaves the time alone
            run.validator.commit(&pose);
        }
        self.maybe_finish(fx);
    }

    /// Checks 1–6 of the module doc; the sequence check's lost count is booked here.
    fn check_pose(&mut self, payload: &[u8], cx: &Ctx<'_>) -> Result<CameraPose, Refusal> {
        let pose = match decode(payload)? {
            Message::CameraPose(p) => p,
            other => return Err(WireError::UnexpectedKind { expected: "camera_pose", got: other.kind().name() }.into()),
        };
        if pose.target != self.name {
            return Err(WireError::BadTarget { reason: "message target differs from the key's" }.into());
        }
        let Some(run) = self.run.as_mut() else { return Err(Refusal::NotConfigured) };
        let step = run.validator.check_sequence(&pose)?;
        self.counters.lost += step.lost;
        if step.lost > 0 && (cx.may_log)() {
            warn!(target = %self.name, lost = step.lost, seq = pose.seq, "sequence gap: poses lost");
        }
        let limits = cx.limits;
        let accel = Vector3::from(pose.force_body_n).norm() / run.mass_kg;
        if accel > limits.max_accel_m_s2 {
            return Err(Refusal::InputOutOfRange { field: "force_body_n", accel, limit: limits.max_accel_m_s2 });
        }
        let alpha = Vector3::from(pose.torque_body_nm).norm() / run.inertia_min_kg_m2;
        if alpha > limits.max_angular_accel_rad_s2 {
            return Err(Refusal::InputOutOfRange {
                field: "torque_body_nm",
                accel: alpha,
                limit: limits.max_angular_accel_rad_s2,
            });
        }
        run.validator.check_time(&pose)?;
        let u = Inputs::default();
        let cost = |from_s: f64, to_s: f64| match substeps(from_s, to_s, &u, run.max_substep_s) {
            Ok(n) => n,
            Err(FilterError::GapTooLong { .. }) => usize::MAX,
            Err(_) => 0, // the filter refuses it itself (and says why)
        };
        let mut worst = 0;
        if run.validator.is_late(&pose) {
            // within every filter's history, and what filtering again from it costs: the
            // substeps from its insertion point to the newest image, one more per pose redone
            for late in run.slots.iter().filter_map(|s| match &s.engine {
                Engine::Late(l) => Some(l),
                Engine::InOrder(_) => None,
            }) {
                match late.late_span(pose.t_s) {
                    Err(e) => return Err(Refusal::OlderThanHistory(e)),
                    Ok(None) => {} // at the newest image time: in order
                    Ok(Some((from_s, redone))) => worst = worst.max(cost(from_s, late.newest_s()).saturating_add(redone)),
                }
            }
        } else {
            // the longest prediction any running filter would make (a lost one restarts: none)
            for f in run.slots.iter().filter_map(|s| s.engine.current().estimate()) {
                worst = worst.max(cost(f.time_s(), pose.t_s));
            }
        }
        if worst > limits.max_substeps_per_pose {
            return Err(Refusal::OverComputeBudget { substeps: worst, budget: limits.max_substeps_per_pose });
        }
        Ok(pose)
    }

    fn on_control(&mut self, payload: &[u8], cx: &Ctx<'_>, fx: &mut Effects) {
        let msg = match control_message(self.name, payload) {
            Ok(m) => m,
            Err(r) => {
                self.reject("control message", &r, cx, fx);
                return self.answer(payload, &r, fx);
            }
        };
        match msg {
            Message::Configure(c) => self.configure(&c, payload, cx, fx),
            Message::EndOfRun(e) => self.end_of_run(e, payload, cx, fx),
            _ => unreachable!("control_message returns only these"),
        }
    }

    fn configure(&mut self, c: &Configure, payload: &[u8], cx: &Ctx<'_>, fx: &mut Effects) {
        if let Some(run) = &self.run {
            if run.run_id == c.run_id && run.configure == payload {
                // a repeat of the configuration in progress (it is sent until answered)
                let s = status_of(self.name, c.run_id, RunPhase::Configured, &self.counters, 0);
                fx.outs.push(Outgoing { target: self.name, channel: OutChannel::Status, bytes: s.encode() });
                return;
            }
        }
        match build_run(c, payload, cx.limits) {
            Ok(run) => {
                // a new run ends the one in progress, with its final status
                self.finish(fx);
                info!(target = %self.name, run_id = c.run_id, filters = c.filters, "configured");
                self.counters = Counters::default();
                self.run = Some(run);
                let s = status_of(self.name, c.run_id, RunPhase::Configured, &self.counters, 0);
                fx.outs.push(Outgoing { target: self.name, channel: OutChannel::Status, bytes: s.encode() });
            }
            Err(r) => {
                // refused: answered, and the run in progress (if any) goes on
                fx.rejected += 1;
                if self.run.is_some() {
                    self.count(r.reason());
                }
                if (cx.may_log)() {
                    warn!(target = %self.name, run_id = c.run_id, "configuration refused: {r}");
                }
                self.answer(payload, &r, fx);
            }
        }
    }

    fn end_of_run(&mut self, e: EndOfRun, payload: &[u8], cx: &Ctx<'_>, fx: &mut Effects) {
        let running = self.run.as_ref().map(|r| r.run_id);
        match running {
            Some(id) if id == e.run_id => {
                let shutdown = e.shutdown && cx.limits.allow_remote_shutdown;
                if e.shutdown && !shutdown {
                    let r = Refusal::ShutdownNotAllowed;
                    self.reject("shutdown request", &r, cx, fx);
                    self.answer(payload, &r, fx);
                }
                if let Some(run) = self.run.as_mut() {
                    run.ending = Some((EndOfRun { shutdown, ..e }, cx.now + cx.end_wait));
                }
                // closes now if every announced pose is in; `finish` passes `shutdown` on
                self.maybe_finish(fx);
            }
            Some(id) => {
                let r = Refusal::WrongRunId { got: e.run_id, running: id };
                self.reject("end of run", &r, cx, fx);
                self.answer(payload, &r, fx);
            }
            None => {
                let r = Refusal::NotConfigured;
                self.reject("end of run", &r, cx, fx);
                self.answer(payload, &r, fx);
            }
        }
    }

    /// Close the run if its end-of-run has seen every message it announced.
    fn maybe_finish(&mut self, fx: &mut Effects) {
        let complete = self.run.as_ref().and_then(|r| r.ending.as_ref()).is_some_and(|(e, _)| self.counters.received >= e.sent);
        if complete {
            self.finish(fx);
        }
    }

    fn finish(&mut self, fx: &mut Effects) {
        let Some(run) = self.run.take() else { return };
        let (sent, shutdown) = run.ending.map(|(e, _)| (e.sent, e.shutdown)).unwrap_or((self.counters.received, false));
        let missing = sent.saturating_sub(self.counters.received);
        if missing > 0 {
            warn!(target = %self.name, run_id = run.run_id, missing, "run closed with poses that never arrived");
        }
        let c = self.counters;
        info!(
            target = %self.name, run_id = run.run_id, received = c.received, rejected = c.rejected, lost = c.lost, missing,
            gated_mekf = c.gated[0], gated_ukf = c.gated[1], filter_errors = c.filter_errors, "run finished"
        );
        let s = status_of(self.name, run.run_id, RunPhase::Finished, &c, missing);
        fx.outs.push(Outgoing { target: self.name, channel: OutChannel::Status, bytes: s.encode() });
        fx.shutdown |= shutdown;
    }
}

#[cfg(test)]
#[path = "target_tests.rs"]
mod tests;
