//! What both filters share: the [`Filter`] interface and its time driver, measurements,
//! configuration, errors, chi-square gating, NEES, the covariance health check, the
//! process-noise discretisation and the linear measurement update.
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
//!   axes) on `v'`, white torque noise of PSD `Wc2` (N²·m²·s, body axes) on `ω'`, uncorrelated.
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

use std::fmt;
use std::str::FromStr;

use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

use crate::attitude::{attitude_error, grp_from_quat, quat_conj, quat_from_grp, quat_mul, sign_continuous, Quat};
use crate::dynamics::{ErrorMatrix, Inputs, RigidBody, RigidState};
pub use crate::error::FilterError;
use crate::error::ModelError;
use crate::propagate::check_dt;

/// Dimension of a pose measurement `[r (3), δθ (3)]`.
pub const MEAS_DIM: usize = 6;
/// A 6×6 matrix on the measurement space `[r (m), δθ (rad)]`.
pub type Matrix6 = SMatrix<f64, MEAS_DIM, MEAS_DIM>;
/// A 6-vector on the measurement space `[r (m), δθ (rad)]`.
pub type Vector6 = SVector<f64, MEAS_DIM>;
/// A 12-element error-state vector `[δr, δv, δθ, δω]`.
pub type ErrorVector = SVector<f64, 12>;

/// GRP parameters used inside both filters: `g = f q_v / (a + q_w)` with `a = 1, f = 4`.
pub(crate) const GRP_A: f64 = 1.0;
/// See [`GRP_A`].
pub(crate) const GRP_F: f64 = 4.0;

/// Default longest prediction substep (s).
pub const DEFAULT_MAX_DT_S: f64 = 0.01;
/// Longest prediction a single call may make, in substeps (guards against a runaway gap).
pub const MAX_SUBSTEPS: usize = 10_000_000;
/// Tolerance on the norm of a measured quaternion.
pub const QUAT_NORM_TOL: f64 = 1e-6;
/// Relative tolerance on the asymmetry of a covariance given to the filters.
pub const SYMMETRY_TOL: f64 = 1e-9;

// ---------------------------------------------------------------------------------------
// Health checks
// ---------------------------------------------------------------------------------------

/// A zero matrix of any fixed size, built at compile time (nalgebra's `zeros()` fills
/// through an iterator, which shows up in the filters' profiles).
#[inline(always)]
pub(crate) const fn zero<const R: usize, const C: usize>() -> SMatrix<f64, R, C> {
    SMatrix::from_array_storage(nalgebra::ArrayStorage([[0.0; R]; C]))
}

/// First non-finite element (column-major index and value), if any.
fn first_non_finite<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Option<(usize, f64)> {
    m.iter().position(|v| !v.is_finite()).map(|i| (i, m[i]))
}

/// Reject a matrix with a NaN or infinite element.
pub fn check_finite<const R: usize, const C: usize>(what: &'static str, m: &SMatrix<f64, R, C>) -> Result<(), ModelError> {
    match first_non_finite(m) {
        Some((index, value)) => Err(ModelError::NonFinite { what, index, value }),
        None => Ok(()),
    }
}

/// The covariance health check: finite, symmetric (to [`SYMMETRY_TOL`] relative to the
/// largest element) and positive definite (a Cholesky factorisation succeeds).
pub fn check_covariance<const N: usize>(what: &'static str, p: &SMatrix<f64, N, N>) -> Result<(), FilterError> {
    // Fast path: a diagonal matrix with positive finite diagonal (the usual camera R) is
    // symmetric positive definite as it stands; anything else is factorised (and any failure
    // named) by health_factor.
    if positive_diagonal(p) {
        return Ok(());
    }
    health_factor(what, p).map(|_| ())
}

/// Whether `p` is diagonal with every diagonal element positive and finite.
#[inline]
fn positive_diagonal<const N: usize>(p: &SMatrix<f64, N, N>) -> bool {
    let mut ok = true;
    for (j, col) in p.data.0.iter().enumerate() {
        for (i, &v) in col.iter().enumerate() {
            ok &= if i == j { v > 0.0 && v.is_finite() } else { v == 0.0 };
        }
    }
    ok
}

/// [`check_covariance`], returning the lower Cholesky factor it computed.
pub fn health_factor<const N: usize>(what: &'static str, p: &SMatrix<f64, N, N>) -> Result<SMatrix<f64, N, N>, FilterError> {
    // Fast path (the filters' own P, symmetrised exactly): exact symmetry and a Cholesky
    // factorisation, which fails on any NaN or infinity as well as on indefiniteness.
    if exactly_symmetric(p) {
        if let Some(l) = cholesky(p) {
            return Ok(l);
        }
    }
    // Slow path: name the problem (non-finite, asymmetric beyond tolerance, or indefinite).
    check_symmetric(what, p)?;
    cholesky(p).ok_or_else(|| FilterError::NotPositiveDefinite { what, min_diagonal: p.diagonal().min() })
}

/// `A == Aᵀ` element by element (false with any NaN).
#[inline]
fn exactly_symmetric<const N: usize>(p: &SMatrix<f64, N, N>) -> bool {
    let a = p.as_slice();
    let mut ok = true;
    for j in 0..N {
        for i in (j + 1)..N {
            ok &= a[i + j * N] == a[j + i * N];
        }
    }
    ok
}

/// Lower Cholesky factor `L` (`A = L Lᵀ`, upper triangle zero) of a symmetric matrix, reading
/// its lower triangle; `None` unless every pivot is positive and finite, i.e. unless `A` is
/// numerically positive definite. Plain loops on the fixed size: the filters' hot path.
#[inline]
pub fn cholesky<const N: usize>(a: &SMatrix<f64, N, N>) -> Option<SMatrix<f64, N, N>> {
    let mut l = zero();
    for j in 0..N {
        let mut d = a[(j, j)];
        for k in 0..j {
            d -= l[(j, k)] * l[(j, k)];
        }
        if !(d > 0.0 && d.is_finite()) {
            return None;
        }
        // 1/√d as √d · (1/d): the square root and the division both wait only for d and
        // overlap, instead of the division waiting for the root (the factorisation is a
        // chain of these, so this is its critical path). Not for a subnormal d, whose
        // reciprocal overflows.
        let djj = d.sqrt();
        let inv_d = 1.0 / d;
        l[(j, j)] = djj;
        let inv = if d >= f64::MIN_POSITIVE { djj * inv_d } else { 1.0 / djj };
        for i in (j + 1)..N {
            let mut v = a[(i, j)];
            for k in 0..j {
                v -= l[(i, k)] * l[(j, k)];
            }
            l[(i, j)] = v * inv;
        }
    }
    Some(l)
}

/// The reciprocals of `L`'s diagonal, shared by the two substitutions.
#[inline(always)]
fn inverse_diagonal<const N: usize>(l: &SMatrix<f64, N, N>) -> [f64; N] {
    std::array::from_fn(|i| 1.0 / l[(i, i)])
}

/// Forward substitution: `Y` with `L Y = B`, for lower triangular `L` with reciprocal
/// diagonal `inv_diag`.
#[inline(always)]
fn forward_substitute<const N: usize, const C: usize>(
    l: &SMatrix<f64, N, N>,
    inv_diag: &[f64; N],
    b: &SMatrix<f64, N, C>,
) -> SMatrix<f64, N, C> {
    let mut x = *b;
    for c in 0..C {
        for i in 0..N {
            let mut v = x[(i, c)];
            for k in 0..i {
                v -= l[(i, k)] * x[(k, c)];
            }
            x[(i, c)] = v * inv_diag[i];
        }
    }
    x
}

/// Solve `L Lᵀ X = B` for `X` given the lower Cholesky factor `L`.
#[inline]
pub fn cholesky_solve<const N: usize, const C: usize>(l: &SMatrix<f64, N, N>, b: &SMatrix<f64, N, C>) -> SMatrix<f64, N, C> {
    let inv_diag = inverse_diagonal(l);
    // forward: L y = b
    let mut x = forward_substitute(l, &inv_diag, b);
    // backward: Lᵀ x = y
    for c in 0..C {
        for i in (0..N).rev() {
            let mut v = x[(i, c)];
            for k in (i + 1)..N {
                v -= l[(k, i)] * x[(k, c)];
            }
            x[(i, c)] = v * inv_diag[i];
        }
    }
    x
}

/// Finite and symmetric (to [`SYMMETRY_TOL`] relative to the largest element).
fn check_symmetric<const N: usize>(what: &'static str, p: &SMatrix<f64, N, N>) -> Result<(), FilterError> {
    let a = p.as_slice();
    let mut scale = 0.0_f64;
    let mut finite = true;
    for &v in a {
        finite &= v.is_finite();
        let m = v.abs();
        scale = if m > scale { m } else { scale };
    }
    if !finite {
        return Ok(check_finite(what, p)?);
    }
    let mut asymmetry = 0.0_f64;
    for j in 0..N {
        for i in (j + 1)..N {
            let d = (a[i + j * N] - a[j + i * N]).abs();
            asymmetry = if d > asymmetry { d } else { asymmetry };
        }
    }
    if asymmetry > SYMMETRY_TOL * scale {
        return Err(FilterError::NotSymmetric { what, asymmetry, scale });
    }
    Ok(())
}

/// Symmetric positive semi-definite check for a 3×3 noise intensity.
fn check_psd3(what: &'static str, m: &Matrix3<f64>) -> Result<(), FilterError> {
    check_finite(what, m)?;
    let scale = m.abs().max();
    let asymmetry = (m - m.transpose()).abs().max();
    if asymmetry > SYMMETRY_TOL * scale {
        return Err(FilterError::NotSymmetric { what, asymmetry, scale });
    }
    let min_eigenvalue = m.symmetric_eigenvalues().min();
    if min_eigenvalue < -1e-12 * scale {
        return Err(FilterError::NotPositiveSemidefinite { what, min_eigenvalue });
    }
    Ok(())
}

/// `(A + Aᵀ) / 2`.
#[inline]
pub fn symmetrize<const N: usize>(a: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
    (a + a.transpose()) * 0.5
}

// ---------------------------------------------------------------------------------------
// Measurements, reports, configuration
// ---------------------------------------------------------------------------------------

/// A timestamped pose measurement of the target in the observer frame (the paper's eq. 13).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Image time (s), on the same clock as the filter.
    pub t_s: f64,
    /// Measured position of the target, observer axes (m).
    pub r_m: Vector3<f64>,
    /// Measured attitude `q_obs_from_body` (unit to 1e-6; either sign).
    pub q_obs_from_body: Quat,
    /// Noise covariance on `[r (m), δθ (rad)]`, with `q_meas = q_true ⊗ exp(n_θ)`.
    pub cov: Matrix6,
}

impl Measurement {
    /// A validated measurement (see [`Measurement::validate`]), quaternion renormalised.
    pub fn new(t_s: f64, r_m: Vector3<f64>, q_obs_from_body: Quat, cov: Matrix6) -> Result<Self, FilterError> {
        let m = Self { t_s, r_m, q_obs_from_body, cov };
        m.validate()?;
        Ok(Self { q_obs_from_body: q_obs_from_body / q_obs_from_body.norm(), ..m })
    }

    /// Finite time and values, unit quaternion (to [`QUAT_NORM_TOL`]), symmetric positive
    /// definite covariance.
    pub fn validate(&self) -> Result<(), FilterError> {
        if !self.t_s.is_finite() {
            return Err(FilterError::BadTime(self.t_s));
        }
        check_finite("measurement r_m", &self.r_m)?;
        check_finite("measurement q", &self.q_obs_from_body.coords)?;
        let norm = self.q_obs_from_body.norm();
        if (norm - 1.0).abs() > QUAT_NORM_TOL {
            return Err(ModelError::QuaternionNotUnit { what: "measurement quaternion", norm }.into());
        }
        check_covariance("measurement covariance R", &self.cov)
    }
}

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
}

/// The two filters.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum FilterKind {
    /// Multiplicative extended Kalman filter ([`crate::mekf::Mekf`]).
    Mekf,
    /// Multiplicative unscented Kalman filter, USQUE ([`crate::ukf::Ukf`]).
    Ukf,
}

impl FilterKind {
    /// `"mekf"` or `"ukf"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Mekf => "mekf",
            Self::Ukf => "ukf",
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
            other => Err(FilterError::UnknownKind(other.to_string())),
        }
    }
}

/// Everything a filter needs besides its initial state: the model and the noise it assumes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FilterConfig {
    /// The target's mass properties as the filter believes them.
    pub body: RigidBody,
    /// PSD of the white force noise, observer axes (N²·s), the paper's `Wc1` (eq. 62).
    pub force_psd_n2_s: Matrix3<f64>,
    /// PSD of the white torque noise, body axes (N²·m²·s), the paper's `Wc2` (eq. 63).
    pub torque_psd_n2m2_s: Matrix3<f64>,
    /// Chi-square gate probability for the NIS (6 dof); `None` (the default): no gating.
    pub gate_probability: Option<f64>,
    /// Longest prediction substep (s), default [`DEFAULT_MAX_DT_S`].
    pub max_dt_s: f64,
}

impl FilterConfig {
    /// A validated configuration with no gating and `max_dt_s` = [`DEFAULT_MAX_DT_S`].
    pub fn new(body: RigidBody, force_psd_n2_s: Matrix3<f64>, torque_psd_n2m2_s: Matrix3<f64>) -> Result<Self, FilterError> {
        let c = Self { body, force_psd_n2_s, torque_psd_n2m2_s, gate_probability: None, max_dt_s: DEFAULT_MAX_DT_S };
        c.validate()?;
        Ok(c)
    }

    /// The same configuration with gating at `p` (or none).
    pub fn with_gate(self, gate_probability: Option<f64>) -> Result<Self, FilterError> {
        let c = Self { gate_probability, ..self };
        c.validate()?;
        Ok(c)
    }

    /// The same configuration with another longest substep.
    pub fn with_max_dt(self, max_dt_s: f64) -> Result<Self, FilterError> {
        let c = Self { max_dt_s, ..self };
        c.validate()?;
        Ok(c)
    }

    /// PSDs symmetric positive semi-definite, gate probability in (0, 1), `max_dt_s > 0`.
    pub fn validate(&self) -> Result<(), FilterError> {
        check_psd3("force_psd_n2_s", &self.force_psd_n2_s)?;
        check_psd3("torque_psd_n2m2_s", &self.torque_psd_n2m2_s)?;
        if let Some(p) = self.gate_probability {
            if !(p > 0.0 && p < 1.0) {
                return Err(FilterError::BadGateProbability(p));
            }
        }
        if !(self.max_dt_s.is_finite() && self.max_dt_s > 0.0) {
            return Err(FilterError::BadMaxDt(self.max_dt_s));
        }
        Ok(())
    }

    /// The NIS gate `χ²₆(p)` (None without gating).
    pub fn gate_threshold(&self) -> Option<f64> {
        self.gate_probability.map(|p| chi2_quantile(p, MEAS_DIM as f64))
    }
}

/// Consecutive gated rejections after which a filter takes itself to be locked out.
///
/// A χ² gate trusts the filter's own prediction to judge the measurements. If an outlier
/// slips through (or the start is poor) the prediction can drift so far that every good
/// measurement then fails the gate, and the filter coasts away for good (seen in the
/// `robust` campaign: 5 % of trials diverged, with 15 % Type I at ×25 variance). After this
/// many rejections in a row (0.1 s at 100 Hz) the estimate, not the camera, is the likely
/// culprit: each further measurement is applied ungated, with the predicted covariance
/// first inflated by `max(1, NIS / 6)` (so that the innovation is consistent with it), until
/// one falls inside the gate again.
pub const GATE_LOCKOUT_REJECTIONS: u32 = 10;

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

// ---------------------------------------------------------------------------------------
// The interface
// ---------------------------------------------------------------------------------------

/// A filter of the 13-state relative pose. See the module doc for the time sequence.
///
/// Implementors provide one-step prediction ([`Filter::step_to`]) and the update; callers
/// use the provided [`Filter::predict_to`], [`Filter::predict`] and [`Filter::process`],
/// which are the one time-handling code path.
pub trait Filter: Clone {
    /// A filter at time `t0_s` with estimate `state` and error covariance `p0` (on
    /// `[δr, δv, δθ, δω]`, δθ in rad). Validates all three.
    fn new(config: &FilterConfig, state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<Self, FilterError>;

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

    /// The covariance health check ([`check_covariance`]) of the current P.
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

/// Step 2 of the module doc (not transactional, no health check: [`Filter::predict_to`]
/// and [`Filter::process`] wrap it).
fn advance<F: Filter>(f: &mut F, t_s: f64, u: &Inputs) -> Result<usize, FilterError> {
    if !t_s.is_finite() {
        return Err(FilterError::BadTime(t_s));
    }
    u.check_finite()?;
    let t0 = f.time_s();
    let span = t_s - t0;
    if span < 0.0 {
        return Err(FilterError::TimeWentBackwards { filter_s: t0, requested_s: t_s });
    }
    if span == 0.0 {
        return Ok(0);
    }
    let max_dt = f.config().max_dt_s;
    let n_f = (span / max_dt - 1e-9).ceil().max(1.0);
    if n_f > MAX_SUBSTEPS as f64 {
        return Err(FilterError::GapTooLong { span_s: span, substeps: n_f, max_dt_s: max_dt, limit: MAX_SUBSTEPS });
    }
    let n = n_f as usize;
    for k in 1..n {
        f.step_to(t0 + k as f64 * max_dt, u)?;
    }
    f.step_to(t_s, u)?;
    Ok(n)
}

/// The initial estimate from a first measurement: `r`, `q` measured, `v = 0`, `ω = omega0`
/// (zero if not given). See [`init_state`].
pub fn init_from_measurement(m: &Measurement, omega0_b_rad_s: Option<Vector3<f64>>) -> Result<RigidState, FilterError> {
    m.validate()?;
    init_state(&m.r_m, &m.q_obs_from_body, omega0_b_rad_s)
}

/// The initial estimate from a measured pose: `r = r_m`, `q = q` (unit to 1e-6, renormalised),
/// `v = 0`, `ω = omega0` (zero if not given).
pub fn init_state(
    r_m: &Vector3<f64>,
    q_obs_from_body: &Quat,
    omega0_b_rad_s: Option<Vector3<f64>>,
) -> Result<RigidState, FilterError> {
    check_finite("measurement r_m", r_m)?;
    check_finite("measurement q", &q_obs_from_body.coords)?;
    let norm = q_obs_from_body.norm();
    if (norm - 1.0).abs() > QUAT_NORM_TOL {
        return Err(ModelError::QuaternionNotUnit { what: "measurement quaternion", norm }.into());
    }
    let omega = omega0_b_rad_s.unwrap_or_else(Vector3::zeros);
    check_finite("omega0_b_rad_s", &omega)?;
    Ok(RigidState { r_m: *r_m, v_m_s: Vector3::zeros(), q_obs_from_body: q_obs_from_body / norm, omega_b_rad_s: omega })
}

/// The inputs to hand to [`Filter::process`] for each image, from an input history that is
/// piecewise constant between steps.
///
/// `u_steps[k]` is held over `[t_steps[k], t_steps[k+1])` (the truth's convention;
/// `t_steps` increasing, one more entry than `u_steps`). For image `m` (time `t_images[m]`,
/// increasing) the result is the time-weighted mean of the history over the interval from
/// the previous *valid* image to `t_images[m]` (for `m = 0`: zero-length, the value held at
/// `t_images[0]`). Holding that mean over the interval preserves the impulse exactly; what
/// remains is second order (the timing of the pulses inside the interval). This is how a
/// missed frame (or a camera slower than the input rate) keeps every thruster pulse.
pub fn interval_mean_inputs(
    t_steps: &[f64],
    u_steps: &[Vector3<f64>],
    t_images: &[f64],
    valid: &[bool],
    out: &mut [Vector3<f64>],
) -> Result<(), FilterError> {
    if t_steps.len() != u_steps.len() + 1 || t_images.len() != valid.len() || out.len() != t_images.len() {
        return Err(FilterError::Model(ModelError::InputLength {
            what: "interval_mean_inputs arrays",
            got: u_steps.len(),
            expected: t_steps.len().saturating_sub(1),
        }));
    }
    for w in t_steps.windows(2) {
        // NaN fails too
        if w[1].partial_cmp(&w[0]) != Some(std::cmp::Ordering::Greater) {
            return Err(FilterError::TimeWentBackwards { filter_s: w[0], requested_s: w[1] });
        }
    }
    for w in t_images.windows(2) {
        if w[1] < w[0] {
            return Err(FilterError::TimeWentBackwards { filter_s: w[0], requested_s: w[1] });
        }
    }
    let (t_first, t_last) = (t_steps[0], t_steps[t_steps.len() - 1]);
    // the step containing t (the last one at or after the end of the history)
    let step_of = |t: f64| t_steps.partition_point(|&ts| ts <= t).saturating_sub(1).min(u_steps.len().saturating_sub(1));
    let held = |t: f64| u_steps.get(step_of(t)).copied().unwrap_or_else(Vector3::zeros);
    // cumulative ∫ u dt at each step start, then ∫ from t_first to t (piecewise linear)
    let mut cum = Vec::with_capacity(u_steps.len() + 1);
    cum.push(Vector3::zeros());
    for k in 0..u_steps.len() {
        cum.push(cum[k] + u_steps[k] * (t_steps[k + 1] - t_steps[k]));
    }
    let integral = |t: f64| -> Vector3<f64> {
        if u_steps.is_empty() {
            return Vector3::zeros();
        }
        let k = step_of(t);
        cum[k] + u_steps[k] * (t - t_steps[k])
    };
    let mut t_prev: Option<f64> = None;
    for m in 0..t_images.len() {
        let t = t_images[m];
        if !t.is_finite() || t < t_first || t > t_last {
            return Err(FilterError::BadTime(t));
        }
        out[m] = match t_prev {
            Some(tp) if t > tp => (integral(t) - integral(tp)) / (t - tp),
            _ => held(t),
        };
        if valid[m] {
            t_prev = Some(t);
        }
    }
    Ok(())
}

/// A filter started at the first measurement (see [`init_from_measurement`]), at `m.t_s`.
pub fn filter_from_measurement<F: Filter>(
    config: &FilterConfig,
    m: &Measurement,
    p0: &ErrorMatrix,
    omega0_b_rad_s: Option<Vector3<f64>>,
) -> Result<F, FilterError> {
    let s = init_from_measurement(m, omega0_b_rad_s)?;
    F::new(config, &s, p0, m.t_s)
}

/// Validate an initial state and covariance (used by the filters' constructors).
pub(crate) fn check_initial(state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<RigidState, FilterError> {
    if !t0_s.is_finite() {
        return Err(FilterError::BadTime(t0_s));
    }
    let s = RigidState::validated(&state.to_vector())?;
    check_covariance("P0", p0)?;
    Ok(s)
}

// ---------------------------------------------------------------------------------------
// Either filter
// ---------------------------------------------------------------------------------------

/// Either filter, chosen at run time (the estimator and the bindings hold one of these).
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)] // both are ~2 kB, held by value: no allocation
pub enum AnyFilter {
    /// A [`crate::mekf::Mekf`].
    Mekf(crate::mekf::Mekf),
    /// A [`crate::ukf::Ukf`].
    Ukf(crate::ukf::Ukf),
}

impl AnyFilter {
    /// A filter of `kind` (see [`Filter::new`]).
    pub fn new_kind(
        kind: FilterKind,
        config: &FilterConfig,
        state: &RigidState,
        p0: &ErrorMatrix,
        t0_s: f64,
    ) -> Result<Self, FilterError> {
        Ok(match kind {
            FilterKind::Mekf => Self::Mekf(crate::mekf::Mekf::new(config, state, p0, t0_s)?),
            FilterKind::Ukf => Self::Ukf(crate::ukf::Ukf::new(config, state, p0, t0_s)?),
        })
    }

    /// A filter of `kind` started at the first measurement (see [`init_from_measurement`]).
    pub fn from_measurement(
        kind: FilterKind,
        config: &FilterConfig,
        m: &Measurement,
        p0: &ErrorMatrix,
        omega0_b_rad_s: Option<Vector3<f64>>,
    ) -> Result<Self, FilterError> {
        let s = init_from_measurement(m, omega0_b_rad_s)?;
        Self::new_kind(kind, config, &s, p0, m.t_s)
    }
}

macro_rules! delegate {
    ($self:ident, $f:ident => $e:expr) => {
        match $self {
            AnyFilter::Mekf($f) => $e,
            AnyFilter::Ukf($f) => $e,
        }
    };
}

impl Filter for AnyFilter {
    /// An [`AnyFilter`] built through the trait is a MEKF; use [`AnyFilter::new_kind`].
    fn new(config: &FilterConfig, state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<Self, FilterError> {
        Self::new_kind(FilterKind::Mekf, config, state, p0, t0_s)
    }
    fn kind(&self) -> FilterKind {
        delegate!(self, f => f.kind())
    }
    fn step_to(&mut self, t_end_s: f64, u: &Inputs) -> Result<(), FilterError> {
        delegate!(self, f => f.step_to(t_end_s, u))
    }
    fn correct(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError> {
        delegate!(self, f => f.correct(m))
    }
    fn check_health(&mut self) -> Result<(), FilterError> {
        delegate!(self, f => f.check_health())
    }
    fn state(&self) -> RigidState {
        delegate!(self, f => f.state())
    }
    fn covariance(&self) -> ErrorMatrix {
        delegate!(self, f => f.covariance())
    }
    fn time_s(&self) -> f64 {
        delegate!(self, f => f.time_s())
    }
    fn config(&self) -> &FilterConfig {
        delegate!(self, f => f.config())
    }
    // Delegate the provided methods too, so that the concrete filter's clone is backed up.
    fn predict_to(&mut self, t_s: f64, u: &Inputs) -> Result<usize, FilterError> {
        delegate!(self, f => f.predict_to(t_s, u))
    }
    fn update(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError> {
        delegate!(self, f => f.update(m))
    }
    fn process(&mut self, m: &Measurement, u: &Inputs) -> Result<UpdateReport, FilterError> {
        delegate!(self, f => f.process(m, u))
    }
}

// ---------------------------------------------------------------------------------------
// Consistency statistics
// ---------------------------------------------------------------------------------------

/// The estimation error `δx = [r − r̂, v − v̂, δθ, ω − ω̂]` of `est` against `truth`, with
/// `q_true = q̂ ⊗ exp(δθ)`.
pub fn error_state(est: &RigidState, truth: &RigidState) -> ErrorVector {
    let mut e: ErrorVector = zero();
    e.fixed_rows_mut::<3>(0).copy_from(&(truth.r_m - est.r_m));
    e.fixed_rows_mut::<3>(3).copy_from(&(truth.v_m_s - est.v_m_s));
    e.fixed_rows_mut::<3>(6).copy_from(&attitude_error(&est.q_obs_from_body, &truth.q_obs_from_body));
    e.fixed_rows_mut::<3>(9).copy_from(&(truth.omega_b_rad_s - est.omega_b_rad_s));
    e
}

/// Normalised estimation error squared, `NEES = δxᵀ P⁻¹ δx` (12 dof for a consistent
/// filter: its mean over runs is 12), with `δx` from [`error_state`].
pub fn nees(est: &RigidState, p: &ErrorMatrix, truth: &RigidState) -> Result<f64, FilterError> {
    check_finite("P", p)?;
    let e = error_state(est, truth);
    check_finite("estimation error", &e)?;
    let l = cholesky(p).ok_or(FilterError::NotPositiveDefinite { what: "P", min_diagonal: p.diagonal().min() })?;
    Ok(e.dot(&cholesky_solve(&l, &e)))
}

// ---------------------------------------------------------------------------------------
// Chi-square quantile
// ---------------------------------------------------------------------------------------

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, 9 terms; relative error ~1e-15).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection: Γ(x) Γ(1 − x) = π / sin(πx)
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularised lower incomplete gamma `P(a, x) = γ(a, x) / Γ(a)`, `a > 0`, `x ≥ 0`:
/// its power series below `x = a + 1`, the Lentz continued fraction for `Q = 1 − P` above.
fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let log_prefactor = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        let mut term = 1.0 / a;
        let mut sum = term;
        let mut n = a;
        for _ in 0..10_000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-17 {
                break;
            }
        }
        (sum * log_prefactor.exp()).min(1.0)
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (1.0 - log_prefactor.exp() * h).max(0.0)
    }
}

/// Chi-square CDF with `dof` degrees of freedom.
pub fn chi2_cdf(x: f64, dof: f64) -> f64 {
    gamma_p(0.5 * dof, 0.5 * x)
}

/// Chi-square quantile (inverse CDF): the `x` with `P(χ²_dof ≤ x) = p`, for `p ∈ (0, 1)`,
/// `dof > 0` (NaN otherwise). Wilson–Hilferty start, then bisection-safeguarded Newton to
/// ~1e-14 relative. Used for the NIS gate (dof 6) and for NEES bands in tests.
pub fn chi2_quantile(p: f64, dof: f64) -> f64 {
    if !(p > 0.0 && p < 1.0 && dof > 0.0 && dof.is_finite()) {
        return f64::NAN;
    }
    let k = dof;
    // Wilson–Hilferty: (x/k)^(1/3) ~ N(1 − 2/(9k), 2/(9k)); z from a rational approximation.
    let z = normal_quantile(p);
    let h = 2.0 / (9.0 * k);
    let mut x = (k * (1.0 - h + z * h.sqrt()).powi(3)).max(1e-8);
    // bracket
    let (mut lo, mut hi) = (0.0_f64, x.max(1.0));
    while chi2_cdf(hi, k) < p {
        lo = hi;
        hi *= 2.0;
    }
    let ln_norm = 0.5 * k * std::f64::consts::LN_2 + ln_gamma(0.5 * k);
    for _ in 0..200 {
        let f = chi2_cdf(x, k) - p;
        if f > 0.0 {
            hi = x;
        } else {
            lo = x;
        }
        let pdf = ((0.5 * k - 1.0) * x.ln() - 0.5 * x - ln_norm).exp();
        let mut next = x - f / pdf;
        if !(next > lo && next < hi && next.is_finite()) {
            next = 0.5 * (lo + hi);
        }
        if (next - x).abs() <= 1e-15 * x.abs() {
            x = next;
            break;
        }
        x = next;
    }
    x
}

/// Standard normal quantile (Acklam's rational approximation, ~1e-9; only a start value).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] =
        [-5.447609879822406e1, 1.615858368580409e2, -1.556989798598866e2, 6.680131188771972e1, -1.328068155288572e1];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [7.784695709041462e-3, 3.224671290700398e-1, 2.445134137142996, 3.754408661907416];
    let pl = 0.02425;
    if p < pl {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - pl {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -normal_quantile(1.0 - p)
    }
}

// ---------------------------------------------------------------------------------------
// Process noise and its discretisation
// ---------------------------------------------------------------------------------------

/// The continuous noise intensities as the error dynamics see them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProcessNoise {
    /// PSD of the acceleration noise on `δv'`, observer axes: `Wc1 / m²` (m²/s³).
    pub accel_psd: Matrix3<f64>,
    /// PSD of the angular-acceleration noise on `δω'`, body axes: `J⁻¹ Wc2 J⁻¹` (rad²/s³).
    pub ang_accel_psd: Matrix3<f64>,
}

impl ProcessNoise {
    /// From the configured force and torque PSDs (eqs. 7, 9, 62–64).
    pub fn from_config(c: &FilterConfig) -> Self {
        let m = c.body.mass_kg();
        let jinv = c.body.inertia_inv();
        Self {
            accel_psd: c.force_psd_n2_s / (m * m),
            ang_accel_psd: symmetrize(&(jinv * c.torque_psd_n2m2_s * jinv.transpose())),
        }
    }
}

/// Order of the truncated series for `Φ = exp(F dt)` (see [`transition_and_noise`]).
pub const PHI_ORDER: usize = 3;
/// Terms beyond the first kept per row block of `Φ(s) B` inside the `Qd` integral (see
/// [`process_noise`]): each block's relative truncation error is `(|ω| s)^(QD_ORDER+1)`.
pub const QD_ORDER: usize = 2;
/// Powers of `F` the `Qd` series needs: up to `FIRST_NONZERO_W[δr] + QD_ORDER`.
const QD_POWERS: usize = 3 + QD_ORDER + 1;

/// A 12×3 column block of `F^k` as its four 3×3 row blocks `[δr, δv, δθ, δω]`.
type Col = [Matrix3<f64>; 4];

/// For the ω columns: the smallest `k` with `(F^k)[group, ω] ≠ 0`, per row group
/// `[δr, δv, δθ, δω]` (the chain `δω → δθ → δv → δr` of F). Tested in `jacobian_has_the_assumed_sparsity`.
const FIRST_NONZERO_W: [usize; 4] = [3, 2, 1, 0];

/// The non-trivial 3×3 blocks of the error-state Jacobian (`dynamics::error_jacobian`):
///
/// ```text
///        δr  δv  δθ  δω
/// δr' [  0   I   0   0 ]
/// δv' [  0   0   C   0 ]     C = −R(q)[f_B×]/m
/// δθ' [  0   0   W   I ]     W = −[ω×]
/// δω' [  0   0   D   E ]     D = J⁻¹[(Rᵀτ_O)×],  E = J⁻¹([(Jω)×] − [ω×]J)
/// ```
#[derive(Clone, Copy, Debug)]
struct JacobianBlocks {
    c: Matrix3<f64>,
    w: Matrix3<f64>,
    d: Matrix3<f64>,
    e: Matrix3<f64>,
    /// `C ≠ 0` (a body-frame force acts): attitude errors leak into `δv`, `δr`. Without it
    /// the `δr, δv` rows of every `F^k[:, θω]` are exactly zero and are skipped.
    coupled: bool,
    /// `D ≠ 0` (an observer-frame torque acts); skipped when zero, as it is for thrusters.
    has_d: bool,
}

impl JacobianBlocks {
    #[inline(always)]
    fn new(body: &RigidBody, state: &RigidState, u: &Inputs) -> Self {
        let f = body.error_jacobian(state, u);
        let c: Matrix3<f64> = f.fixed_view::<3, 3>(3, 6).into();
        let d: Matrix3<f64> = f.fixed_view::<3, 3>(9, 6).into();
        Self {
            c,
            w: f.fixed_view::<3, 3>(6, 6).into(),
            d,
            e: f.fixed_view::<3, 3>(9, 9).into(),
            coupled: c != zero::<3, 3>(),
            has_d: d != zero::<3, 3>(),
        }
    }

    /// `F X` for a 12×3 block `X`, using the sparsity above (when not `coupled`, `X`'s
    /// `δr, δv` rows are zero and stay zero).
    #[inline(always)]
    fn apply(&self, x: &Col) -> Col {
        let wt = self.w * x[2] + x[3];
        let wo = if self.has_d { self.d * x[2] + self.e * x[3] } else { self.e * x[3] };
        if self.coupled {
            [x[1], self.c * x[2], wt, wo]
        } else {
            [zero(), zero(), wt, wo]
        }
    }

    /// `[X, F X, F² X, …, F^(K−1) X]` for `X` = [`seed`]`(group)`, the columns of error group
    /// `group` (2: `δθ`, 3: `δω`).
    #[inline(always)]
    fn powers<const K: usize>(&self, group: usize) -> [Col; K] {
        self.powers_upto(group, K)
    }

    /// As [`JacobianBlocks::powers`] but only the first `n ≤ K` are computed (the rest zero).
    /// The first powers are written down rather than multiplied out: `F X` is column block
    /// `group` of `F`, and for `δω` also `F² X = [0, C, W + E, D + E²]`, so no product with a
    /// zero or identity block of the seed is evaluated (the same numbers as [`Self::apply`]).
    #[inline(always)]
    fn powers_upto<const K: usize>(&self, group: usize, n: usize) -> [Col; K] {
        let n = n.min(K);
        let mut p = [[zero(); 4]; K];
        p[0] = seed(group);
        let c = if self.coupled { self.c } else { zero() };
        let d = if self.has_d { self.d } else { zero() };
        let written = match group {
            2 if n > 1 => {
                p[1] = [zero(), c, self.w, d];
                2
            }
            3 if n > 2 => {
                p[1] = [zero(), zero(), Matrix3::identity(), self.e];
                p[2] = [zero(), c, self.w + self.e, d + self.e * self.e];
                3
            }
            _ => 1,
        };
        for k in written..n {
            p[k] = self.apply(&p[k - 1]);
        }
        p
    }

    /// How many ω-column powers the `Qd` series needs: up to `f_g + QD_ORDER` over the row
    /// groups present (all four when coupled, else `δθ, δω`).
    fn qd_powers_needed(&self) -> usize {
        let first_group = if self.coupled { 0 } else { 2 };
        FIRST_NONZERO_W[first_group] + QD_ORDER + 1
    }
}

/// The seed `F⁰ [cols of group g]` (identity in row block `g`).
fn seed(group: usize) -> Col {
    let mut c = [zero(); 4];
    c[group] = Matrix3::identity();
    c
}

/// `1/k!` for `k = 0..=9`.
const INV_FACT: [f64; 10] =
    [1.0, 1.0, 0.5, 1.0 / 6.0, 1.0 / 24.0, 1.0 / 120.0, 1.0 / 720.0, 1.0 / 5040.0, 1.0 / 40320.0, 1.0 / 362880.0];

/// `1 / (i! j! (i + j + 1))`: the `Qd` series coefficients without their `dt^(i+j+1)`.
const QD_COEF: [[f64; QD_POWERS]; QD_POWERS] = {
    let mut c = [[0.0; QD_POWERS]; QD_POWERS];
    let mut i = 0;
    while i < QD_POWERS {
        let mut j = 0;
        while j < QD_POWERS {
            c[i][j] = INV_FACT[i] * INV_FACT[j] / (i + j + 1) as f64;
            j += 1;
        }
        i += 1;
    }
    c
};

/// The discrete process noise `Qd = ∫₀^dt Φ(s) G Qc Gᵀ Φ(s)ᵀ ds` (eq. 29's noise term).
///
/// * Force channel (white acceleration `Qa` on `δv'`): exact,
///   `[[Qa dt³/3, Qa dt²/2], [Qa dt²/2, Qa dt]]` on `(δr, δv)`, since `F²` vanishes on the
///   `δv` columns.
/// * Torque channel (white angular acceleration `Qω` on `δω'`): `Φ(s) B = Σᵢ s^i/i! Bᵢ`,
///   `Bᵢ = F^i B` (the ω columns). Row block `g` of `Bᵢ` vanishes for `i < f_g`
///   ([`FIRST_NONZERO_W`]: the chain `δω → δθ → δv → δr`); keeping `i ∈ [f_g, f_g + K]`
///   (`K` = [`QD_ORDER`]) in every row block and integrating the product exactly,
///   `Qd[a, b] = Σᵢ Σⱼ dt^{i+j+1} / (i! j! (i+j+1)) Bᵢ[a] Qω Bⱼ[b]ᵀ`, gives every block the
///   same relative accuracy `(|ω| dt)^(K+1)`.
#[inline(always)]
fn noise_from_powers(b: &[Col; QD_POWERS], coupled: bool, noise: &ProcessNoise, dt_s: f64) -> ErrorMatrix {
    const K: usize = QD_ORDER;
    let mut dt_pow = [1.0; 2 * QD_POWERS];
    for k in 1..dt_pow.len() {
        dt_pow[k] = dt_pow[k - 1] * dt_s;
    }
    let coef = |i: usize, j: usize| dt_pow[i + j + 1] * QD_COEF[i][j];
    // Without a body force the δr, δv rows of every Bᵢ vanish: only δθ, δω blocks remain.
    let first_group = if coupled { 0 } else { 2 };
    // L[i][a] = Bᵢ[a] Qω
    let mut l = [[zero(); 4]; QD_POWERS];
    for ga in first_group..4 {
        let fa = FIRST_NONZERO_W[ga];
        for i in fa..=fa + K {
            l[i][ga] = b[i][ga] * noise.ang_accel_psd;
        }
    }
    let mut qd: ErrorMatrix = zero();
    for gb in first_group..4 {
        let fb = FIRST_NONZERO_W[gb];
        // G[i] = Σⱼ c_ij Bⱼ[b] for every i some a ≤ b needs: i ∈ [f_b, f_first + K]
        let i_max = FIRST_NONZERO_W[first_group] + K;
        let mut g = [zero(); QD_POWERS];
        for (i, gi) in g.iter_mut().enumerate().take(i_max + 1).skip(fb) {
            for (j, bj) in b.iter().enumerate().take(fb + K + 1).skip(fb) {
                *gi += bj[gb] * coef(i, j);
            }
        }
        for ga in first_group..=gb {
            let fa = FIRST_NONZERO_W[ga];
            let mut blk = zero();
            for i in fa..=fa + K {
                blk += l[i][ga] * g[i].transpose();
            }
            if ga == gb {
                blk = symmetrize(&blk);
            }
            qd.fixed_view_mut::<3, 3>(3 * ga, 3 * gb).copy_from(&blk);
            if ga != gb {
                qd.fixed_view_mut::<3, 3>(3 * gb, 3 * ga).copy_from(&blk.transpose());
            }
        }
    }
    let qa = &noise.accel_psd;
    let (dt, dt2, dt3) = (dt_s, dt_s * dt_s, dt_s * dt_s * dt_s);
    let mut rr = qd.fixed_view_mut::<3, 3>(0, 0);
    rr += qa * (dt3 / 3.0);
    let mut rv = qd.fixed_view_mut::<3, 3>(0, 3);
    rv += qa * (dt2 / 2.0);
    let mut vr = qd.fixed_view_mut::<3, 3>(3, 0);
    vr += qa * (dt2 / 2.0);
    let mut vv = qd.fixed_view_mut::<3, 3>(3, 3);
    vv += qa * dt;
    qd
}

/// Copy the lower triangle of a column-major 12×12 array onto its upper triangle, making it
/// exactly symmetric.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // (i, j) ↔ (j, i) reads clearest with indices
pub(crate) fn mirror_lower(c: &mut [[f64; 12]; 12]) {
    for j in 0..12 {
        for i in (j + 1)..12 {
            c[i][j] = c[j][i];
        }
    }
}

/// The state transition matrix of one step, stored by its structure: `Φ = T + Φₐ [0 I]`
/// with `T = [[I, dt I, 0, 0], [0, I, 0, 0], 0, 0]` (the exact `δr, δv` columns) and `Φₐ`
/// the 12×6 `δθ, δω` columns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    /// Step length (s).
    pub dt_s: f64,
    /// Columns `δθ, δω` of `Φ` (12×6).
    pub att_cols: SMatrix<f64, 12, 6>,
}

impl Transition {
    /// The dense 12×12 `Φ`.
    pub fn matrix(&self) -> ErrorMatrix {
        let mut phi = ErrorMatrix::identity();
        phi.fixed_view_mut::<3, 3>(0, 3).copy_from(&(Matrix3::identity() * self.dt_s));
        phi.fixed_columns_mut::<6>(6).copy_from(&self.att_cols);
        phi
    }

    /// `Φ P Φᵀ`, using the structure: `M = Φ P = T P + Φₐ P[θω, :]`, then
    /// `M Φᵀ = M Tᵀ + M[:, θω] Φₐᵀ`, its lower triangle mirrored so that the result is
    /// exactly symmetric. When `Φₐ`'s `δr, δv` rows are zero (no body force) the products
    /// run over its `δθ, δω` rows only. The inner loops are fixed-length axpys down
    /// contiguous columns, which the compiler vectorises.
    pub fn propagate_covariance(&self, p: &ErrorMatrix) -> ErrorMatrix {
        if self.att_cols.data.0.iter().all(|col| col[..6].iter().all(|&v| v == 0.0)) {
            self.propagate_covariance_rows::<6>(p)
        } else {
            self.propagate_covariance_rows::<0>(p)
        }
    }

    /// [`Transition::propagate_covariance`] with `Φₐ` zero above row `R0`.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // block-index arithmetic reads better with indices
    fn propagate_covariance_rows<const R0: usize>(&self, p: &ErrorMatrix) -> ErrorMatrix {
        let dt = self.dt_s;
        let a = &self.att_cols.data.0; // a[c][i] = Φₐ(i, c)
                                       // M = T P + Φₐ P[θω, :], column by column (T: δr ← δr + dt δv, δv ← δv, δθω ← 0).
        let mut m = [[0.0_f64; 12]; 12];
        for (mj, pj) in m.iter_mut().zip(p.data.0.iter()) {
            for i in 0..3 {
                mj[i] = pj[i] + dt * pj[3 + i];
                mj[3 + i] = pj[3 + i];
            }
            for (ac, &s) in a.iter().zip(&pj[6..]) {
                for (x, &y) in mj[R0..].iter_mut().zip(&ac[R0..]) {
                    *x += y * s;
                }
            }
        }
        // M Φᵀ: column j is M Tᵀ's column j plus Σ_c M[:, 6+c] Φₐ(j, c) (zero for j < R0).
        let mut out = zero::<12, 12>();
        let oc = &mut out.data.0;
        for j in 0..12 {
            let oj = &mut oc[j];
            match j {
                0..=2 => {
                    for i in 0..12 {
                        oj[i] = m[j][i] + dt * m[j + 3][i];
                    }
                }
                3..=5 => *oj = m[j],
                _ => {}
            }
            // (only the lower triangle, rounded out to 4×4 blocks, is needed: it is mirrored)
            if j >= R0 {
                match j / 4 {
                    0 => add_att_columns::<0>(a, &m, oj, j),
                    1 => add_att_columns::<4>(a, &m, oj, j),
                    _ => add_att_columns::<8>(a, &m, oj, j),
                }
            }
        }
        mirror_lower(oc);
        out
    }
}

/// `out_j[ROW0..] += Σ_c M[ROW0.., 6+c] Φₐ(j, c)`: the `Φₐᵀ` part of column `j` of `M Φᵀ`.
#[inline(always)]
fn add_att_columns<const ROW0: usize>(a: &[[f64; 12]; 6], m: &[[f64; 12]; 12], oj: &mut [f64; 12], j: usize) {
    for (ac, mc) in a.iter().zip(&m[6..]) {
        let f = ac[j];
        for (x, &y) in oj[ROW0..].iter_mut().zip(&mc[ROW0..]) {
            *x += y * f;
        }
    }
}

/// State transition `Φ ≈ exp(F dt)` (in its structured form, [`Transition`]) and discrete process noise `Qd` of the error state over
/// one step of `dt_s`, with `F` the Jacobian at `state` and `u` (the paper's eqs. 29–30).
///
/// Both come from the column powers `F^k [δθ cols]`, `F^k [δω cols]`, computed with the block
/// sparsity of `F` (3×3 products only; no 12×12 products, no 24×24 exponential):
/// `Φ[:, θω] = Σ_{k≤4} dt^k/k! F^k[:, θω]`; the `δr, δv` columns of `Φ` are exact (`F²`
/// vanishes on them); `Qd` as in [`process_noise`]. The truncation error is about
/// `(|ω| dt)⁵/120` in `Φ` and relative `(|ω| dt)⁴` in `Qd`: ~1e-12 at |ω| = 1 rad/s,
/// dt = 10 ms (checked against a Van Loan 24×24 matrix exponential in the tests).
#[allow(clippy::needless_range_loop)] // block-index arithmetic reads better with indices
#[inline(always)]
pub fn transition_and_noise(
    body: &RigidBody,
    state: &RigidState,
    u: &Inputs,
    noise: &ProcessNoise,
    dt_s: f64,
) -> (Transition, ErrorMatrix) {
    let blocks = JacobianBlocks::new(body, state, u);
    let a = blocks.powers::<{ PHI_ORDER + 1 }>(2);
    let b = blocks.powers_upto::<QD_POWERS>(3, blocks.qd_powers_needed().max(PHI_ORDER + 1));
    let mut att = [[zero(); 4]; 2];
    let mut c = 1.0;
    for k in 0..=PHI_ORDER {
        for g in 0..4 {
            att[0][g] += a[k][g] * c;
            att[1][g] += b[k][g] * c;
        }
        c *= dt_s / (k + 1) as f64;
    }
    let mut att_cols: SMatrix<f64, 12, 6> = zero();
    for g in 0..4 {
        att_cols.fixed_view_mut::<3, 3>(3 * g, 0).copy_from(&att[0][g]);
        att_cols.fixed_view_mut::<3, 3>(3 * g, 3).copy_from(&att[1][g]);
    }
    (Transition { dt_s, att_cols }, noise_from_powers(&b, blocks.coupled, noise, dt_s))
}

/// Discrete process noise `Qd` alone (the UKF's additive noise); identical to the `Qd` of
/// [`transition_and_noise`]. See [`noise_from_powers`] for the formula.
#[inline(always)]
pub fn process_noise(body: &RigidBody, state: &RigidState, u: &Inputs, noise: &ProcessNoise, dt_s: f64) -> ErrorMatrix {
    let blocks = JacobianBlocks::new(body, state, u);
    noise_from_powers(&blocks.powers_upto::<QD_POWERS>(3, blocks.qd_powers_needed()), blocks.coupled, noise, dt_s)
}

// ---------------------------------------------------------------------------------------
// The measurement update both filters share
// ---------------------------------------------------------------------------------------

/// Error-state rows seen by a pose measurement: `H = [I 0 0 0; 0 0 I 0]` (rows `δr`, `δθ`).
const H_ROWS: [usize; 6] = [0, 1, 2, 6, 7, 8];

/// The innovation `ν = [r_meas − r̂, g(q̂* ⊗ q_meas)]` (the paper's eq. 18, written as a
/// body-frame error), after flipping `q_meas` to the side of `q̂` (`q_meas · q̂ ≥ 0`).
pub fn innovation(est: &RigidState, m: &Measurement) -> Vector6 {
    let q_meas = sign_continuous(&(m.q_obs_from_body / m.q_obs_from_body.norm()), &est.q_obs_from_body);
    let dq = quat_mul(&quat_conj(&est.q_obs_from_body), &q_meas);
    let g = grp_from_quat(&dq, GRP_A, GRP_F);
    let dr = m.r_m - est.r_m;
    Vector6::new(dr.x, dr.y, dr.z, g.x, g.y, g.z)
}

/// Result of [`linear_update`].
pub struct LinearUpdate {
    /// The error-state correction `K ν` (zero if rejected).
    pub dx: ErrorVector,
    /// Updated covariance (the prior if rejected).
    pub p: ErrorMatrix,
    /// `νᵀ S⁻¹ ν`.
    pub nis: f64,
    /// Whether applied.
    pub accepted: bool,
}

/// What the update needs from a pose innovation: `B = P Hᵀ` (12×6), `S = H P Hᵀ + R`,
/// its lower Cholesky factor `L` and the NIS `νᵀ S⁻¹ ν = |L⁻¹ ν|²`.
pub(crate) struct InnovationStatistics {
    pub b: SMatrix<f64, 12, 6>,
    pub s: Matrix6,
    pub l: Matrix6,
    pub nis: f64,
}

/// [`InnovationStatistics`] of a pose innovation (`H` is a row selection, never formed).
#[inline(always)]
pub(crate) fn innovation_statistics(p: &ErrorMatrix, nu: &Vector6, r: &Matrix6) -> Result<InnovationStatistics, FilterError> {
    // P Hᵀ (12×6) and H P Hᵀ (6×6): column/row selection.
    let mut b: SMatrix<f64, 12, 6> = zero();
    for (j, &c) in H_ROWS.iter().enumerate() {
        b.data.0[j] = p.data.0[c];
    }
    let mut s = *r;
    for (i, &ri) in H_ROWS.iter().enumerate() {
        for j in 0..6 {
            s[(i, j)] += b[(ri, j)];
        }
    }
    let s = symmetrize(&s);
    let l = cholesky(&s)
        .ok_or(FilterError::NotPositiveDefinite { what: "innovation covariance S", min_diagonal: s.diagonal().min() })?;
    // NIS = |y|² with L y = ν
    let nis = forward_substitute(&l, &inverse_diagonal(&l), nu).norm_squared();
    if !nis.is_finite() {
        return Err(ModelError::NonFinite { what: "NIS", index: 0, value: nis }.into());
    }
    Ok(InnovationStatistics { b, s, l, nis })
}

/// The gain `K = B S⁻¹` from `S = L Lᵀ`, by two triangular solves on whole 12-long columns
/// (`Y Lᵀ = B`, then `K L = Y`), which vectorise down the columns; no `S⁻¹` is formed.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // triangular index ranges read clearest with indices
fn gain(b: &SMatrix<f64, 12, 6>, l: &Matrix6) -> SMatrix<f64, 12, 6> {
    let lc = &l.data.0; // lc[c][m] = L(m, c)
    let mut k = b.data.0; // k[c][i] = K(i, c), first Y
                          // column c of B = Σ_{m ≤ c} Y[:, m] L(c, m)
    for c in 0..MEAS_DIM {
        for m in 0..c {
            let (f, ym) = (lc[m][c], k[m]);
            for (x, y) in k[c].iter_mut().zip(ym) {
                *x -= y * f;
            }
        }
        let inv = 1.0 / lc[c][c];
        k[c].iter_mut().for_each(|x| *x *= inv);
    }
    // column c of Y = Σ_{m ≥ c} K[:, m] L(m, c)
    for c in (0..MEAS_DIM).rev() {
        for m in c + 1..MEAS_DIM {
            let (f, km) = (lc[c][m], k[m]);
            for (x, y) in k[c].iter_mut().zip(km) {
                *x -= y * f;
            }
        }
        let inv = 1.0 / lc[c][c];
        k[c].iter_mut().for_each(|x| *x *= inv);
    }
    SMatrix::from_array_storage(nalgebra::ArrayStorage(k))
}

/// The Joseph form `P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ` for any gain `K`, given
/// `B = P Hᵀ` and `S = H P Hᵀ + R`. Multiplied out it is
/// `P − K Bᵀ − B Kᵀ + K S Kᵀ = P + D Kᵀ − K Bᵀ` with `D = K S − B`; relnav evaluates that
/// on the lower triangle rounded out to 2×2 blocks (column pieces of even fixed length,
/// which vectorise into whole two-lane registers: 300 → 200 ns against whole columns, where
/// 4×4 blocks gained 3 %) and mirrors it, so `P⁺` is exactly symmetric. Nothing here assumes `K` is
/// optimal: a gain error `δK` changes `P⁺` by `δK S δKᵀ` only (second order), which is the
/// property the Joseph form is chosen for (`D` ≈ 0 for the optimal gain, and carries its
/// rounding).
#[inline(always)]
pub(crate) fn joseph_update(p: &ErrorMatrix, k: &SMatrix<f64, 12, 6>, b: &SMatrix<f64, 12, 6>, s: &Matrix6) -> ErrorMatrix {
    // D = K S − B, column by column (12-long axpys)
    let (kc, sc) = (&k.data.0, &s.data.0);
    let d = SMatrix::from_array_storage(nalgebra::ArrayStorage(std::array::from_fn(|c| {
        let mut col = b.data.0[c].map(|v| -v);
        for (km, &f) in kc.iter().zip(&sc[c]) {
            for (x, &y) in col.iter_mut().zip(km) {
                *x += y * f;
            }
        }
        col
    })));
    let mut out = *p;
    joseph_block::<0>(&d, k, b, &mut out);
    joseph_block::<2>(&d, k, b, &mut out);
    joseph_block::<4>(&d, k, b, &mut out);
    joseph_block::<6>(&d, k, b, &mut out);
    joseph_block::<8>(&d, k, b, &mut out);
    joseph_block::<10>(&d, k, b, &mut out);
    mirror_lower(&mut out.data.0);
    out
}

/// [`joseph_update`]'s `out += D Kᵀ − K Bᵀ` on columns `R0..R0 + 2`, rows `R0..` (the lower
/// triangle rounded out to 2×2 blocks; the rest is mirrored afterwards).
#[inline(always)]
fn joseph_block<const R0: usize>(
    d: &SMatrix<f64, 12, 6>,
    k: &SMatrix<f64, 12, 6>,
    b: &SMatrix<f64, 12, 6>,
    out: &mut ErrorMatrix,
) {
    let (dc, kc, bc) = (&d.data.0, &k.data.0, &b.data.0); // column-major: x[c][i] = X(i, c)
    for j in R0..R0 + 2 {
        let oj = &mut out.data.0[j];
        for c in 0..MEAS_DIM {
            let (kj, bj) = (kc[c][j], bc[c][j]);
            for ((x, &dv), &kv) in oj[R0..].iter_mut().zip(&dc[c][R0..]).zip(&kc[c][R0..]) {
                *x += dv * kj - kv * bj;
            }
        }
    }
}

/// The Kalman update with the linear pose measurement (the paper's eqs. 42–44):
/// `S = H P Hᵀ + R`, `NIS = νᵀ S⁻¹ ν`, gate, `K = P Hᵀ S⁻¹`, `δx = K ν`, and the Joseph form
/// (see [`joseph_update`]), exactly symmetric.
#[inline(always)]
pub fn linear_update(p: &ErrorMatrix, nu: &Vector6, r: &Matrix6, gate: Option<f64>) -> Result<LinearUpdate, FilterError> {
    let st = innovation_statistics(p, nu, r)?;
    if let Some(g) = gate {
        if st.nis > g {
            return Ok(LinearUpdate { dx: zero(), p: *p, nis: st.nis, accepted: false });
        }
    }
    // K = P Hᵀ S⁻¹ (eq. 42)
    let k = gain(&st.b, &st.l);
    let dx = k * nu;
    Ok(LinearUpdate { dx, p: joseph_update(p, &k, &st.b, &st.s), nis: st.nis, accepted: true })
}

/// The reset (the paper's eq. 19): add the correction `δx = [δr, δv, a, δω]` to `s`, the
/// attitude multiplicatively, `q ← q ⊗ δq(a)` with the GRP (`a = 1, f = 4`) error quaternion.
#[inline(always)]
pub(crate) fn reset(s: &RigidState, dx: &ErrorVector) -> RigidState {
    let a: Vector3<f64> = dx.fixed_rows::<3>(6).into();
    let q = quat_mul(&s.q_obs_from_body, &quat_from_grp(&a, GRP_A, GRP_F));
    RigidState {
        r_m: s.r_m + dx.fixed_rows::<3>(0),
        v_m_s: s.v_m_s + dx.fixed_rows::<3>(3),
        q_obs_from_body: q / q.norm(),
        omega_b_rad_s: s.omega_b_rad_s + dx.fixed_rows::<3>(9),
    }
}

/// Seeded truth and measurement generation for the filter tests (no MuJoCo here: the core
/// propagator with optional white process noise, and Gaussian pose noise composed as
/// `q_meas = q_true ⊗ exp(n_θ)`).
/// The update both filters share (`m` validated, at time `t_s`): innovation with the sign
/// flip, [`linear_update`], [`reset`], health check of the resulting P; then, and only if
/// every step succeeded, the new state, covariance and gate record are written in place.
/// Returns the report and the lower Cholesky factor of the new P (the health check's; the
/// UKF reuses it for its next sigma points).
#[inline(always)]
pub(crate) fn correct_shared(
    state: &mut RigidState,
    p: &mut ErrorMatrix,
    t_s: f64,
    m: &Measurement,
    gate: &mut Gate,
) -> Result<(UpdateReport, ErrorMatrix), FilterError> {
    let nu = innovation(state, m);
    let threshold = gate.threshold();
    let up = if gate.locked_out() {
        // Lock-out recovery (GATE_LOCKOUT_REJECTIONS): the prediction is the suspect, so its
        // covariance is inflated until this innovation is consistent (NIS = m), then the
        // measurement is applied ungated.
        let nis = innovation_statistics(p, &nu, &m.cov)?.nis;
        let inflate = (nis / MEAS_DIM as f64).max(1.0);
        linear_update(&(*p * inflate), &nu, &m.cov, None)?
    } else {
        linear_update(p, &nu, &m.cov, threshold)?
    };
    let new_state = if up.accepted { reset(state, &up.dx) } else { *state };
    check_finite("state after update", &new_state.to_vector())?;
    let chol = health_factor("P after update", &up.p)?;
    gate.record(up.nis);
    *state = new_state;
    *p = up.p;
    Ok((UpdateReport { t_s, nis: up.nis, accepted: up.accepted, gate_threshold: threshold, innovation: nu }, chol))
}

#[cfg(test)]
pub(crate) mod testkit {
    use super::*;
    use crate::attitude::quat_from_rotvec;
    use crate::propagate::rk4_step;
    use nalgebra::Quaternion;

    /// SplitMix64 with Box–Muller normals: small, seeded, reproducible.
    pub struct Rng {
        state: u64,
        spare: Option<f64>,
    }

    impl Rng {
        pub fn new(seed: u64) -> Self {
            Self { state: seed ^ 0x9E37_79B9_7F4A_7C15, spare: None }
        }
        pub fn next_u64(&mut self) -> u64 {
            self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.state;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        /// Uniform in (0, 1).
        pub fn uniform(&mut self) -> f64 {
            ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        }
        pub fn normal(&mut self) -> f64 {
            if let Some(s) = self.spare.take() {
                return s;
            }
            let (u1, u2) = (self.uniform(), self.uniform());
            let r = (-2.0 * u1.ln()).sqrt();
            let (s, c) = (2.0 * std::f64::consts::PI * u2).sin_cos();
            self.spare = Some(r * s);
            r * c
        }
        pub fn normal3(&mut self) -> Vector3<f64> {
            Vector3::new(self.normal(), self.normal(), self.normal())
        }
        /// A draw from N(0, C) given the lower Cholesky factor of C.
        pub fn gaussian6(&mut self, l: &Matrix6) -> Vector6 {
            l * Vector6::from_fn(|_, _| self.normal())
        }
    }

    pub fn spheres() -> RigidBody {
        RigidBody::new(4.616, Matrix3::new(0.0230, -0.0003, 0.0002, -0.0003, 0.0242, -0.0001, 0.0002, -0.0001, 0.0214)).unwrap()
    }

    /// The paper's initial state (eqs. 70–74, scalar-first quaternion).
    pub fn paper_x0() -> RigidState {
        RigidState {
            r_m: Vector3::new(1.0, 0.0, 0.0),
            v_m_s: Vector3::new(-0.1, 0.0, 0.0),
            q_obs_from_body: Quaternion::new(0.0, 0.0, 0.0, 1.0),
            omega_b_rad_s: Vector3::new(0.1, -0.02, -0.0001),
        }
    }

    /// Truth at `t_k = k dt` (k = 0..=steps): RK4 with inputs `u(k)` plus, per step, a white
    /// force (observer axes) and torque (body axes) of the given PSDs held over the step
    /// (variance PSD/dt per axis, the discrete equivalent of the continuous noise).
    #[allow(clippy::too_many_arguments)]
    pub fn truth(
        body: &RigidBody,
        x0: &RigidState,
        dt: f64,
        steps: usize,
        u: impl Fn(usize) -> Inputs,
        force_psd: f64,
        torque_psd: f64,
        rng: &mut Rng,
    ) -> Vec<RigidState> {
        let mut out = Vec::with_capacity(steps + 1);
        let mut x = x0.to_vector();
        out.push(*x0);
        let (sf, st) = ((force_psd / dt).sqrt(), (torque_psd / dt).sqrt());
        for k in 0..steps {
            let mut uk = u(k);
            uk.force_obs_n += rng.normal3() * sf;
            uk.torque_body_nm += rng.normal3() * st;
            x = rk4_step(body, &x, &uk, dt);
            out.push(RigidState::from_vector(&x));
        }
        out
    }

    /// A Gaussian pose measurement of `truth` at `t_s` with covariance `cov`.
    pub fn measure(truth: &RigidState, t_s: f64, cov: &Matrix6, rng: &mut Rng) -> Measurement {
        let l = cholesky(cov).unwrap();
        let n = rng.gaussian6(&l);
        let q = quat_mul(&truth.q_obs_from_body, &quat_from_rotvec(&Vector3::new(n[3], n[4], n[5])));
        // random sign: the filters must not care
        let q = if rng.uniform() < 0.5 { -q } else { q };
        Measurement::new(t_s, truth.r_m + Vector3::new(n[0], n[1], n[2]), q, *cov).unwrap()
    }

    /// Diagonal 6×6 covariance from 1-σ position (m) and attitude (rad).
    pub fn pose_cov(sigma_r_m: f64, sigma_theta_rad: f64) -> Matrix6 {
        let (a, b) = (sigma_r_m * sigma_r_m, sigma_theta_rad * sigma_theta_rad);
        Matrix6::from_diagonal(&Vector6::new(a, a, a, b, b, b))
    }

    /// Diagonal P0 from 1-σ per error group.
    pub fn p0(sr: f64, sv: f64, st: f64, sw: f64) -> ErrorMatrix {
        let mut d = ErrorVector::zeros();
        for i in 0..3 {
            d[i] = sr * sr;
            d[3 + i] = sv * sv;
            d[6 + i] = st * st;
            d[9 + i] = sw * sw;
        }
        ErrorMatrix::from_diagonal(&d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::{normalized, quat_from_rotvec};
    use nalgebra::{Quaternion, SMatrix};

    use super::testkit::spheres;

    fn sample_state(omega: Vector3<f64>) -> RigidState {
        RigidState {
            r_m: Vector3::new(1.0, 0.2, -0.3),
            v_m_s: Vector3::new(-0.1, 0.02, 0.01),
            q_obs_from_body: normalized(&Quaternion::new(0.3, -0.2, 0.9, 0.1)),
            omega_b_rad_s: omega,
        }
    }

    /// `exp(M)` by scaling and squaring with a degree-24 Taylor series (test reference only).
    fn expm<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
        let norm = m.abs().row_sum().max();
        let s = if norm > 0.5 { (norm / 0.5).log2().ceil() as i32 } else { 0 };
        let a = m / 2f64.powi(s);
        let mut term = SMatrix::<f64, N, N>::identity();
        let mut sum = term;
        for k in 1..=24 {
            term = term * a / k as f64;
            sum += term;
        }
        for _ in 0..s {
            sum = sum * sum;
        }
        sum
    }

    /// Van Loan (1978): with `M = [[−F, G Qc Gᵀ], [0, Fᵀ]] dt`, `exp(M) = [[·, Φ⁻¹ Qd], [0, Φᵀ]]`.
    fn van_loan(f: &ErrorMatrix, gqg: &ErrorMatrix, dt: f64) -> (ErrorMatrix, ErrorMatrix) {
        let mut m = SMatrix::<f64, 24, 24>::zeros();
        m.fixed_view_mut::<12, 12>(0, 0).copy_from(&(-f * dt));
        m.fixed_view_mut::<12, 12>(0, 12).copy_from(&(gqg * dt));
        m.fixed_view_mut::<12, 12>(12, 12).copy_from(&(f.transpose() * dt));
        let e = expm(&m);
        let phi: ErrorMatrix = e.fixed_view::<12, 12>(12, 12).transpose();
        let qd = phi * e.fixed_view::<12, 12>(0, 12);
        (phi, qd)
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn jacobian_has_the_assumed_sparsity() {
        let body = spheres();
        let u = Inputs {
            force_body_n: Vector3::new(0.112, -0.05, 0.02),
            torque_body_nm: Vector3::new(0.01, 0.0, -0.004),
            force_obs_n: Vector3::new(1e-4, 2e-4, -1e-4),
            torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3),
        };
        let s = sample_state(Vector3::new(0.4, -0.3, 0.25));
        let f = body.error_jacobian(&s, &u);
        let b = JacobianBlocks::new(&body, &s, &u);
        // Rebuild F from the blocks and the structural identities; it must be F exactly.
        let mut g = ErrorMatrix::zeros();
        g.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
        g.fixed_view_mut::<3, 3>(3, 6).copy_from(&b.c);
        g.fixed_view_mut::<3, 3>(6, 6).copy_from(&b.w);
        g.fixed_view_mut::<3, 3>(6, 9).copy_from(&Matrix3::identity());
        g.fixed_view_mut::<3, 3>(9, 6).copy_from(&b.d);
        g.fixed_view_mut::<3, 3>(9, 9).copy_from(&b.e);
        assert_eq!(f, g, "error_jacobian has blocks outside the structure transition_and_noise assumes");
        // and apply() is F X
        let x = SMatrix::<f64, 12, 3>::from_fn(|i, j| (i as f64 * 0.37 + j as f64 * 1.3).sin());
        let xb: Col = [0, 1, 2, 3].map(|g| x.fixed_rows::<3>(3 * g).into());
        let fx = f * x;
        let got = b.apply(&xb);
        for g in 0..4 {
            assert!((got[g] - fx.fixed_rows::<3>(3 * g)).abs().max() < 1e-15, "apply row block {g}");
        }
        // and the ω-column chain: (F^k)[g, ω] = 0 exactly for k < FIRST_NONZERO_W[g], nonzero at it
        let pw = b.powers::<5>(3);
        for g in 0..4 {
            for (k, pk) in pw.iter().enumerate() {
                let zero = pk[g] == Matrix3::zeros();
                assert_eq!(zero, k < FIRST_NONZERO_W[g], "(F^{k})[{g}, ω] zero = {zero}");
            }
        }
        // and the written-down first powers are the multiplied-out ones, bit for bit
        // (coupled, with an observer-frame torque, and without either)
        for blocks in [b, JacobianBlocks::new(&body, &s, &Inputs::default())] {
            for group in [2, 3] {
                let got = blocks.powers::<5>(group);
                let mut x = seed(group);
                for (k, pk) in got.iter().enumerate() {
                    assert_eq!(*pk, x, "power {k} of group {group}");
                    x = blocks.apply(&x);
                }
            }
        }
    }

    #[test]
    fn val_transition_and_noise_match_van_loan() {
        let body = spheres();
        let torque_psd = Matrix3::new(1e-7, 0.0, 1e-8, 0.0, 2e-7, 0.0, 1e-8, 0.0, 1.5e-7);
        let thrusting = Inputs {
            force_body_n: Vector3::new(0.112, -0.05, 0.02),
            torque_body_nm: Vector3::new(0.01, 0.0, -0.004),
            force_obs_n: Vector3::zeros(),
            torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3),
        };
        let coasting = Inputs { torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3), ..Inputs::default() };
        // With a zero force PSD the δr, δv blocks of Qd come from the torque channel alone
        // (through the thrust coupling C), so their relative accuracy is tested too.
        for force_psd in [Matrix3::new(4e-6, 1e-7, 0.0, 1e-7, 3e-6, 2e-7, 0.0, 2e-7, 5e-6), Matrix3::zeros()] {
            let noise = ProcessNoise::from_config(&FilterConfig::new(body, force_psd, torque_psd).unwrap());
            for u in [thrusting, coasting] {
                for (omega, dt) in [
                    (Vector3::new(0.1, -0.02, -0.0001), 0.01),
                    (Vector3::new(1.0, -0.6, 0.8), 0.01),
                    (Vector3::new(0.4, -0.3, 0.25), 0.05),
                ] {
                    let s = sample_state(omega);
                    let f = body.error_jacobian(&s, &u);
                    let mut gqg = ErrorMatrix::zeros();
                    gqg.fixed_view_mut::<3, 3>(3, 3).copy_from(&noise.accel_psd);
                    gqg.fixed_view_mut::<3, 3>(9, 9).copy_from(&noise.ang_accel_psd);
                    let (phi_ref, qd_ref) = van_loan(&f, &gqg, dt);
                    let (tr, qd) = transition_and_noise(&body, &s, &u, &noise, dt);
                    let phi = tr.matrix();
                    let e_phi = (phi - phi_ref).abs().max();
                    let mut pm = ErrorMatrix::from_fn(|i, j| ((i * 5 + j * 11) as f64).cos() * 1e-2);
                    pm = pm * pm.transpose() + ErrorMatrix::identity() * 1e-3;
                    let dense = phi * pm * phi.transpose();
                    let e_prop = (tr.propagate_covariance(&pm) - dense).abs().max() / dense.abs().max();
                    assert!(e_prop < 1e-14, "structured Φ P Φᵀ differs from dense by {e_prop:.3e}");
                    // Each element relative to its row's and column's variance scale.
                    let mut e_qd: f64 = 0.0;
                    for i in 0..12 {
                        for j in 0..12 {
                            let scale = (qd_ref[(i, i)] * qd_ref[(j, j)]).sqrt();
                            if scale > 0.0 {
                                e_qd = e_qd.max((qd[(i, j)] - qd_ref[(i, j)]).abs() / scale);
                            } else {
                                assert_eq!(qd[(i, j)], 0.0, "Qd[{i},{j}] should vanish like the reference's");
                            }
                        }
                    }
                    // Truncation bounds: the series tail Σ_{k>N} (‖F‖dt)^k/k! ≤ (‖F‖dt)^(N+1)/(N+1)! e^(‖F‖dt)
                    // with the induced ∞-norm (≥ 1: F has identity blocks), plus the reference's rounding.
                    let fdt = f.abs().column_sum().max().max(f.abs().transpose().column_sum().max()) * dt;
                    let tail = |n: usize| fdt.powi(n as i32 + 1) * INV_FACT[n + 1] * fdt.exp();
                    let tol_phi = 1e-13 + tail(PHI_ORDER);
                    let tol_qd = 1e-11 + 4.0 * tail(QD_ORDER) * (QD_ORDER + 1) as f64;
                    eprintln!("|ω| = {:.2}, dt = {dt}: Φ error {e_phi:.2e}, Qd relative error {e_qd:.2e}", omega.norm());
                    assert!(e_phi < tol_phi, "Φ vs Van Loan at ‖F‖dt = {fdt:.3e}: max error {e_phi:.3e} (tol {tol_phi:.1e})");
                    assert!(
                        e_qd < tol_qd,
                        "Qd vs Van Loan at ‖F‖dt = {fdt:.3e}: max relative error {e_qd:.3e} (tol {tol_qd:.1e})"
                    );
                    let qd_only = process_noise(&body, &s, &u, &noise, dt);
                    assert_eq!(qd_only, qd, "process_noise and transition_and_noise must agree exactly");
                }
            }
        }
    }

    /// The errors against Van Loan shrink at the orders of the truncations: by ~2^(N+1)
    /// when dt halves (a constant error, i.e. a wrong term, would not shrink).
    #[test]
    fn val_discretisation_converges_at_its_order() {
        let body = spheres();
        let noise =
            ProcessNoise::from_config(&FilterConfig::new(body, Matrix3::identity() * 4e-6, Matrix3::identity() * 1e-7).unwrap());
        let u = Inputs {
            force_body_n: Vector3::new(0.112, -0.05, 0.02),
            torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3),
            ..Inputs::default()
        };
        let s = sample_state(Vector3::new(2.0, -1.5, 1.0));
        let f = body.error_jacobian(&s, &u);
        let mut gqg = ErrorMatrix::zeros();
        gqg.fixed_view_mut::<3, 3>(3, 3).copy_from(&noise.accel_psd);
        gqg.fixed_view_mut::<3, 3>(9, 9).copy_from(&noise.ang_accel_psd);
        let errors = |dt: f64| {
            let (phi_ref, qd_ref) = van_loan(&f, &gqg, dt);
            let (tr, qd) = transition_and_noise(&body, &s, &u, &noise, dt);
            let e_phi = (tr.matrix() - phi_ref).abs().max();
            let e_qd = ((qd - qd_ref).abs().max()) / qd_ref.abs().max();
            (e_phi, e_qd)
        };
        let (p1, q1) = errors(0.1);
        let (p2, q2) = errors(0.05);
        let (rp, rq) = (p1 / p2, q1 / q2);
        let want_p = 2f64.powi(PHI_ORDER as i32 + 1);
        assert!(
            rp > 0.6 * want_p && rp < 1.6 * want_p,
            "Φ error ratio for dt/2 should be ~{want_p}, got {rp:.2} ({p1:.2e} -> {p2:.2e})"
        );
        // Qd's error relative to Qd (which itself scales as dt): one order fewer than Φ(s)B's tail.
        let want_q = 2f64.powi(QD_ORDER as i32 + 1);
        assert!(
            rq > 0.6 * want_q && rq < 1.6 * want_q,
            "Qd relative error ratio for dt/2 should be ~{want_q}, got {rq:.2} ({q1:.2e} -> {q2:.2e})"
        );
    }

    #[test]
    fn interval_mean_inputs_preserve_the_impulse() {
        let t: Vec<f64> = (0..=10).map(|k| k as f64 * 0.01).collect();
        let u: Vec<Vector3<f64>> =
            (0..10).map(|k| Vector3::new(k as f64, -(k as f64), if k % 2 == 0 { 1.0 } else { 0.0 })).collect();
        let t_img = [0.0, 0.01, 0.02, 0.03, 0.05, 0.1];
        let valid = [true, true, false, true, true, true];
        let mut out = [Vector3::zeros(); 6];
        interval_mean_inputs(&t, &u, &t_img, &valid, &mut out).unwrap();
        assert_eq!(out[0], u[0], "first image: the value held at its time");
        assert!((out[1] - u[0]).norm() < 1e-12, "one step: that step's input");
        assert!((out[2] - u[1]).norm() < 1e-12, "a missed image still gets its own interval's mean");
        assert!((out[3] - (u[1] + u[2]) / 2.0).norm() < 1e-12, "after a missed image: the mean of both steps, {:?}", out[3]);
        assert!((out[4] - (u[3] + u[4]) / 2.0).norm() < 1e-12);
        let mean5: Vector3<f64> = (5..10).map(|k| u[k]).sum::<Vector3<f64>>() / 5.0;
        assert!((out[5] - mean5).norm() < 1e-12, "camera slower than the inputs: mean over the interval");
        assert!(matches!(interval_mean_inputs(&t, &u, &[0.0, 0.2], &[true, true], &mut out[..2]), Err(FilterError::BadTime(_))));
        assert!(matches!(
            interval_mean_inputs(&t, &u, &[0.05, 0.02], &[true, true], &mut out[..2]),
            Err(FilterError::TimeWentBackwards { .. })
        ));
    }

    #[test]
    fn val_chi2_quantiles_against_tables() {
        // Reference values: scipy.stats.chi2.ppf (also cross-checked in tests/test_filters.py).
        let cases = [
            (0.99, 6.0, 16.811_893_829_770_927),
            (0.999, 6.0, 22.457_744_484_825_323),
            (0.95, 3.0, 7.814_727_903_251_179),
            (0.5, 1.0, 0.454_936_423_119_572),
            (0.025, 1200.0, 1_105.889_881_156_058),
            (0.975, 1200.0, 1_297.898_276_336_809_9),
            (0.001, 2.0, 0.002_001_000_667_167_068),
            (0.025, 600.0, 534.018_550_465_932_7),
        ];
        for (p, k, want) in cases {
            let got = chi2_quantile(p, k);
            assert!(((got - want) / want).abs() < 1e-10, "chi2_quantile({p}, {k}) = {got}, expected {want}");
            let back = chi2_cdf(got, k);
            assert!((back - p).abs() < 1e-12, "cdf(quantile) = {back}, expected {p}");
        }
        assert!(chi2_quantile(1.0, 6.0).is_nan() && chi2_quantile(0.5, 0.0).is_nan());
    }

    #[test]
    fn measurement_validation_names_the_problem() {
        let q = quat_from_rotvec(&Vector3::new(0.1, 0.2, 0.3));
        let r = Matrix6::identity() * 1e-4;
        assert!(Measurement::new(0.0, Vector3::zeros(), q, r).is_ok());
        let e = Measurement::new(0.0, Vector3::new(f64::NAN, 0.0, 0.0), q, r).unwrap_err();
        assert!(matches!(e, FilterError::Model(ModelError::NonFinite { what: "measurement r_m", index: 0, .. })), "{e}");
        let e = Measurement::new(0.0, Vector3::zeros(), q * 1.1, r).unwrap_err();
        assert!(
            matches!(e, FilterError::Model(ModelError::QuaternionNotUnit { what: "measurement quaternion", .. }))
                && e.to_string().contains("1.1"),
            "{e}"
        );
        let mut bad = r;
        bad[(3, 3)] = -1e-4;
        let e = Measurement::new(0.0, Vector3::zeros(), q, bad).unwrap_err();
        assert!(matches!(e, FilterError::NotPositiveDefinite { what: "measurement covariance R", .. }), "{e}");
        let mut asym = r;
        asym[(0, 1)] = 1e-5;
        assert!(matches!(Measurement::new(0.0, Vector3::zeros(), q, asym), Err(FilterError::NotSymmetric { .. })));
        assert!(matches!(Measurement::new(f64::INFINITY, Vector3::zeros(), q, r), Err(FilterError::BadTime(_))));
    }

    /// The factorisation at the ends of the double range: a subnormal pivot (whose reciprocal
    /// overflows) and a huge one still give the exact factor of a diagonal-plus-coupling matrix.
    #[test]
    fn cholesky_handles_tiny_and_huge_pivots() {
        for d0 in [1e-310, 1e-300, 1e300] {
            let a = nalgebra::Matrix3::new(d0, 0.0, 0.0, 0.0, 4.0, 2.0, 0.0, 2.0, 5.0);
            let l = cholesky(&a).unwrap_or_else(|| panic!("pivot {d0:e} refused"));
            assert_eq!(l[(0, 0)], d0.sqrt());
            assert_eq!(l[(1, 0)], 0.0);
            let back = l * l.transpose();
            for (x, y) in back.iter().zip(a.iter()) {
                assert!((x - y).abs() <= 1e-15 * y.abs().max(1.0), "pivot {d0:e}: L Lᵀ = {back}");
            }
        }
    }

    /// The diagonal fast path of `check_covariance` must decide exactly as the factorisation
    /// does: accept a positive finite diagonal, and leave everything else (a zero, negative,
    /// NaN or infinite diagonal element, an off-diagonal element) to `health_factor`, whose
    /// error names the problem.
    #[test]
    fn covariance_check_fast_path_agrees_with_factorisation() {
        let d = Matrix6::from_diagonal(&Vector6::new(2.5e-5, 2.5e-5, 1e-300, 3e-4, 1e300, 3e-4));
        assert!(positive_diagonal(&d));
        assert!(check_covariance("R", &d).is_ok() && health_factor("R", &d).is_ok());
        for bad in [0.0, -1e-4, f64::NAN, f64::INFINITY] {
            let mut m = d;
            m[(4, 4)] = bad;
            assert!(!positive_diagonal(&m), "{bad}");
            let (fast, slow) = (check_covariance("R", &m).unwrap_err(), health_factor("R", &m).unwrap_err());
            assert_eq!(fast.to_string(), slow.to_string(), "{bad}");
        }
        let mut offdiag = d;
        offdiag[(0, 1)] = 1e-6;
        offdiag[(1, 0)] = 1e-6;
        assert!(!positive_diagonal(&offdiag));
        assert!(check_covariance("R", &offdiag).is_ok());
        offdiag[(0, 1)] = 1.0; // indefinite now
        offdiag[(1, 0)] = 1.0;
        assert!(matches!(check_covariance("R", &offdiag), Err(FilterError::NotPositiveDefinite { what: "R", .. })));
    }

    #[test]
    fn config_validation() {
        let body = spheres();
        let z = Matrix3::zeros();
        assert!(FilterConfig::new(body, z, z).is_ok(), "zero noise is allowed");
        let neg = Matrix3::from_diagonal(&Vector3::new(1.0, -1.0, 1.0));
        assert!(matches!(
            FilterConfig::new(body, neg, z),
            Err(FilterError::NotPositiveSemidefinite { what: "force_psd_n2_s", .. })
        ));
        let c = FilterConfig::new(body, z, z).unwrap();
        assert!(matches!(c.with_gate(Some(1.0)), Err(FilterError::BadGateProbability(_))));
        assert!(matches!(c.with_gate(Some(f64::NAN)), Err(FilterError::BadGateProbability(_))));
        assert!(matches!(c.with_max_dt(0.0), Err(FilterError::BadMaxDt(_))));
        let g = c.with_gate(Some(0.99)).unwrap().gate_threshold().unwrap();
        assert!((g - 16.811_893_829_770_93).abs() < 1e-9);
        assert_eq!("ukf".parse::<FilterKind>().unwrap(), FilterKind::Ukf);
        assert!(matches!("ekf".parse::<FilterKind>(), Err(FilterError::UnknownKind(_))));
    }

    #[test]
    fn linear_update_joseph_equals_textbook_form() {
        // For the optimal gain, the Joseph form equals (I − K H) P; compare against a direct
        // dense evaluation with H formed explicitly.
        let mut p = ErrorMatrix::from_fn(|i, j| ((i * 7 + j * 3) as f64).sin() * 1e-3);
        p = p * p.transpose() + ErrorMatrix::identity() * 1e-4;
        let r = Matrix6::from_diagonal(&Vector6::new(1e-4, 2e-4, 1e-4, 3e-4, 1e-4, 2e-4));
        let nu = Vector6::new(0.01, -0.02, 0.005, 0.01, 0.0, -0.01);
        let up = linear_update(&p, &nu, &r, None).unwrap();
        let mut h = SMatrix::<f64, 6, 12>::zeros();
        for (i, &c) in H_ROWS.iter().enumerate() {
            h[(i, c)] = 1.0;
        }
        let s = h * p * h.transpose() + r;
        let k = p * h.transpose() * s.try_inverse().unwrap();
        let a = ErrorMatrix::identity() - k * h;
        let joseph = a * p * a.transpose() + k * r * k.transpose();
        assert!((up.p - joseph).abs().max() < 1e-15, "Joseph form mismatch {:.3e}", (up.p - joseph).abs().max());
        assert!((up.p - a * p).abs().max() < 1e-12, "optimal gain: Joseph = (I − KH)P");
        assert!((up.dx - k * nu).abs().max() < 1e-15);
        let nis = nu.dot(&(s.try_inverse().unwrap() * nu));
        assert!((up.nis - nis).abs() < 1e-9 * nis);
        // gated out: nothing changes
        let g = linear_update(&p, &nu, &r, Some(nis * 0.5)).unwrap();
        assert!(!g.accepted && g.p == p && g.dx == ErrorVector::zeros());
    }

    #[test]
    fn joseph_update_holds_for_any_gain() {
        // The expanded evaluation must equal the dense Joseph product for a gain that is
        // not the optimal one (that is what the Joseph form is for), and be exactly symmetric.
        let mut p = ErrorMatrix::from_fn(|i, j| ((i * 5 + j * 11) as f64).cos() * 1e-3);
        p = p * p.transpose() + ErrorMatrix::identity() * 1e-4;
        let r = Matrix6::from_diagonal(&Vector6::new(2e-4, 1e-4, 3e-4, 1e-4, 2e-4, 1e-4));
        let mut h = SMatrix::<f64, 6, 12>::zeros();
        for (i, &c) in H_ROWS.iter().enumerate() {
            h[(i, c)] = 1.0;
        }
        let b = p * h.transpose();
        let s = h * p * h.transpose() + r;
        let k_opt = b * s.try_inverse().unwrap();
        let k = k_opt + SMatrix::<f64, 12, 6>::from_fn(|i, j| 0.05 * ((i + 2 * j) as f64).sin());
        let a = ErrorMatrix::identity() - k * h;
        let dense = a * p * a.transpose() + k * r * k.transpose();
        let got = joseph_update(&p, &k, &b, &s);
        let err = (got - dense).abs().max() / dense.abs().max();
        assert!(err < 1e-13, "joseph_update differs from (I−KH)P(I−KH)ᵀ + KRKᵀ by {err:.3e} (relative)");
        assert_eq!(got, got.transpose(), "joseph_update must be exactly symmetric");
        // and the suboptimal gain gives a larger covariance than the optimal one, by δK S δKᵀ
        let dk = k - k_opt;
        let excess = got - joseph_update(&p, &k_opt, &b, &s) - dk * s * dk.transpose();
        assert!(
            excess.abs().max() < 1e-13 * dense.abs().max(),
            "P⁺(K) − P⁺(K*) should be δK S δKᵀ, off by {:.3e}",
            excess.abs().max()
        );
    }

    #[test]
    fn innovation_flips_quaternion_sign() {
        let s = sample_state(Vector3::zeros());
        let dq = quat_from_rotvec(&Vector3::new(0.01, -0.02, 0.03));
        let qm = quat_mul(&s.q_obs_from_body, &dq);
        let m1 = Measurement::new(0.0, s.r_m, qm, Matrix6::identity()).unwrap();
        let m2 = Measurement::new(0.0, s.r_m, -qm, Matrix6::identity()).unwrap();
        let a = innovation(&s, &m1);
        let b = innovation(&s, &m2);
        assert_eq!(a, b, "q and −q must give the same residual");
        let th = Vector3::new(a[3], a[4], a[5]);
        let want = Vector3::new(0.01, -0.02, 0.03);
        // |g| = 4 tan(|δθ|/4) = |δθ| (1 + |δθ|²/48 + ...)
        assert!((th - want).norm() < want.norm().powi(3) / 40.0, "GRP(a=1,f=4) ≈ δθ, got {th:?}");
    }

    #[test]
    fn nees_of_exact_estimate_is_zero_and_scales() {
        let s = sample_state(Vector3::new(0.1, 0.0, 0.0));
        let p = ErrorMatrix::identity() * 0.01;
        assert!(nees(&s, &p, &s).unwrap() < 1e-25, "NEES of the truth itself should be ~0");
        let mut t = s;
        t.r_m.x += 0.1;
        t.q_obs_from_body = quat_mul(&s.q_obs_from_body, &quat_from_rotvec(&Vector3::new(0.0, 0.2, 0.0)));
        let n = nees(&s, &p, &t).unwrap();
        assert!((n - (0.01 + 0.04) / 0.01).abs() < 1e-9, "NEES = {n}");
        assert!(matches!(nees(&s, &(-p), &t), Err(FilterError::NotPositiveDefinite { .. })));
    }
}

/// Scenario tests run on both filters (generic over [`Filter`]): truth from the core
/// propagator with white process noise, Gaussian `white` pose measurements, all seeded.
#[cfg(test)]
mod scenario_tests {
    use super::testkit::*;
    use super::*;
    use crate::mekf::Mekf;
    use crate::ukf::Ukf;

    /// The scenario defaults (`[disturbance]`, `[camera]` white model): Wc1, Wc2, σ_r, σ_θ.
    const FORCE_PSD: f64 = 1e-8;
    const TORQUE_PSD: f64 = 1e-10;
    const SIGMA_R: f64 = 0.002;
    const SIGMA_TH: f64 = 0.02;
    const DT: f64 = 0.01;

    fn config() -> FilterConfig {
        FilterConfig::new(spheres(), Matrix3::identity() * FORCE_PSD, Matrix3::identity() * TORQUE_PSD).unwrap()
    }

    fn meas_cov() -> Matrix6 {
        pose_cov(SIGMA_R, SIGMA_TH)
    }

    fn p0_default() -> ErrorMatrix {
        // the [filter] defaults
        p0(0.01, 0.2, 0.05, 0.3)
    }

    struct Run {
        truth: Vec<RigidState>,
        est: Vec<RigidState>,
        cov: Vec<ErrorMatrix>,
        reports: Vec<UpdateReport>,
    }

    /// `F` over the paper's scenario (20 s, 100 Hz), started from the first measurement.
    fn run_paper<F: Filter>(seed: u64) -> Run {
        let mut rng = Rng::new(seed);
        let truth = truth(&spheres(), &paper_x0(), DT, 2000, |_| Inputs::default(), FORCE_PSD, TORQUE_PSD, &mut rng);
        let ms: Vec<Measurement> =
            truth.iter().enumerate().map(|(k, x)| measure(x, k as f64 * DT, &meas_cov(), &mut rng)).collect();
        let mut f: F = filter_from_measurement(&config(), &ms[0], &p0_default(), None).unwrap();
        let mut run = Run { truth: truth.clone(), est: vec![f.state()], cov: vec![f.covariance()], reports: vec![] };
        for m in &ms[1..] {
            run.reports.push(f.process(m, &Inputs::default()).unwrap());
            run.est.push(f.state());
            run.cov.push(f.covariance());
        }
        run
    }

    fn rms(run: &Run, group: usize, from: usize) -> f64 {
        let n = run.est.len() - from;
        let ss: f64 = (from..run.est.len())
            .map(|k| error_state(&run.est[k], &run.truth[k]).fixed_rows::<3>(3 * group).norm_squared())
            .sum();
        (ss / n as f64).sqrt()
    }

    fn converges<F: Filter>(name: &str) {
        let run = run_paper::<F>(11);
        let after = 500; // 5 s
                         // Bounds: the measurement noise per axis (√3 σ for the 3-vector) for r and θ, which the
                         // filter must beat by smoothing; for v and ω (not measured) a tenth of their P0 σ.
        let bounds = [("r", SIGMA_R * 3f64.sqrt()), ("v", 0.02), ("θ", SIGMA_TH * 3f64.sqrt()), ("ω", 0.03)];
        for (g, (label, bound)) in bounds.iter().enumerate() {
            let e = rms(&run, g, after);
            assert!(e < 0.5 * bound, "{name}: RMS {label} error after 5 s should be below {:.2e}, got {e:.3e}", 0.5 * bound);
        }
        let (mut inside, mut total) = (0usize, 0usize);
        for k in after..run.est.len() {
            let e = error_state(&run.est[k], &run.truth[k]);
            for i in 0..12 {
                total += 1;
                inside += usize::from(e[i].abs() < 3.0 * run.cov[k][(i, i)].sqrt());
            }
        }
        let frac = inside as f64 / total as f64;
        assert!(frac > 0.98, "{name}: fraction of errors inside ±3σ should be ~0.997, got {frac:.4}");
    }

    /// A filter started 5 cm off with a confident P0 fails the gate on every good
    /// measurement; without lock-out recovery it would coast away for ever. It must reject
    /// exactly GATE_LOCKOUT_REJECTIONS, then take measurements ungated until they fall inside
    /// the gate again, and converge.
    fn recovers_from_gate_lockout<F: Filter>(name: &str) {
        let cfg = config().with_gate(Some(0.999)).unwrap();
        let truth = paper_x0();
        let start = RigidState { r_m: truth.r_m + Vector3::new(0.05, 0.0, 0.0), ..truth };
        let mut f = F::new(&cfg, &start, &p0(1e-4, 1e-3, 0.05, 0.01), 0.0).unwrap();
        let mut rng = Rng::new(11);
        let mut s = truth;
        let body = spheres();
        let mut accepted = Vec::new();
        for k in 1..=300 {
            s = RigidState::from_vector(&crate::propagate::rk4_step(&body, &s.to_vector(), &Inputs::default(), 0.01));
            let m = measure(&s, k as f64 * 0.01, &meas_cov(), &mut rng);
            accepted.push(f.process(&m, &Inputs::default()).unwrap().accepted);
        }
        let first = accepted.iter().position(|&a| a).unwrap();
        assert_eq!(
            first, GATE_LOCKOUT_REJECTIONS as usize,
            "{name}: should reject exactly the lock-out count first, took {first}"
        );
        let err = (f.state().r_m - s.r_m).norm();
        assert!(err < 5.0 * SIGMA_R, "{name}: should have recovered, position error {err:.3e} m");
        let late = accepted[200..].iter().filter(|&&a| a).count();
        assert!(late >= 95, "{name}: after recovery good measurements pass the gate, {late}/100 did");
    }

    #[test]
    fn mekf_recovers_from_gate_lockout() {
        recovers_from_gate_lockout::<Mekf>("MEKF");
    }

    #[test]
    fn ukf_recovers_from_gate_lockout() {
        recovers_from_gate_lockout::<Ukf>("UKF");
    }

    #[test]
    fn mekf_converges_on_paper_scenario() {
        converges::<Mekf>("MEKF");
    }

    #[test]
    fn ukf_converges_on_paper_scenario() {
        converges::<Ukf>("UKF");
    }

    /// On the same data the two filters must agree far better than either knows the state:
    /// over 10 ms the dynamics are nearly linear at the filters' uncertainty, so the
    /// linearisation (MEKF) and the unscented transform (UKF) differ only by terms of order
    /// σ² × curvature. Tolerance: 5 % of the filter's own 1-σ in every component, after
    /// convergence; covariances within 2 %.
    #[test]
    fn mekf_and_ukf_agree_on_paper_scenario() {
        let a = run_paper::<Mekf>(5);
        let b = run_paper::<Ukf>(5);
        let mut worst: f64 = 0.0;
        let mut worst_cov: f64 = 0.0;
        for k in 300..a.est.len() {
            let d = error_state(&a.est[k], &b.est[k]);
            for i in 0..12 {
                worst = worst.max(d[i].abs() / a.cov[k][(i, i)].sqrt());
                worst_cov = worst_cov.max((a.cov[k][(i, i)] / b.cov[k][(i, i)] - 1.0).abs());
            }
        }
        assert!(worst < 0.05, "MEKF and UKF estimates should differ by < 5 % of σ, worst {worst:.3e} σ");
        assert!(worst_cov < 0.02, "MEKF and UKF variances should agree to 2 %, worst {worst_cov:.3e}");
    }

    /// One prediction from the same state and a small P: the UKF's sigma-point covariance
    /// must reproduce the MEKF's Φ P Φᵀ + Qd (exact for the linearised dynamics) to
    /// O(σ) relative: with σ ~ 1e-4 that is ~1e-4.
    #[test]
    fn val_ukf_prediction_matches_linearised_covariance_for_small_p() {
        let s = RigidState { omega_b_rad_s: Vector3::new(0.6, -0.4, 0.3), ..paper_x0() };
        let mut p = ErrorMatrix::from_fn(|i, j| ((i * 7 + j * 3) as f64).sin() * 1e-5);
        p = p * p.transpose() + ErrorMatrix::identity() * 1e-8;
        let u = Inputs::body(Vector3::new(0.112, 0.0, -0.05), Vector3::new(0.0, 0.004, 0.0));
        let mut m = Mekf::new(&config(), &s, &p, 0.0).unwrap();
        let mut k = Ukf::new(&config(), &s, &p, 0.0).unwrap();
        m.predict(0.01, &u).unwrap();
        k.predict(0.01, &u).unwrap();
        let (pm, pk) = (m.covariance(), k.covariance());
        let mut worst: f64 = 0.0;
        for i in 0..12 {
            for j in 0..12 {
                worst = worst.max((pm[(i, j)] - pk[(i, j)]).abs() / (pm[(i, i)] * pm[(j, j)]).sqrt());
            }
        }
        assert!(worst < 2e-4, "UKF vs linearised predicted covariance: worst relative difference {worst:.3e}");
        let d = error_state(&m.state(), &k.state());
        assert!(d.norm() < 1e-8, "predicted means should agree to second order, differ by {:.3e}", d.norm());
    }

    /// The driver's time sequence (module doc): substeps of max_dt, the last shorter,
    /// the time exactly the measurement's, and the same bits as calling step_to by hand.
    fn time_driver<F: Filter>() {
        let cfg = config();
        let mut rng = Rng::new(3);
        let s0 = paper_x0();
        let mut f = F::new(&cfg, &s0, &p0_default(), 0.3).unwrap();
        let mut g = f.clone();
        let t_m = 0.3 + 0.105; // a gap: 10 full substeps and one of 5 ms
        let m = measure(&s0, t_m, &meas_cov(), &mut rng);
        let u = Inputs::body(Vector3::new(0.05, 0.0, 0.0), Vector3::zeros());
        let n = f.predict_to(t_m, &u).unwrap();
        assert_eq!(n, 11, "0.105 s in substeps of 0.01 s");
        assert_eq!(f.time_s(), t_m, "predict_to must land exactly on the requested time");
        for k in 1..11 {
            g.step_to(0.3 + k as f64 * 0.01, &u).unwrap();
        }
        g.step_to(t_m, &u).unwrap();
        assert_eq!(f.state(), g.state(), "predict_to must be exactly the documented step_to sequence");
        assert_eq!(f.covariance(), g.covariance());
        // process == predict_to + update, bit for bit
        let mut h = F::new(&cfg, &s0, &p0_default(), 0.3).unwrap();
        let rep_h = h.process(&m, &u).unwrap();
        let rep_f = f.update(&m).unwrap();
        assert_eq!(rep_h, rep_f);
        assert_eq!(h.state(), f.state());
        assert_eq!(h.covariance(), f.covariance());
        // a span that is a whole number of substeps up to rounding is not split into a sliver
        let mut a = F::new(&cfg, &s0, &p0_default(), 0.3).unwrap();
        assert_eq!(a.predict_to(0.31, &u).unwrap(), 1, "0.31 - 0.3 = 0.010000000000000009 is one substep");
        assert_eq!(a.predict_to(0.31, &u).unwrap(), 0, "no time, no step");
    }

    #[test]
    fn mekf_time_driver() {
        time_driver::<Mekf>();
    }

    #[test]
    fn ukf_time_driver() {
        time_driver::<Ukf>();
    }

    /// Bad input is a typed error naming the problem, and the filter is left exactly as it was.
    fn bad_input_leaves_filter_unchanged<F: Filter>() {
        let mut rng = Rng::new(4);
        let s0 = paper_x0();
        let mut f = F::new(&config(), &s0, &p0_default(), 0.0).unwrap();
        f.process(&measure(&s0, 0.01, &meas_cov(), &mut rng), &Inputs::default()).unwrap();
        let (x, p, t) = (f.state(), f.covariance(), f.time_s());
        let good = measure(&s0, 0.02, &meas_cov(), &mut rng);
        let unchanged = |f: &F, what: &str| {
            assert_eq!(f.state(), x, "{what}: state changed");
            assert_eq!(f.covariance(), p, "{what}: covariance changed");
            assert_eq!(f.time_s(), t, "{what}: time changed");
        };
        let mut m = good;
        m.r_m.y = f64::NAN;
        assert!(matches!(
            f.process(&m, &Inputs::default()),
            Err(FilterError::Model(ModelError::NonFinite { what: "measurement r_m", index: 1, .. }))
        ));
        unchanged(&f, "NaN position");
        let mut m = good;
        m.q_obs_from_body *= 1.01;
        assert!(matches!(f.process(&m, &Inputs::default()), Err(FilterError::Model(ModelError::QuaternionNotUnit { .. }))));
        unchanged(&f, "non-unit quaternion");
        let mut m = good;
        m.cov[(4, 4)] = -1.0;
        assert!(matches!(
            f.process(&m, &Inputs::default()),
            Err(FilterError::NotPositiveDefinite { what: "measurement covariance R", .. })
        ));
        unchanged(&f, "indefinite R");
        let mut m = good;
        m.t_s = 0.005;
        let e = f.process(&m, &Inputs::default()).unwrap_err();
        assert!(matches!(e, FilterError::TimeWentBackwards { .. }) && e.to_string().contains("0.005"), "{e}");
        unchanged(&f, "time backwards");
        assert!(matches!(f.update(&good), Err(FilterError::TimeMismatch { .. })), "update away from the filter time");
        unchanged(&f, "update at the wrong time");
        let u = Inputs::body(Vector3::new(f64::INFINITY, 0.0, 0.0), Vector3::zeros());
        assert!(matches!(f.process(&good, &u), Err(FilterError::Model(ModelError::NonFinite { what: "force_body_n", .. }))));
        unchanged(&f, "infinite force");
        assert!(matches!(
            f.predict(-0.01, &Inputs::default()),
            Err(FilterError::Model(ModelError::NonPositiveDt { what: "time step", .. }))
        ));
        assert!(matches!(f.predict_to(f64::NAN, &Inputs::default()), Err(FilterError::BadTime(_))));
        assert!(matches!(f.predict_to(1e9, &Inputs::default()), Err(FilterError::GapTooLong { .. })));
        unchanged(&f, "bad prediction times");
        // a measurement whose innovation is astronomically large still gives a finite result
        // or a typed error, never NaN
        let mut m = good;
        m.r_m = Vector3::new(1e150, 0.0, 0.0);
        match f.clone().process(&m, &Inputs::default()) {
            Ok(r) => assert!(r.nis.is_finite()),
            Err(e) => assert!(!e.to_string().is_empty()),
        }
        // and the good one still works
        f.process(&good, &Inputs::default()).unwrap();
        // bad initial conditions
        let mut bad_p0 = p0_default();
        bad_p0[(0, 1)] = 1.0;
        assert!(matches!(F::new(&config(), &s0, &bad_p0, 0.0), Err(FilterError::NotSymmetric { what: "P0", .. })));
        let neg_p0 = -p0_default();
        assert!(matches!(F::new(&config(), &s0, &neg_p0, 0.0), Err(FilterError::NotPositiveDefinite { what: "P0", .. })));
        let mut bad_s = s0;
        bad_s.q_obs_from_body *= 2.0;
        assert!(matches!(
            F::new(&config(), &bad_s, &p0_default(), 0.0),
            Err(FilterError::Model(ModelError::QuaternionNotUnit { .. }))
        ));
    }

    #[test]
    fn mekf_bad_input_leaves_filter_unchanged() {
        bad_input_leaves_filter_unchanged::<Mekf>();
    }

    #[test]
    fn ukf_bad_input_leaves_filter_unchanged() {
        bad_input_leaves_filter_unchanged::<Ukf>();
    }

    /// Gating at p = 0.99: of good measurements a fraction 1 − p is rejected (the NIS of a
    /// consistent filter is χ²₆); injected outliers (a 10σ position or attitude jump) all are.
    fn gating<F: Filter>(name: &str) {
        let p_gate = 0.99;
        let cfg = config().with_gate(Some(p_gate)).unwrap();
        let mut rng = Rng::new(21);
        let steps = 20_000;
        let x0 = RigidState { v_m_s: Vector3::zeros(), ..paper_x0() };
        let truth = truth(&spheres(), &x0, DT, steps, |_| Inputs::default(), FORCE_PSD, TORQUE_PSD, &mut rng);
        let m0 = measure(&truth[0], 0.0, &meas_cov(), &mut rng);
        let mut f: F = filter_from_measurement(&cfg, &m0, &p0_default(), None).unwrap();
        let (mut good, mut good_rejected, mut bad, mut bad_rejected) = (0usize, 0usize, 0usize, 0usize);
        for (k, x) in truth.iter().enumerate().skip(1) {
            let mut m = measure(x, k as f64 * DT, &meas_cov(), &mut rng);
            let outlier = k > 500 && rng.uniform() < 0.05;
            if outlier {
                if rng.uniform() < 0.5 {
                    m.r_m += rng.normal3().normalize() * (10.0 * SIGMA_R * 3f64.sqrt());
                } else {
                    let kick = crate::attitude::quat_from_rotvec(&(rng.normal3().normalize() * (10.0 * SIGMA_TH * 3f64.sqrt())));
                    m.q_obs_from_body = quat_mul(&m.q_obs_from_body, &kick);
                }
            }
            let rep = f.process(&m, &Inputs::default()).unwrap();
            assert_eq!(rep.gate_threshold, cfg.gate_threshold());
            if k > 500 {
                if outlier {
                    bad += 1;
                    bad_rejected += usize::from(!rep.accepted);
                } else {
                    good += 1;
                    good_rejected += usize::from(!rep.accepted);
                }
            }
        }
        let rate = good_rejected as f64 / good as f64;
        let sd = ((1.0 - p_gate) * p_gate / good as f64).sqrt();
        assert!(
            (rate - (1.0 - p_gate)).abs() < 4.0 * sd,
            "{name}: good measurements rejected at {rate:.4}, expected {:.4} ± {:.4} (4σ)",
            1.0 - p_gate,
            4.0 * sd
        );
        assert_eq!(bad_rejected, bad, "{name}: every 10σ outlier must be rejected ({bad_rejected} of {bad})");
    }

    #[test]
    fn mekf_gating_rejects_outliers_and_keeps_good_measurements() {
        gating::<Mekf>("MEKF");
    }

    #[test]
    fn ukf_gating_rejects_outliers_and_keeps_good_measurements() {
        gating::<Ukf>("UKF");
    }

    /// 10⁶ steps (2.8 h at 100 Hz) with outliers (5 % Type I at 5× variance, which the
    /// gate mostly lets through, and 1 % 30σ position jumps, which it rejects) and dropouts
    /// (10 % missed frames and a 2 s gap every 1000 s): every step passes the health check
    /// (process would return an error), P stays well conditioned and the error bounded.
    fn million_steps<F: Filter>(name: &str) {
        let steps = 1_000_000usize;
        let cfg = config().with_gate(Some(0.9999)).unwrap();
        let body = spheres();
        let mut rng = Rng::new(99);
        let mut x = RigidState { v_m_s: Vector3::zeros(), ..paper_x0() }.to_vector();
        let (sf, st) = ((FORCE_PSD / DT).sqrt(), (TORQUE_PSD / DT).sqrt());
        let m0 = measure(&RigidState::from_vector(&x), 0.0, &meas_cov(), &mut rng);
        let mut f: F = filter_from_measurement(&cfg, &m0, &p0_default(), None).unwrap();
        let (mut processed, mut worst_err, mut min_eig, mut max_eig) = (0usize, 0.0_f64, f64::INFINITY, 0.0_f64);
        for k in 1..=steps {
            let u = Inputs { force_obs_n: rng.normal3() * sf, torque_body_nm: rng.normal3() * st, ..Inputs::default() };
            x = crate::propagate::rk4_step(&body, &x, &u, DT);
            let t = k as f64 * DT;
            let in_gap = (k % 100_000) < 200;
            if in_gap || rng.uniform() < 0.1 {
                continue;
            }
            let truth = RigidState::from_vector(&x);
            let u_draw = rng.uniform();
            let cov = if u_draw < 0.05 { meas_cov() * 5.0 } else { meas_cov() };
            let mut m = measure(&truth, t, &cov, &mut rng);
            m.cov = meas_cov();
            if u_draw > 0.99 {
                m.r_m += rng.normal3() * (30.0 * SIGMA_R);
            }
            if let Err(e) = f.process(&m, &Inputs::default()) {
                panic!("{name}: step {k} (t = {t} s): {e}");
            }
            processed += 1;
            if k % 10_000 == 0 {
                let e = error_state(&f.state(), &truth);
                let p = f.covariance();
                worst_err = worst_err.max((0..12).map(|i| e[i].abs() / p[(i, i)].sqrt()).fold(0.0, f64::max));
                let eig = p.symmetric_eigenvalues();
                min_eig = min_eig.min(eig.min());
                max_eig = max_eig.max(eig.max());
            }
        }
        assert!(processed > 850_000, "{name}: processed {processed}");
        assert!(min_eig > 0.0, "{name}: smallest eigenvalue of P seen {min_eig:.3e}");
        assert!(max_eig / min_eig < 1e12, "{name}: P condition number grew to {:.3e}", max_eig / min_eig);
        eprintln!(
            "{name}: {processed} updates, worst checkpoint error {worst_err:.2} σ, eig(P) in [{min_eig:.3e}, {max_eig:.3e}]"
        );
        assert!(worst_err < 6.0, "{name}: estimation error at the checkpoints reached {worst_err:.2} σ");
    }

    #[test]
    fn mekf_covariance_healthy_over_a_million_steps() {
        million_steps::<Mekf>("MEKF");
    }

    #[test]
    fn ukf_covariance_healthy_over_a_million_steps() {
        million_steps::<Ukf>("UKF");
    }
}
