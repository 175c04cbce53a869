//! The NIS gate with lock-out recovery: a measurement whose normalised innovation squared
//! exceeds `χ²₆(p)` is reported and not applied, unless the filter has rejected
//! [`GATE_LOCKOUT_REJECTIONS`](crate::filter::gate::GATE_LOCKOUT_REJECTIONS) in a row, when the estimate rather than the camera is the
//! suspect (see that constant).

/// Consecutive gated rejections after which a filter takes itself to be locked out.
///
/// A χ² gate trusts the filter's own prediction to judge the measurements. If an outlier
/// slips through (or the start is poor) the prediction can drift so far that every good
/// measurement then fails the gate, and the filter coasts away for good (seen in the
/// `robust` campaign: 5 % of trials diverged, with 15 % Type I at ×25 variance). After this
/// many rejections in a row (0.1 s at 100 Hz) the estimate, not the camera, is the likely
/// culprit: each further measurement is applied ungated, with the predicted covariance
/// first inflated by `clamp(NIS / 6, 1,` [`LOCKOUT_MAX_INFLATION`]`)` (towards the point where the innovation is
/// consistent with it), until one falls inside the gate again.
pub const GATE_LOCKOUT_REJECTIONS: u32 = 10;

/// The largest factor one lock-out recovery update inflates `P` by (×100 in σ).
///
/// The factor that makes the innovation consistent, `NIS / 6`, is unbounded: a burst of
/// 180°-flipped attitudes (a 4 rad GRP residual against σ_θ ≈ 1e-3) asks for ~1e10, and a
/// covariance blown up that much in every direction (velocity and rate too, which the pose
/// does not see) loses its positive definiteness to rounding in the next updates. Capped,
/// a recovery moves the estimate at most ~100 σ per measurement; if that is not enough the
/// next measurement fails the gate again and recovers again (the lock-out count does not
/// reset until one passes), so a real divergence is still caught up within a few frames,
/// while a garbage burst cannot wreck `P` in one.
pub const LOCKOUT_MAX_INFLATION: f64 = 1e4;

/// The lock-out recovery's inflation of `P` for an innovation of normalised square `nis`:
/// `clamp(nis / 6, 1, LOCKOUT_MAX_INFLATION)`.
#[inline]
pub(crate) fn lockout_inflation(nis: f64) -> f64 {
    (nis / crate::filter::measurement::MEAS_DIM as f64).clamp(1.0, LOCKOUT_MAX_INFLATION)
}

/// The NIS gate of one filter, with lock-out recovery ([`GATE_LOCKOUT_REJECTIONS`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Gate {
    threshold: Option<f64>,
    rejected_in_a_row: u32,
}

impl Gate {
    /// A gate at `threshold` (None: no gating).
    pub(crate) fn new(threshold: Option<f64>) -> Self {
        Self { threshold, rejected_in_a_row: 0 }
    }

    /// Whether the last [`GATE_LOCKOUT_REJECTIONS`] updates all failed the gate.
    pub(crate) fn locked_out(&self) -> bool {
        self.threshold.is_some() && self.rejected_in_a_row >= GATE_LOCKOUT_REJECTIONS
    }

    /// The threshold for the next update: none while locked out.
    pub(crate) fn threshold(&self) -> Option<f64> {
        if self.locked_out() {
            None
        } else {
            self.threshold
        }
    }

    /// Count an update's NIS against the configured threshold.
    pub(crate) fn record(&mut self, nis: f64) {
        self.rejected_in_a_row = match self.threshold {
            Some(g) if nis > g => self.rejected_in_a_row.saturating_add(1),
            _ => 0,
        };
    }
}
