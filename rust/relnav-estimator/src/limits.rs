//! The bounds every target is held to (set on the command line, `cli::Args::limits`).
//!
//! They exist so that no target, however its poses look, can cost the others more than a
//! bounded delay, and so that no number can lock a target out (docs/wire.md, "Bounds"):
//!
//! * a pose may predict at most `max_gap_s` past the stream's last pose, and at most
//!   `max_substeps_per_pose` substeps (the compute budget: ~6 µs per substep for both filters
//!   on the benchmark machine, so 20 000 substeps ≈ 0.12 s);
//! * a pose may skip at most `max_seq_skip` sequence numbers;
//! * a thruster input may accelerate the configured body by at most `max_accel_m_s2`
//!   (|F| / m) and `max_angular_accel_rad_s2` (|τ| / I_min, the smallest principal moment);
//! * a target holds at most `queue_per_target` payloads waiting for its worker, all targets
//!   together at most `max_queued_bytes`;
//! * a run keeps at most `max_history_len` poses to re-filter a late one from (its
//!   configure's `history_len`; never more than [`HISTORY_LEN_CAP`]): a late pose costs at
//!   most that many filter steps per filter, plus the substeps from its insertion point to
//!   the newest image, which the compute budget bounds like any prediction.

use relnav_wire::StreamLimits;

/// The hard cap on a run's late-pose history (poses): `--max-history-len` may not exceed it.
/// Each entry holds a copy of each filter's track (under 5 KiB each, ~14 KiB for the three
/// filters, allocated when the run is configured), so one target's history is at most
/// ~14 MiB, ~1.7 MiB at the default `--max-history-len` of 128.
pub const HISTORY_LEN_CAP: usize = 1024;

/// The bounds of one estimator process (module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// Longest prediction one pose may ask for (s).
    pub max_gap_s: f64,
    /// Most substeps one pose may cost (per filter).
    pub max_substeps_per_pose: usize,
    /// Most sequence numbers one pose may skip.
    pub max_seq_skip: u64,
    /// Largest |F| / m of a pose's thruster force (m/s²).
    pub max_accel_m_s2: f64,
    /// Largest |τ| / I_min of a pose's thruster torque (rad/s²).
    pub max_angular_accel_rad_s2: f64,
    /// Most payloads waiting for one target's worker.
    pub queue_per_target: usize,
    /// Most payload bytes waiting for all workers together.
    pub max_queued_bytes: usize,
    /// Whether an end of run may ask the process to exit.
    pub allow_remote_shutdown: bool,
    /// Longest late-pose history a configure may ask for (poses, at most [`HISTORY_LEN_CAP`]).
    pub max_history_len: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_gap_s: 60.0,
            max_substeps_per_pose: 20_000,
            max_seq_skip: 100_000,
            max_accel_m_s2: 100.0,
            max_angular_accel_rad_s2: 100.0,
            queue_per_target: 1024,
            max_queued_bytes: 32 << 20,
            allow_remote_shutdown: false,
            max_history_len: 128,
        }
    }
}

impl Limits {
    /// The stream bounds of one run.
    pub fn stream(&self) -> StreamLimits {
        StreamLimits { max_skip: self.max_seq_skip, max_gap_s: self.max_gap_s }
    }
}
