//! The covariance health check and the validation of what a filter is started with.
//!
//! A covariance passes when it is finite, symmetric to [`SYMMETRY_TOL`](crate::filter::health::SYMMETRY_TOL) relative to its
//! largest element, and positive definite (its Cholesky factorisation succeeds). The
//! filters run it on P at the end of every `predict_to`/`process` (the one time path,
//! `filter` module doc), on P0 and on every measurement covariance; on failure the error
//! names the matrix and the problem (non-finite element, asymmetry, the failed pivot).

use nalgebra::{Matrix3, SMatrix};

use crate::dynamics::{ErrorMatrix, RigidState};
use crate::error::FilterError;
use crate::linalg::{check_finite, cholesky, exactly_symmetric, positive_diagonal};

/// Relative tolerance on the asymmetry of a covariance given to the filters.
pub const SYMMETRY_TOL: f64 = 1e-9;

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

/// [`check_covariance`], returning the lower Cholesky factor it computed.
pub fn health_factor<const N: usize>(what: &'static str, p: &SMatrix<f64, N, N>) -> Result<SMatrix<f64, N, N>, FilterError> {
    // Fast path (the filters' own P, exactly symmetric by construction): exact symmetry and a Cholesky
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
pub(crate) fn check_psd3(what: &'static str, m: &Matrix3<f64>) -> Result<(), FilterError> {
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

/// Validate an initial state and covariance (used by the filters' constructors).
pub(crate) fn check_initial(state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<RigidState, FilterError> {
    if !t0_s.is_finite() {
        return Err(FilterError::BadTime(t0_s));
    }
    let s = RigidState::validated(&state.to_vector())?;
    check_covariance("P0", p0)?;
    Ok(s)
}
#[cfg(test)]
mod tests {
    use nalgebra::Vector6;

    use super::*;
    use crate::filter::measurement::Matrix6;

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
}
