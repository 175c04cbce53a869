//! The pose measurement (the paper's eq. 13): its type, its validation, the measurement
//! model's row selection `H`, and the initial estimate taken from a first measurement.
//!
//! A measurement is a position `r` (observer axes, m) and an attitude `q_obs_from_body`
//! with a 6×6 noise covariance on `[r (m), δθ (rad)]`, `q_meas = q_true ⊗ exp(n_θ)`.
//! Measured this way the pose is linear in the error state: `H = [I 0 0 0; 0 0 I 0]`, the
//! rows [`POSE_ROWS`](crate::filter::measurement::POSE_ROWS) of `[δr, δv, δθ, δω]`.

use nalgebra::{SMatrix, SVector, Vector3};

use crate::attitude::Quat;
use crate::dynamics::{eidx, RigidState};
use crate::error::{FilterError, ModelError};
use crate::filter::health::check_covariance;
use crate::linalg::check_finite;

/// Dimension of a pose measurement `[r (3), δθ (3)]`.
pub const MEAS_DIM: usize = 6;

/// A 6×6 matrix on the measurement space `[r (m), δθ (rad)]`.
pub type Matrix6 = SMatrix<f64, MEAS_DIM, MEAS_DIM>;

/// A 6-vector on the measurement space `[r (m), δθ (rad)]`.
pub type Vector6 = SVector<f64, MEAS_DIM>;

/// Error-state rows a pose measurement sees, `H = [I 0 0 0; 0 0 I 0]`: `δr`, then `δθ`.
pub const POSE_ROWS: [usize; MEAS_DIM] = {
    let (r, t) = (eidx::R.start, eidx::THETA.start);
    [r, r + 1, r + 2, t, t + 1, t + 2]
};

/// Tolerance on the norm of a measured quaternion.
pub const QUAT_NORM_TOL: f64 = 1e-6;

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
        check_pose(&self.r_m, &self.q_obs_from_body)?;
        check_covariance("measurement covariance R", &self.cov)
    }
}

/// A measured pose `r_m`, `q_obs_from_body`: finite, and the quaternion of unit norm to
/// [`QUAT_NORM_TOL`]. Returns that norm.
fn check_pose(r_m: &Vector3<f64>, q_obs_from_body: &Quat) -> Result<f64, FilterError> {
    check_finite("measurement r_m", r_m)?;
    check_finite("measurement q", &q_obs_from_body.coords)?;
    let norm = q_obs_from_body.norm();
    if (norm - 1.0).abs() > QUAT_NORM_TOL {
        return Err(ModelError::QuaternionNotUnit { what: "measurement quaternion", norm }.into());
    }
    Ok(norm)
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
    let norm = check_pose(r_m, q_obs_from_body)?;
    let omega = omega0_b_rad_s.unwrap_or_else(Vector3::zeros);
    check_finite("omega0_b_rad_s", &omega)?;
    Ok(RigidState { r_m: *r_m, v_m_s: Vector3::zeros(), q_obs_from_body: q_obs_from_body / norm, omega_b_rad_s: omega })
}
#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::quat_from_rotvec;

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
}
