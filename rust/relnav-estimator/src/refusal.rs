//! Why the estimator refused a payload: a decode or stream error of relnav-wire, or one of
//! its own reasons, each with its stable code (`relnav_wire::Reason`, docs/wire.md).

use std::fmt;

use relnav_core::filter::late::LateError;
use relnav_core::FilterError;
use relnav_wire::{Reason, WireError};

/// One refusal, with what made it.
#[derive(Debug, Clone, PartialEq)]
pub enum Refusal {
    /// Malformed, or refused by the stream checks.
    Wire(WireError),
    /// A pose (or an end of run) for a target with no run in progress.
    NotConfigured,
    /// A payload longer than the longest message.
    TooLarge {
        /// Its length (bytes).
        len: usize,
    },
    /// A prediction that would cost more substeps than one pose may.
    OverComputeBudget {
        /// Substeps the pose would need.
        substeps: usize,
        /// The budget.
        budget: usize,
    },
    /// A thruster input the configured body could not feel.
    InputOutOfRange {
        /// `"force_body_n"` or `"torque_body_nm"`.
        field: &'static str,
        /// The acceleration it gives (m/s² or rad/s²).
        accel: f64,
        /// The bound.
        limit: f64,
    },
    /// An end of run for a run other than the one in progress.
    WrongRunId {
        /// The run it names.
        got: u64,
        /// The run in progress.
        running: u64,
    },
    /// An end of run asking the process to exit, which it does not allow.
    ShutdownNotAllowed,
    /// A configuration for a new target while every slot is taken.
    TooManyTargets {
        /// The limit.
        max_targets: usize,
    },
    /// A configuration relnav-core refuses.
    ConfigRefused(FilterError),
    /// No room in the target's queue or the estimator's.
    QueueFull,
    /// A configure asking for a longer late-pose history than this estimator keeps.
    HistoryTooLong {
        /// The configure's `history_len`.
        history_len: u16,
        /// `--max-history-len`.
        max: usize,
    },
    /// A late pose older than the run's history reaches (relnav-core's `LateError::TooOld`).
    OlderThanHistory(LateError),
}

impl Refusal {
    /// The stable reason.
    pub fn reason(&self) -> Reason {
        match self {
            Self::Wire(e) => e.reason_kind(),
            Self::NotConfigured => Reason::NotConfigured,
            Self::TooLarge { .. } => Reason::TooLarge,
            Self::OverComputeBudget { .. } => Reason::OverComputeBudget,
            Self::InputOutOfRange { .. } => Reason::InputOutOfRange,
            Self::WrongRunId { .. } => Reason::WrongRunId,
            Self::ShutdownNotAllowed => Reason::ShutdownNotAllowed,
            Self::TooManyTargets { .. } => Reason::TooManyTargets,
            Self::ConfigRefused(_) => Reason::ConfigRefused,
            Self::QueueFull => Reason::QueueFull,
            Self::HistoryTooLong { .. } => Reason::OutOfRangeOrEnum,
            Self::OlderThanHistory(_) => Reason::OlderThanHistory,
        }
    }
}

impl From<WireError> for Refusal {
    fn from(e: WireError) -> Self {
        Self::Wire(e)
    }
}

impl fmt::Display for Refusal {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Wire(e) => write!(f, "{e}"),
            Self::NotConfigured => f.write_str("no run in progress for this target"),
            Self::TooLarge { len } => {
                write!(f, "{len} bytes, longer than the longest message ({} bytes)", relnav_wire::MAX_MESSAGE_LEN)
            }
            Self::OverComputeBudget { substeps, budget } => {
                write!(f, "the prediction would take {substeps} substeps, more than the {budget} one pose may cost")
            }
            Self::InputOutOfRange { field, accel, limit } => {
                write!(f, "{field} accelerates the configured body by {accel:e}, more than the bound {limit:e}")
            }
            Self::WrongRunId { got, running } => write!(f, "end of run {got}, but run {running} is in progress"),
            Self::ShutdownNotAllowed => {
                f.write_str("remote shutdown is not allowed (start the estimator with --allow-remote-shutdown)")
            }
            Self::TooManyTargets { max_targets } => write!(f, "all {max_targets} target slots are taken"),
            Self::ConfigRefused(e) => write!(f, "relnav-core refuses the configuration: {e}"),
            Self::QueueFull => f.write_str("the target's queue (or the estimator's) is full"),
            Self::HistoryTooLong { history_len, max } => {
                write!(f, "history_len = {history_len} is longer than this estimator keeps (--max-history-len {max})")
            }
            Self::OlderThanHistory(e) => write!(f, "late pose: {e}"),
        }
    }
}
