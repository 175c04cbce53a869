//! Typed decode errors: each variant names the field and the offending value.

use thiserror::Error;

/// Why a payload was refused. Every malformed input maps to exactly one variant; decoding
/// never panics.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum WireError {
    /// Fewer bytes than the header, or than the length the header declares.
    #[error("truncated message: need {needed} bytes, got {got}")]
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes present.
        got: usize,
    },
    /// The first two bytes are not `b"RN"`.
    #[error("bad magic: expected 52 4e (\"RN\"), got {:02x} {:02x}", found[0], found[1])]
    BadMagic {
        /// The two bytes found.
        found: [u8; 2],
    },
    /// A version this decoder does not speak.
    #[error("unsupported wire version {found} (this decoder speaks version {supported})")]
    UnsupportedVersion {
        /// Version byte found.
        found: u8,
        /// The version this crate encodes and decodes.
        supported: u8,
    },
    /// A message kind byte that names no message.
    #[error("unknown message kind {found}")]
    UnknownKind {
        /// Kind byte found.
        found: u8,
    },
    /// The declared body length, or the payload size, does not match the kind's layout.
    #[error("wrong length for {kind}: expected {expected} bytes, got {got}")]
    WrongLength {
        /// Message kind.
        kind: &'static str,
        /// Length the layout requires.
        expected: usize,
        /// Length found (declared in the header, or the payload's size).
        got: usize,
    },
    /// A message of another kind than the caller asked for.
    #[error("expected a {expected} message, got {got}")]
    UnexpectedKind {
        /// Kind asked for.
        expected: &'static str,
        /// Kind found.
        got: &'static str,
    },
    /// The target id is empty, too long, not key-safe ASCII, or badly padded.
    #[error("bad target id: {reason}")]
    BadTarget {
        /// What is wrong with it.
        reason: &'static str,
    },
    /// A NaN or infinite number.
    #[error("{field}[{index}] must be finite, got {value}")]
    NonFinite {
        /// Field name.
        field: &'static str,
        /// Element index within the field.
        index: usize,
        /// Value found.
        value: f64,
    },
    /// An all-zero quaternion (no attitude at all).
    #[error("{field} is the zero quaternion")]
    ZeroQuaternion {
        /// Field name.
        field: &'static str,
    },
    /// A quaternion whose norm is not 1 (to 1e-6).
    #[error("{field} must have unit norm (to 1e-6), got norm {norm}")]
    QuaternionNotUnit {
        /// Field name.
        field: &'static str,
        /// Norm found.
        norm: f64,
    },
    /// A covariance that is not symmetric (relative 1e-9).
    #[error("{field} is not symmetric: |C[{row},{col}] - C[{col},{row}]| = {asymmetry:.3e}")]
    NotSymmetric {
        /// Field name.
        field: &'static str,
        /// Row of the worst pair.
        row: usize,
        /// Column of the worst pair.
        col: usize,
        /// Its absolute asymmetry.
        asymmetry: f64,
    },
    /// A covariance that is not positive definite (its Cholesky factorisation fails).
    #[error("{field} is not positive definite (Cholesky pivot {pivot} is {value:.3e})")]
    NotPositiveDefinite {
        /// Field name.
        field: &'static str,
        /// Index of the failing pivot.
        pivot: usize,
        /// Value of the pivot.
        value: f64,
    },
    /// A number outside its allowed range.
    #[error("{field} out of range ({allowed}), got {value}")]
    OutOfRange {
        /// Field name.
        field: &'static str,
        /// The allowed range, in words.
        allowed: &'static str,
        /// Value found.
        value: f64,
    },
    /// An enumeration or flag byte with a value the layout does not define.
    #[error("{field} has undefined value {value}")]
    BadEnum {
        /// Field name.
        field: &'static str,
        /// Value found.
        value: u64,
    },
    /// Image time not after the previous accepted message of the same stream.
    #[error("time went backwards: t_s = {t_s} is not after the previous image time {last_t_s}")]
    TimeWentBackwards {
        /// Time of this message (s).
        t_s: f64,
        /// Time of the previous accepted message (s).
        last_t_s: f64,
    },
    /// Sequence number not after the previous accepted message of the same stream.
    #[error("sequence number {seq} is not after the previous one {last_seq} (duplicate or reordered)")]
    SequenceNotIncreasing {
        /// Sequence number of this message.
        seq: u64,
        /// Sequence number of the previous accepted message.
        last_seq: u64,
    },
    /// A sequence number that skips more numbers than a stream can lose.
    #[error("sequence number {seq} skips {skipped} numbers after {after:?} (at most {max_skip} may be lost at once)")]
    SequenceJump {
        /// Sequence number of this message.
        seq: u64,
        /// The highest sequence number seen before it (`None`: the first pose of the run).
        after: Option<u64>,
        /// Numbers it would count as lost.
        skipped: u64,
        /// The stream's limit.
        max_skip: u64,
    },
    /// An image time further after the stream's last one than one prediction may reach.
    #[error("image time t_s = {t_s} is {gap_s} s after the last one ({from_s}); the longest allowed gap is {max_gap_s} s")]
    GapTooLong {
        /// Time of this message (s).
        t_s: f64,
        /// The time it is measured from: the last accepted pose's, or the run's `t0_s` (s).
        from_s: f64,
        /// `t_s − from_s` (s).
        gap_s: f64,
        /// The stream's limit (s).
        max_gap_s: f64,
    },
    /// A covariance whose diagonal leaves its physical range.
    #[error("{field}[{index}][{index}] = {value:e} is above its bound {limit:e}")]
    CovarianceOutOfRange {
        /// Field name.
        field: &'static str,
        /// Diagonal index.
        index: usize,
        /// Value found.
        value: f64,
        /// The bound.
        limit: f64,
    },
}

/// Every reason a payload (or a control message) can be refused for, with its stable code:
/// the index of its counter in a status's `rejected_by_reason` and the `reason` byte of a
/// refusal status. Codes 1–13 and 21 are properties of one payload ([`crate::decode`]), 14,
/// 17 and 18 of a stream ([`crate::StreamValidator`]); the others are the estimator's.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Reason {
    /// Fewer bytes than the header or its declared length.
    Truncated = 1,
    /// Not `RN`.
    BadMagic = 2,
    /// A version byte other than this crate's.
    UnsupportedVersion = 3,
    /// A kind byte that names no message.
    UnknownKind = 4,
    /// A declared length other than the kind's, or trailing bytes.
    WrongLength = 5,
    /// A valid message of the wrong kind for its key.
    UnexpectedKind = 6,
    /// A bad target id, or one other than the key's.
    BadTarget = 7,
    /// A NaN or an infinity.
    NonFinite = 8,
    /// An all-zero quaternion.
    ZeroQuaternion = 9,
    /// A quaternion whose norm is off 1 by more than 1e-6.
    QuaternionNotUnit = 10,
    /// An asymmetric covariance (or inertia, PSD).
    NotSymmetric = 11,
    /// A covariance or inertia that is not positive definite.
    NotPositiveDefinite = 12,
    /// A number out of its range, an undefined enum or flag, non-zero reserved bytes.
    OutOfRangeOrEnum = 13,
    /// A pose not after the last accepted one (sequence number or image time).
    TimeOrSequenceBackwards = 14,
    /// A pose for a target with no run in progress.
    NotConfigured = 15,
    /// A payload longer than the longest message (dropped before it is decoded).
    TooLarge = 16,
    /// A sequence number that skips more numbers than a stream may lose at once.
    SequenceJump = 17,
    /// An image time further after the last one than one prediction may reach.
    GapTooLong = 18,
    /// A prediction that would need more substeps than one pose may cost.
    OverComputeBudget = 19,
    /// A thruster force or torque beyond what the configured body can feel.
    InputOutOfRange = 20,
    /// A covariance whose diagonal leaves its physical range.
    CovarianceOutOfRange = 21,
    /// An end of run for a run other than the one in progress.
    WrongRunId = 22,
    /// An end of run asking the estimator to exit, which this estimator does not allow.
    ShutdownNotAllowed = 23,
    /// A configuration for a new target while every slot is taken.
    TooManyTargets = 24,
    /// A configuration relnav-core refuses (e.g. an inertia no body can have).
    ConfigRefused = 25,
    /// The target's queue, or the estimator's, is full.
    QueueFull = 26,
    /// A late pose older than the run's late-pose history reaches (it cannot be re-filtered).
    OlderThanHistory = 27,
}

impl Reason {
    /// Every reason, in code order.
    pub const ALL: [Reason; 27] = [
        Self::Truncated,
        Self::BadMagic,
        Self::UnsupportedVersion,
        Self::UnknownKind,
        Self::WrongLength,
        Self::UnexpectedKind,
        Self::BadTarget,
        Self::NonFinite,
        Self::ZeroQuaternion,
        Self::QuaternionNotUnit,
        Self::NotSymmetric,
        Self::NotPositiveDefinite,
        Self::OutOfRangeOrEnum,
        Self::TimeOrSequenceBackwards,
        Self::NotConfigured,
        Self::TooLarge,
        Self::SequenceJump,
        Self::GapTooLong,
        Self::OverComputeBudget,
        Self::InputOutOfRange,
        Self::CovarianceOutOfRange,
        Self::WrongRunId,
        Self::ShutdownNotAllowed,
        Self::TooManyTargets,
        Self::ConfigRefused,
        Self::QueueFull,
        Self::OlderThanHistory,
    ];

    /// The stable code (index into [`REASON_NAMES`] and into `rejected_by_reason`).
    pub fn code(self) -> usize {
        self as usize
    }

    /// The reason with this code, if any.
    pub fn from_code(code: usize) -> Option<Self> {
        Self::ALL.get(code.checked_sub(1)?).copied()
    }

    /// The short stable name (`REASON_NAMES[code]`).
    pub fn name(self) -> &'static str {
        REASON_NAMES[self.code()]
    }
}

/// Length of per-reason counter arrays (`Status::rejected_by_reason`): the codes of
/// [`Reason`] and room for later ones.
pub const REASON_COUNT: usize = 32;

/// Short stable names of the reasons, indexed by code ([`Reason::code`]); `"unused"` for a
/// code no reason has (0, and 28–31, free for later versions).
pub const REASON_NAMES: [&str; REASON_COUNT] = [
    "unused",
    "truncated",
    "bad_magic",
    "unsupported_version",
    "unknown_kind",
    "wrong_length",
    "unexpected_kind",
    "bad_target",
    "non_finite",
    "zero_quaternion",
    "quaternion_not_unit",
    "not_symmetric",
    "not_positive_definite",
    "out_of_range_or_enum",
    "time_or_sequence_backwards",
    "not_configured",
    "too_large",
    "sequence_jump",
    "gap_too_long",
    "over_compute_budget",
    "input_out_of_range",
    "covariance_out_of_range",
    "wrong_run_id",
    "shutdown_not_allowed",
    "too_many_targets",
    "config_refused",
    "queue_full",
    "older_than_history",
    "unused",
    "unused",
    "unused",
    "unused",
];

impl WireError {
    /// Why, as a [`Reason`].
    pub fn reason_kind(&self) -> Reason {
        match self {
            Self::Truncated { .. } => Reason::Truncated,
            Self::BadMagic { .. } => Reason::BadMagic,
            Self::UnsupportedVersion { .. } => Reason::UnsupportedVersion,
            Self::UnknownKind { .. } => Reason::UnknownKind,
            Self::WrongLength { .. } => Reason::WrongLength,
            Self::UnexpectedKind { .. } => Reason::UnexpectedKind,
            Self::BadTarget { .. } => Reason::BadTarget,
            Self::NonFinite { .. } => Reason::NonFinite,
            Self::ZeroQuaternion { .. } => Reason::ZeroQuaternion,
            Self::QuaternionNotUnit { .. } => Reason::QuaternionNotUnit,
            Self::NotSymmetric { .. } => Reason::NotSymmetric,
            Self::NotPositiveDefinite { .. } => Reason::NotPositiveDefinite,
            Self::OutOfRange { .. } | Self::BadEnum { .. } => Reason::OutOfRangeOrEnum,
            Self::TimeWentBackwards { .. } | Self::SequenceNotIncreasing { .. } => Reason::TimeOrSequenceBackwards,
            Self::SequenceJump { .. } => Reason::SequenceJump,
            Self::GapTooLong { .. } => Reason::GapTooLong,
            Self::CovarianceOutOfRange { .. } => Reason::CovarianceOutOfRange,
        }
    }

    /// Stable small integer for per-reason counters; `REASON_NAMES[code]` names it.
    pub fn code(&self) -> usize {
        self.reason_kind().code()
    }

    /// The short stable name of this error's reason.
    pub fn reason(&self) -> &'static str {
        self.reason_kind().name()
    }
}
