//! The estimator's state machine, free of I/O: payloads in, encoded messages out.
//!
//! One [`Engine`] holds every target. A target is idle until a `Configure` arrives on its
//! control key; then each camera pose is decoded, checked against the stream (time order,
//! sequence gaps), and handed to each configured filter through relnav-core's
//! [`Filter::process`] (the one time-handling code path, shared with the in-process
//! `relnav.run_filter`), and one estimate per filter goes out. Anything refused is counted
//! (per target and per reason) and logged, and processing goes on. An `EndOfRun` closes the
//! run once every message the simulator says it sent has arrived (or a wait runs out) and
//! publishes the final counters.
//!
//! Bounded however long it runs: at most `max_targets` targets are known at once (payloads
//! for more are refused and counted; a `Configure` for one more is answered
//! `config_refused`); a target silent for longer than the state timeout is closed (its
//! final status published) and forgotten; warnings are logged at most `warnings_per_s` a
//! second, the rest counted and summarised once a second.

use std::collections::HashMap;
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Quaternion, Vector3};
use relnav_core::{CovFrame, Filter, FilterConfig, FilterError, FilterKind as CoreKind, Matrix6, Measurement, StudentT};
use relnav_core::{ErrorMatrix, Inputs, MeanPropagation, RigidBody, RigidState, StateVector, Track, TrackStart, TrackStep};
use relnav_wire::MeanPropagation as WireMean;
use relnav_wire::{
    decode, CameraPose, Configure, EndOfRun, Estimate, FilterKind, InitMode, Message, RunPhase, Status, StreamValidator,
    TargetId, WireError, REASON_COUNT, REASON_NOT_CONFIGURED,
};
use tracing::{info, warn};

/// Which key a payload arrived on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Inbound {
    /// `<prefix>/<target>/camera/pose`.
    Pose,
    /// `<prefix>/<target>/control`.
    Control,
}

/// Where an outgoing message goes: `<prefix>/<target>/estimate/<filter>` or `.../status`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum OutChannel {
    /// One filter's estimates.
    Estimate(FilterKind),
    /// Run status and counters.
    Status,
}

impl OutChannel {
    /// Last key chunk.
    pub fn leaf(self) -> &'static str {
        match self {
            Self::Estimate(k) => k.name(),
            Self::Status => "status",
        }
    }
}

/// An encoded message to publish.
#[derive(Debug, Clone, PartialEq)]
pub struct Outgoing {
    /// Target it is about.
    pub target: TargetId,
    /// Key leaf.
    pub channel: OutChannel,
    /// Encoded bytes.
    pub bytes: Vec<u8>,
    /// Put once without keeping a publisher (an answer to a target that is not kept).
    pub transient: bool,
}

/// Process-wide counts, logged at exit.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Totals {
    /// Payloads received on any key.
    pub received: u64,
    /// Payloads refused, on any key.
    pub rejected: u64,
    /// Estimates produced.
    pub estimates: u64,
    /// Payloads on a key whose target chunk is not a valid target id.
    pub bad_keys: u64,
    /// Payloads refused because `max_targets` targets were already known.
    pub refused_targets: u64,
    /// Targets forgotten after the state timeout (silent that long).
    pub expired_targets: u64,
    /// Warnings not logged because of the log budget.
    pub warnings_suppressed: u64,
}

/// Per-run counters (reset by a `Configure`).
#[derive(Debug, Clone, Copy, Default)]
struct Counters {
    received: u64,
    rejected: u64,
    lost: u64,
    filter_errors: u64,
    gated: [u64; 3],
    reinitialised: [u64; 3],
    by_reason: [u64; REASON_COUNT],
}

/// One filter of a run: relnav-core's [`Track`] (lost on a failed step, restarted from the
/// next pose), the same wrapper `relnav.run_filter` drives.
#[derive(Debug, Clone)]
struct Slot {
    kind: FilterKind,
    track: Track,
}

/// The flags of one estimate (`relnav_wire::Estimate`).
#[derive(Debug, Clone, Copy, Default)]
struct Flags {
    accepted: bool,
    initialised: bool,
    failed: bool,
    reinitialised: bool,
    lost: bool,
}

/// A configured run of one target.
#[derive(Debug, Clone)]
struct Run {
    run_id: u64,
    slots: Vec<Slot>,
    validator: StreamValidator,
    /// An `EndOfRun` waiting for poses still in flight, with its deadline.
    ending: Option<(EndOfRun, Instant)>,
}

#[derive(Debug, Clone, Default)]
struct TargetState {
    run: Option<Run>,
    counters: Counters,
    /// When a payload for this target last arrived.
    last_seen: Option<Instant>,
}

/// At most `per_s` warnings a second; the others are counted, and the count is logged once
/// the second is over (so a flood of bad payloads cannot grow the log without bound).
#[derive(Debug, Clone)]
struct LogBudget {
    per_s: u32,
    window_start: Option<Instant>,
    used: u32,
    suppressed: u64,
}

impl LogBudget {
    fn new(per_s: u32) -> Self {
        Self { per_s, window_start: None, used: 0, suppressed: 0 }
    }

    /// May a warning be logged now? (`per_s == 0`: no limit.)
    fn allow(&mut self, now: Instant) -> bool {
        if self.per_s == 0 {
            return true;
        }
        self.roll(now);
        if self.used < self.per_s {
            self.used += 1;
            true
        } else {
            self.suppressed += 1;
            false
        }
    }

    /// Start a new one-second window if the current one is over, reporting what it held
    /// back; returns how many warnings that was.
    fn roll(&mut self, now: Instant) -> u64 {
        let start = *self.window_start.get_or_insert(now);
        if now.duration_since(start) < Duration::from_secs(1) {
            return 0;
        }
        let n = std::mem::take(&mut self.suppressed);
        if n > 0 {
            warn!(suppressed = n, per_s = self.per_s, "log budget: {n} similar warnings not logged in the last second");
        }
        self.window_start = Some(now);
        self.used = 0;
        n
    }
}

/// All targets of one estimator process.
#[derive(Debug)]
pub struct Engine {
    targets: HashMap<TargetId, TargetState>,
    max_targets: usize,
    end_wait: Duration,
    /// Forget a target silent for longer than this (`None`: never).
    state_timeout: Option<Duration>,
    totals: Totals,
    shutdown: bool,
    log: LogBudget,
    /// Targets forgotten since the last [`Engine::take_expired`].
    expired: Vec<TargetId>,
}

/// May a warning be logged now (counting it as suppressed if not)?
fn warn_allowed(log: &mut LogBudget, totals: &mut Totals) -> bool {
    let ok = log.allow(Instant::now());
    if !ok {
        totals.warnings_suppressed += 1;
    }
    ok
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

fn build_run(c: &Configure) -> Result<Run, FilterError> {
    let config = filter_config(c)?;
    let p0 = ErrorMatrix::from_row_slice(&c.p0_12x12);
    let x0 = RigidState::from_vector(&StateVector::from_row_slice(&c.x0));
    let start = match c.init {
        InitMode::Given => TrackStart::Given { state: x0, t0_s: c.t0_s },
        InitMode::FromFirstMeasurement => TrackStart::FirstMeasurement,
    };
    let mut slots = Vec::new();
    for kind in FilterKind::ALL.into_iter().filter(|k| c.runs(*k)) {
        // (re)starts from a pose take the rate x0[10..13] in both modes
        let track = Track::new(core_kind(kind), &config, start, &p0, x0.omega_b_rad_s)?;
        slots.push(Slot { kind, track });
    }
    Ok(Run { run_id: c.run_id, slots, validator: StreamValidator::new(), ending: None })
}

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

impl Engine {
    /// An engine serving at most `max_targets` targets; an end-of-run waits at most
    /// `end_wait` for poses still in flight.
    pub fn new(max_targets: usize, end_wait: Duration) -> Self {
        Self {
            targets: HashMap::with_capacity(max_targets.min(4096)),
            max_targets,
            end_wait,
            state_timeout: None,
            totals: Totals::default(),
            shutdown: false,
            log: LogBudget::new(0),
            expired: Vec::new(),
        }
    }

    /// Close and forget a target after `timeout` without any payload for it (`None`: never).
    pub fn with_state_timeout(mut self, timeout: Option<Duration>) -> Self {
        self.state_timeout = timeout;
        self
    }

    /// Log at most `per_s` warnings a second (0: every one).
    pub fn with_warnings_per_s(mut self, per_s: u32) -> Self {
        self.log = LogBudget::new(per_s);
        self
    }

    /// Targets known now (configured or not).
    pub fn target_count(&self) -> usize {
        self.targets.len()
    }

    /// Targets forgotten (state timeout) since the last call: their publishers can go.
    pub fn take_expired(&mut self) -> Vec<TargetId> {
        std::mem::take(&mut self.expired)
    }

    fn warn_allowed(&mut self) -> bool {
        warn_allowed(&mut self.log, &mut self.totals)
    }

    /// Process-wide counts.
    pub fn totals(&self) -> Totals {
        self.totals
    }

    /// An end-of-run with `shutdown` set has been completed: the process should exit.
    pub fn shutdown_requested(&self) -> bool {
        self.shutdown
    }

    /// Handle one payload that arrived on `channel` for the key's target chunk `key_target`.
    pub fn handle(&mut self, channel: Inbound, key_target: &str, payload: &[u8], now: Instant) -> Vec<Outgoing> {
        self.totals.received += 1;
        let Ok(target) = TargetId::new(key_target) else {
            self.totals.bad_keys += 1;
            self.totals.rejected += 1;
            if self.warn_allowed() {
                warn!(key_target, "rejected payload: key target chunk is not a valid target id");
            }
            return Vec::new();
        };
        if !self.targets.contains_key(&target) && self.targets.len() >= self.max_targets {
            self.totals.refused_targets += 1;
            self.totals.rejected += 1;
            if self.warn_allowed() {
                warn!(%target, max_targets = self.max_targets, "rejected payload: too many targets");
            }
            // A configuration gets an answer, so that its sender fails fast instead of
            // repeating it until a timeout. Sent on a key that is not kept (transient): the
            // publishers stay bounded too.
            if channel == Inbound::Control {
                if let Ok(Message::Configure(c)) = decode(payload) {
                    if c.target == target {
                        let s = status_of(target, c.run_id, RunPhase::ConfigRefused, &Counters::default(), 0);
                        return vec![Outgoing { target, channel: OutChannel::Status, bytes: s.encode(), transient: true }];
                    }
                }
            }
            return Vec::new();
        }
        self.targets.entry(target).or_default().last_seen = Some(now);
        let mut out = Vec::new();
        match channel {
            Inbound::Pose => self.on_pose(target, payload, &mut out),
            Inbound::Control => self.on_control(target, payload, now, &mut out),
        }
        out
    }

    /// Close runs whose end-of-run wait has run out, and close and forget targets silent
    /// for longer than the state timeout.
    pub fn poll(&mut self, now: Instant) -> Vec<Outgoing> {
        self.log.roll(now);
        let due: Vec<TargetId> = self
            .targets
            .iter()
            .filter(|(_, s)| s.run.as_ref().and_then(|r| r.ending.as_ref()).is_some_and(|(_, d)| now >= *d))
            .map(|(t, _)| *t)
            .collect();
        let mut out = Vec::new();
        for t in due {
            self.finish(t, &mut out);
        }
        if let Some(timeout) = self.state_timeout {
            let silent: Vec<(TargetId, Duration)> = self
                .targets
                .iter()
                .filter_map(|(t, s)| {
                    let quiet = now.saturating_duration_since(s.last_seen?);
                    (quiet > timeout).then_some((*t, quiet))
                })
                .collect();
            for (t, quiet) in silent {
                let had_run = self.targets.get(&t).is_some_and(|s| s.run.is_some());
                if had_run {
                    warn!(target = %t, silent_s = quiet.as_secs_f64(), "no payload for longer than the state timeout: run closed, state dropped");
                    self.finish(t, &mut out);
                } else {
                    info!(target = %t, silent_s = quiet.as_secs_f64(), "idle target forgotten after the state timeout");
                }
                self.targets.remove(&t);
                self.totals.expired_targets += 1;
                self.expired.push(t);
            }
        }
        out
    }

    /// Close every run now (process exit), publishing final statuses.
    pub fn finish_all(&mut self) -> Vec<Outgoing> {
        let ts: Vec<TargetId> = self.targets.iter().filter(|(_, s)| s.run.is_some()).map(|(t, _)| *t).collect();
        let mut out = Vec::new();
        for t in ts {
            self.finish(t, &mut out);
        }
        out
    }

    fn reject(&mut self, target: TargetId, what: &str, code: usize, detail: &dyn std::fmt::Display) {
        self.totals.rejected += 1;
        let st = self.targets.entry(target).or_default();
        st.counters.rejected += 1;
        st.counters.by_reason[code] += 1;
        if self.warn_allowed() {
            warn!(%target, reason = relnav_wire::REASON_NAMES[code], "rejected {what}: {detail}");
        }
    }

    fn on_pose(&mut self, target: TargetId, payload: &[u8], out: &mut Vec<Outgoing>) {
        self.targets.entry(target).or_default().counters.received += 1;
        let pose = match decode(payload) {
            Ok(Message::CameraPose(p)) => p,
            Ok(other) => {
                let e = WireError::UnexpectedKind { expected: "camera_pose", got: other.kind().name() };
                return self.reject(target, "pose", e.code(), &e);
            }
            Err(e) => return self.reject(target, "pose", e.code(), &e),
        };
        if pose.target != target {
            let e = WireError::BadTarget { reason: "message target differs from the key's" };
            return self.reject(target, "pose", e.code(), &e);
        }
        let st = self.targets.get_mut(&target).expect("inserted above");
        let Some(run) = st.run.as_mut() else {
            return self.reject(target, "pose", REASON_NOT_CONFIGURED, &"no Configure for this target");
        };
        let stream_before = run.validator;
        let step = match run.validator.accept(&pose) {
            Ok(s) => s,
            Err(e) => return self.reject(target, "pose", e.code(), &e),
        };
        st.counters.lost += step.lost;
        if step.lost > 0 && warn_allowed(&mut self.log, &mut self.totals) {
            warn!(%target, lost = step.lost, seq = pose.seq, "sequence gap: poses lost");
        }
        let (m, u) = measurement(&pose);
        let mut all_failed = true;
        for slot in run.slots.iter_mut() {
            let i = slot_index(slot.kind);
            let t0 = Instant::now();
            let result = slot.track.process(&m, &u);
            let compute_ns = t0.elapsed().as_nanos() as u64;
            all_failed &= result.is_err();
            let mut flags = Flags::default();
            let mut nis = 0.0;
            match result {
                Ok(TrackStep::Updated(r)) => {
                    (flags.accepted, nis) = (r.accepted, r.nis);
                    if !r.accepted {
                        st.counters.gated[i] += 1;
                    }
                }
                Ok(TrackStep::Initialised) => (flags.accepted, flags.initialised) = (true, true),
                Ok(TrackStep::Reinitialised) => {
                    flags.reinitialised = true;
                    st.counters.reinitialised[i] += 1;
                }
                Ok(TrackStep::Lost(e)) => {
                    (flags.failed, flags.lost) = (true, true);
                    st.counters.filter_errors += 1;
                    if warn_allowed(&mut self.log, &mut self.totals) {
                        warn!(%target, filter = slot.kind.name(), seq = pose.seq, "filter lost, restarts from the next pose: {e}");
                    }
                }
                Err(e) => {
                    (flags.failed, flags.lost) = (true, slot.track.is_lost());
                    st.counters.filter_errors += 1;
                    if warn_allowed(&mut self.log, &mut self.totals) {
                        warn!(%target, filter = slot.kind.name(), seq = pose.seq, "pose refused by the filter, estimate unchanged: {e}");
                    }
                }
            }
            // A filter that has never started has no estimate yet: nothing to send. A lost
            // one sends its last valid estimate, flagged lost (no estimate: NaN to a reader).
            let Some(f) = slot.track.last_filter() else { continue };
            let x = f.state().to_vector();
            let p = f.covariance();
            let mut cov_12x12 = [0.0; 144];
            for r in 0..12 {
                for c in 0..12 {
                    cov_12x12[r * 12 + c] = p[(r, c)];
                }
            }
            let mut state = [0.0; 13];
            state.copy_from_slice(x.as_slice());
            let e = Estimate {
                target,
                filter: slot.kind,
                accepted: flags.accepted,
                initialised: flags.initialised,
                failed: flags.failed,
                reinitialised: flags.reinitialised,
                filter_lost: flags.lost,
                seq: pose.seq,
                t_s: if flags.lost { pose.t_s } else { f.time_s() },
                state,
                cov_12x12,
                nis,
                received: st.counters.received,
                rejected: st.counters.rejected,
                lost: st.counters.lost,
                gated: st.counters.gated[i],
                compute_ns,
            };
            self.totals.estimates += 1;
            out.push(Outgoing { target, channel: OutChannel::Estimate(slot.kind), bytes: e.encode(), transient: false });
        }
        if all_failed {
            // No filter could use it (e.g. an image time far in the future, beyond the
            // longest prediction): do not let it move the stream, or every good pose after it
            // would look like time going backwards.
            run.validator = stream_before;
        }
        self.maybe_finish(target, out);
    }

    fn on_control(&mut self, target: TargetId, payload: &[u8], now: Instant, out: &mut Vec<Outgoing>) {
        let msg = match decode(payload) {
            Ok(m) => m,
            Err(e) => return self.reject(target, "control message", e.code(), &e),
        };
        if msg.target() != target {
            let e = WireError::BadTarget { reason: "message target differs from the key's" };
            return self.reject(target, "control message", e.code(), &e);
        }
        match msg {
            Message::Configure(c) => self.configure(target, &c, out),
            Message::EndOfRun(e) => {
                let st = self.targets.entry(target).or_default();
                let current = st.run.as_ref().map(|r| r.run_id);
                match current {
                    Some(id) if id == e.run_id => {
                        if let Some(run) = st.run.as_mut() {
                            run.ending = Some((e, now + self.end_wait));
                        }
                        // Closes now if every announced pose is in; `finish` honours `shutdown`.
                        self.maybe_finish(target, out);
                    }
                    Some(id) => {
                        let detail = format!("end of run {} but run {id} is in progress", e.run_id);
                        self.reject(target, "end of run", REASON_NOT_CONFIGURED, &detail);
                        self.shutdown |= e.shutdown;
                    }
                    None if e.shutdown => {
                        info!(%target, "shutdown requested");
                        self.shutdown = true;
                    }
                    None => self.reject(target, "end of run", REASON_NOT_CONFIGURED, &"no run in progress"),
                }
            }
            other => {
                let e = WireError::UnexpectedKind { expected: "configure or end_of_run", got: other.kind().name() };
                self.reject(target, "control message", e.code(), &e)
            }
        }
    }

    fn configure(&mut self, target: TargetId, c: &Configure, out: &mut Vec<Outgoing>) {
        let st = self.targets.entry(target).or_default();
        st.counters = Counters::default();
        match build_run(c) {
            Ok(run) => {
                info!(%target, run_id = c.run_id, filters = c.filters, "configured");
                st.run = Some(run);
                let s = status_of(target, c.run_id, RunPhase::Configured, &st.counters, 0);
                out.push(Outgoing { target, channel: OutChannel::Status, bytes: s.encode(), transient: false });
            }
            Err(e) => {
                st.run = None;
                if warn_allowed(&mut self.log, &mut self.totals) {
                    warn!(%target, run_id = c.run_id, "configuration refused: {e}");
                }
                let s = status_of(target, c.run_id, RunPhase::ConfigRefused, &st.counters, 0);
                out.push(Outgoing { target, channel: OutChannel::Status, bytes: s.encode(), transient: false });
            }
        }
    }

    /// Close the run if its end-of-run has seen every message it announced.
    fn maybe_finish(&mut self, target: TargetId, out: &mut Vec<Outgoing>) {
        let Some(st) = self.targets.get(&target) else { return };
        let complete = st.run.as_ref().and_then(|r| r.ending.as_ref()).is_some_and(|(e, _)| st.counters.received >= e.sent);
        if complete {
            self.finish(target, out);
        }
    }

    fn finish(&mut self, target: TargetId, out: &mut Vec<Outgoing>) {
        let Some(st) = self.targets.get_mut(&target) else { return };
        let Some(run) = st.run.take() else { return };
        let (sent, shutdown) = run.ending.map(|(e, _)| (e.sent, e.shutdown)).unwrap_or((st.counters.received, false));
        let missing = sent.saturating_sub(st.counters.received);
        if missing > 0 {
            warn!(%target, run_id = run.run_id, missing, "run closed with poses that never arrived");
        }
        let c = st.counters;
        info!(
            %target, run_id = run.run_id, received = c.received, rejected = c.rejected, lost = c.lost, missing,
            gated_mekf = c.gated[0], gated_ukf = c.gated[1], filter_errors = c.filter_errors, "run finished"
        );
        let s = status_of(target, run.run_id, RunPhase::Finished, &c, missing);
        out.push(Outgoing { target, channel: OutChannel::Status, bytes: s.encode(), transient: false });
        self.shutdown |= shutdown;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use relnav_core::attitude::{quat_from_rotvec, quat_mul};
    use relnav_core::propagate::rk4_step;
    use relnav_core::AnyFilter;
    use relnav_core::{Track, TrackStart, TrackStep};
    use relnav_wire::REASON_NAMES;

    use crate::spheres::{SPHERES_INERTIA_KG_M2, SPHERES_MASS_KG};

    fn target() -> TargetId {
        TargetId::new("t0").unwrap()
    }

    fn configure(init: InitMode) -> Configure {
        let mut x0 = [0.0; 13];
        x0[0] = 1.0;
        x0[3] = -0.1;
        x0[9] = 1.0;
        x0[10] = 0.1;
        x0[11] = -0.02;
        let mut p0 = [0.0; 144];
        for (i, d) in [1e-2, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-4, 1e-4, 1e-4].iter().enumerate() {
            p0[i * 13] = *d;
        }
        let d3 = |v: f64| [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v];
        Configure {
            target: target(),
            run_id: 7,
            filters: 7,
            init,
            mean_propagation: WireMean::Rk4,
            mass_kg: SPHERES_MASS_KG,
            inertia_kg_m2: SPHERES_INERTIA_KG_M2,
            force_psd_n2_s: d3(1e-8),
            torque_psd_n2m2_s: d3(1e-10),
            gate_probability: 0.0,
            max_substep_s: 0.01,
            t0_s: 0.0,
            x0,
            p0_12x12: p0,
            rmekf_dof: relnav_core::filter::config::DEFAULT_STUDENT_T_DOF,
            rmekf_r_is_covariance: false,
            rmekf_max_iterations: relnav_core::filter::config::DEFAULT_STUDENT_T_MAX_ITERATIONS as u8,
            rmekf_tolerance: relnav_core::filter::config::DEFAULT_STUDENT_T_TOLERANCE,
        }
    }

    /// Poses of a torque-free tumble with deterministic pseudo-noise, every 20 ms (two
    /// substeps), the first at t = 0.02 s.
    fn poses(n: usize) -> Vec<CameraPose> {
        let c = configure(InitMode::Given);
        let body = RigidBody::new(c.mass_kg, Matrix3::from_row_slice(&c.inertia_kg_m2)).unwrap();
        let mut x = StateVector::from_row_slice(&c.x0);
        let mut out = Vec::new();
        let mut cov = [0.0; 36];
        for i in 0..6 {
            cov[i * 7] = if i < 3 { 1e-6 } else { 1e-4 };
        }
        for k in 0..n {
            for _ in 0..2 {
                x = rk4_step(&body, &x, &Inputs::default(), 0.01);
            }
            let noise = |j: usize| ((k * 7 + j * 13) as f64 * 0.618).sin();
            let s = RigidState::from_vector(&x);
            let dq = quat_from_rotvec(&Vector3::new(noise(3), noise(4), noise(5)).scale(0.01));
            let q = quat_mul(&s.q_obs_from_body, &dq);
            out.push(CameraPose {
                target: target(),
                seq: k as u64,
                t_s: 0.02 * (k + 1) as f64,
                r_m: [s.r_m.x + 1e-3 * noise(0), s.r_m.y + 1e-3 * noise(1), s.r_m.z + 1e-3 * noise(2)],
                q_obs_from_body: [q.w, q.i, q.j, q.k],
                cov_6x6: cov,
                force_body_n: [0.0; 3],
                torque_body_nm: [0.0; 3],
                cov_observer_frame: false,
            });
        }
        out
    }

    fn decode_estimates(outs: &[Outgoing], kind: FilterKind) -> Vec<Estimate> {
        outs.iter().filter(|o| o.channel == OutChannel::Estimate(kind)).map(|o| Estimate::decode(&o.bytes).unwrap()).collect()
    }

    fn last_status(outs: &[Outgoing]) -> Status {
        let o = outs.iter().rev().find(|o| o.channel == OutChannel::Status).expect("a status");
        match decode(&o.bytes).unwrap() {
            Message::Status(s) => s,
            m => panic!("not a status: {m:?}"),
        }
    }

    fn run_engine(c: &Configure, ps: &[CameraPose], bad: &[(usize, Vec<u8>)]) -> (Vec<Outgoing>, Engine) {
        let mut e = Engine::new(16, Duration::from_millis(100));
        let now = Instant::now();
        let mut outs = e.handle(Inbound::Control, "t0", &c.encode(), now);
        let mut sent = 0;
        for (k, p) in ps.iter().enumerate() {
            outs.extend(e.handle(Inbound::Pose, "t0", &p.encode(), now));
            sent += 1;
            for (_, b) in bad.iter().filter(|(i, _)| *i == k) {
                outs.extend(e.handle(Inbound::Pose, "t0", b, now));
                sent += 1;
            }
        }
        let end = EndOfRun { target: target(), run_id: c.run_id, sent, shutdown: false };
        outs.extend(e.handle(Inbound::Control, "t0", &end.encode(), now));
        (outs, e)
    }

    /// The engine's estimates are bit for bit those of the core filters driven directly
    /// through the same `process` call, for both initialisation modes.
    #[test]
    fn estimates_equal_direct_core_filter_calls() {
        let ps = poses(50);
        for init in [InitMode::Given, InitMode::FromFirstMeasurement] {
            let c = configure(init);
            let (outs, _) = run_engine(&c, &ps, &[]);
            for kind in FilterKind::ALL {
                let got = decode_estimates(&outs, kind);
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
                    let nis = match f.as_mut() {
                        Some(f) => f.process(&m, &u).unwrap().nis,
                        None => {
                            f = Some(
                                AnyFilter::from_measurement(core_kind(kind), &cfg, &m, &p0, Some(x0.omega_b_rad_s)).unwrap(),
                            );
                            0.0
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
                    assert_eq!(e.nis.to_bits(), nis.to_bits());
                    assert_eq!(e.t_s, p.t_s);
                }
            }
            let s = last_status(&outs);
            assert_eq!(s.phase, RunPhase::Finished);
            assert_eq!((s.received, s.rejected, s.lost, s.missing), (50, 0, 0, 0));
        }
    }

    /// Through failures: poses in observer axes, five of them with a roll variance of 1e-24
    /// that breaks the MEKF's and the UKF's update (and some of the robust MEKF's). The engine's estimates are those of a relnav-core
    /// `Track` driven directly (bit for bit), the failed pose is answered lost, the next one
    /// restarts the filter, and the status counts both.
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
            let (outs, _) = run_engine(&c, &ps, &[]);
            let mut counts = [0u64; 3];
            for kind in FilterKind::ALL {
                let got = decode_estimates(&outs, kind);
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
                    let f = t.last_filter().unwrap();
                    assert_eq!(
                        e.state.map(f64::to_bits).to_vec(),
                        f.state().to_vector().iter().map(|v| v.to_bits()).collect::<Vec<_>>()
                    );
                }
                let lost: Vec<usize> = (0..got.len()).filter(|&k| got[k].filter_lost).collect();
                // The MEKF and the UKF fail on every such pose; the robust MEKF's
                // down-weighting survives some of them (which ones depends on the start).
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
        let (clean, _) = run_engine(&c, &ps, &[]);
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
        v2[2] = relnav_wire::VERSION + 1;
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
        let (dirty, e) = run_engine(&c, &ps, &bad);
        for kind in FilterKind::ALL {
            let a = decode_estimates(&clean, kind);
            let b = decode_estimates(&dirty, kind);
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
        assert_eq!(e.totals().rejected, bad.len() as u64);
    }

    #[test]
    fn end_of_run_waits_then_reports_missing_and_gaps() {
        let ps = poses(10);
        let c = configure(InitMode::Given);
        let mut e = Engine::new(4, Duration::from_millis(50));
        let t0 = Instant::now();
        e.handle(Inbound::Control, "t0", &c.encode(), t0);
        for p in ps.iter().filter(|p| p.seq != 3 && p.seq != 4) {
            e.handle(Inbound::Pose, "t0", &p.encode(), t0);
        }
        // The simulator says it sent 12 payloads: 10 poses were made, 8 arrived here.
        let end = EndOfRun { target: target(), run_id: 7, sent: 12, shutdown: true };
        let outs = e.handle(Inbound::Control, "t0", &end.encode(), t0);
        assert!(outs.is_empty(), "waits for the 4 payloads in flight");
        assert!(e.poll(t0 + Duration::from_millis(10)).is_empty(), "still waiting");
        assert!(!e.shutdown_requested());
        let outs = e.poll(t0 + Duration::from_millis(60));
        let s = last_status(&outs);
        assert_eq!((s.phase, s.received, s.lost, s.missing), (RunPhase::Finished, 8, 2, 4));
        assert!(e.shutdown_requested(), "shutdown honoured once the run is closed");
        // A pose after the run closed is refused as not configured.
        e.handle(Inbound::Pose, "t0", &ps[9].encode(), t0);
        assert_eq!(e.totals().rejected, 1);
    }

    /// A pose no filter can use (its time is beyond the longest prediction) is reported as
    /// failed, and the poses after it are processed as if it had not come.
    #[test]
    fn a_pose_every_filter_fails_on_does_not_poison_the_stream() {
        let ps = poses(20);
        let c = configure(InitMode::Given);
        let (clean, _) = run_engine(&c, &ps, &[]);
        let mut far = ps[9];
        far.seq = 10;
        far.t_s = 1e12; // 1e14 substeps of 10 ms: relnav-core refuses (GapTooLong)
        let (dirty, _) = run_engine(&c, &ps, &[(9, far.encode())]);
        for kind in FilterKind::ALL {
            let a = decode_estimates(&clean, kind);
            let b: Vec<Estimate> = decode_estimates(&dirty, kind);
            let failed: Vec<&Estimate> = b.iter().filter(|e| e.failed).collect();
            assert_eq!(failed.len(), 1, "{kind:?}: the far pose is answered as failed");
            assert_eq!(failed[0].state, a[9].state, "a failed estimate repeats the previous one");
            let good: Vec<&Estimate> = b.iter().filter(|e| !e.failed).collect();
            assert_eq!(good.len(), a.len());
            for (x, y) in a.iter().zip(good) {
                assert_eq!(x.state.map(f64::to_bits), y.state.map(f64::to_bits), "seq {}", x.seq);
            }
        }
        let s = last_status(&dirty);
        assert_eq!((s.filter_errors, s.rejected, s.lost), (FilterKind::ALL.len() as u64, 0, 0));
    }

    #[test]
    fn refused_configurations_and_too_many_targets() {
        let mut e = Engine::new(2, Duration::from_millis(50));
        let now = Instant::now();
        // Positive definite (so the wire accepts it) but no physical body: I1 + I2 < I3.
        let mut c = configure(InitMode::Given);
        c.inertia_kg_m2 = [0.01, 0.0, 0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.03];
        let s = last_status(&e.handle(Inbound::Control, "t0", &c.encode(), now));
        assert_eq!(s.phase, RunPhase::ConfigRefused);
        // The key's target must be the message's.
        let outs = e.handle(Inbound::Control, "t1", &configure(InitMode::Given).encode(), now);
        assert!(outs.is_empty());
        assert_eq!(e.totals().rejected, 1);
        // Two targets known (t0, t1): a third is refused.
        let mut c3 = configure(InitMode::Given);
        c3.target = TargetId::new("t2").unwrap();
        let outs = e.handle(Inbound::Control, "t2", &c3.encode(), now);
        assert_eq!(last_status(&outs).phase, RunPhase::ConfigRefused, "answered, so the sender need not wait");
        assert_eq!(e.totals().refused_targets, 1);
        let mut p = poses(1)[0];
        p.target = c3.target;
        assert!(e.handle(Inbound::Pose, "t2", &p.encode(), now).is_empty(), "a pose past the limit: no answer");
        assert_eq!(e.totals().refused_targets, 2);
        // A key chunk that is no target id.
        assert!(e.handle(Inbound::Pose, "a.b", &[1, 2, 3], now).is_empty());
        assert_eq!(e.totals().bad_keys, 1);
    }

    /// A target that falls silent is closed (final status out) and forgotten after the state
    /// timeout, and its slot is free for another target.
    #[test]
    fn silent_target_times_out_and_frees_its_slot() {
        let ps = poses(10);
        let c = configure(InitMode::Given);
        let mut e = Engine::new(1, Duration::from_millis(50)).with_state_timeout(Some(Duration::from_secs(2)));
        let t0 = Instant::now();
        e.handle(Inbound::Control, "t0", &c.encode(), t0);
        for p in &ps[..6] {
            e.handle(Inbound::Pose, "t0", &p.encode(), t0);
        }
        // A second target is refused while t0 holds the only slot.
        let mut c1 = configure(InitMode::Given);
        c1.target = TargetId::new("t1").unwrap();
        let outs = e.handle(Inbound::Control, "t1", &c1.encode(), t0);
        assert_eq!(last_status(&outs).phase, RunPhase::ConfigRefused, "a configuration past the limit is answered");
        assert!(outs[0].transient, "the refusal does not keep a publisher");
        assert_eq!(e.totals().refused_targets, 1);
        assert!(e.poll(t0 + Duration::from_millis(1900)).is_empty(), "not silent long enough yet");
        assert!(e.take_expired().is_empty());
        let outs = e.poll(t0 + Duration::from_millis(2100));
        let s = last_status(&outs);
        assert_eq!((s.phase, s.received, s.lost), (RunPhase::Finished, 6, 0), "final counters of the silent run");
        assert_eq!(e.take_expired(), vec![target()]);
        assert_eq!((e.target_count(), e.totals().expired_targets), (0, 1));
        // The slot is free: t1 is served now, and t0's late pose is not configured.
        let outs = e.handle(Inbound::Control, "t1", &c1.encode(), t0 + Duration::from_secs(3));
        assert_eq!(last_status(&outs).phase, RunPhase::Configured);
        assert!(e.handle(Inbound::Pose, "t0", &ps[6].encode(), t0 + Duration::from_secs(3)).is_empty());
        assert_eq!(e.totals().refused_targets, 2, "t0 is a new target now, past the limit");
    }

    /// A flood of new target ids cannot grow the engine past its limit, and is counted; the
    /// warnings it causes are held to the log budget.
    #[test]
    fn a_flood_of_target_ids_is_refused_and_counted() {
        let mut e = Engine::new(8, Duration::from_millis(50)).with_warnings_per_s(10);
        let now = Instant::now();
        let good = poses(1)[0];
        let n = 20_000u64;
        for i in 0..n {
            let name = format!("flood{i}");
            let mut p = good;
            p.target = TargetId::new(&name).unwrap();
            e.handle(Inbound::Pose, &name, &p.encode(), now);
        }
        let t = e.totals();
        assert_eq!(e.target_count(), 8, "no more targets than the limit are kept");
        assert_eq!(t.refused_targets, n - 8, "every payload past the limit is counted");
        assert_eq!(t.rejected, n, "the 8 kept ones are not configured, the rest refused");
        // 20 000 refusals in well under a second: at most 10 logged in any one second.
        assert!(t.warnings_suppressed >= n - 30, "only {} of {n} warnings suppressed", t.warnings_suppressed);
    }
}
