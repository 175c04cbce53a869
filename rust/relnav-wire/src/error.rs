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
}

/// Number of distinct [`WireError`] reasons (the length of per-reason counter arrays).
pub const REASON_COUNT: usize = 16;

/// Short stable names of the reasons, indexed by [`WireError::code`]. Codes 0 and 15 are not
/// decode errors: 0 is unused, 15 is "not configured" (a pose for a target the estimator has
/// no filter configuration for), counted by the estimator beside the decode errors.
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
];

/// Code of the "not configured" rejection (see [`REASON_NAMES`]).
pub const REASON_NOT_CONFIGURED: usize = 15;

impl WireError {
    /// Stable small integer for per-reason counters; `REASON_NAMES[code]` names it.
    pub fn code(&self) -> usize {
        match self {
            Self::Truncated { .. } => 1,
            Self::BadMagic { .. } => 2,
            Self::UnsupportedVersion { .. } => 3,
            Self::UnknownKind { .. } => 4,
            Self::WrongLength { .. } => 5,
            Self::UnexpectedKind { .. } => 6,
            Self::BadTarget { .. } => 7,
            Self::NonFinite { .. } => 8,
            Self::ZeroQuaternion { .. } => 9,
            Self::QuaternionNotUnit { .. } => 10,
            Self::NotSymmetric { .. } => 11,
            Self::NotPositiveDefinite { .. } => 12,
            Self::OutOfRange { .. } | Self::BadEnum { .. } => 13,
            Self::TimeWentBackwards { .. } | Self::SequenceNotIncreasing { .. } => 14,
        }
    }

    /// The short stable name of this error's reason.
    pub fn reason(&self) -> &'static str {
        REASON_NAMES[self.code()]
    }
}
