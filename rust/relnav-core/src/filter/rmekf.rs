//! The robust MEKF (`"rmekf"`): the MEKF's prediction and a variational-Bayes update for
//! heavy-tailed measurement noise, one shared noise scale per image: Student-t noise, or a
//! two-component outlier mixture matched to Type I errors.
//!
//! # Noise model
//!
//! The pose measurement is the MEKF's, `y = H δx + v` with `H` the row selection of `δr`
//! and `δθ` ([`POSE_ROWS`](crate::filter::measurement::POSE_ROWS)), but its noise is
//! conditionally Gaussian with a precision multiplier `λ` drawn once per image,
//! `v | λ ~ N(0, Σ/λ)`, with one of two priors ([`RmekfNoise`](crate::filter::config::RmekfNoise)):
//!
//! ```text
//! student_t:  λ ~ Gamma(ν/2, rate ν/2)                  Σ = R  or  Σ = (ν − 2)/ν · R
//! mixture:    λ = 1 w.p. 1 − ρ,  λ = 1/f w.p. ρ          Σ = R  or  Σ = R / (1 − ρ + ρ f)
//! ```
//!
//! The first makes `v` multivariate Student-t with `ν` degrees of freedom and scale `Σ`;
//! the second is the contaminated normal (Tukey 1960, Huber 1964): an ordinary image
//! `N(0, Σ)`, an outlier (prior probability `ρ`, `rmekf_outlier_rate`) `N(0, f Σ)` (`f`,
//! `rmekf_outlier_factor`, a variance factor), which is the paper's Type I error model when
//! `ρ` and `f` are the camera's. One `λ` for all six components models a bad image
//! degrading the whole pose. What `R` is decides `Σ`
//! ([`StudentT::r_is_covariance`](crate::filter::config::StudentT::r_is_covariance)): by
//! default the covariance of an *ordinary* image (a camera's nominal R, with outliers on
//! top, as in Type I errors), taken as `Σ = R`; or the covariance of the whole noise (the
//! second column: `E[1/λ] Σ = R`). `ν → ∞` and `ρ = 0` are the MEKF's Gaussian.
//!
//! # Update (variational Bayes)
//!
//! The exact posterior of `δx` and `λ` is not Gaussian. The variational approximation
//! `p(δx, λ | y) ≈ q(δx) q(λ)` (Särkkä & Nummenmaa 2009 for unknown noise variances;
//! Agamennoni, Nieto & Nebot 2012 and Roth, Özkan & Gustafsson 2013 for Student-t noise in
//! the Kalman update; Huang et al. 2017 for the joint form) makes `q(δx)` the Kalman update
//! with `R` replaced by `Σ / E[λ]`, and `q(λ) ∝ p(λ) λ^{m/2} exp(−λ β / 2)` with
//! `β = E_q(δx)[(y − Hδx)ᵀ Σ⁻¹ (y − Hδx)]`: a Gamma density for the Student-t prior, a
//! two-point one (the posterior probability `π` of the outlier component) for the mixture.
//! The two are iterated to a fixed point. Everything but the final update lives in the
//! 6-dimensional measurement space, because `H` is a selection: with `A = H P⁻ Hᵀ`, the
//! prior innovation `ν` and `w = E[λ]`,
//!
//! ```text
//! w ← E[λ] of the prior                                   (1; 1 − ρ + ρ/f)
//! repeat:
//!   S(w)      = A + Σ/w                                    innovation covariance at R = Σ/w
//!   e         = (Σ/w) S⁻¹ ν                                posterior residual y − H δx̂⁺
//!   H P⁺ Hᵀ   = A − A S⁻¹ A = A S⁻¹ Σ/w
//!   β         = eᵀ Σ⁻¹ e + tr(Σ⁻¹ H P⁺ Hᵀ)
//!             = yᵀ Σ y / w² + (m − tr(S⁻¹ Σ)/w) / w         y = S⁻¹ ν, m = 6
//!   student_t: w' = (ν + m) / (ν + β)                      E[λ] of Gamma((ν+m)/2, (ν+β)/2)
//!   mixture:   logit π = ln(ρ/(1−ρ)) − (m/2) ln f + (β/2)(1 − 1/f)
//!              w' = 1 − π (1 − 1/f)                        E[λ] of the two-point q(λ)
//! until |w' − w| ≤ tol · w' or max_iterations
//! ```
//!
//! with `S = L Lᵀ` factorised once per iteration, `tr(S⁻¹ Σ) = ‖L⁻¹ L_Σ‖²_F` and
//! `L_Σ = chol(Σ)` computed once per update. Then the state takes the shared update with
//! `R_eff = Σ / w` — gain `K = P⁻ Hᵀ S(w)⁻¹` (eq. 42), `δx = K ν` (eq. 43), reset (eq. 19).
//!
//! The covariance is the Joseph form of eq. 44 for that gain with the noise covariance at
//! its posterior mean, `E[Σ/λ] = Σ E[1/λ]`,
//!
//! ```text
//! P⁺ = (I − K H) P⁻ (I − K H)ᵀ + K Σ E[1/λ] Kᵀ
//! student_t: Σ E[1/λ] = R_eff (ν+m)/(ν+m−2)     (Gamma(a, b): E[1/λ] = b/(a−1), 1/E[λ] = b/a)
//! mixture:   Σ E[1/λ] = Σ (1 − π + π f),  π = (1 − w)/(1 − 1/f)
//! ```
//!
//! rather than the mean-field posterior's own `P(E[λ])`. Mean-field VB drops the coupling
//! of `δx` and `λ` and so understates the posterior spread; measured (docs/filters.md), the
//! mean-field covariance left the NEES of the Student-t (ν = 3) campaign at 13.7 where this
//! one gives ~11.5–12, with the same RMS (within 0.3 %). Then the health check.
//! `R_eff / R` (`Σ/(w R)`) is reported as
//! [`UpdateReport::r_scale`](crate::filter::UpdateReport::r_scale): large for an image the
//! update takes to be an outlier (`w` small; `f` for a sure mixture outlier), about 1 for a
//! typical one.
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
use crate::filter::common::{common_accessors, Common};
use crate::filter::config::{FilterConfig, OutlierMixture, RmekfNoise, StudentT};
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
    /// `[δr, δv, δθ, δω]`, δθ in rad); its noise model is `config.rmekf_noise` with the
    /// settings `config.student_t`. Validates all four arguments.
    pub fn new(config: &FilterConfig, state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<Self, FilterError> {
        Ok(Self { c: Common::new(config, state, p0, t0_s)? })
    }

    /// A robust MEKF continuing from an estimate of a robust MEKF, bit for bit
    /// ([`crate::AnyFilter::resume`]).
    pub fn resume(config: &FilterConfig, x: &StateVector, p: &ErrorMatrix, t_s: f64) -> Result<Self, FilterError> {
        Ok(Self { c: Common::resume(config, x, p, t_s)? })
    }
}

/// `Σ / R`: 1, or `1/E[1/λ]` of the prior when `R` is the covariance (module doc).
#[inline(always)]
fn sigma_scale(t: &StudentT, noise: &RmekfNoise) -> f64 {
    match (t.r_is_covariance, noise) {
        (false, _) => 1.0,
        (true, RmekfNoise::StudentT) => (t.dof - 2.0) / t.dof,
        (true, RmekfNoise::Mixture(mx)) => 1.0 / (1.0 - mx.rate + mx.rate * mx.factor),
    }
}

/// The prior mean of `λ`: 1 for the Student-t, `1 − ρ + ρ/f` for the mixture.
#[inline(always)]
fn prior_precision(noise: &RmekfNoise) -> f64 {
    match noise {
        RmekfNoise::StudentT => 1.0,
        RmekfNoise::Mixture(mx) => 1.0 - mx.rate * (1.0 - 1.0 / mx.factor),
    }
}

/// The mixture's `E[λ]` given `β` (module doc): `1 − π (1 − 1/f)` with the posterior
/// outlier probability `π` from its log-odds (`ρ = 0`: `π = 0`, `E[λ] = 1`).
#[inline(always)]
fn mixture_precision(mx: &OutlierMixture, beta: f64) -> f64 {
    let m = MEAS_DIM as f64;
    let log_odds = mx.rate.ln() - (-mx.rate).ln_1p() - 0.5 * m * mx.factor.ln() + 0.5 * beta * (1.0 - 1.0 / mx.factor);
    let outlier = 1.0 / (1.0 + (-log_odds).exp());
    1.0 - outlier * (1.0 - 1.0 / mx.factor)
}

/// The variational fixed point of `E[λ]` (module doc) for the pose block `a = H P⁻ Hᵀ`, the
/// innovation `nu`, the measurement covariance `r`, the settings `t` and the noise model
/// `noise`: returns `(E[λ], iterations)`. `Err` if `r` is not positive definite or an
/// `S(w)` loses definiteness.
pub fn expected_precision(
    a: &Matrix6,
    nu: &Vector6,
    r: &Matrix6,
    t: &StudentT,
    noise: &RmekfNoise,
) -> Result<(f64, u32), FilterError> {
    let m = MEAS_DIM as f64;
    let scale = sigma_scale(t, noise);
    let sigma = r * scale;
    let l_r = cholesky(r)
        .ok_or(FilterError::NotPositiveDefinite { what: "measurement covariance R", min_diagonal: r.diagonal().min() })?;
    let l_sigma = l_r * scale.sqrt();
    let mut w = prior_precision(noise);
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
        let w_new = match noise {
            RmekfNoise::StudentT => (t.dof + m) / (t.dof + residual + spread),
            RmekfNoise::Mixture(mx) => mixture_precision(mx, residual + spread),
        };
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
/// Joseph form at the posterior-mean noise `Σ E[1/λ]` (module doc).
#[inline(always)]
pub fn robust_update(
    p: &ErrorMatrix,
    nu: &Vector6,
    r: &Matrix6,
    gate: Option<f64>,
    t: &StudentT,
    noise: &RmekfNoise,
) -> Result<LinearUpdate, FilterError> {
    let nominal = innovation_statistics(p, nu, r)?;
    if let Some(g) = gate {
        if nominal.nis > g {
            return Ok(LinearUpdate { dx: zero(), p: *p, nis: nominal.nis, accepted: false, r_scale: 1.0 });
        }
    }
    // A = H P⁻ Hᵀ: the pose rows of B = P⁻ Hᵀ
    let a = Matrix6::from_fn(|i, j| nominal.b[(POSE_ROWS[i], j)]);
    let (w, _) = expected_precision(&a, nu, r, t, noise)?;
    let r_scale = sigma_scale(t, noise) / w;
    let st = innovation_statistics(p, nu, &(r * r_scale))?;
    // S with the posterior-mean noise Σ E[1/λ] = S(w) + R_eff (w E[1/λ] − 1)
    let excess = match noise {
        // w E[1/λ] − 1 = 2/(ν+m−2)
        RmekfNoise::StudentT => r_scale * 2.0 / (t.dof + MEAS_DIM as f64 - 2.0),
        // w E[1/λ] − 1 = w (1 + π (f − 1)) − 1 with π = (1 − w)/(1 − 1/f)
        RmekfNoise::Mixture(mx) => {
            let outlier = ((1.0 - w) / (1.0 - 1.0 / mx.factor)).clamp(0.0, 1.0);
            r_scale * (w * (1.0 + outlier * (mx.factor - 1.0)) - 1.0).max(0.0)
        }
    };
    let s_noise = st.s + r * excess;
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
        let (t, noise) = (self.c.config.student_t, self.c.config.rmekf_noise);
        self.c.correct_with(m, |p, nu, r, gate| robust_update(p, nu, r, gate, &t, &noise)).map(|(report, _)| report)
    }

    fn check_health(&mut self) -> Result<(), FilterError> {
        check_covariance("P after predict", &self.c.p)
    }

    common_accessors!();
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

    /// `H`, the selection of the pose rows `δr, δθ` of the error state, formed.
    fn pose_h() -> SMatrix<f64, 6, 12> {
        let mut h = SMatrix::<f64, 6, 12>::zeros();
        for (i, &c) in POSE_ROWS.iter().enumerate() {
            h[(i, c)] = 1.0;
        }
        h
    }

    /// An MEKF and a robust MEKF of `cfg` run side by side over 300 steps of Gaussian pose
    /// measurements (seed `seed`), `check` called with each step's two reports.
    fn paired_with_mekf(
        cfg: &FilterConfig,
        seed: u64,
        mut check: impl FnMut(usize, &UpdateReport, &UpdateReport),
    ) -> (Mekf, Rmekf) {
        let cov = pose_cov(0.002, 0.01);
        let mut rng = Rng::new(seed);
        let (mut a, mut b) =
            (Mekf::new(cfg, &paper_x0(), &bench_p0(), 0.0).unwrap(), Rmekf::new(cfg, &paper_x0(), &bench_p0(), 0.0).unwrap());
        for k in 1..=300 {
            let m = measure(&paper_x0(), k as f64 * 0.01, &cov, &mut rng);
            let (ra, rb) = (a.process(&m, &Inputs::default()).unwrap(), b.process(&m, &Inputs::default()).unwrap());
            check(k, &ra, &rb);
        }
        (a, b)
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
        let sigma = if t.r_is_covariance { r * ((t.dof - 2.0) / t.dof) } else { *r };
        let mut w = 1.0;
        for _ in 0..iterations {
            w = (t.dof + 6.0) / (t.dof + dense_beta(p, nu, &sigma, w));
        }
        w
    }

    /// One dense evaluation of `β` at `E[λ] = w`: the Kalman update at `R = Σ/w` with `H`
    /// formed and 12×12 inverses, the residual `ν − H δx̂` and the spread of `H δx`.
    fn dense_beta(p: &ErrorMatrix, nu: &Vector6, sigma: &Matrix6, w: f64) -> f64 {
        let h = pose_h();
        let sigma_inv = sigma.try_inverse().unwrap();
        let s = h * p * h.transpose() + sigma / w;
        let k = p * h.transpose() * s.try_inverse().unwrap();
        let post = (ErrorMatrix::identity() - k * h) * p;
        let e = nu - h * (k * nu);
        e.dot(&(sigma_inv * e)) + (sigma_inv * h * post * h.transpose()).trace()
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
                let (w, k) = expected_precision(&a, &nu, &r, &t, &RmekfNoise::StudentT).unwrap();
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
        let (w1, k1) = expected_precision(&a, &typical, &r, &t, &RmekfNoise::StudentT).unwrap();
        let (w2, k2) = expected_precision(&a, &(typical * 20.0), &r, &t, &RmekfNoise::StudentT).unwrap();
        assert!(k1 < 100 && k2 < 100, "converged: {k1}, {k2} iterations");
        assert!((0.7..1.3).contains(&w1), "a 1σ innovation: E[λ] = {w1}");
        assert!(w2 < 0.05, "a 20σ innovation: E[λ] = {w2}");
        let up = robust_update(&p, &(typical * 20.0), &r, None, &t, &RmekfNoise::StudentT).unwrap();
        assert!(up.r_scale > 10.0 && up.accepted, "r_scale {}", up.r_scale);
        let nominal = linear_update(&p, &(typical * 20.0), &r, None).unwrap();
        assert_eq!(up.nis, nominal.nis, "the NIS is reported with the nominal R");
        assert!(up.dx.norm() < 0.2 * nominal.dx.norm(), "the outlier moves the estimate much less");
        // the correction is the linear update's with R · r_scale, bit for bit; the covariance
        // the dense Joseph form for that gain with the noise R · r_scale · (ν+6)/(ν+4)
        let nu20 = typical * 20.0;
        let same = linear_update(&p, &nu20, &(r * up.r_scale), None).unwrap();
        assert_eq!(same.dx, up.dx);
        let h = pose_h();
        let r_eff = r * up.r_scale;
        let k = p * h.transpose() * (h * p * h.transpose() + r_eff).try_inverse().unwrap();
        let i_kh = ErrorMatrix::identity() - k * h;
        let want = i_kh * p * i_kh.transpose() + k * (r_eff * (10.0 / 8.0)) * k.transpose();
        assert!((up.p - want).abs().max() < 1e-12 * want.abs().max(), "P⁺ off the dense Joseph form");
        assert!((up.p - same.p).trace() > 0.0, "the posterior-mean noise makes P⁺ larger than P(E[λ])");
    }

    /// The mixture's VB iteration written the dense way: `H` formed, 12×12 inverses, and the
    /// posterior outlier probability from the two Gaussian densities (not the log-odds).
    fn dense_mixture_vb(p: &ErrorMatrix, nu: &Vector6, r: &Matrix6, mx: &OutlierMixture, r_is_cov: bool, iterations: u32) -> f64 {
        let sigma = if r_is_cov { r / (1.0 - mx.rate + mx.rate * mx.factor) } else { *r };
        let (lam_ok, lam_out) = (1.0, 1.0 / mx.factor);
        let mut w = (1.0 - mx.rate) * lam_ok + mx.rate * lam_out;
        for _ in 0..iterations {
            let beta = dense_beta(p, nu, &sigma, w);
            // q(λ) ∝ p(λ) λ^{m/2} exp(−λ β/2) at λ = 1 and λ = 1/f
            let g_ok = (1.0 - mx.rate) * lam_ok.powf(3.0) * (-lam_ok * beta / 2.0).exp();
            let g_out = mx.rate * lam_out.powf(3.0) * (-lam_out * beta / 2.0).exp();
            let pi = g_out / (g_ok + g_out);
            w = (1.0 - pi) * lam_ok + pi * lam_out;
        }
        w
    }

    /// The mixture's `expected_precision` (6×6 algebra, log-odds) equals the dense iteration.
    #[test]
    fn mixture_precision_matches_the_dense_iteration() {
        let mut r = pose_cov(0.003, 0.01);
        r[(0, 4)] = 1e-6;
        r[(4, 0)] = 1e-6;
        for (seed, rate, factor, r_is_covariance) in
            [(0, 0.15, 25.0, false), (1, 0.05, 5.0, false), (2, 0.3, 100.0, true), (3, 0.01, 1.5, true)]
        {
            let p = sample_p(seed);
            let mx = OutlierMixture { rate, factor };
            for scale in [0.1, 1.0, 3.0, 8.0] {
                let nu = Vector6::new(0.004, -0.002, 0.001, 0.01, -0.02, 0.005) * scale;
                let t = StudentT { r_is_covariance, max_iterations: 7, tolerance: f64::MIN_POSITIVE, ..StudentT::default() };
                let a = Matrix6::from_fn(|i, j| p[(POSE_ROWS[i], POSE_ROWS[j])]);
                let (w, _) = expected_precision(&a, &nu, &r, &t, &RmekfNoise::Mixture(mx)).unwrap();
                let want = dense_mixture_vb(&p, &nu, &r, &mx, r_is_covariance, 7);
                assert!((w - want).abs() < 1e-10 * want, "ρ = {rate}, f = {factor}, ×{scale}: {w} against dense {want}");
            }
        }
    }

    /// The mixture's limits: a huge innovation is a sure outlier (`E[λ] → 1/f`, `r_scale → f`,
    /// P⁺ the Joseph form at `f Σ`), a zero one a sure ordinary image for a small rate; an
    /// ambiguous one has P⁺ the dense Joseph form at `Σ (1 − π + π f)`.
    #[test]
    fn mixture_limits_and_posterior_mean_noise() {
        let r = pose_cov(0.003, 0.01);
        let p = p0(0.001, 0.01, 0.003, 0.01);
        let mx = OutlierMixture { rate: 0.15, factor: 25.0 };
        let noise = RmekfNoise::Mixture(mx);
        let t = StudentT { max_iterations: 100, tolerance: 1e-12, ..StudentT::default() };
        let typical = Vector6::new(0.003, -0.003, 0.003, 0.01, -0.01, 0.01);
        let huge = robust_update(&p, &(typical * 1e3), &r, None, &t, &noise).unwrap();
        assert!((huge.r_scale - 25.0).abs() < 1e-9 * 25.0, "a 1000σ image: r_scale {}", huge.r_scale);
        let as_linear = linear_update(&p, &(typical * 1e3), &(r * huge.r_scale), None).unwrap();
        assert_eq!(huge.dx, as_linear.dx);
        assert!((huge.p - as_linear.p).abs().max() < 1e-12 * as_linear.p.abs().max(), "a sure outlier: the noise is f Σ");
        let a = Matrix6::from_fn(|i, j| p[(POSE_ROWS[i], POSE_ROWS[j])]);
        let (w0, _) =
            expected_precision(&a, &Vector6::zeros(), &r, &t, &RmekfNoise::Mixture(OutlierMixture { rate: 1e-6, factor: 25.0 }))
                .unwrap();
        assert!((w0 - 1.0).abs() < 1e-5, "no innovation, ρ = 1e-6: E[λ] = {w0}");
        // an ambiguous image: find one with π between 0.2 and 0.8
        let h = pose_h();
        let mut checked = 0;
        for k in 1..=60 {
            let nu = typical * (0.25 * k as f64);
            let up = robust_update(&p, &nu, &r, None, &t, &noise).unwrap();
            let w = 1.0 / up.r_scale;
            let pi = (1.0 - w) / (1.0 - 1.0 / 25.0);
            if !(0.2..0.8).contains(&pi) {
                continue;
            }
            let r_eff = r * up.r_scale;
            let gain = p * h.transpose() * (h * p * h.transpose() + r_eff).try_inverse().unwrap();
            let i_kh = ErrorMatrix::identity() - gain * h;
            let want = i_kh * p * i_kh.transpose() + gain * (r * (1.0 - pi + pi * 25.0)) * gain.transpose();
            assert!((up.p - want).abs().max() < 1e-12 * want.abs().max(), "P⁺ off the dense Joseph form at π = {pi}");
            checked += 1;
        }
        assert!(checked > 0, "no ambiguous innovation in the sweep");
    }

    /// `ρ = 0` is the MEKF: the same filter run agrees with the MEKF over 300 steps.
    #[test]
    fn zero_outlier_rate_is_the_mekf() {
        let mx = OutlierMixture { rate: 0.0, factor: 25.0 };
        let cfg = config().with_rmekf_noise(RmekfNoise::Mixture(mx)).unwrap();
        let (a, b) = paired_with_mekf(&cfg, 11, |k, ra, rb| {
            assert_eq!(ra.nis, rb.nis, "step {k}");
            assert_eq!(rb.r_scale, 1.0);
        });
        assert_eq!(a.state(), b.state());
        assert_eq!(a.covariance(), b.covariance());
    }

    /// ν → ∞ is the MEKF: the same filter run with ν = 1e9 agrees with the MEKF to ~1e-8 σ.
    #[test]
    fn large_dof_is_the_mekf() {
        let cfg = config().with_student_t(StudentT { dof: 1e9, ..StudentT::default() }).unwrap();
        let (a, b) = paired_with_mekf(&cfg, 7, |_, ra, rb| {
            assert!((ra.nis - rb.nis).abs() < 1e-6 * ra.nis.max(1.0));
            assert!((rb.r_scale - 1.0).abs() < 1e-6, "r_scale {}", rb.r_scale);
        });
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
