//! Per-stream checks that one message alone cannot show: time order and sequence gaps.

use crate::error::WireError;
use crate::messages::CameraPose;

/// What one accepted pose did to its stream.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StreamStep {
    /// Sequence numbers skipped just before this one (messages lost).
    pub lost: u64,
}

/// The state of one target's pose stream: the last accepted sequence number and image time.
///
/// A stream starts at `seq = 0` (so poses missing at the very start count as lost).
/// A pose is refused, and leaves the stream unchanged, if its sequence number is not after
/// the last accepted one (duplicate or reordered) or its image time is not after the last
/// accepted one (time going backwards, or standing still).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StreamValidator {
    last: Option<(u64, f64)>,
}

impl StreamValidator {
    /// A fresh stream.
    pub fn new() -> Self {
        Self::default()
    }

    /// Check `pose` against the stream and, if it passes, advance the stream.
    pub fn accept(&mut self, pose: &CameraPose) -> Result<StreamStep, WireError> {
        let lost = match self.last {
            None => pose.seq,
            Some((last_seq, last_t_s)) => {
                if pose.seq <= last_seq {
                    return Err(WireError::SequenceNotIncreasing { seq: pose.seq, last_seq });
                }
                // Both finite (the decoder refuses NaN), so `<=` also covers "standing still".
                if pose.t_s <= last_t_s {
                    return Err(WireError::TimeWentBackwards { t_s: pose.t_s, last_t_s });
                }
                pose.seq - last_seq - 1
            }
        };
        self.last = Some((pose.seq, pose.t_s));
        Ok(StreamStep { lost })
    }

    /// Last accepted `(seq, t_s)`, if any.
    pub fn last(&self) -> Option<(u64, f64)> {
        self.last
    }
}
