//! Typed errors of the core: each variant's message names the offending value.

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
        /// Which argument.
        what: &'static str,
        /// Flat index of the element.
        index: usize,
        /// The value found.
        value: f64,
    },
    /// The attitude quaternion must have unit norm.
    #[error("attitude quaternion must have unit norm (to 1e-6), got norm {norm}")]
    QuaternionNotUnit {
        /// Norm found.
        norm: f64,
    },
    /// The time step must be positive and finite.
    #[error("dt_s must be positive and finite, got {0}")]
    NonPositiveDt(f64),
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
