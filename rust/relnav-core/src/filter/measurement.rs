//! The pose measurement (the paper's eq. 13): its type, its validation, the measurement
//! model's row selection `H`, the frame of its attitude covariance, and the initial
//! estimate taken from a first measurement.
//!
//! A measurement is a position `r` (observer axes, m) and an attitude `q_obs_from_body`
//! with a 6×6 noise covariance `R` on `[r (m), δθ (rad)]`. Measured this way the pose is
//! linear in the error state: `H = [I 0 0 0; 0 0 I 0]`, the rows
//! [`POSE_ROWS`](crate::filter::measurement::POSE_ROWS) of `[δr, δv, δθ, δω]`.
//!
//! # The frame of the attitude block ([`CovFrame`](crate::filter::measurement::CovFrame))
//!
//! The attitude error of a measurement can be written on either side of it:
//!
//! ```text
//! Body     : q_true = q_meas ⊗ exp(δθ_b)      δθ_b in target-body axes (the filters' own)
//! Observer : q_true = exp(δθ_o) ⊗ q_meas      δθ_o in observer (camera) axes
//! ```
//!
//! A camera knows its error in its own axes (line of sight, image plane), so a covariance
//! that does not depend on the noise draw is naturally `Observer`; expressing it in body
//! axes needs the target's attitude, which the camera only has as its own noisy estimate.
//! With `Observer` the filter does the rotation with its *predicted* attitude `q̂⁻`:
//! since `exp(a) ⊗ q = q ⊗ exp(R(q)ᵀ a)` (`R(q)` the rotation matrix of `q`, body →
//! observer), `q_meas = exp(−δθ_o) ⊗ q_true = q_true ⊗ exp(−R(q_true)ᵀ δθ_o)`, and the
//! filter's residual is, to first order in the errors,
//!
//! ```text
//! log(q̂⁻* ⊗ q_meas) ≈ δθ − R(q̂⁻)ᵀ δθ_o            (δθ the filter's body-frame error)
//! ```
//!
//! (`R(q_true)` and `R(q̂⁻)` differ by a first-order rotation, whose effect on the noise
//! term is second order.) The position part is the same in both frames. So the covariance
//! of the residual's noise is `R_b = T R_o Tᵀ` with `T = blockdiag(I₃, R(q̂⁻)ᵀ)`: the
//! attitude block becomes `Rᵀ R_θθ R`, the cross block `R_rθ R`
//! ([`Measurement::body_covariance`](crate::filter::measurement::Measurement::body_covariance)). Both filters use the one shared update
//! (`filter::update`), so the rotation is done in one place. The PCRB does the same with
//! the *true* attitude (the bound knows it). The initial estimate from a measurement is
//! unaffected (it takes `r` and `q` as measured).

use nalgebra::{SMatrix, SVector, Vector3};

use crate::attitude::{rotation_matrix, Quat};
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

/// The axes of a measurement's attitude error, and so of the attitude block of its
/// covariance (module doc).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum CovFrame {
    /// `q_true = q_meas ⊗ exp(δθ_b)`: target-body axes, the filters' own (the default).
    #[default]
    Body,
    /// `q_true = exp(δθ_o) ⊗ q_meas`: observer (camera) axes; the filter rotates `R` into
    /// body axes with its predicted attitude.
    Observer,
}

impl CovFrame {
    /// `"body"` or `"observer"`.
    pub fn name(self) -> &'static str {
        match self {
            Self::Body => "body",
            Self::Observer => "observer",
        }
    }
}

impl std::str::FromStr for CovFrame {
    type Err = FilterError;
    fn from_str(s: &str) -> Result<Self, FilterError> {
        match s {
            "body" => Ok(Self::Body),
            "observer" => Ok(Self::Observer),
            other => Err(FilterError::UnknownOption {
                what: "attitude_cov_frame",
                got: other.to_string(),
                expected: "\"body\" or \"observer\"",
            }),
        }
    }
}

/// A timestamped pose measurement of the target in the observer frame (the paper's eq. 13).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Measurement {
    /// Image time (s), on the same clock as the filter.
    pub t_s: f64,
    /// Measured position of the target, observer axes (m).
    pub r_m: Vector3<f64>,
    /// Measured attitude `q_obs_from_body` (unit to 1e-6; either sign).
    pub q_obs_from_body: Quat,
    /// Noise covariance on `[r (m), δθ (rad)]`, the attitude error in the axes
    /// `attitude_cov_frame` names (module doc).
    pub cov: Matrix6,
    /// The axes of the attitude block of `cov`.
    pub attitude_cov_frame: CovFrame,
}

impl Measurement {
    /// A validated measurement (see [`Measurement::validate`]), quaternion renormalised,
    /// covariance in body axes ([`CovFrame::Body`]).
    pub fn new(t_s: f64, r_m: Vector3<f64>, q_obs_from_body: Quat, cov: Matrix6) -> Result<Self, FilterError> {
        Self::in_frame(t_s, r_m, q_obs_from_body, cov, CovFrame::Body)
    }

    /// [`Measurement::new`] with the attitude block of `cov` in the axes `frame` names.
    pub fn in_frame(
        t_s: f64,
        r_m: Vector3<f64>,
        q_obs_from_body: Quat,
        cov: Matrix6,
        frame: CovFrame,
    ) -> Result<Self, FilterError> {
        let m = Self { t_s, r_m, q_obs_from_body, cov, attitude_cov_frame: frame };
        m.validate()?;
        Ok(Self { q_obs_from_body: q_obs_from_body / q_obs_from_body.norm(), ..m })
    }

    /// The covariance with its attitude block in body axes, for a filter whose attitude is
    /// `q_obs_from_body` (module doc): `cov` itself for [`CovFrame::Body`] (not copied
    /// through any arithmetic: bit for bit), `T cov Tᵀ` with `T = blockdiag(I, R(q)ᵀ)` for
    /// [`CovFrame::Observer`], exactly symmetric.
    #[inline(always)]
    pub fn body_covariance(&self, q_obs_from_body: &Quat) -> Matrix6 {
        match self.attitude_cov_frame {
            CovFrame::Body => self.cov,
            CovFrame::Observer => observer_to_body(&self.cov, q_obs_from_body),
        }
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

/// `T R_o Tᵀ` with `T = blockdiag(I₃, R(q)ᵀ)` (module doc), evaluated blockwise: the
/// position block as it is, the cross block `R_rθ R`, the attitude block `Rᵀ R_θθ R`
/// (symmetrised, so the result is exactly symmetric).
pub fn observer_to_body(r_o: &Matrix6, q_obs_from_body: &Quat) -> Matrix6 {
    let rot = rotation_matrix(&(q_obs_from_body / q_obs_from_body.norm()));
    let cross = r_o.fixed_view::<3, 3>(0, 3) * rot;
    let att = rot.transpose() * r_o.fixed_view::<3, 3>(3, 3) * rot;
    let att = (att + att.transpose()) * 0.5;
    let mut out = *r_o;
    out.fixed_view_mut::<3, 3>(0, 3).copy_from(&cross);
    out.fixed_view_mut::<3, 3>(3, 0).copy_from(&cross.transpose());
    out.fixed_view_mut::<3, 3>(3, 3).copy_from(&att);
    out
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
