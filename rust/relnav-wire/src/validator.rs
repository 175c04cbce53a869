//! Per-stream checks that one message alone cannot show: sequence order and gaps, time
//! order, and how far one pose may jump ahead.
//!
//! A stream (one target's poses in one run) keeps three things: the last *accepted* pose's
//! `(seq, t_s)` (a pose the filters used), the highest sequence number *seen* (a pose that
//! passed the sequence check, used or not), and the time the run starts from (`t0_s` of a
//! configuration with a given initial state). The checks, in this order:
//!
//! 1. [`StreamValidator::check_sequence`]: `seq` must be after the last accepted one
//!    (else `time_or_sequence_backwards`: a duplicate or a reordered pose), and may skip at
//!    most `max_skip` numbers after the highest seen (else `sequence_jump`; the first pose of a
//!    run counts from −1, so `seq ≤ max_skip`). A pose that passes counts the numbers it skips
//!    as lost, once: the highest seen moves up even if the pose is refused afterwards, so the
//!    same gap is never counted again.
//! 2. [`StreamValidator::check_time`]: `t_s` must be after the last accepted pose's time
//!    (else `time_or_sequence_backwards`), not before the run's `t0_s` before the first one,
//!    and at most `max_gap_s` after either (else `gap_too_long`). Nothing changes.
//! 3. [`StreamValidator::commit`]: the filters used the pose; it becomes the last accepted.
//!
//! A pose refused by 1 or 2 leaves the accepted pose as it was, so a good pose after a bad
//! one is judged against the last good one: a far-future image time cannot lock the stream
//! out, nor can a bogus sequence number.
//!
//! A stream that takes late poses ([`StreamValidator::taking_late`], a run with a late-pose
//! history) keeps the sequence check as it is but lets 2 pass a `t_s` at or before the
//! newest accepted one (not before `t0_s`): whether it can still be re-filtered is the
//! history's to say. Its time is then the newest accepted image time, which a late pose
//! does not move back, and the gap bound still holds from it, so a far-future time is refused
//! before it reaches any history.

use crate::error::WireError;
use crate::messages::CameraPose;

/// What one pose did to its stream's sequence.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamStep {
    /// Sequence numbers skipped just before this one (messages lost).
    pub lost: u64,
}

/// The bounds of one stream.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamLimits {
    /// Most sequence numbers one pose may skip.
    pub max_skip: u64,
    /// Longest time (s) from the last accepted pose (or `t0_s`) to the next.
    pub max_gap_s: f64,
}

impl StreamLimits {
    /// No bounds (every skip and every gap allowed).
    pub const NONE: Self = Self { max_skip: u64::MAX, max_gap_s: f64::INFINITY };
}

impl Default for StreamLimits {
    fn default() -> Self {
        Self::NONE
    }
}

/// The state of one target's pose stream (module doc).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StreamValidator {
    limits: StreamLimits,
    last: Option<(u64, f64)>,
    seen: Option<u64>,
    t0_s: Option<f64>,
    late: bool,
}

impl StreamValidator {
    /// A fresh stream without bounds.
    pub fn new() -> Self {
        Self::default()
    }

    /// A fresh stream with `limits`, starting at `t0_s` (`None`: the first pose's time
    /// starts it, as a run initialised from its first measurement does).
    pub fn with_limits(limits: StreamLimits, t0_s: Option<f64>) -> Self {
        Self { limits, last: None, seen: None, t0_s, late: false }
    }

    /// The same stream, taking late poses (module doc).
    pub fn taking_late(self) -> Self {
        Self { late: true, ..self }
    }

    /// Whether `pose` would be late: at or before the newest accepted image time.
    pub fn is_late(&self, pose: &CameraPose) -> bool {
        self.last.is_some_and(|(_, t)| pose.t_s <= t)
    }

    /// Check 1 of the module doc; on success the highest seen moves up to `pose.seq` and the
    /// numbers skipped are returned as lost.
    pub fn check_sequence(&mut self, pose: &CameraPose) -> Result<StreamStep, WireError> {
        if let Some((last_seq, _)) = self.last {
            if pose.seq <= last_seq {
                return Err(WireError::SequenceNotIncreasing { seq: pose.seq, last_seq });
            }
        }
        let lost = match self.seen {
            None => pose.seq,
            Some(seen) if pose.seq > seen => pose.seq - seen - 1,
            Some(_) => 0, // at or below a number seen already (that pose was refused): nothing new skipped
        };
        if lost > self.limits.max_skip {
            return Err(WireError::SequenceJump {
                seq: pose.seq,
                after: self.seen,
                skipped: lost,
                max_skip: self.limits.max_skip,
            });
        }
        self.seen = Some(self.seen.map_or(pose.seq, |s| s.max(pose.seq)));
        Ok(StreamStep { lost })
    }

    /// Check 2 of the module doc. Returns the gap (s) from the time the pose is measured
    /// from (0 for the first pose of a run without `t0_s`, and for a late pose).
    pub fn check_time(&self, pose: &CameraPose) -> Result<f64, WireError> {
        let from_s = match (self.last, self.t0_s) {
            (Some((_, last_t_s)), _) => {
                // Both finite (the decoder refuses NaN), so `<=` also covers "standing still".
                if pose.t_s <= last_t_s {
                    match self.t0_s {
                        Some(t0) if self.late && pose.t_s < t0 => {
                            return Err(WireError::TimeWentBackwards { t_s: pose.t_s, last_t_s: t0 })
                        }
                        _ if self.late => return Ok(0.0), // late: the history decides
                        _ => return Err(WireError::TimeWentBackwards { t_s: pose.t_s, last_t_s }),
                    }
                }
                last_t_s
            }
            (None, Some(t0)) => {
                if pose.t_s < t0 {
                    return Err(WireError::TimeWentBackwards { t_s: pose.t_s, last_t_s: t0 });
                }
                t0
            }
            (None, None) => return Ok(0.0),
        };
        let gap_s = pose.t_s - from_s;
        if gap_s > self.limits.max_gap_s {
            return Err(WireError::GapTooLong { t_s: pose.t_s, from_s, gap_s, max_gap_s: self.limits.max_gap_s });
        }
        Ok(gap_s)
    }

    /// Step 3 of the module doc: `pose` (which passed both checks) was used; the stream's
    /// time stays the newest accepted (a late pose does not move it back).
    pub fn commit(&mut self, pose: &CameraPose) {
        let t_s = self.last.map_or(pose.t_s, |(_, t)| t.max(pose.t_s));
        self.last = Some((pose.seq, t_s));
    }

    /// All three steps at once (for a caller whose every checked pose is used).
    pub fn accept(&mut self, pose: &CameraPose) -> Result<StreamStep, WireError> {
        let before = *self;
        let step = self.check_sequence(pose)?;
        if let Err(e) = self.check_time(pose) {
            *self = before;
            return Err(e);
        }
        self.commit(pose);
        Ok(step)
    }

    /// The last accepted `seq` and the newest accepted `t_s`, if any.
    pub fn last(&self) -> Option<(u64, f64)> {
        self.last
    }

    /// The highest sequence number seen so far, if any.
    pub fn highest_seen(&self) -> Option<u64> {
        self.seen
    }
}
