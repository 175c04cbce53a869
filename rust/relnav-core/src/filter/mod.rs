//! The filters: the [`Filter`] interface and its one time path, [`FilterKind`] and
//! [`UpdateReport`] here; what the filters share (configuration, measurement, health check,
//! gate, discretisation, update) and the three implementations in the submodules below.
//!
//! Dependencies point one way: this module names no implementation; `mekf` and `ukf`
//! implement [`Filter`] on the shared parts, `rmekf` on the MEKF's prediction and the shared
//! update with a Student-t noise model; `any` is the one place that names all three.
//!
//! # Conventions at this interface (see `docs/conventions.md`)
//!
//! * State `x = [r, v, q, ω]` ([`RigidState`]); error state `δx = [δr, δv, δθ, δω]` with the
//!   attitude error a body-frame rotation vector, `q_true = q_est ⊗ exp(δθ)`. Every
//!   covariance that enters or leaves (P0, P, the measurement R on `[r (m), δθ (rad)]`) is in
//!   those units. Inside, both filters carry the attitude error as generalized Rodrigues
//!   parameters `g = 4 q_v / (1 + q_w)` (four times the MRP, USQUE's `a = 1, f = 4`); its
//!   Jacobian with respect to `δθ` is the identity at `δθ = 0`, which is where the error sits
//!   after every reset, so P needs no conversion at the boundary; the nonlinear maps (the
//!   residual and the reset) use the exact GRP formulas.
//! * Process noise (the paper's eqs. 62–64): white force noise of PSD `Wc1` (N²·s, observer
//!   axes) on `v'`, white torque noise of PSD `Wc2` (N²·m²·s, body axes) on `ω'`, uncorrelated
//!   (`discretize`).
//!
//! # Time handling: the one code path
//!
//! Every caller (the estimator process, the Python bindings, the tests) moves a filter in
//! time only through [`Filter::predict_to`] / [`Filter::process`], so that the same inputs
//! give bit-for-bit the same outputs everywhere. The exact sequence of
//! `process(m, u)` from filter time `t0` is:
//!
//! 1. validate `m` (finite, unit quaternion to 1e-6, SPD covariance) and `u` (finite);
//!    `m.t_s < t0` is [`FilterError::TimeWentBackwards`];
//! 2. `span = m.t_s - t0`; if `span > 0`, `n = max(1, ceil(span / max_dt_s - 1e-9))`
//!    substeps; substep `k` (1-based) ends at `t_k = t0 + k · max_dt_s` for `k < n` and at
//!    `t_n = m.t_s` exactly; each is one [`Filter::step_to`] with `u` held, its length
//!    `t_k − t_{k−1}` computed inside. So all substeps are `max_dt_s` long except a last,
//!    shorter one (or one up to `1e-9 · max_dt_s` longer, which absorbs rounding);
//! 3. [`Filter::correct`] at `t = m.t_s`: innovation (with the quaternion sign flip), NIS,
//!    gate, Joseph-form update, reset, and the covariance health check of the final P
//!    (the predicted one if the gate rejected the measurement).
//!
//! [`Filter::predict_to`] alone is step 2 followed by the health check;
//! [`Filter::update`] alone is step 3 after checking that `m.t_s` equals the filter time.
//!
//! If any step fails the filter is left exactly as it was before the call.
//! A missed frame is simply not processed: the next `process` predicts across the gap.

/// Any filter chosen at run time ([`any::AnyFilter`]): the one place naming all three.
pub mod any;
/// What both filters carry: configuration, noise, gate, estimate, covariance, time.
mod common;
/// The filter configuration: assumed model, process noise, gate, longest substep.
pub mod config;
/// Process noise and the per-step discretisation `Φ`, `Qd`, and `Φ P Φᵀ`.
pub mod discretize;
/// The NIS gate with lock-out recovery.
pub mod gate;
/// The covariance health check and the validation of initial conditions.
pub mod health;
/// Per-image inputs from a piecewise-constant input history (interval means).
pub mod inputs;
/// The pose measurement, its validation, `H`, and the initial estimate from it.
pub mod measurement;
/// The multiplicative extended Kalman filter (MRP-type attitude error).
pub mod mekf;
/// The robust MEKF: the MEKF's prediction, a variational-Bayes Student-t update.
pub mod rmekf;
/// A filter run that never aborts: lost on a failed step, restarted from the next measurement.
pub mod track;
/// The multiplicative unscented Kalman filter (USQUE).
pub mod ukf;
/// The linear measurement update both filters share: innovation, gain, Joseph form, reset.
pub mod update;

use std::fmt;
use std::str::FromStr;

use crate::dynamics::{ErrorMatrix, Inputs, RigidState};
use crate::error::FilterError;
use crate::propagate::check_dt;
use config::FilterConfig;
use measurement::{Measurement, Vector6};

/// GRP parameters used inside both filters: `g = f q_v / (a + q_w)` with `a = 1, f = 4`.
pub(crate) const GRP_A: f64 = 1.0;

/// See [`GRP_A`].
pub(crate) const GRP_F: f64 = 4.0;

/// Longest prediction a single call may make, in substeps (guards against a runaway gap).
pub const MAX_SUBSTEPS: usize = 10_000_000;

/// What one update did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct UpdateReport {
    /// Time of the update (s).
    pub t_s: f64,
    /// Normalised innovation squared `νᵀ S⁻¹ ν` (6 degrees of freedom).
    pub nis: f64,
    /// Whether the measurement was applied (false: rejected by the gate).
    pub accepted: bool,
    /// The gate threshold `χ²₆(p)`, when gating is on.
    pub gate_threshold: Option<f64>,
    /// The innovation `ν = [r_meas − r̂ (m), g(q̂* ⊗ q_meas) (rad)]`, attitude as GRP (≈ δθ).
    pub innovation: Vector6,
    /// The factor the update multiplied `R` by: 1 for the MEKF and the UKF; the robust
    /// MEKF's `(ν − 2) / (ν E[λ])` (large for an image it takes to be an outlier); 1 when
    /// the measurement was not applied.
    pub r_scale: f64,
}

/// The three filters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FilterKind {
    /// Multiplicative extended Kalman filter (`mekf`).
    Mekf,
    /// Multiplicative unscented Kalman filter, USQUE (`ukf`).
    Ukf,
    /// Robust MEKF with a variational-Bayes Student-t update (`rmekf`).
    Rmekf,
}

impl FilterKind {
    /// All three, in code order.
    pub const ALL: [FilterKind; 3] = [FilterKind::Mekf, FilterKind::Ukf, FilterKind::Rmekf];

    /// `"mekf"`, `"ukf"` or `"rmekf"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mekf => "mekf",
            Self::Ukf => "ukf",
            Self::Rmekf => "rmekf",
        }
    }
}

impl fmt::Display for FilterKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for FilterKind {
    type Err = FilterError;
    fn from_str(s: &str) -> Result<Self, FilterError> {
        match s {
            "mekf" => Ok(Self::Mekf),
            "ukf" => Ok(Self::Ukf),
            "rmekf" => Ok(Self::Rmekf),
            other => Err(FilterError::UnknownKind(other.to_string())),
        }
    }
}

/// A filter of the 13-state relative pose. See the module doc for the time sequence.
///
/// Implementors provide one-step prediction ([`Filter::step_to`]) and the update; callers
/// use the provided [`Filter::predict_to`], [`Filter::predict`] and [`Filter::process`],
/// which are the one time-handling code path. Construction is each implementation's own
/// (`new(config, state, p0, t0_s)`), not part of the interface.
pub trait Filter: Clone {
    /// Which filter this is.
    fn kind(&self) -> FilterKind;

    /// One prediction step from [`Filter::time_s`] to `t_end_s` (`> time_s`), with `u` held,
    /// no substeps. Transactional. Most callers want [`Filter::predict_to`].
    fn step_to(&mut self, t_end_s: f64, u: &Inputs) -> Result<(), FilterError>;

    /// The measurement update proper, for a measurement already validated and at
    /// [`Filter::time_s`]: NIS, gate, update, reset, and the covariance health check of the
    /// resulting P (the prior's if gated out). Transactional. Callers use
    /// [`Filter::update`] or [`Filter::process`].
    fn correct(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError>;

    /// The covariance health check ([`health::check_covariance`]) of the current P.
    fn check_health(&mut self) -> Result<(), FilterError>;

    /// Current estimate.
    fn state(&self) -> RigidState;

    /// Current error covariance on `[δr, δv, δθ, δω]` (δθ in rad).
    fn covariance(&self) -> ErrorMatrix;

    /// Time of the estimate (s).
    fn time_s(&self) -> f64;

    /// The configuration the filter was built with.
    fn config(&self) -> &FilterConfig;

    /// Predict to `t_s` in substeps of at most `max_dt_s` (module doc, step 2), then run the
    /// covariance health check. Returns the number of substeps (0 if `t_s` is the current
    /// time). On error the filter is unchanged.
    fn predict_to(&mut self, t_s: f64, u: &Inputs) -> Result<usize, FilterError> {
        let backup = self.clone();
        let result = advance(self, t_s, u).and_then(|n| self.check_health().map(|_| n));
        if result.is_err() {
            *self = backup;
        }
        result
    }

    /// Predict by `dt_s > 0` (as [`Filter::predict_to`]`(time_s + dt_s)`).
    fn predict(&mut self, dt_s: f64, u: &Inputs) -> Result<usize, FilterError> {
        check_dt("time step", dt_s)?;
        self.predict_to(self.time_s() + dt_s, u)
    }

    /// Measurement update at `m.t_s`, which must equal [`Filter::time_s`] exactly (use
    /// [`Filter::process`] to predict there first). With gating on and the NIS above the
    /// gate, the measurement is reported and not applied. On error the filter is unchanged.
    fn update(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError> {
        m.validate()?;
        if m.t_s != self.time_s() {
            return Err(FilterError::TimeMismatch { measurement_s: m.t_s, filter_s: self.time_s() });
        }
        self.correct(m)
    }

    /// The driver (module doc): validate `m`, predict to `m.t_s` with `u` held (the inputs
    /// in effect over the interval that ends at the measurement), then update; one health
    /// check, on the final P. On error the filter is unchanged.
    fn process(&mut self, m: &Measurement, u: &Inputs) -> Result<UpdateReport, FilterError> {
        m.validate()?;
        let backup = self.clone();
        let result = advance(self, m.t_s, u).and_then(|_| self.correct(m));
        if result.is_err() {
            *self = backup;
        }
        result
    }
}

/// The input checks of step 2 of the module doc, and its substep count: `t_s` finite and
/// not before `t0_s`, `u` finite, at most [`MAX_SUBSTEPS`] substeps of `max_dt_s`
/// (0 when `t_s = t0_s`). Every error here is one of the input, not of the filter.
pub fn substeps(t0_s: f64, t_s: f64, u: &Inputs, max_dt_s: f64) -> Result<usize, FilterError> {
    if !t_s.is_finite() {
        return Err(FilterError::BadTime(t_s));
    }
    u.check_finite()?;
    let span = t_s - t0_s;
    if span < 0.0 {
        return Err(FilterError::TimeWentBackwards { filter_s: t0_s, requested_s: t_s });
    }
    if span == 0.0 {
        return Ok(0);
    }
    let n_f = (span / max_dt_s - 1e-9).ceil().max(1.0);
    if n_f > MAX_SUBSTEPS as f64 {
        return Err(FilterError::GapTooLong { span_s: span, substeps: n_f, max_dt_s, limit: MAX_SUBSTEPS });
    }
    Ok(n_f as usize)
}

/// Step 2 of the module doc (not transactional, no health check: [`Filter::predict_to`]
/// and [`Filter::process`] wrap it).
fn advance<F: Filter>(f: &mut F, t_s: f64, u: &Inputs) -> Result<usize, FilterError> {
    let t0 = f.time_s();
    let max_dt = f.config().max_dt_s;
    let n = substeps(t0, t_s, u, max_dt)?;
    if n == 0 {
        return Ok(0);
    }
    for k in 1..n {
        f.step_to(t0 + k as f64 * max_dt, u)?;
    }
    f.step_to(t_s, u)?;
    Ok(n)
}
