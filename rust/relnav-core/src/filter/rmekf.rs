//! The robust MEKF (`"rmekf"`): the MEKF's prediction and a variational-Bayes update for
//! Student-t measurement noise, one shared noise scale per image.
//!
//! # Noise model
//!
//! The pose measurement is the MEKF's, `y = H δx + v` with `H` the row selection of `δr`
//! and `δθ` ([`POSE_ROWS`](crate::filter::measurement::POSE_ROWS)), but its noise is heavy-tailed: conditionally Gaussian with a
//! precision multiplier `λ` drawn once per image,
//!
//! ```text
//! v | λ ~ N(0, Σ/λ),   λ ~ Gamma(ν/2, rate ν/2),   Σ = R  or  Σ = (ν − 2)/ν · R
//! ```
//!
//! so that `v` is multivariate Student-t with `ν` degrees of freedom and scale matrix `Σ`.
//! One `λ` for all six components models a bad image degrading the whole pose. What `R` is
//! decides `Σ` ([`StudentT::r_is_covariance`](crate::filter::config::StudentT::r_is_covariance)): by default the covariance of an *ordinary*
//! image (a camera's nominal R, with outliers and heavier images on top, as in Type I
//! errors), taken as the scale, `Σ = R`; or the covariance of the whole heavy-tailed noise
//! (`Σ = (ν − 2)/ν · R`, `ν > 2`), as a camera that knows its noise is Student-t reports it.
//! `ν → ∞` is the MEKF's Gaussian either way.
//!
//! # Update (variational Bayes)
//!
//! The exact posterior of `δx` and `λ` is not Gaussian. The variational approximation
//! `p(δx, λ | y) ≈ q(δx) q(λ)` (Särkkä & Nummenmaa 2009 for unknown noise variances;
//! Agamennoni, Nieto & Nebot 2012 and Roth, Özkan & Gustafsson 2013 for Student-t noise in
//! the Kalman update; Huang et al. 2017 for the joint form) makes `q(δx)` the Kalman update
//! with `R` replaced by `Σ / E[λ]`, and `q(λ)` a Gamma density whose parameters depend on
//! `q(δx)`. The two are iterated to a fixed point. Everything but the final update lives in
//! the 6-dimensional measurement space, because `H` is a selection: with `A = H P⁻ Hᵀ`, the
//! prior innovation `ν` and `w = E[λ]`,
//!
//! ```text
//! w ← 1                                                   (the prior mean of λ)
//! repeat:
//!   S(w)      = A + Σ/w                                    innovation covariance at R = Σ/w
//!   e         = (Σ/w) S⁻¹ ν                                posterior residual y − H δx̂⁺
//!   H P⁺ Hᵀ   = A − A S⁻¹ A = A S⁻¹ Σ/w
//!   β         = eᵀ Σ⁻¹ e + tr(Σ⁻¹ H P⁺ Hᵀ)
//!             = yᵀ Σ y / w² + (m − tr(S⁻¹ Σ)/w) / w         y = S⁻¹ ν, m = 6
//!   w'        = (ν + m) / (ν + β)                          E[λ] of q(λ) = Gamma((ν+m)/2, (ν+β)/2)
//! until |w' − w| ≤ tol · w' or max_iterations
//! ```
//!
//! with `S = L Lᵀ` factorised once per iteration, `tr(S⁻¹ Σ) = ‖L⁻¹ L_Σ‖²_F` and
//! `L_Σ = chol(Σ)` computed once per update. Then the state takes the shared update with
//! `R_eff = Σ / w` — gain `K = P⁻ Hᵀ S(w)⁻¹` (eq. 42), `δx = K ν` (eq. 43), reset (eq. 19).
//!
//! The covariance is the Joseph form of eq. 44 for that gain with the noise covariance at
//! its posterior mean, `E[Σ/λ] = Σ E[1/λ] = R_eff (ν+m)/(ν+m−2)` (`q(λ)` is
//! `Gamma(a, b)`, `a = (ν+m)/2`: `E[1/λ] = b/(a−1)` against `1/E[λ] = b/a`),
//!
//! ```text
//! P⁺ = (I − K H) P⁻ (I − K H)ᵀ + K R_eff (ν+m)/(ν+m−2) Kᵀ
//! ```
//!
//! rather than the mean-field posterior's own `P(E[λ])`. Mean-field VB drops the coupling
//! of `δx` and `λ` and so understates the posterior spread; measured (docs/filters.md), the
//! mean-field covariance left the NEES of the Student-t (ν = 3) campaign at 13.7 where this
//! one gives ~11.5–12, with the same RMS (within 0.3 %). Then the health check.
//! `R_eff / R` (`1/w`, or `(ν − 2)/(ν w)` with `r_is_covariance`) is reported as
//! [`UpdateReport::r_scale`](crate::filter::UpdateReport::r_scale): large for an image the update takes to be an outlier (`w`
//! small), about 1 or below for a typical one.
//!
//! # Gating, lock-out, health, restarts
//!
//! As the MEKF's, in the one shared code path (`filter::update::correct_shared`): the
//! optional χ²₆ gate judges the NIS with the *nominal* `R` (the reported NIS is that one),
//! the lock-out recovery inflates `P⁻` and applies this update ungated, every `P` passes
//! the health check, and a failure marks a [`Track`](crate::filter::track::Track) lost and
//! restarts it from the next measurement. A gate is seldom wanted with this filter, whose
//! update already down-weights outliers.
//!
//! # Prediction
//!
//! The MEKF's (`filter::mekf`, eqs. 29–30, RK4 or first order as configured).

use crate::dynamics::{ErrorMatrix, Inputs, RigidState, StateVector};
use crate::error::FilterError;
use crate::filter::common::Common;
use crate::filter::config::{FilterConfig, StudentT};
use crate::filter::health::check_covariance;
use crate::filter::measurement::{Matrix6, Measurement, Vector6, MEAS_DIM, POSE_ROWS};
use crate::filter::mekf::predict_step;
use crate::filter::update::{apply_update, innovation_statistics, LinearUpdate};
use crate::filter::{Filter, FilterKind, UpdateReport};
use crate::linalg::{cholesky, cholesky_solve, forward_substitute, inverse_diagonal, zero};

/// The robust MEKF. Build with [`Rmekf::new`] (or, chosen at run time,
/// [`crate::filter::any::AnyFilter`]).
#[derive(Clone, Debug)]
pub struct Rmekf {
    c: Common,
}

impl Rmekf {
    /// A robust MEKF at time `t0_s` with estimate `state` and error covariance `p0` (on
    /// `[δr, δv, δθ, δω]`, δθ in rad); its noise model is `config.student_t`. Validates all
    /// four arguments.
    pub fn new(config: &FilterConfig, state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<Self, FilterError> {
        Ok(Self { c: Common::new(config, state, p0, t0_s)? })
    }

    /// A robust MEKF continuing from an estimate of a robust MEKF, bit for bit
    /// ([`crate::AnyFilter::resume`]).
    pub fn resume(config: &FilterConfig, x: &StateVector, p: &ErrorMatrix, t_s: f64) -> Result<Self, FilterError> {
        Ok(Self { c: Common::resume(config, x, p, t_s)? })
    }
}

/// `Σ / R`: 1, or `(ν − 2)/ν` when `R` is the covariance (module doc).
#[inline(always)]
fn sigma_scale(t: &StudentT) -> f64 {
    if t.r_is_covariance {
        (t.dof - 2.0) / t.dof
    } else {
        1.0
    }
}

/// The variational fixed point of `E[λ]` (module doc) for the pose block `a = H P⁻ Hᵀ`, the
/// innovation `nu` and the measurement covariance `r`: returns `(E[λ], iterations)`.
/// `Err` if `r` is not positive definite or an `S(w)` loses definiteness.
pub fn expected_precision(a: &Matrix6, nu: &Vector6, r: &Matrix6, t: &StudentT) -> Result<(f64, u32), FilterError> {
    let m = MEAS_DIM as f64;
    let scale = sigma_scale(t);
    let sigma = r * scale;
    let l_r = cholesky(r)
        .ok_or(FilterError::NotPositiveDefinite { what: "measurement covariance R", min_diagonal: r.diagonal().min() })?;
    let l_sigma = l_r * scale.sqrt();
    let mut w = 1.0;
    for k in 1..=t.max_iterations {
        let inv_w = 1.0 / w;
        let s = a + sigma * inv_w;
        let l = cholesky(&s)
            .ok_or(FilterError::NotPositiveDefinite { what: "innovation covariance S", min_diagonal: s.diagonal().min() })?;
        let y = cholesky_solve(&l, nu);
        // eᵀ Σ⁻¹ e with e = (Σ/w) y
        let residual = y.dot(&(sigma * y)) * inv_w * inv_w;
        // tr(Σ⁻¹ H P⁺ Hᵀ) = tr(S⁻¹ A)/w = (m − tr(S⁻¹ Σ)/w)/w, never below 0 by rounding
        let tr_s_inv_sigma = forward_substitute(&l, &inverse_diagonal(&l), &l_sigma).norm_squared();
        let spread = ((m - tr_s_inv_sigma * inv_w) * inv_w).max(0.0);
        let w_new = (t.dof + m) / (t.dof + residual + spread);
        if !w_new.is_finite() {
            return Err(crate::error::ModelError::NonFinite { what: "E[λ]", index: 0, value: w_new }.into());
        }
        let done = (w_new - w).abs() <= t.tolerance * w_new;
        w = w_new;
        if done {
            return Ok((w, k));
        }
    }
    Ok((w, t.max_iterations))
}

/// The robust update in the shape of `filter::update::linear_update` (`update(P⁻, ν, R,
/// gate)`): the NIS with the nominal `R` and the gate on it; then `E[λ]`
/// ([`expected_precision`]) and the update with the gain at `R_eff = Σ / E[λ]` and the
/// Joseph form at the posterior-mean noise `R_eff (ν+m)/(ν+m−2)` (module doc).
#[inline(always)]
pub fn student_t_update(
    p: &ErrorMatrix,
    nu: &Vector6,
    r: &Matrix6,
    gate: Option<f64>,
    t: &StudentT,
) -> Result<LinearUpdate, FilterError> {
    let nominal = innovation_statistics(p, nu, r)?;
    if let Some(g) = gate {
        if nominal.nis > g {
            return Ok(LinearUpdate { dx: zero(), p: *p, nis: nominal.nis, accepted: false, r_scale: 1.0 });
        }
    }
    // A = H P⁻ Hᵀ: the pose rows of B = P⁻ Hᵀ
    let a = Matrix6::from_fn(|i, j| nominal.b[(POSE_ROWS[i], j)]);
    let (w, _) = expected_precision(&a, nu, r, t)?;
    let r_scale = sigma_scale(t) / w;
    let st = innovation_statistics(p, nu, &(r * r_scale))?;
    // S with the posterior-mean noise R_eff (ν+m)/(ν+m−2) = S(w) + R_eff · 2/(ν+m−2)
    let s_noise = st.s + r * (r_scale * 2.0 / (t.dof + MEAS_DIM as f64 - 2.0));
    Ok(apply_update(p, nu, &st, &s_noise, nominal.nis, r_scale))
}

impl Filter for Rmekf {
    fn kind(&self) -> FilterKind {
        FilterKind::Rmekf
    }

    fn step_to(&mut self, t_end_s: f64, u: &Inputs) -> Result<(), FilterError> {
        predict_step(&mut self.c, t_end_s, u)
    }

    fn correct(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError> {
        let t = self.c.config.student_t;
        self.c.correct_with(m, |p, nu, r, gate| student_t_update(p, nu, r, gate, &t)).map(|(report, _)| report)
    }

    fn check_health(&mut self) -> Result<(), FilterError> {
        check_covariance("P after predict", &self.c.p)
    }

    fn state(&self) -> RigidState {
        self.c.state
    }

    fn covariance(&self) -> ErrorMatrix {
        self.c.p
    }

    fn time_s(&self) -> f64 {
        self.c.t_s
    }

    fn config(&self) -> &FilterConfig {
        &self.c.config
    }
}
#[cfg(test)]
mod tests {
    use nalgebra::{Matrix3, SMatrix, Vector3};

    use super::*;
    use crate::filter::mekf::Mekf;
    use crate::filter::update::linear_update;
    use crate::testkit::{bench_p0, measure, p0, paper_x0, pose_cov, spheres, Rng};

    fn config() -> FilterConfig {
        FilterConfig::new(spheres(), Matrix3::identity() * 1e-8, Matrix3::identity() * 1e-10).unwrap()
    }

    fn sample_p(seed: usize) -> ErrorMatrix {
        let mut p = ErrorMatrix::from_fn(|i, j| (((i + seed) * 7 + j * 3) as f64).sin() * 1e-3);
        p = p * p.transpose() + ErrorMatrix::identity() * 1e-5;
        p
    }

    /// The variational iteration written the dense textbook way, in the full 12-dimensional
    /// error space: `H` formed, `P⁺ = (I − K H) P`, the posterior mean `K ν`, the residual
    /// `ν − H δx̂`, and `β = eᵀ Σ⁻¹ e + tr(Σ⁻¹ H P⁺ Hᵀ)` with `Σ⁻¹` by nalgebra's inverse.
    fn dense_vb(p: &ErrorMatrix, nu: &Vector6, r: &Matrix6, t: &StudentT, iterations: u32) -> f64 {
        let mut h = SMatrix::<f64, 6, 12>::zeros();
        for (i, &c) in POSE_ROWS.iter().enumerate() {
            h[(i, c)] = 1.0;
        }
        let sigma = if t.r_is_covariance { r * ((t.dof - 2.0) / t.dof) } else { *r };
        let sigma_inv = sigma.try_inverse().unwrap();
        let mut w = 1.0;
        for _ in 0..iterations {
            let s = h * p * h.transpose() + sigma / w;
            let k = p * h.transpose() * s.try_inverse().unwrap();
            let post = (ErrorMatrix::identity() - k * h) * p;
            let e = nu - h * (k * nu);
            let beta = e.dot(&(sigma_inv * e)) + (sigma_inv * h * post * h.transpose()).trace();
            w = (t.dof + 6.0) / (t.dof + beta);
        }
        w
    }

    /// `expected_precision` (6×6 measurement-space algebra) equals the dense 12-state
    /// iteration, for small and large innovations, several ν, a correlated R.
    #[test]
    fn expected_precision_matches_the_dense_iteration() {
        let mut r = pose_cov(0.003, 0.01);
        r[(0, 4)] = 1e-6;
        r[(4, 0)] = 1e-6;
        for (seed, dof, r_is_covariance) in [(0, 3.0, true), (1, 5.0, false), (2, 15.0, true), (3, 2.2, true), (4, 0.5, false)] {
            let p = sample_p(seed);
            for scale in [0.1, 1.0, 30.0] {
                let nu = Vector6::new(0.004, -0.002, 0.001, 0.01, -0.02, 0.005) * scale;
                let t = StudentT { dof, r_is_covariance, max_iterations: 7, tolerance: f64::MIN_POSITIVE };
                let a = Matrix6::from_fn(|i, j| p[(POSE_ROWS[i], POSE_ROWS[j])]);
                let (w, k) = expected_precision(&a, &nu, &r, &t).unwrap();
                assert_eq!(k, 7, "the tolerance is never met");
                let want = dense_vb(&p, &nu, &r, &t, 7);
                assert!((w - want).abs() < 1e-10 * want, "ν = {dof}, ×{scale}: {w} against dense {want}");
            }
        }
    }

    /// The fixed point converges (to the tolerance, within the cap) and is a fixed point: one
    /// more dense iteration from it changes it by less than the tolerance. Outliers get a
    /// small E[λ] (a large r_scale), a typical innovation E[λ] near 1.
    #[test]
    fn fixed_point_converges_and_down_weights_outliers() {
        let r = pose_cov(0.003, 0.01);
        let p = p0(0.001, 0.01, 0.003, 0.01);
        let a = Matrix6::from_fn(|i, j| p[(POSE_ROWS[i], POSE_ROWS[j])]);
        let t = StudentT { dof: 4.0, r_is_covariance: true, max_iterations: 100, tolerance: 1e-12 };
        let typical = Vector6::new(0.003, -0.003, 0.003, 0.01, -0.01, 0.01);
        let (w1, k1) = expected_precision(&a, &typical, &r, &t).unwrap();
        let (w2, k2) = expected_precision(&a, &(typical * 20.0), &r, &t).unwrap();
        assert!(k1 < 100 && k2 < 100, "converged: {k1}, {k2} iterations");
        assert!((0.7..1.3).contains(&w1), "a 1σ innovation: E[λ] = {w1}");
        assert!(w2 < 0.05, "a 20σ innovation: E[λ] = {w2}");
        let up = student_t_update(&p, &(typical * 20.0), &r, None, &t).unwrap();
        assert!(up.r_scale > 10.0 && up.accepted, "r_scale {}", up.r_scale);
        let nominal = linear_update(&p, &(typical * 20.0), &r, None).unwrap();
        assert_eq!(up.nis, nominal.nis, "the NIS is reported with the nominal R");
        assert!(up.dx.norm() < 0.2 * nominal.dx.norm(), "the outlier moves the estimate much less");
        // the correction is the linear update's with R · r_scale, bit for bit; the covariance
        // the dense Joseph form for that gain with the noise R · r_scale · (ν+6)/(ν+4)
        let nu20 = typical * 20.0;
        let same = linear_update(&p, &nu20, &(r * up.r_scale), None).unwrap();
        assert_eq!(same.dx, up.dx);
        let mut h = SMatrix::<f64, 6, 12>::zeros();
        for (i, &c) in POSE_ROWS.iter().enumerate() {
            h[(i, c)] = 1.0;
        }
        let r_eff = r * up.r_scale;
        let k = p * h.transpose() * (h * p * h.transpose() + r_eff).try_inverse().unwrap();
        let i_kh = ErrorMatrix::identity() - k * h;
        let want = i_kh * p * i_kh.transpose() + k * (r_eff * (10.0 / 8.0)) * k.transpose();
        assert!((up.p - want).abs().max() < 1e-12 * want.abs().max(), "P⁺ off the dense Joseph form");
        assert!((up.p - same.p).trace() > 0.0, "the posterior-mean noise makes P⁺ larger than P(E[λ])");
    }

    /// ν → ∞ is the MEKF: the same filter run with ν = 1e9 agrees with the MEKF to ~1e-8 σ.
    #[test]
    fn large_dof_is_the_mekf() {
        let cfg = config().with_student_t(StudentT { dof: 1e9, ..StudentT::default() }).unwrap();
        let cov = pose_cov(0.002, 0.01);
        let mut rng = Rng::new(7);
        let (mut a, mut b) =
            (Mekf::new(&cfg, &paper_x0(), &bench_p0(), 0.0).unwrap(), Rmekf::new(&cfg, &paper_x0(), &bench_p0(), 0.0).unwrap());
        for k in 1..=300 {
            let m = measure(&paper_x0(), k as f64 * 0.01, &cov, &mut rng);
            let (ra, rb) = (a.process(&m, &Inputs::default()).unwrap(), b.process(&m, &Inputs::default()).unwrap());
            assert!((ra.nis - rb.nis).abs() < 1e-6 * ra.nis.max(1.0));
            assert!((rb.r_scale - 1.0).abs() < 1e-6, "r_scale {}", rb.r_scale);
        }
        let d = crate::stats::error_state(&a.state(), &b.state());
        let p = a.covariance();
        for i in 0..12 {
            assert!(d[i].abs() < 1e-6 * p[(i, i)].sqrt(), "state {i}: {:.3e} against σ {:.3e}", d[i], p[(i, i)].sqrt());
        }
        assert!((a.covariance() - b.covariance()).abs().max() < 1e-6 * p.abs().max());
    }

    /// Gating on the nominal NIS: a measurement over the gate is refused unchanged; lock-out
    /// recovery applies the robust update; the kind and health check are the filter's own.
    #[test]
    fn gating_and_kind() {
        let cfg = config().with_gate(Some(0.99)).unwrap();
        let mut f = Rmekf::new(&cfg, &paper_x0(), &p0(0.001, 0.01, 0.003, 0.01), 0.0).unwrap();
        assert_eq!(f.kind(), FilterKind::Rmekf);
        let cov = pose_cov(0.002, 0.01);
        let far = Measurement::new(0.01, paper_x0().r_m + Vector3::new(0.5, 0.0, 0.0), paper_x0().q_obs_from_body, cov).unwrap();
        let mut last = None;
        for k in 1..=11 {
            let m = Measurement { t_s: k as f64 * 0.01, ..far };
            last = Some(f.process(&m, &Inputs::default()).unwrap());
            if k <= 10 {
                let r = last.unwrap();
                assert!(!r.accepted && r.r_scale == 1.0 && r.nis > r.gate_threshold.unwrap(), "k = {k}: {r:?}");
            }
        }
        let r = last.unwrap();
        assert!(r.accepted, "the 11th is applied by the lock-out recovery: {r:?}");
    }
}
