//! The message types and their fixed little-endian layouts (see `docs/wire.md`).

use crate::codec::{check_covariance, check_positive, check_unit_quaternion, Reader, Writer};
use crate::error::WireError;
use crate::target::{TargetId, TARGET_FIELD_LEN};
use crate::{Kind, HEADER_LEN, MAGIC, VERSION};

/// Which filter an estimate comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum FilterKind {
    /// The multiplicative EKF.
    Mekf,
    /// The multiplicative UKF (USQUE).
    Ukf,
    /// The robust MEKF (variational-Bayes Student-t update).
    Rmekf,
}

impl FilterKind {
    /// All filters, in code order.
    pub const ALL: [FilterKind; 3] = [FilterKind::Mekf, FilterKind::Ukf, FilterKind::Rmekf];

    /// The name used in key expressions (`relnav/<target>/estimate/<name>`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Mekf => "mekf",
            Self::Ukf => "ukf",
            Self::Rmekf => "rmekf",
        }
    }
    /// Parse a key-expression name.
    pub fn from_name(s: &str) -> Option<Self> {
        match s {
            "mekf" => Some(Self::Mekf),
            "ukf" => Some(Self::Ukf),
            "rmekf" => Some(Self::Rmekf),
            _ => None,
        }
    }
    fn code(self) -> u8 {
        match self {
            Self::Mekf => 1,
            Self::Ukf => 2,
            Self::Rmekf => 4,
        }
    }
    fn from_code(c: u8) -> Result<Self, WireError> {
        match c {
            1 => Ok(Self::Mekf),
            2 => Ok(Self::Ukf),
            4 => Ok(Self::Rmekf),
            v => Err(WireError::BadEnum { field: "filter", value: u64::from(v) }),
        }
    }
    /// Bit of this filter in [`Configure::filters`].
    pub fn bit(self) -> u8 {
        self.code()
    }
}

/// A camera pose measurement of one target: simulator → estimator on
/// `relnav/<target>/camera/pose`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPose {
    /// Which target was seen.
    pub target: TargetId,
    /// Per-stream sequence number, 0 for the first pose after a `Configure`; gaps are losses.
    pub seq: u64,
    /// Image time on the simulation clock (s).
    pub t_s: f64,
    /// Measured position of the target's centre of mass, observer axes (m).
    pub r_m: [f64; 3],
    /// Measured attitude `q_obs_from_body`, scalar first `[w, x, y, z]`, unit.
    pub q_obs_from_body: [f64; 4],
    /// Measurement covariance on `[position (m, observer axes), δθ (rad)]`, row-major 6×6,
    /// symmetric positive definite; `δθ` in body axes, or observer axes with
    /// `cov_observer_frame`.
    pub cov_6x6: [f64; 36],
    /// Thruster force held, body axes (N), over the interval that ends at this image.
    pub force_body_n: [f64; 3],
    /// Thruster torque held, body axes (N·m), over the same interval.
    pub torque_body_nm: [f64; 3],
    /// The attitude block of `cov_6x6` is in observer axes (`q_true = exp(δθ) ⊗ q_meas`);
    /// false: body axes (`q_true = q_meas ⊗ exp(δθ)`). Flags bit 0.
    pub cov_observer_frame: bool,
}

/// One filter's estimate after processing one measurement: estimator → simulator on
/// `relnav/<target>/estimate/<filter>`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Target.
    pub target: TargetId,
    /// Filter.
    pub filter: FilterKind,
    /// An update was made with this measurement and applied; false when the chi-square gate
    /// refused it, and on every row without an update (initialised, reinitialised, failed).
    pub accepted: bool,
    /// This estimate was initialised from this measurement (no update, NIS 0).
    pub initialised: bool,
    /// The filter could not use this measurement (counted in `Status::filter_errors`); the
    /// estimate is the filter's unchanged previous one. With `filter_lost`: its step failed the
    /// health check; without: the filter refused the pose as input (e.g. a gap too long).
    pub failed: bool,
    /// The filter had been lost and was restarted from this measurement (`P0`, no update).
    pub reinitialised: bool,
    /// The filter has no valid estimate now (its step on this measurement failed); it
    /// restarts from the next pose. `state`/`cov_12x12` are its last valid ones.
    pub filter_lost: bool,
    /// A revision: the re-filtered estimate at the image time of pose `seq`, published
    /// after a late pose changed it (flags bit 5); the flags, NIS and state are that
    /// image's. Clear: the answer to pose `seq` itself.
    pub revision: bool,
    /// The answer to a late pose (its image time before the newest): `t_s` is the newest
    /// image time, not the pose's (flags bit 6); its own image's estimate follows as a revision.
    pub late: bool,
    /// Sequence number of the measurement it answers.
    pub seq: u64,
    /// Estimate time (s), the measurement's image time.
    pub t_s: f64,
    /// State `[r(3), v(3), q(4: w, x, y, z), ω(3)]` (see `docs/conventions.md`).
    pub state: [f64; 13],
    /// Error covariance on `[δr, δv, δθ, δω]`, row-major 12×12.
    pub cov_12x12: [f64; 144],
    /// Normalised innovation squared of this update (6 degrees of freedom); 0 on a row
    /// without an update (the wire carries no NaN; `relnav.bus` reads NaN there).
    pub nis: f64,
    /// Pose messages received on this target's key since its `Configure`, good or bad.
    pub received: u64,
    /// Of those, refused (malformed, time going backwards, ...).
    pub rejected: u64,
    /// Measurements missing from the sequence (gaps in `seq`).
    pub lost: u64,
    /// Measurements this filter's gate refused.
    pub gated: u64,
    /// Time the estimator spent on this filter's predict + update (ns).
    pub compute_ns: u64,
}

/// How a filter's state is initialised after a [`Configure`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum InitMode {
    /// Start from the given `x0` and `p0` at the first measurement's time.
    Given,
    /// Start at the first measurement's time from its position and attitude, zero velocity
    /// and the rate `x0[10..13]`, covariance `p0` (relnav-core's `init_from_measurement`);
    /// that first measurement is not also used as an update.
    FromFirstMeasurement,
}

/// The robust MEKF's noise model (relnav-core's `RmekfNoise`; the other filters ignore it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RmekfNoise {
    /// Student-t noise with `rmekf_dof` degrees of freedom (0 on the wire; the default).
    StudentT,
    /// The two-component outlier mixture, `rmekf_outlier_rate` and `rmekf_outlier_factor` (1).
    Mixture,
}

/// How the MEKF propagates its mean (relnav-core's `MeanPropagation`; the UKF ignores it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum MeanPropagation {
    /// RK4 of the full nonlinear model (0 on the wire; the default).
    Rk4,
    /// One explicit Euler step of the full nonlinear model per substep (1).
    FirstOrder,
}

/// Filter configuration for one target; (re)starts its run: simulator → estimator on
/// `relnav/<target>/control`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Configure {
    /// Target.
    pub target: TargetId,
    /// Caller-chosen run id, echoed in every [`Status`] of this run.
    pub run_id: u64,
    /// Filters to run: a bitmask of [`FilterKind::bit`] (1 = MEKF, 2 = UKF, 4 = robust MEKF).
    pub filters: u8,
    /// Initialisation.
    pub init: InitMode,
    /// The MEKF's mean propagation.
    pub mean_propagation: MeanPropagation,
    /// Target mass (kg).
    pub mass_kg: f64,
    /// Inertia tensor about the centre of mass, body axes, row-major (kg·m²).
    pub inertia_kg_m2: [f64; 9],
    /// White force noise PSD (the paper's Wc1), row-major 3×3 (N²·s).
    pub force_psd_n2_s: [f64; 9],
    /// White torque noise PSD (the paper's Wc2), row-major 3×3 (N²·m²·s).
    pub torque_psd_n2m2_s: [f64; 9],
    /// Chi-square gate probability in (0, 1); 0 turns gating off.
    pub gate_probability: f64,
    /// Longest prediction sub-step (s).
    pub max_substep_s: f64,
    /// Time of `x0` (s), used with [`InitMode::Given`] (the filter then predicts from `t0_s`
    /// to the first image time and updates there).
    pub t0_s: f64,
    /// Initial state `[r, v, q, ω]`: all of it with [`InitMode::Given`]; only `ω` with
    /// [`InitMode::FromFirstMeasurement`].
    pub x0: [f64; 13],
    /// Initial error covariance, row-major 12×12.
    pub p0_12x12: [f64; 144],
    /// The robust MEKF's Student-t degrees of freedom (> 0; > 2 with `rmekf_r_is_covariance`,
    /// which relnav-core checks).
    pub rmekf_dof: f64,
    /// Whether the robust MEKF takes R as the covariance of the Student-t noise (else as its scale).
    pub rmekf_r_is_covariance: bool,
    /// The robust MEKF's iteration cap per update (1–100).
    pub rmekf_max_iterations: u8,
    /// The robust MEKF's tolerance on the relative change of `E[λ]`, in (0, 1).
    pub rmekf_tolerance: f64,
    /// The robust MEKF's noise model.
    pub rmekf_noise: RmekfNoise,
    /// Late poses: how many of the newest poses the estimator keeps to re-filter from
    /// (relnav-core's `LateTrack`); 0: none, a pose older than the newest is refused.
    pub history_len: u16,
    /// The mixture's prior outlier probability, in [0, 1) (checked whatever the model).
    pub rmekf_outlier_rate: f64,
    /// The mixture's outlier variance factor, > 1 (checked whatever the model).
    pub rmekf_outlier_factor: f64,
}

/// The end of one target's run: simulator → estimator on `relnav/<target>/control`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EndOfRun {
    /// Target.
    pub target: TargetId,
    /// Run id of the `Configure` that started the run.
    pub run_id: u64,
    /// Messages the simulator put on the pose key in this run, good or bad: the estimator
    /// waits (bounded) until it has received that many, then reports the difference as missing.
    pub sent: u64,
    /// Stop the estimator process once this run's final status is out.
    pub shutdown: bool,
}

/// Run phase reported by a [`Status`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunPhase {
    /// Configured; filters will start from the next pose.
    Configured,
    /// Finished (after an `EndOfRun`, a new configuration, the state timeout or the
    /// estimator's exit); the counters are final.
    Finished,
    /// The `Configure` was refused (malformed, invalid physics, no slot free): `reason` says why.
    ConfigRefused,
    /// Another control message was refused (an end of run for another run, a shutdown this
    /// estimator does not allow, a payload that is no control message): `reason` says why.
    Refused,
}

/// Per-target run status and counters: estimator → simulator on
/// `relnav/<target>/estimate/status`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    /// Target.
    pub target: TargetId,
    /// Run id echoed from the `Configure`.
    pub run_id: u64,
    /// Phase.
    pub phase: RunPhase,
    /// With [`RunPhase::ConfigRefused`] and [`RunPhase::Refused`]: the code of the refusal
    /// (`Reason::code`); 0 otherwise.
    pub reason: u8,
    /// Pose messages received on the target's key, good or bad.
    pub received: u64,
    /// Of those, refused.
    pub rejected: u64,
    /// Measurements missing from the sequence (gaps in `seq`).
    pub lost: u64,
    /// `EndOfRun.sent − received` when the run finished (messages that never arrived).
    pub missing: u64,
    /// Measurements refused by the MEKF's gate.
    pub gated_mekf: u64,
    /// Measurements refused by the UKF's gate.
    pub gated_ukf: u64,
    /// Poses a filter could not use (a step that failed its health check, after which the
    /// filter restarts from the next pose, or a pose it refused as input).
    pub filter_errors: u64,
    /// Restarts of the MEKF after a failed step.
    pub reinitialised_mekf: u64,
    /// Restarts of the UKF after a failed step.
    pub reinitialised_ukf: u64,
    /// Refusals per reason, indexed by `WireError::code` (see `REASON_NAMES`).
    pub rejected_by_reason: [u64; crate::REASON_COUNT],
}

/// Any message.
#[derive(Debug, Clone, Copy, PartialEq)]
#[allow(clippy::large_enum_variant)] // fixed-size messages decoded by value: no allocation
pub enum Message {
    /// See [`CameraPose`].
    CameraPose(CameraPose),
    /// See [`Estimate`].
    Estimate(Estimate),
    /// See [`Configure`].
    Configure(Configure),
    /// See [`EndOfRun`].
    EndOfRun(EndOfRun),
    /// See [`Status`].
    Status(Status),
}

impl Message {
    /// The message's kind.
    pub fn kind(&self) -> Kind {
        match self {
            Self::CameraPose(_) => Kind::CameraPose,
            Self::Estimate(_) => Kind::Estimate,
            Self::Configure(_) => Kind::Configure,
            Self::EndOfRun(_) => Kind::EndOfRun,
            Self::Status(_) => Kind::Status,
        }
    }
    /// The target the message is about.
    pub fn target(&self) -> TargetId {
        match self {
            Self::CameraPose(m) => m.target,
            Self::Estimate(m) => m.target,
            Self::Configure(m) => m.target,
            Self::EndOfRun(m) => m.target,
            Self::Status(m) => m.target,
        }
    }
    /// Encode with header.
    pub fn encode(&self) -> Vec<u8> {
        match self {
            Self::CameraPose(m) => m.encode(),
            Self::Estimate(m) => m.encode(),
            Self::Configure(m) => m.encode(),
            Self::EndOfRun(m) => m.encode(),
            Self::Status(m) => m.encode(),
        }
    }
}

fn writer(kind: Kind) -> Writer {
    let body = kind.body_len();
    let mut w = Writer::with_capacity(HEADER_LEN + body);
    w.buf.extend_from_slice(&MAGIC);
    w.u8(VERSION);
    w.u8(kind.code());
    w.u32(body as u32);
    w
}

/// Byte offsets of every field of a kind's layout, relative to the start of the message
/// (header included), for `docs/wire.md` and for tests that corrupt single fields.
pub fn field_offsets(kind: Kind) -> &'static [(&'static str, usize, usize)] {
    match kind {
        Kind::CameraPose => CAMERA_POSE_FIELDS,
        Kind::Estimate => ESTIMATE_FIELDS,
        Kind::Configure => CONFIGURE_FIELDS,
        Kind::EndOfRun => END_OF_RUN_FIELDS,
        Kind::Status => STATUS_FIELDS,
    }
}

// (name, offset, length in bytes); the header is bytes 0..8 of every kind.
const CAMERA_POSE_FIELDS: &[(&str, usize, usize)] = &[
    ("target", 8, 32),
    ("seq", 40, 8),
    ("t_s", 48, 8),
    ("r_m", 56, 24),
    ("q_obs_from_body", 80, 32),
    ("cov_6x6", 112, 288),
    ("force_body_n", 400, 24),
    ("torque_body_nm", 424, 24),
    ("flags", 448, 1),
    ("reserved", 449, 7),
];
const ESTIMATE_FIELDS: &[(&str, usize, usize)] = &[
    ("target", 8, 32),
    ("filter", 40, 1),
    ("flags", 41, 1),
    ("reserved", 42, 6),
    ("seq", 48, 8),
    ("t_s", 56, 8),
    ("state", 64, 104),
    ("cov_12x12", 168, 1152),
    ("nis", 1320, 8),
    ("received", 1328, 8),
    ("rejected", 1336, 8),
    ("lost", 1344, 8),
    ("gated", 1352, 8),
    ("compute_ns", 1360, 8),
];
const CONFIGURE_FIELDS: &[(&str, usize, usize)] = &[
    ("target", 8, 32),
    ("run_id", 40, 8),
    ("filters", 48, 1),
    ("init", 49, 1),
    ("mean_propagation", 50, 1),
    ("rmekf_max_iterations", 51, 1),
    ("rmekf_r_is_covariance", 52, 1),
    ("rmekf_noise", 53, 1),
    ("history_len", 54, 2),
    ("mass_kg", 56, 8),
    ("inertia_kg_m2", 64, 72),
    ("force_psd_n2_s", 136, 72),
    ("torque_psd_n2m2_s", 208, 72),
    ("gate_probability", 280, 8),
    ("max_substep_s", 288, 8),
    ("t0_s", 296, 8),
    ("x0", 304, 104),
    ("p0_12x12", 408, 1152),
    ("rmekf_dof", 1560, 8),
    ("rmekf_tolerance", 1568, 8),
    ("rmekf_outlier_rate", 1576, 8),
    ("rmekf_outlier_factor", 1584, 8),
];
const END_OF_RUN_FIELDS: &[(&str, usize, usize)] =
    &[("target", 8, 32), ("run_id", 40, 8), ("sent", 48, 8), ("flags", 56, 1), ("reserved", 57, 7)];
const STATUS_FIELDS: &[(&str, usize, usize)] = &[
    ("target", 8, 32),
    ("run_id", 40, 8),
    ("phase", 48, 1),
    ("reason", 49, 1),
    ("reserved", 50, 6),
    ("received", 56, 8),
    ("rejected", 64, 8),
    ("lost", 72, 8),
    ("missing", 80, 8),
    ("gated_mekf", 88, 8),
    ("gated_ukf", 96, 8),
    ("filter_errors", 104, 8),
    ("reinitialised_mekf", 112, 8),
    ("reinitialised_ukf", 120, 8),
    ("rejected_by_reason", 128, 256),
];

pub(crate) const CAMERA_POSE_BODY: usize = TARGET_FIELD_LEN + 8 + 8 + 3 * 8 + 4 * 8 + 36 * 8 + 3 * 8 + 3 * 8 + 8;
pub(crate) const ESTIMATE_BODY: usize = TARGET_FIELD_LEN + 8 + 8 + 8 + 13 * 8 + 144 * 8 + 8 + 5 * 8;
pub(crate) const CONFIGURE_BODY: usize = TARGET_FIELD_LEN + 8 + 8 + 8 + 3 * 9 * 8 + 8 + 8 + 8 + 13 * 8 + 144 * 8 + 4 * 8;
pub(crate) const END_OF_RUN_BODY: usize = TARGET_FIELD_LEN + 8 + 8 + 8;
pub(crate) const STATUS_BODY: usize = TARGET_FIELD_LEN + 8 + 8 + 9 * 8 + crate::REASON_COUNT * 8;
/// The longest body of any kind (the configuration, 1584 bytes; 1592 with the header).
pub(crate) const MAX_BODY: usize = CONFIGURE_BODY;

/// Largest variance of a measured position, per axis (m²): σ = 1 km.
pub const POSE_POSITION_VARIANCE_MAX_M2: f64 = 1e6;
/// Largest variance of an attitude error, per axis (rad²): σ = π (beyond that an attitude
/// carries no information); also bounds `P0`'s attitude block.
pub const ATTITUDE_VARIANCE_MAX_RAD2: f64 = std::f64::consts::PI * std::f64::consts::PI;
/// Largest diagonal of `P0` per block `[δr (m²), δv (m²/s²), δθ (rad²), δω (rad²/s²)]`:
/// σ = 1000 km, 1 km/s, π rad, 100 rad/s.
pub const P0_VARIANCE_MAX: [f64; 4] = [1e12, 1e6, ATTITUDE_VARIANCE_MAX_RAD2, 1e4];

/// The diagonal of a row-major `n × n` covariance (checked positive definite already) below
/// `limit(i)`.
fn check_variances(field: &'static str, c: &[f64], n: usize, limit: impl Fn(usize) -> f64) -> Result<(), WireError> {
    for i in 0..n {
        let (value, limit) = (c[i * n + i], limit(i));
        if value > limit {
            return Err(WireError::CovarianceOutOfRange { field, index: i, value, limit });
        }
    }
    Ok(())
}

/// A 13-state's quaternion `x[6..10]` must be unit (its other elements are checked finite on read).
fn check_state(field: &'static str, x: &[f64; 13]) -> Result<(), WireError> {
    let q = [x[6], x[7], x[8], x[9]];
    check_unit_quaternion(field, &q)
}

/// A symmetric positive semi-definite 3×3 (noise PSD): symmetric and non-negative diagonal.
fn check_psd3(field: &'static str, m: &[f64; 9]) -> Result<(), WireError> {
    for i in 0..3 {
        if m[i * 4] < 0.0 {
            return Err(WireError::NotPositiveDefinite { field, pivot: i, value: m[i * 4] });
        }
        for j in (i + 1)..3 {
            let a = (m[i * 3 + j] - m[j * 3 + i]).abs();
            let scale = m.iter().fold(0.0_f64, |s, v| s.max(v.abs()));
            if a > 1e-9 * scale {
                return Err(WireError::NotSymmetric { field, row: i, col: j, asymmetry: a });
            }
        }
    }
    Ok(())
}

impl CameraPose {
    /// Encode with header (456 bytes). Encoding does not validate: [`CameraPose::decode`] does.
    pub fn encode(&self) -> Vec<u8> {
        let mut w = writer(Kind::CameraPose);
        w.target(&self.target);
        w.u64(self.seq);
        w.f64(self.t_s);
        w.f64s(&self.r_m);
        w.f64s(&self.q_obs_from_body);
        w.f64s(&self.cov_6x6);
        w.f64s(&self.force_body_n);
        w.f64s(&self.torque_body_nm);
        w.u8(u8::from(self.cov_observer_frame));
        w.zeros(7);
        w.buf
    }

    /// Decode and validate a whole message that must be a camera pose.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        match crate::decode(bytes)? {
            Message::CameraPose(m) => Ok(m),
            other => Err(WireError::UnexpectedKind { expected: Kind::CameraPose.name(), got: other.kind().name() }),
        }
    }

    pub(crate) fn read_body(r: &mut Reader<'_>) -> Result<Self, WireError> {
        let target = r.target()?;
        let seq = r.u64()?;
        let t_s = r.f64("t_s")?;
        let r_m = r.f64s::<3>("r_m")?;
        let q_obs_from_body = r.f64s::<4>("q_obs_from_body")?;
        let cov_6x6 = r.f64s::<36>("cov_6x6")?;
        let force_body_n = r.f64s::<3>("force_body_n")?;
        let torque_body_nm = r.f64s::<3>("torque_body_nm")?;
        let flags = r.u8()?;
        if flags > 1 {
            return Err(WireError::BadEnum { field: "flags", value: u64::from(flags) });
        }
        r.reserved(7)?;
        check_unit_quaternion("q_obs_from_body", &q_obs_from_body)?;
        check_covariance::<6>("cov_6x6", &cov_6x6)?;
        check_variances(
            "cov_6x6",
            &cov_6x6,
            6,
            |i| if i < 3 { POSE_POSITION_VARIANCE_MAX_M2 } else { ATTITUDE_VARIANCE_MAX_RAD2 },
        )?;
        Ok(Self { target, seq, t_s, r_m, q_obs_from_body, cov_6x6, force_body_n, torque_body_nm, cov_observer_frame: flags == 1 })
    }
}

impl Estimate {
    /// Encode with header (1368 bytes).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = writer(Kind::Estimate);
        w.target(&self.target);
        w.u8(self.filter.code());
        w.u8(u8::from(self.accepted)
            | (u8::from(self.initialised) << 1)
            | (u8::from(self.failed) << 2)
            | (u8::from(self.reinitialised) << 3)
            | (u8::from(self.filter_lost) << 4)
            | (u8::from(self.revision) << 5)
            | (u8::from(self.late) << 6));
        w.zeros(6);
        w.u64(self.seq);
        w.f64(self.t_s);
        w.f64s(&self.state);
        w.f64s(&self.cov_12x12);
        w.f64(self.nis);
        for c in [self.received, self.rejected, self.lost, self.gated, self.compute_ns] {
            w.u64(c);
        }
        w.buf
    }

    /// Decode and validate a whole message that must be an estimate.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        match crate::decode(bytes)? {
            Message::Estimate(m) => Ok(m),
            other => Err(WireError::UnexpectedKind { expected: Kind::Estimate.name(), got: other.kind().name() }),
        }
    }

    pub(crate) fn read_body(r: &mut Reader<'_>) -> Result<Self, WireError> {
        let target = r.target()?;
        let filter = FilterKind::from_code(r.u8()?)?;
        let flags = r.u8()?;
        if flags & !0b111_1111 != 0 {
            return Err(WireError::BadEnum { field: "flags", value: u64::from(flags) });
        }
        r.reserved(6)?;
        let seq = r.u64()?;
        let t_s = r.f64("t_s")?;
        let state = r.f64s::<13>("state")?;
        let cov_12x12 = r.f64s::<144>("cov_12x12")?;
        let nis = r.f64("nis")?;
        let received = r.u64()?;
        let rejected = r.u64()?;
        let lost = r.u64()?;
        let gated = r.u64()?;
        let compute_ns = r.u64()?;
        check_state("state", &state)?;
        Ok(Self {
            target,
            filter,
            accepted: flags & 1 != 0,
            initialised: flags & 2 != 0,
            failed: flags & 4 != 0,
            reinitialised: flags & 8 != 0,
            filter_lost: flags & 16 != 0,
            revision: flags & 32 != 0,
            late: flags & 64 != 0,
            seq,
            t_s,
            state,
            cov_12x12,
            nis,
            received,
            rejected,
            lost,
            gated,
            compute_ns,
        })
    }
}

impl Configure {
    /// Encode with header (1592 bytes).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = writer(Kind::Configure);
        w.target(&self.target);
        w.u64(self.run_id);
        w.u8(self.filters);
        w.u8(match self.init {
            InitMode::Given => 0,
            InitMode::FromFirstMeasurement => 1,
        });
        w.u8(match self.mean_propagation {
            MeanPropagation::Rk4 => 0,
            MeanPropagation::FirstOrder => 1,
        });
        w.u8(self.rmekf_max_iterations);
        w.u8(u8::from(self.rmekf_r_is_covariance));
        w.u8(match self.rmekf_noise {
            RmekfNoise::StudentT => 0,
            RmekfNoise::Mixture => 1,
        });
        w.u16(self.history_len);
        w.f64(self.mass_kg);
        w.f64s(&self.inertia_kg_m2);
        w.f64s(&self.force_psd_n2_s);
        w.f64s(&self.torque_psd_n2m2_s);
        w.f64(self.gate_probability);
        w.f64(self.max_substep_s);
        w.f64(self.t0_s);
        w.f64s(&self.x0);
        w.f64s(&self.p0_12x12);
        w.f64(self.rmekf_dof);
        w.f64(self.rmekf_tolerance);
        w.f64(self.rmekf_outlier_rate);
        w.f64(self.rmekf_outlier_factor);
        w.buf
    }

    /// Decode and validate a whole message that must be a configuration.
    pub fn decode(bytes: &[u8]) -> Result<Self, WireError> {
        match crate::decode(bytes)? {
            Message::Configure(m) => Ok(m),
            other => Err(WireError::UnexpectedKind { expected: Kind::Configure.name(), got: other.kind().name() }),
        }
    }

    /// Whether `filter` is to run.
    pub fn runs(&self, filter: FilterKind) -> bool {
        self.filters & filter.bit() != 0
    }

    pub(crate) fn read_body(r: &mut Reader<'_>) -> Result<Self, WireError> {
        let target = r.target()?;
        let run_id = r.u64()?;
        let filters = r.u8()?;
        if filters == 0 || filters & !0b111 != 0 {
            return Err(WireError::BadEnum { field: "filters", value: u64::from(filters) });
        }
        let init = match r.u8()? {
            0 => InitMode::Given,
            1 => InitMode::FromFirstMeasurement,
            v => return Err(WireError::BadEnum { field: "init", value: u64::from(v) }),
        };
        let mean_propagation = match r.u8()? {
            0 => MeanPropagation::Rk4,
            1 => MeanPropagation::FirstOrder,
            v => return Err(WireError::BadEnum { field: "mean_propagation", value: u64::from(v) }),
        };
        let rmekf_max_iterations = r.u8()?;
        let rmekf_r_is_covariance = match r.u8()? {
            0 => false,
            1 => true,
            v => return Err(WireError::BadEnum { field: "rmekf_r_is_covariance", value: u64::from(v) }),
        };
        let rmekf_noise = match r.u8()? {
            0 => RmekfNoise::StudentT,
            1 => RmekfNoise::Mixture,
            v => return Err(WireError::BadEnum { field: "rmekf_noise", value: u64::from(v) }),
        };
        let history_len = r.u16()?;
        let mass_kg = r.f64("mass_kg")?;
        let inertia_kg_m2 = r.f64s::<9>("inertia_kg_m2")?;
        let force_psd_n2_s = r.f64s::<9>("force_psd_n2_s")?;
        let torque_psd_n2m2_s = r.f64s::<9>("torque_psd_n2m2_s")?;
        let gate_probability = r.f64("gate_probability")?;
        let max_substep_s = r.f64("max_substep_s")?;
        let t0_s = r.f64("t0_s")?;
        let x0 = r.f64s::<13>("x0")?;
        let p0_12x12 = r.f64s::<144>("p0_12x12")?;
        let rmekf_dof = r.f64("rmekf_dof")?;
        let rmekf_tolerance = r.f64("rmekf_tolerance")?;
        let rmekf_outlier_rate = r.f64("rmekf_outlier_rate")?;
        let rmekf_outlier_factor = r.f64("rmekf_outlier_factor")?;
        check_positive("mass_kg", mass_kg)?;
        check_covariance::<3>("inertia_kg_m2", &inertia_kg_m2)?;
        check_psd3("force_psd_n2_s", &force_psd_n2_s)?;
        check_psd3("torque_psd_n2m2_s", &torque_psd_n2m2_s)?;
        if !(0.0..1.0).contains(&gate_probability) {
            return Err(WireError::OutOfRange {
                field: "gate_probability",
                allowed: "0 (off) or in (0, 1)",
                value: gate_probability,
            });
        }
        check_positive("max_substep_s", max_substep_s)?;
        check_state("x0", &x0)?;
        check_covariance::<12>("p0_12x12", &p0_12x12)?;
        check_variances("p0_12x12", &p0_12x12, 12, |i| P0_VARIANCE_MAX[i / 3])?;
        if !(1..=100).contains(&rmekf_max_iterations) {
            return Err(WireError::BadEnum { field: "rmekf_max_iterations", value: u64::from(rmekf_max_iterations) });
        }
        if rmekf_dof <= 0.0 {
            return Err(WireError::OutOfRange { field: "rmekf_dof", allowed: "> 0", value: rmekf_dof });
        }
        if !(rmekf_tolerance > 0.0 && rmekf_tolerance < 1.0) {
            return Err(WireError::OutOfRange { field: "rmekf_tolerance", allowed: "in (0, 1)", value: rmekf_tolerance });
        }
        // the mixture's two numbers are checked whatever the model (finite already)
        if !(0.0..1.0).contains(&rmekf_outlier_rate) {
            return Err(WireError::OutOfRange { field: "rmekf_outlier_rate", allowed: "in [0, 1)", value: rmekf_outlier_rate });
        }
        if rmekf_outlier_factor <= 1.0 {
            return Err(WireError::OutOfRange {
                field: "rmekf_outlier_factor",
                allowed: "> 1 (a variance factor)",
                value: rmekf_outlier_factor,
            });
        }
        Ok(Self {
            target,
            run_id,
            filters,
            init,
            mean_propagation,
            mass_kg,
            inertia_kg_m2,
            force_psd_n2_s,
            torque_psd_n2m2_s,
            gate_probability,
            max_substep_s,
            t0_s,
            x0,
            p0_12x12,
            rmekf_dof,
            rmekf_r_is_covariance,
            rmekf_max_iterations,
            rmekf_tolerance,
            rmekf_noise,
            history_len,
            rmekf_outlier_rate,
            rmekf_outlier_factor,
        })
    }
}

impl EndOfRun {
    /// Encode with header (64 bytes).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = writer(Kind::EndOfRun);
        w.target(&self.target);
        w.u64(self.run_id);
        w.u64(self.sent);
        w.u8(u8::from(self.shutdown));
        w.zeros(7);
        w.buf
    }

    pub(crate) fn read_body(r: &mut Reader<'_>) -> Result<Self, WireError> {
        let target = r.target()?;
        let run_id = r.u64()?;
        let sent = r.u64()?;
        let flags = r.u8()?;
        if flags > 1 {
            return Err(WireError::BadEnum { field: "flags", value: u64::from(flags) });
        }
        r.reserved(7)?;
        Ok(Self { target, run_id, sent, shutdown: flags == 1 })
    }
}

impl Status {
    /// A status with all counters zero.
    pub fn new(target: TargetId, run_id: u64, phase: RunPhase) -> Self {
        Self {
            target,
            run_id,
            phase,
            reason: 0,
            received: 0,
            rejected: 0,
            lost: 0,
            missing: 0,
            gated_mekf: 0,
            gated_ukf: 0,
            filter_errors: 0,
            reinitialised_mekf: 0,
            reinitialised_ukf: 0,
            rejected_by_reason: [0; crate::REASON_COUNT],
        }
    }

    /// Encode with header (384 bytes).
    pub fn encode(&self) -> Vec<u8> {
        let mut w = writer(Kind::Status);
        w.target(&self.target);
        w.u64(self.run_id);
        w.u8(match self.phase {
            RunPhase::Configured => 1,
            RunPhase::Finished => 2,
            RunPhase::ConfigRefused => 3,
            RunPhase::Refused => 4,
        });
        w.u8(self.reason);
        w.zeros(6);
        for c in [
            self.received,
            self.rejected,
            self.lost,
            self.missing,
            self.gated_mekf,
            self.gated_ukf,
            self.filter_errors,
            self.reinitialised_mekf,
            self.reinitialised_ukf,
        ] {
            w.u64(c);
        }
        for c in self.rejected_by_reason {
            w.u64(c);
        }
        w.buf
    }

    pub(crate) fn read_body(r: &mut Reader<'_>) -> Result<Self, WireError> {
        let target = r.target()?;
        let run_id = r.u64()?;
        let phase = match r.u8()? {
            1 => RunPhase::Configured,
            2 => RunPhase::Finished,
            3 => RunPhase::ConfigRefused,
            4 => RunPhase::Refused,
            v => return Err(WireError::BadEnum { field: "phase", value: u64::from(v) }),
        };
        let reason = r.u8()?;
        if usize::from(reason) >= crate::REASON_COUNT {
            return Err(WireError::BadEnum { field: "reason", value: u64::from(reason) });
        }
        r.reserved(6)?;
        let mut s = Self::new(target, run_id, phase);
        s.reason = reason;
        s.received = r.u64()?;
        s.rejected = r.u64()?;
        s.lost = r.u64()?;
        s.missing = r.u64()?;
        s.gated_mekf = r.u64()?;
        s.gated_ukf = r.u64()?;
        s.filter_errors = r.u64()?;
        s.reinitialised_mekf = r.u64()?;
        s.reinitialised_ukf = r.u64()?;
        for c in s.rejected_by_reason.iter_mut() {
            *c = r.u64()?;
        }
        Ok(s)
    }
}
