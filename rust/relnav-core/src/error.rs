//! Typed errors of the core, one type per domain, each variant's message naming the
//! offending value:
//!
//! * [`ModelError`]: invalid input to the model itself (mass properties, a non-finite
//!   number, a non-unit quaternion, a bad time step, arrays of the wrong length). Every
//!   layer uses these for those checks, so each exists once.
//! * [`FilterError`]: what a filter (or the bound) refuses beyond that: covariances that are
//!   not symmetric positive (semi-)definite, time going backwards, bad configuration. A
//!   [`ModelError`] found on the way is carried as [`FilterError::Model`], its message
//!   unchanged.

use thiserror::Error;

/// Invalid model or propagation input.
#[derive(Debug, Clone, Copy, PartialEq, Error)]
pub enum ModelError {
    /// Mass must be a positive finite number.
    #[error("mass_kg must be positive and finite, got {0}")]
    NonPositiveMass(f64),
    /// The inertia tensor must be symmetric.
    #[error("inertia_kg_m2 is not symmetric: largest |J - Jᵀ| element is {asymmetry:.3e} kg·m²")]
    InertiaNotSymmetric {
        /// Largest absolute asymmetry (kg·m²).
        asymmetry: f64,
    },
    /// The inertia tensor must be positive definite.
    #[error("inertia_kg_m2 is not positive definite: eigenvalues {eigenvalues:?} kg·m²")]
    InertiaNotPositiveDefinite {
        /// Eigenvalues in ascending order (kg·m²).
        eigenvalues: [f64; 3],
    },
    /// Principal moments of a physical body satisfy I1 + I2 ≥ I3.
    #[error("inertia_kg_m2 violates the triangle inequality: principal moments {principal:?} kg·m² (need I1 + I2 ≥ I3)")]
    InertiaTriangleInequality {
        /// Principal moments in ascending order (kg·m²).
        principal: [f64; 3],
    },
    /// A number that must be finite was NaN or infinite.
    #[error("{what}[{index}] must be finite, got {value}")]
    NonFinite {
        /// Which quantity (e.g. `"state"`, `"measurement r_m"`, `"P after predict"`).
        what: &'static str,
        /// Flat (column-major) index of the element.
        index: usize,
        /// The value found.
        value: f64,
    },
    /// A quaternion must have unit norm (to 1e-6).
    #[error("{what} must have unit norm (to 1e-6), got norm {norm}")]
    QuaternionNotUnit {
        /// Which quaternion (`"attitude quaternion"`, `"measurement quaternion"`).
        what: &'static str,
        /// Norm found.
        norm: f64,
    },
    /// A time step must be positive and finite.
    #[error("{what} must be positive and finite, got dt = {dt_s} s")]
    NonPositiveDt {
        /// Which step (`"dt_s"` for the propagator, `"time step"` for a filter).
        what: &'static str,
        /// The step found (s).
        dt_s: f64,
    },
    /// An input sequence has the wrong length.
    #[error("{what} has {got} rows, expected {expected} (one per step)")]
    InputLength {
        /// Which argument.
        what: &'static str,
        /// Rows found.
        got: usize,
        /// Rows expected.
        expected: usize,
    },
}

/// Why a filter call failed. A failed call leaves the filter unchanged.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum FilterError {
    /// Invalid model input (mass properties, non-finite numbers, a non-unit quaternion, a
    /// bad time step).
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A covariance that must be symmetric is not.
    #[error("{what} is not symmetric: largest |A - Aᵀ| element is {asymmetry:.3e}, largest element {scale:.3e}")]
    NotSymmetric {
        /// Which matrix.
        what: &'static str,
        /// Largest absolute asymmetry.
        asymmetry: f64,
        /// Largest absolute element.
        scale: f64,
    },
    /// A covariance that must be positive definite is not (its Cholesky factorisation failed).
    #[error("{what} is not positive definite: Cholesky factorisation failed (smallest diagonal element {min_diagonal:.3e})")]
    NotPositiveDefinite {
        /// Which matrix.
        what: &'static str,
        /// Smallest diagonal element, a hint at the offending direction.
        min_diagonal: f64,
    },
    /// A noise intensity must be symmetric positive semi-definite.
    #[error("{what} must be symmetric positive semi-definite, smallest eigenvalue {min_eigenvalue:.3e}")]
    NotPositiveSemidefinite {
        /// Which matrix.
        what: &'static str,
        /// Smallest eigenvalue.
        min_eigenvalue: f64,
    },
    /// Time must not go backwards.
    #[error("time went backwards: the filter is at t = {filter_s} s, asked for t = {requested_s} s")]
    TimeWentBackwards {
        /// Filter time (s).
        filter_s: f64,
        /// Requested time (s).
        requested_s: f64,
    },
    /// An update must happen at the filter's time.
    #[error(
        "measurement time t = {measurement_s} s is not the filter time t = {filter_s} s: predict to it first (Filter::process does)"
    )]
    TimeMismatch {
        /// Measurement time (s).
        measurement_s: f64,
        /// Filter time (s).
        filter_s: f64,
    },
    /// A time stamp must be finite.
    #[error("time stamp must be finite, got t = {0} s")]
    BadTime(f64),
    /// The gate probability must lie strictly between 0 and 1.
    #[error("gate_probability must be in (0, 1), got {0}")]
    BadGateProbability(f64),
    /// The longest substep must be positive and finite.
    #[error("max_dt_s must be positive and finite, got {0}")]
    BadMaxDt(f64),
    /// A prediction across an enormous gap.
    #[error("predicting over {span_s} s would take {substeps} substeps of max_dt_s = {max_dt_s} s (limit {limit})")]
    GapTooLong {
        /// Requested span (s).
        span_s: f64,
        /// Substeps it would take.
        substeps: f64,
        /// Configured substep (s).
        max_dt_s: f64,
        /// The most substeps one call may take.
        limit: usize,
    },
    /// Unknown filter name.
    #[error("unknown filter kind {0:?}: expected \"mekf\", \"ukf\" or \"rmekf\"")]
    UnknownKind(String),

    /// A numeric setting outside its range.
    #[error("{what} must be {allowed}, got {value}")]
    BadSetting {
        /// The setting.
        what: &'static str,
        /// Its range.
        allowed: &'static str,
        /// What was given.
        value: f64,
    },

    /// A named option given a value it does not have.
    #[error("unknown {what} {got:?}: expected {expected}")]
    UnknownOption {
        /// The option.
        what: &'static str,
        /// What was given.
        got: String,
        /// The values it takes.
        expected: &'static str,
    },
}
