//! Posterior Cramér–Rao bound (PCRB) for the pose-tracking problem.
//!
//! Tichavský, Muravchik & Nehorai (1998) give the information `J_k` whose inverse bounds
//! the error covariance of *any* estimator of the state at step `k`. For additive
//! Gaussian process noise `w ~ N(0, Qd)` on the error state and a measurement
//! `y = h(x) + v`, `v ~ N(0, R)`:
//!
//! ```text
//! J_{k+1} = D22 − D21 (J_k + D11)⁻¹ D12
//! D11 = E[Φᵀ Qd⁻¹ Φ],   D12 = D21ᵀ = −E[Φᵀ] Qd⁻¹,   D22 = Qd⁻¹ + E[Hᵀ R⁻¹ H]
//! ```
//!
//! For this model `Qd` is badly conditioned (position is driven only through velocity, and
//! the torque noise is tiny), so `Qd⁻¹` loses most of its digits. By the matrix inversion
//! lemma the recursion equals the covariance form
//!
//! ```text
//! J_{k+1} = (Qd + Φ J_k⁻¹ Φᵀ)⁻¹ + Hᵀ R_{k+1}⁻¹ H
//! ```
//!
//! when `Φ` is the same in every realisation. [`information_along`](crate::pcrb::information_along) evaluates that form
//! along one truth trajectory, with `Φ` and `Qd` from [`crate::filter::discretize::transition_and_noise`]
//! (the MEKF's discretisation of the core Jacobian) at the *true* state and the true noise
//! intensities. The expectation over truth trajectories is then taken by averaging the
//! per-trajectory information over Monte Carlo trials (the Python side); that average
//! equals the exact PCRB when `Φ` and `H` do not depend on the trajectory and approximates
//! it otherwise (documented in `docs/filters.md`).
//!
//! The measurement is a pose, `H = [I 0 0 0; 0 0 I 0]` on `[δr, δv, δθ, δω]`, with its
//! covariance `R` on `[r (m), δθ (rad)]`.

use nalgebra::{Cholesky, Matrix3};

use crate::dynamics::{ErrorMatrix, Inputs, RigidBody, RigidState, StateVector};
use crate::error::FilterError;
use crate::filter::config::FilterConfig;
use crate::filter::discretize::{transition_and_noise, ProcessNoise};
use crate::filter::health::check_covariance;
use crate::filter::measurement::{Matrix6, POSE_ROWS};
use crate::linalg::symmetrize;
use crate::propagate::check_dt;

/// The true noise and mass properties the bound is computed for.
#[derive(Clone, Copy, Debug)]
pub struct BoundModel {
    body: RigidBody,
    noise: ProcessNoise,
}

impl BoundModel {
    /// From the *true* force PSD (N²·s, observer axes) and torque PSD (N²·m²·s, body axes).
    pub fn new(body: RigidBody, force_psd_n2_s: Matrix3<f64>, torque_psd_n2m2_s: Matrix3<f64>) -> Result<Self, FilterError> {
        let config = FilterConfig::new(body, force_psd_n2_s, torque_psd_n2m2_s)?;
        Ok(Self { body, noise: ProcessNoise::from_config(&config) })
    }
}

/// `Hᵀ R⁻¹ H` of a pose measurement as a 12×12 matrix.
fn pose_information(r: &Matrix6) -> Result<ErrorMatrix, FilterError> {
    check_covariance("measurement covariance R", r)?;
    let r_inv = Cholesky::new(*r)
        .ok_or(FilterError::NotPositiveDefinite { what: "measurement covariance R", min_diagonal: r.diagonal().min() })?
        .inverse();
    let mut out = ErrorMatrix::zeros();
    for (a, &i) in POSE_ROWS.iter().enumerate() {
        for (b, &j) in POSE_ROWS.iter().enumerate() {
            out[(i, j)] = r_inv[(a, b)];
        }
    }
    Ok(out)
}

fn spd_inverse(what: &'static str, m: &ErrorMatrix) -> Result<ErrorMatrix, FilterError> {
    let chol = Cholesky::new(symmetrize(m)).ok_or(FilterError::NotPositiveDefinite { what, min_diagonal: m.diagonal().min() })?;
    Ok(symmetrize(&chol.inverse()))
}

/// The PCRB information along one truth trajectory (covariance form, module doc).
///
/// * `truth[k]`: the true state at step `k` (`k = 0..n`), each `dt_s` apart;
/// * `inputs(k)`: the known inputs held over step `k → k+1` (thrusters);
/// * `measurement(k)`: the covariance of the pose measurement at step `k`, or `None` when
///   there is none (dropout, between frames);
/// * `p0`: the prior covariance at step `start` (the filters' P0 at their first measurement).
///
/// Returns `J_k` for every `k` (zero for `k < start`), or the first error, with nothing
/// half-computed handed out. `J_start = P0⁻¹` (the filters start from the first
/// measurement, whose information P0 already reflects).
pub fn information_along<I, M>(
    model: &BoundModel,
    truth: &[StateVector],
    dt_s: f64,
    start: usize,
    p0: &ErrorMatrix,
    inputs: I,
    measurement: M,
) -> Result<Vec<ErrorMatrix>, FilterError>
where
    I: Fn(usize) -> Inputs,
    M: Fn(usize) -> Option<Matrix6>,
{
    check_dt("time step", dt_s)?;
    check_covariance("P0", p0)?;
    let n = truth.len();
    let mut out = vec![ErrorMatrix::zeros(); n];
    if start >= n {
        return Ok(out);
    }
    let mut p = *p0;
    out[start] = spd_inverse("P0", p0)?;
    for k in start..n - 1 {
        let state = RigidState::from_vector(&truth[k]);
        let (phi, qd) = transition_and_noise(&model.body, &state, &inputs(k), &model.noise, dt_s);
        // predicted bound covariance: Φ J⁻¹ Φᵀ + Qd
        let p_pred = symmetrize(&(phi.propagate_covariance(&p) + qd));
        let mut j = spd_inverse("PCRB predicted covariance", &p_pred)?;
        if let Some(r) = measurement(k + 1) {
            j += pose_information(&r)?;
        }
        p = spd_inverse("PCRB information", &j)?;
        out[k + 1] = j;
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::filter::measurement::Measurement;
    use crate::filter::mekf::Mekf;
    use crate::filter::Filter;
    use crate::propagate::rk4_step;
    use crate::testkit::{paper_x0, spheres as body};
    use crate::ErrorVector;
    use nalgebra::{Quaternion, Vector3};

    /// With measurements every step and small errors the MEKF is nearly the optimal linear
    /// filter about the truth, so its covariance must approach the bound computed along the
    /// same trajectory, and the bound must never be above the filter's own covariance by
    /// more than the linearisation difference.
    #[test]
    fn bound_equals_mekf_riccati_on_the_same_trajectory() {
        let b = body();
        let fpsd = Matrix3::identity() * 1e-8;
        let tpsd = Matrix3::identity() * 1e-10;
        let model = BoundModel::new(b, fpsd, tpsd).unwrap();
        let dt = 0.01;
        let n = 500;
        let mut truth = vec![paper_x0().to_vector()];
        while truth.len() < n {
            let next = rk4_step(&b, &truth[truth.len() - 1], &Inputs::default(), dt);
            truth.push(next);
        }
        let r = Matrix6::from_diagonal(&nalgebra::SVector::<f64, 6>::from_column_slice(&[1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4]));
        let p0 = ErrorMatrix::from_diagonal(&ErrorVector::from_column_slice(&[
            1e-6, 1e-6, 1e-6, 1e-2, 1e-2, 1e-2, 1e-4, 1e-4, 1e-4, 1e-2, 1e-2, 1e-2,
        ]));
        let info = information_along(&model, &truth, dt, 0, &p0, |_| Inputs::default(), |_| Some(r)).unwrap();
        // The MEKF fed noise-free measurements of the truth, started at the truth: its
        // covariance recursion is the same Riccati equation, linearised at its estimate
        // (= truth here, as the measurements are exact).
        let config = FilterConfig::new(b, fpsd, tpsd).unwrap();
        let mut f = Mekf::new(&config, &RigidState::from_vector(&truth[0]), &p0, 0.0).unwrap();
        for (k, x) in truth.iter().enumerate().skip(1) {
            let s = RigidState::from_vector(x);
            let m = Measurement::new(k as f64 * dt, s.r_m, s.q_obs_from_body, r).unwrap();
            f.process(&m, &Inputs::default()).unwrap();
        }
        let bound = spd_inverse("test", &info[n - 1]).unwrap();
        let p = f.covariance();
        for i in 0..12 {
            let rel = (p[(i, i)] - bound[(i, i)]).abs() / bound[(i, i)];
            assert!(rel < 1e-6, "state {i}: MEKF variance {:.6e} vs PCRB {:.6e} (rel {rel:.2e})", p[(i, i)], bound[(i, i)]);
        }
        // and measurements add information: the bound shrinks from the prior
        assert!(bound[(0, 0)] < p0[(0, 0)] && bound[(9, 9)] < p0[(9, 9)]);
    }

    #[test]
    fn gaps_lose_information() {
        let b = body();
        let model = BoundModel::new(b, Matrix3::identity() * 1e-8, Matrix3::identity() * 1e-10).unwrap();
        let truth = vec![
            RigidState {
                r_m: Vector3::x(),
                v_m_s: Vector3::zeros(),
                q_obs_from_body: Quaternion::identity(),
                omega_b_rad_s: Vector3::new(0.1, 0.0, 0.0)
            }
            .to_vector();
            200
        ];
        let r = Matrix6::identity() * 1e-4;
        let p0 = ErrorMatrix::identity() * 1e-2;
        let full = information_along(&model, &truth, 0.01, 0, &p0, |_| Inputs::default(), |_| Some(r)).unwrap();
        let gappy =
            information_along(&model, &truth, 0.01, 0, &p0, |_| Inputs::default(), |k| (k % 2 == 0).then_some(r)).unwrap();
        let a = spd_inverse("t", &full[198]).unwrap();
        let g = spd_inverse("t", &gappy[198]).unwrap();
        for i in 0..12 {
            assert!(g[(i, i)] > a[(i, i)], "state {i}: fewer measurements must not tighten the bound");
        }
        let err = information_along(&model, &truth, 0.0, 0, &p0, |_| Inputs::default(), |_| Some(r)).unwrap_err();
        assert!(matches!(err, FilterError::Model(crate::error::ModelError::NonPositiveDt { .. })), "{err}");
    }
}
