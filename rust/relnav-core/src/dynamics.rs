//! The 6-DOF rigid-body model of the paper's section 3, and its error-state linearisation.
//!
//! Relative to an inertially fixed observer (frame O), the target (body frame B, origin at
//! its centre of mass) obeys
//!
//! ```text
//! r'     = v                                            (6)
//! v'     = (R(q) f_B + f_O) / m                         (7)  f: force, held over a step
//! q'     = ½ q ⊗ [0, ω]                                 (8)  ω in body axes
//! ω'     = J⁻¹ (τ_B + R(q)ᵀ τ_O − ω × J ω)              (9)  J: full inertia tensor
//! ```
//!
//! The paper's printed (8) and (11) read as a left-multiplied rate; relnav's kinematics are
//! the right-multiplied body rate above, which is what MuJoCo integrates (tested in
//! `tests/test_truth_*.py`). Inputs come in two frames because thrusters push in body axes and
//! air drafts in observer axes.
//!
//! The error state is `δx = [δr, δv, δθ, δω]` (12) with `q_true = q ⊗ exp(δθ)` (δθ in body
//! axes). Its Jacobian (the paper's appendix A.3, here with the full tensor and both input
//! frames) is
//!
//! ```text
//! δr' = δv
//! δv' = −R(q) [f_B×] δθ / m
//! δθ' = −[ω×] δθ + δω
//! δω' = J⁻¹ [(R(q)ᵀ τ_O)×] δθ + J⁻¹ ([(J ω)×] − [ω×] J) δω
//! ```

use nalgebra::{Matrix3, Quaternion, SMatrix, SVector, Vector3};

use crate::attitude::{quat_mul, rotation_matrix, skew, Quat};
use crate::error::ModelError;

/// Number of elements in the full state `[r, v, q, ω]`.
pub const STATE_DIM: usize = 13;
/// Number of elements in the error state `[δr, δv, δθ, δω]`.
pub const ERROR_DIM: usize = 12;

/// The full state as a flat array, in the order of the brief.
pub type StateVector = SVector<f64, STATE_DIM>;
/// A 12×12 error-state matrix (Jacobian, covariance).
pub type ErrorMatrix = SMatrix<f64, ERROR_DIM, ERROR_DIM>;
/// A 12-element error-state vector `[δr, δv, δθ, δω]`.
pub type ErrorVector = SVector<f64, ERROR_DIM>;

/// Index ranges of the 13-element state vector `x = [r(3), v(3), q(4: w, x, y, z), ω(3)]`.
pub mod idx {
    use std::ops::Range;
    /// Position of the target relative to the observer, observer axes (m).
    pub const R: Range<usize> = 0..3;
    /// Velocity relative to the observer, observer axes (m/s).
    pub const V: Range<usize> = 3..6;
    /// Attitude quaternion `q_obs_from_body`, scalar first.
    pub const Q: Range<usize> = 6..10;
    /// Body rate relative to the observer, body axes (rad/s).
    pub const W: Range<usize> = 10..13;
}

/// Index ranges of the 12-element error state `[δr, δv, δθ, δω]`.
pub mod eidx {
    use std::ops::Range;
    /// Position error (m).
    pub const R: Range<usize> = 0..3;
    /// Velocity error (m/s).
    pub const V: Range<usize> = 3..6;
    /// Attitude error rotation vector, body axes (rad).
    pub const THETA: Range<usize> = 6..9;
    /// Body-rate error (rad/s).
    pub const W: Range<usize> = 9..12;
}

/// The state of the target relative to the observer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidState {
    /// Position of the target's centre of mass, observer axes (m).
    pub r_m: Vector3<f64>,
    /// Velocity, observer axes (m/s).
    pub v_m_s: Vector3<f64>,
    /// Attitude, rotates body vectors into the observer frame (unit).
    pub q_obs_from_body: Quat,
    /// Body rate relative to the observer, body axes (rad/s).
    pub omega_b_rad_s: Vector3<f64>,
}

impl RigidState {
    /// Build from the flat 13-vector (no normalisation; see [`RigidState::validated`]).
    pub fn from_vector(x: &StateVector) -> Self {
        Self {
            r_m: x.fixed_rows::<3>(0).into(),
            v_m_s: x.fixed_rows::<3>(3).into(),
            q_obs_from_body: Quaternion::new(x[6], x[7], x[8], x[9]),
            omega_b_rad_s: x.fixed_rows::<3>(10).into(),
        }
    }

    /// The flat 13-vector `[r, v, q(w, x, y, z), ω]`.
    pub fn to_vector(&self) -> StateVector {
        let q = &self.q_obs_from_body;
        let mut x = StateVector::zeros();
        x.fixed_rows_mut::<3>(0).copy_from(&self.r_m);
        x.fixed_rows_mut::<3>(3).copy_from(&self.v_m_s);
        x[6] = q.w;
        x[7] = q.i;
        x[8] = q.j;
        x[9] = q.k;
        x.fixed_rows_mut::<3>(10).copy_from(&self.omega_b_rad_s);
        x
    }

    /// Check that every element is finite and the quaternion has unit norm (to 1e-6);
    /// returns the state with the quaternion renormalised exactly.
    pub fn validated(x: &StateVector) -> Result<Self, ModelError> {
        if let Some(i) = x.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite { what: "state", index: i, value: x[i] });
        }
        let s = Self::from_vector(x);
        let n = s.q_obs_from_body.norm();
        if (n - 1.0).abs() > 1e-6 {
            return Err(ModelError::QuaternionNotUnit { what: "attitude quaternion", norm: n });
        }
        Ok(Self { q_obs_from_body: s.q_obs_from_body / n, ..s })
    }
}

/// Forces and torques acting on the target, held constant over one step.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Inputs {
    /// Force in body axes (thrusters) (N).
    pub force_body_n: Vector3<f64>,
    /// Torque about the centre of mass in body axes (thrusters) (N·m).
    pub torque_body_nm: Vector3<f64>,
    /// Force in observer axes (air drafts) (N).
    pub force_obs_n: Vector3<f64>,
    /// Torque in observer axes (air drafts) (N·m).
    pub torque_obs_nm: Vector3<f64>,
}

impl Inputs {
    /// Body-frame force and torque only (the common case).
    pub fn body(force_body_n: Vector3<f64>, torque_body_nm: Vector3<f64>) -> Self {
        Self { force_body_n, torque_body_nm, ..Self::default() }
    }

    /// Reject non-finite inputs, naming the offending component.
    pub fn check_finite(&self) -> Result<(), ModelError> {
        let parts: [(&'static str, &Vector3<f64>); 4] = [
            ("force_body_n", &self.force_body_n),
            ("torque_body_nm", &self.torque_body_nm),
            ("force_obs_n", &self.force_obs_n),
            ("torque_obs_nm", &self.torque_obs_nm),
        ];
        for (what, v) in parts {
            if let Some(i) = v.iter().position(|c| !c.is_finite()) {
                return Err(ModelError::NonFinite { what, index: i, value: v[i] });
            }
        }
        Ok(())
    }
}

/// Mass properties of the target, validated once at construction.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidBody {
    mass_kg: f64,
    inertia_kg_m2: Matrix3<f64>,
    inertia_inv: Matrix3<f64>,
}

impl RigidBody {
    /// A rigid body of mass `mass_kg` and inertia tensor `inertia_kg_m2` about the centre of
    /// mass in body axes (the matrix of eq. 10: off-diagonals are minus the products of
    /// inertia).
    ///
    /// Errors: non-positive or non-finite mass; a non-finite, non-symmetric (relative 1e-9),
    /// not positive-definite tensor, or principal moments violating the triangle inequality
    /// `I1 + I2 ≥ I3` (relative 1e-9), which no physical body can have.
    pub fn new(mass_kg: f64, inertia_kg_m2: Matrix3<f64>) -> Result<Self, ModelError> {
        if !mass_kg.is_finite() || mass_kg <= 0.0 {
            return Err(ModelError::NonPositiveMass(mass_kg));
        }
        if let Some(i) = inertia_kg_m2.iter().position(|v| !v.is_finite()) {
            return Err(ModelError::NonFinite { what: "inertia_kg_m2", index: i, value: inertia_kg_m2[i] });
        }
        let scale = inertia_kg_m2.abs().max();
        let asym = (inertia_kg_m2 - inertia_kg_m2.transpose()).abs().max();
        if asym > 1e-9 * scale {
            return Err(ModelError::InertiaNotSymmetric { asymmetry: asym });
        }
        let sym = 0.5 * (inertia_kg_m2 + inertia_kg_m2.transpose());
        let mut eig = sym.symmetric_eigenvalues();
        eig.as_mut_slice().sort_by(f64::total_cmp);
        if eig[0] <= 0.0 {
            return Err(ModelError::InertiaNotPositiveDefinite { eigenvalues: [eig[0], eig[1], eig[2]] });
        }
        if eig[0] + eig[1] < eig[2] * (1.0 - 1e-9) {
            return Err(ModelError::InertiaTriangleInequality { principal: [eig[0], eig[1], eig[2]] });
        }
        let inertia_inv =
            sym.try_inverse().ok_or(ModelError::InertiaNotPositiveDefinite { eigenvalues: [eig[0], eig[1], eig[2]] })?;
        Ok(Self { mass_kg, inertia_kg_m2: sym, inertia_inv })
    }

    /// Mass (kg).
    pub fn mass_kg(&self) -> f64 {
        self.mass_kg
    }

    /// Inertia tensor about the centre of mass, body axes (kg·m²).
    pub fn inertia_kg_m2(&self) -> &Matrix3<f64> {
        &self.inertia_kg_m2
    }

    /// Inverse inertia tensor (1/(kg·m²)).
    pub fn inertia_inv(&self) -> &Matrix3<f64> {
        &self.inertia_inv
    }

    /// Time derivative of the flat state, eqs. (6)–(9). The quaternion part is not
    /// normalised: that is the integrator's job.
    pub fn derivative(&self, x: &StateVector, u: &Inputs) -> StateVector {
        let q = Quaternion::new(x[6], x[7], x[8], x[9]);
        let v: Vector3<f64> = x.fixed_rows::<3>(3).into();
        let w: Vector3<f64> = x.fixed_rows::<3>(10).into();
        let rot = rotation_matrix(&q);
        let acc = (rot * u.force_body_n + u.force_obs_n) / self.mass_kg;
        let torque_b = u.torque_body_nm + rot.transpose() * u.torque_obs_nm;
        let wdot = self.inertia_inv * (torque_b - w.cross(&(self.inertia_kg_m2 * w)));
        let qdot = quat_mul(&q, &Quaternion::from_imag(w)) * 0.5;
        let mut dx = StateVector::zeros();
        dx.fixed_rows_mut::<3>(0).copy_from(&v);
        dx.fixed_rows_mut::<3>(3).copy_from(&acc);
        dx[6] = qdot.w;
        dx[7] = qdot.i;
        dx[8] = qdot.j;
        dx[9] = qdot.k;
        dx.fixed_rows_mut::<3>(10).copy_from(&wdot);
        dx
    }

    /// Continuous-time error-state Jacobian `F = ∂δx'/∂δx` at `state` (see the module doc).
    pub fn error_jacobian(&self, state: &RigidState, u: &Inputs) -> ErrorMatrix {
        let rot = rotation_matrix(&state.q_obs_from_body);
        let w = &state.omega_b_rad_s;
        let mut f = ErrorMatrix::zeros();
        f.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
        f.fixed_view_mut::<3, 3>(3, 6).copy_from(&(-rot * skew(&u.force_body_n) / self.mass_kg));
        f.fixed_view_mut::<3, 3>(6, 6).copy_from(&(-skew(w)));
        f.fixed_view_mut::<3, 3>(6, 9).copy_from(&Matrix3::identity());
        let tau_obs_in_body = rot.transpose() * u.torque_obs_nm;
        f.fixed_view_mut::<3, 3>(9, 6).copy_from(&(self.inertia_inv * skew(&tau_obs_in_body)));
        let dwdw = self.inertia_inv * (skew(&(self.inertia_kg_m2 * w)) - skew(w) * self.inertia_kg_m2);
        f.fixed_view_mut::<3, 3>(9, 9).copy_from(&dwdw);
        f
    }

    /// Angular momentum in observer axes, `R(q) J ω` (kg·m²/s); conserved without torque.
    pub fn angular_momentum_obs(&self, state: &RigidState) -> Vector3<f64> {
        rotation_matrix(&state.q_obs_from_body) * (self.inertia_kg_m2 * state.omega_b_rad_s)
    }

    /// Rotational kinetic energy `½ ωᵀ J ω` (J).
    pub fn rotational_energy_j(&self, state: &RigidState) -> f64 {
        0.5 * state.omega_b_rad_s.dot(&(self.inertia_kg_m2 * state.omega_b_rad_s))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::quat_from_rotvec;
    use crate::testkit::spheres;

    fn sample_state() -> RigidState {
        crate::testkit::sample_state(Vector3::new(0.4, -0.3, 0.25))
    }

    /// Error-state map: x ⊞ δx, with q ⊗ exp(δθ).
    fn boxplus(s: &RigidState, dx: &SVector<f64, 12>) -> StateVector {
        RigidState {
            r_m: s.r_m + dx.fixed_rows::<3>(0),
            v_m_s: s.v_m_s + dx.fixed_rows::<3>(3),
            q_obs_from_body: quat_mul(&s.q_obs_from_body, &quat_from_rotvec(&dx.fixed_rows::<3>(6).into())),
            omega_b_rad_s: s.omega_b_rad_s + dx.fixed_rows::<3>(9),
        }
        .to_vector()
    }

    /// The error-state derivative of a perturbed state, expressed back in error coordinates:
    /// δθ' = ω_true − R(δq)ᵀ ω (from q_true' = q' ⊗ δq + q ⊗ δq').
    fn error_rate(body: &RigidBody, s: &RigidState, dx: &SVector<f64, 12>, u: &Inputs) -> SVector<f64, 12> {
        let xt = boxplus(s, dx);
        let dtrue = body.derivative(&xt, u);
        let dnom = body.derivative(&s.to_vector(), u);
        let dq = quat_from_rotvec(&dx.fixed_rows::<3>(6).into());
        let wt: Vector3<f64> = xt.fixed_rows::<3>(10).into();
        let mut out = SVector::<f64, 12>::zeros();
        out.fixed_rows_mut::<3>(0).copy_from(&(dtrue.fixed_rows::<3>(0) - dnom.fixed_rows::<3>(0)));
        out.fixed_rows_mut::<3>(3).copy_from(&(dtrue.fixed_rows::<3>(3) - dnom.fixed_rows::<3>(3)));
        // δq' = ½ δq ⊗ ω_true − ½ ω ⊗ δq; to first order in δθ, δθ' = 2 Im(δq') .
        let half_wt = Quaternion::from_imag(wt * 0.5);
        let half_w = Quaternion::from_imag(s.omega_b_rad_s * 0.5);
        let dqdot = quat_mul(&dq, &half_wt) - quat_mul(&half_w, &dq);
        out.fixed_rows_mut::<3>(6).copy_from(&(dqdot.imag() * 2.0));
        out.fixed_rows_mut::<3>(9).copy_from(&(dtrue.fixed_rows::<3>(10) - dnom.fixed_rows::<3>(10)));
        out
    }

    #[test]
    fn jacobian_matches_central_differences() {
        let body = spheres();
        let s = sample_state();
        let u = Inputs {
            force_body_n: Vector3::new(0.112, -0.05, 0.02),
            torque_body_nm: Vector3::new(0.01, 0.0, -0.004),
            force_obs_n: Vector3::new(1e-4, 2e-4, -1e-4),
            torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3),
        };
        let f = body.error_jacobian(&s, &u);
        let h = 1e-6;
        let mut worst: f64 = 0.0;
        for j in 0..12 {
            let mut e = SVector::<f64, 12>::zeros();
            e[j] = h;
            let col = (error_rate(&body, &s, &e, &u) - error_rate(&body, &s, &(-e), &u)) / (2.0 * h);
            let diff = (col - f.column(j)).abs().max();
            worst = worst.max(diff);
            assert!(diff < 1e-8, "column {j}: analytic {:?} vs numeric {:?}", f.column(j), col);
        }
        assert!(worst < 1e-8, "worst Jacobian column mismatch {worst:.3e}");
    }

    #[test]
    fn rejects_bad_mass_properties() {
        let j = Matrix3::from_diagonal(&Vector3::new(0.023, 0.024, 0.021));
        assert!(matches!(RigidBody::new(0.0, j), Err(ModelError::NonPositiveMass(m)) if m == 0.0));
        assert!(matches!(RigidBody::new(f64::NAN, j), Err(ModelError::NonPositiveMass(_))));
        let mut asym = j;
        asym[(0, 1)] = 0.001;
        assert!(matches!(RigidBody::new(1.0, asym), Err(ModelError::InertiaNotSymmetric { .. })));
        let neg = Matrix3::from_diagonal(&Vector3::new(0.023, -0.024, 0.021));
        assert!(matches!(RigidBody::new(1.0, neg), Err(ModelError::InertiaNotPositiveDefinite { .. })));
        let tri = Matrix3::from_diagonal(&Vector3::new(0.01, 0.01, 0.03));
        let err = RigidBody::new(1.0, tri).unwrap_err();
        assert!(matches!(err, ModelError::InertiaTriangleInequality { .. }));
        assert!(err.to_string().contains("0.03"), "message names the values: {err}");
        let mut nan = j;
        nan[(2, 2)] = f64::INFINITY;
        assert!(matches!(RigidBody::new(1.0, nan), Err(ModelError::NonFinite { what: "inertia_kg_m2", index: 8, .. })));
        // A thin disc sits exactly on the triangle boundary and is allowed.
        assert!(RigidBody::new(1.0, Matrix3::from_diagonal(&Vector3::new(0.5, 0.5, 1.0))).is_ok());
    }

    #[test]
    fn state_vector_round_trip_and_validation() {
        let s = sample_state();
        assert_eq!(RigidState::from_vector(&s.to_vector()), s);
        let mut x = s.to_vector();
        x[7] *= 2.0;
        assert!(matches!(RigidState::validated(&x), Err(ModelError::QuaternionNotUnit { .. })));
        x[7] = f64::NAN;
        assert!(matches!(RigidState::validated(&x), Err(ModelError::NonFinite { index: 7, .. })));
    }
}
