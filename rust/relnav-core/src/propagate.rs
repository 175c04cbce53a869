//! Fixed-step RK4 propagation of the rigid-body model.
//!
//! Classic four-stage Runge–Kutta on the flat 13-state with the inputs held over the step,
//! then the quaternion renormalised. The stages integrate `q' = ½ q ⊗ [0, ω]` in the
//! embedding space, so the result is fourth order in `dt` and the unit norm is restored
//! exactly at each step (the drift it removes is O(dt⁵)).

use crate::dynamics::{Inputs, RigidBody, RigidState, StateVector};
use crate::error::ModelError;

/// One RK4 step of length `dt_s` from `x` with inputs `u` held constant.
///
/// Allocation-free; does not validate (see [`propagate`] for the checked entry point).
#[inline]
pub fn rk4_step(body: &RigidBody, x: &StateVector, u: &Inputs, dt_s: f64) -> StateVector {
    let k1 = body.derivative(x, u);
    let k2 = body.derivative(&(x + k1 * (0.5 * dt_s)), u);
    let k3 = body.derivative(&(x + k2 * (0.5 * dt_s)), u);
    let k4 = body.derivative(&(x + k3 * dt_s), u);
    let mut next = x + (k1 + (k2 + k3) * 2.0 + k4) * (dt_s / 6.0);
    let n = (next[6] * next[6] + next[7] * next[7] + next[8] * next[8] + next[9] * next[9]).sqrt();
    for i in 6..10 {
        next[i] /= n;
    }
    next
}

/// One explicit (forward) Euler step of length `dt_s` of the full nonlinear model, the
/// quaternion renormalised: `x + f(x, u) dt`, i.e. `r += v dt`, `v += a dt`,
/// `q ← normalise(q + ½ q ⊗ [0, ω] dt)`, `ω += ω̇ dt`. First order in `dt`; the MEKF's
/// `MeanPropagation::FirstOrder` (the paper's eq. 30 read literally, docs/filters.md).
#[inline]
pub fn euler_step(body: &RigidBody, x: &StateVector, u: &Inputs, dt_s: f64) -> StateVector {
    let mut next = x + body.derivative(x, u) * dt_s;
    let n = (next[6] * next[6] + next[7] * next[7] + next[8] * next[8] + next[9] * next[9]).sqrt();
    for i in 6..10 {
        next[i] /= n;
    }
    next
}

/// One RK4 step on the typed state.
#[inline]
pub fn step(body: &RigidBody, state: &RigidState, u: &Inputs, dt_s: f64) -> RigidState {
    RigidState::from_vector(&rk4_step(body, &state.to_vector(), u, dt_s))
}

/// Check a step length `dt_s`: positive and finite (the one time-step check of the crate;
/// `what` names the step in the error, e.g. `"dt_s"`, `"time step"`).
pub fn check_dt(what: &'static str, dt_s: f64) -> Result<(), ModelError> {
    if dt_s.is_finite() && dt_s > 0.0 {
        Ok(())
    } else {
        Err(ModelError::NonPositiveDt { what, dt_s })
    }
}

/// Propagate `x0` over `out.len() - 1` steps of `dt_s`, writing the trajectory (including
/// `x0`) into `out`. `inputs(k)` gives the inputs held over step `k`.
///
/// Validates `x0` (finite, unit quaternion), `dt_s` and every input before integrating, so
/// that an error leaves `out` untouched.
pub fn propagate<F>(body: &RigidBody, x0: &StateVector, dt_s: f64, inputs: F, out: &mut [StateVector]) -> Result<(), ModelError>
where
    F: Fn(usize) -> Inputs,
{
    check_dt("dt_s", dt_s)?;
    let start = RigidState::validated(x0)?.to_vector();
    let steps = out.len().saturating_sub(1);
    for k in 0..steps {
        inputs(k).check_finite()?;
    }
    if out.is_empty() {
        return Ok(());
    }
    out[0] = start;
    for k in 0..steps {
        out[k + 1] = rk4_step(body, &out[k], &inputs(k), dt_s);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::attitude::{quat_from_rotvec, quat_mul, rotation_matrix};
    use crate::testkit::spheres as spheres_full;
    use nalgebra::{Matrix3, Vector3};

    /// The paper's initial state as a flat vector.
    fn paper_x0() -> StateVector {
        crate::testkit::paper_x0().to_vector()
    }

    #[test]
    fn val_momentum_and_energy_conserved_paper_scenario() {
        let body = spheres_full();
        let mut traj = vec![StateVector::zeros(); 2001];
        propagate(&body, &paper_x0(), 0.01, |_| Inputs::default(), &mut traj).unwrap();
        let s0 = RigidState::from_vector(&traj[0]);
        let h0 = body.angular_momentum_obs(&s0);
        let e0 = body.rotational_energy_j(&s0);
        let mut worst_h: f64 = 0.0;
        let mut worst_e: f64 = 0.0;
        for x in &traj {
            let s = RigidState::from_vector(x);
            worst_h = worst_h.max((body.angular_momentum_obs(&s) - h0).norm() / h0.norm());
            worst_e = worst_e.max((body.rotational_energy_j(&s) - e0).abs() / e0);
            assert!((s.q_obs_from_body.norm() - 1.0).abs() < 1e-15);
        }
        assert!(worst_h < 1e-10, "angular momentum relative drift {worst_h:.3e}");
        assert!(worst_e < 1e-10, "rotational energy relative drift {worst_e:.3e}");
        // and translation is exact for a constant velocity
        let last = RigidState::from_vector(&traj[2000]);
        assert!((last.r_m - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12, "r(20 s) = {:?}", last.r_m);
    }

    /// Torque-free axisymmetric body (J = diag(It, It, Ia)): in body axes ω precesses about z at
    /// λ = (Ia − It)/It ω_z (ω_b(t) = R_z(λt) ω_0); in inertial space the body spins about the fixed momentum vector.
    /// The closed form attitude is q(t) = q_H(Ω_p t) ⊗ q0 ⊗ q_z(−λ t) with
    /// Ω_p = |H| / It about the momentum direction h in observer axes.
    #[test]
    fn val_axisymmetric_precession_closed_form() {
        let (it, ia) = (0.025, 0.015);
        let body = RigidBody::new(4.6, Matrix3::from_diagonal(&Vector3::new(it, it, ia))).unwrap();
        let w0 = Vector3::new(0.3, -0.1, 0.8);
        let q0 = quat_from_rotvec(&Vector3::new(0.4, -0.7, 0.2));
        let x0 =
            RigidState { r_m: Vector3::zeros(), v_m_s: Vector3::zeros(), q_obs_from_body: q0, omega_b_rad_s: w0 }.to_vector();
        let dt = 0.01;
        let n = 2000;
        let mut traj = vec![StateVector::zeros(); n + 1];
        propagate(&body, &x0, dt, |_| Inputs::default(), &mut traj).unwrap();
        let lambda = (ia - it) / it * w0.z;
        let h_obs = rotation_matrix(&q0) * (body.inertia_kg_m2() * w0);
        let omega_p = h_obs.norm() / it;
        let h_hat = h_obs / h_obs.norm();
        let mut worst_q: f64 = 0.0;
        let mut worst_w: f64 = 0.0;
        for (k, x) in traj.iter().enumerate() {
            let t = k as f64 * dt;
            let (s, c) = (lambda * t).sin_cos();
            // Euler's equations: (ω_x, ω_y) turns by +λ t about body z
            let w_exact = Vector3::new(c * w0.x - s * w0.y, s * w0.x + c * w0.y, w0.z);
            let q_exact = quat_mul(
                &quat_mul(&quat_from_rotvec(&(h_hat * (omega_p * t))), &q0),
                &quat_from_rotvec(&Vector3::new(0.0, 0.0, -lambda * t)),
            );
            let st = RigidState::from_vector(x);
            let dq = (st.q_obs_from_body.coords - q_exact.coords).norm().min((st.q_obs_from_body.coords + q_exact.coords).norm());
            worst_q = worst_q.max(dq);
            worst_w = worst_w.max((st.omega_b_rad_s - w_exact).norm());
        }
        assert!(worst_w < 1e-9, "body rate vs closed form: {worst_w:.3e} rad/s");
        assert!(worst_q < 1e-9, "attitude vs closed form: {worst_q:.3e}");
    }

    #[test]
    fn rk4_is_fourth_order() {
        // Halving dt must cut the error at t = 5 s by ~16x against a fine reference.
        let body = spheres_full();
        let mut x0 = paper_x0();
        x0.fixed_rows_mut::<3>(10).copy_from(&Vector3::new(0.9, -0.6, 1.1));
        let u = |_k: usize| Inputs::body(Vector3::new(0.05, 0.0, -0.02), Vector3::new(1e-3, -2e-3, 5e-4));
        let run = |n: usize| {
            let mut t = vec![StateVector::zeros(); n + 1];
            propagate(&body, &x0, 5.0 / n as f64, u, &mut t).unwrap();
            t[n]
        };
        let reference = run(20000);
        let e1 = (run(125) - reference).norm();
        let e2 = (run(250) - reference).norm();
        let ratio = e1 / e2;
        assert!((12.0..20.0).contains(&ratio), "error ratio for dt/2 = {ratio:.2} (e1 {e1:.3e}, e2 {e2:.3e})");
    }

    /// The Euler step is first order: over a fixed 5 s the error against a fine RK4
    /// reference halves when dt halves (RK4's would fall 16×), with inputs in both frames.
    #[test]
    fn euler_step_is_first_order() {
        let body = spheres_full();
        let x0 = paper_x0();
        let u = Inputs {
            force_body_n: Vector3::new(0.05, 0.0, -0.02),
            torque_body_nm: Vector3::new(1e-3, -2e-3, 5e-4),
            force_obs_n: Vector3::new(0.0, 0.01, 0.0),
            torque_obs_nm: Vector3::new(0.0, 0.0, 1e-4),
        };
        let euler = |n: usize| {
            let mut x = x0;
            for _ in 0..n {
                x = euler_step(&body, &x, &u, 5.0 / n as f64);
            }
            x
        };
        let mut reference = x0;
        for _ in 0..20000 {
            reference = rk4_step(&body, &reference, &u, 5.0 / 20000.0);
        }
        let errs: Vec<f64> = [500, 1000, 2000, 4000].iter().map(|&n| (euler(n) - reference).norm()).collect();
        for w in errs.windows(2) {
            let ratio = w[0] / w[1];
            assert!((1.8..2.2).contains(&ratio), "Euler error ratio for dt/2 = {ratio:.3} ({errs:?})");
        }
        let q = euler(500);
        assert!(((q[6] * q[6] + q[7] * q[7] + q[8] * q[8] + q[9] * q[9]).sqrt() - 1.0).abs() < 1e-15, "unit quaternion");
    }

    #[test]
    fn propagate_validates_before_writing() {
        let body = spheres_full();
        let mut out = vec![StateVector::repeat(7.0); 3];
        let bad = |k: usize| {
            if k == 1 {
                Inputs::body(Vector3::new(f64::NAN, 0.0, 0.0), Vector3::zeros())
            } else {
                Inputs::default()
            }
        };
        let err = propagate(&body, &paper_x0(), 0.01, bad, &mut out).unwrap_err();
        assert!(matches!(err, ModelError::NonFinite { what: "force_body_n", index: 0, .. }), "{err}");
        assert!(out.iter().all(|x| x == &StateVector::repeat(7.0)), "nothing written on error");
        assert!(matches!(
            propagate(&body, &paper_x0(), 0.0, |_| Inputs::default(), &mut out),
            Err(ModelError::NonPositiveDt { what: "dt_s", .. })
        ));
        assert!(matches!(
            propagate(&body, &paper_x0(), -1.0, |_| Inputs::default(), &mut out),
            Err(ModelError::NonPositiveDt { what: "dt_s", .. })
        ));
    }
}
