//! Consistency statistics of the filters: the estimation error on the error state, the
//! normalised estimation error squared (NEES), and the chi-square distribution (CDF and
//! quantile) used for the NIS gate and for NEES/NIS bands.
//!
//! The chi-square functions are written here rather than taken from `statrs`: measured
//! side by side (docs/filters.md), `statrs` 0.19's `ChiSquared::inverse_cdf` ends its root
//! search early, up to 1.7e-10 relative off (dof 2, p = 0.95, whose exact quantile is
//! `−2 ln 0.05`) and 2.4e-11 at the gate's χ²₆(0.999), which would fail the 1e-10 scipy
//! cross-check of the Python tests and move the gate threshold; this Newton iteration
//! ends with `cdf(quantile(p)) − p` below 1.2e-14 on that grid. The quantile is computed
//! once per filter configuration, so its speed does not matter.
//!
//! `ln Γ` is Lanczos (g = 7, 9 terms); the regularised incomplete gamma `P(a, x)` its
//! series below `x = a + 1` and a Lentz continued fraction above; the quantile a
//! Wilson–Hilferty start refined by bisection-safeguarded Newton.

use crate::attitude::attitude_error;
use crate::dynamics::{eidx, ErrorMatrix, ErrorVector, RigidState};
use crate::error::FilterError;
use crate::linalg::{check_finite, cholesky, cholesky_solve, zero};

/// The estimation error `δx = [r − r̂, v − v̂, δθ, ω − ω̂]` of `est` against `truth`, with
/// `q_true = q̂ ⊗ exp(δθ)`.
pub fn error_state(est: &RigidState, truth: &RigidState) -> ErrorVector {
    let mut e: ErrorVector = zero();
    e.fixed_rows_mut::<3>(eidx::R.start).copy_from(&(truth.r_m - est.r_m));
    e.fixed_rows_mut::<3>(eidx::V.start).copy_from(&(truth.v_m_s - est.v_m_s));
    e.fixed_rows_mut::<3>(eidx::THETA.start).copy_from(&attitude_error(&est.q_obs_from_body, &truth.q_obs_from_body));
    e.fixed_rows_mut::<3>(eidx::W.start).copy_from(&(truth.omega_b_rad_s - est.omega_b_rad_s));
    e
}

/// Normalised estimation error squared, `NEES = δxᵀ P⁻¹ δx` (12 dof for a consistent
/// filter: its mean over runs is 12), with `δx` from [`error_state`].
pub fn nees(est: &RigidState, p: &ErrorMatrix, truth: &RigidState) -> Result<f64, FilterError> {
    check_finite("P", p)?;
    let e = error_state(est, truth);
    check_finite("estimation error", &e)?;
    let l = cholesky(p).ok_or(FilterError::NotPositiveDefinite { what: "P", min_diagonal: p.diagonal().min() })?;
    Ok(e.dot(&cholesky_solve(&l, &e)))
}

/// `ln Γ(x)` for `x > 0` (Lanczos, g = 7, 9 terms; relative error ~1e-15).
fn ln_gamma(x: f64) -> f64 {
    const G: f64 = 7.0;
    const C: [f64; 9] = [
        0.999_999_999_999_809_9,
        676.520_368_121_885_1,
        -1_259.139_216_722_402_8,
        771.323_428_777_653_1,
        -176.615_029_162_140_6,
        12.507_343_278_686_905,
        -0.138_571_095_265_720_12,
        9.984_369_578_019_572e-6,
        1.505_632_735_149_311_6e-7,
    ];
    if x < 0.5 {
        // reflection: Γ(x) Γ(1 − x) = π / sin(πx)
        return (std::f64::consts::PI / (std::f64::consts::PI * x).sin()).ln() - ln_gamma(1.0 - x);
    }
    let x = x - 1.0;
    let mut a = C[0];
    let t = x + G + 0.5;
    for (i, c) in C.iter().enumerate().skip(1) {
        a += c / (x + i as f64);
    }
    0.5 * (2.0 * std::f64::consts::PI).ln() + (x + 0.5) * t.ln() - t + a.ln()
}

/// Regularised lower incomplete gamma `P(a, x) = γ(a, x) / Γ(a)`, `a > 0`, `x ≥ 0`:
/// its power series below `x = a + 1`, the Lentz continued fraction for `Q = 1 − P` above.
fn gamma_p(a: f64, x: f64) -> f64 {
    if x <= 0.0 {
        return 0.0;
    }
    let log_prefactor = -x + a * x.ln() - ln_gamma(a);
    if x < a + 1.0 {
        let mut term = 1.0 / a;
        let mut sum = term;
        let mut n = a;
        for _ in 0..10_000 {
            n += 1.0;
            term *= x / n;
            sum += term;
            if term.abs() < sum.abs() * 1e-17 {
                break;
            }
        }
        (sum * log_prefactor.exp()).min(1.0)
    } else {
        let tiny = 1e-300;
        let mut b = x + 1.0 - a;
        let mut c = 1.0 / tiny;
        let mut d = 1.0 / b;
        let mut h = d;
        for i in 1..10_000 {
            let an = -(i as f64) * (i as f64 - a);
            b += 2.0;
            d = an * d + b;
            if d.abs() < tiny {
                d = tiny;
            }
            c = b + an / c;
            if c.abs() < tiny {
                c = tiny;
            }
            d = 1.0 / d;
            let delta = d * c;
            h *= delta;
            if (delta - 1.0).abs() < 1e-16 {
                break;
            }
        }
        (1.0 - log_prefactor.exp() * h).max(0.0)
    }
}

/// Chi-square CDF with `dof` degrees of freedom.
pub fn chi2_cdf(x: f64, dof: f64) -> f64 {
    gamma_p(0.5 * dof, 0.5 * x)
}

/// Chi-square quantile (inverse CDF): the `x` with `P(χ²_dof ≤ x) = p`, for `p ∈ (0, 1)`,
/// `dof > 0` (NaN otherwise). Wilson–Hilferty start, then bisection-safeguarded Newton to
/// ~1e-14 relative. Used for the NIS gate (dof 6) and for NEES bands in tests.
pub fn chi2_quantile(p: f64, dof: f64) -> f64 {
    if !(p > 0.0 && p < 1.0 && dof > 0.0 && dof.is_finite()) {
        return f64::NAN;
    }
    let k = dof;
    // Wilson–Hilferty: (x/k)^(1/3) ~ N(1 − 2/(9k), 2/(9k)); z from a rational approximation.
    let z = normal_quantile(p);
    let h = 2.0 / (9.0 * k);
    let mut x = (k * (1.0 - h + z * h.sqrt()).powi(3)).max(1e-8);
    // bracket
    let (mut lo, mut hi) = (0.0_f64, x.max(1.0));
    while chi2_cdf(hi, k) < p {
        lo = hi;
        hi *= 2.0;
    }
    let ln_norm = 0.5 * k * std::f64::consts::LN_2 + ln_gamma(0.5 * k);
    for _ in 0..200 {
        let f = chi2_cdf(x, k) - p;
        if f > 0.0 {
            hi = x;
        } else {
            lo = x;
        }
        let pdf = ((0.5 * k - 1.0) * x.ln() - 0.5 * x - ln_norm).exp();
        let mut next = x - f / pdf;
        if !(next > lo && next < hi && next.is_finite()) {
            next = 0.5 * (lo + hi);
        }
        if (next - x).abs() <= 1e-15 * x.abs() {
            x = next;
            break;
        }
        x = next;
    }
    x
}

/// Standard normal quantile (Acklam's rational approximation, ~1e-9; only a start value).
fn normal_quantile(p: f64) -> f64 {
    const A: [f64; 6] = [
        -3.969683028665376e1,
        2.209460984245205e2,
        -2.759285104469687e2,
        1.38357751867269e2,
        -3.066479806614716e1,
        2.506628277459239,
    ];
    const B: [f64; 5] =
        [-5.447609879822406e1, 1.615858368580409e2, -1.556989798598866e2, 6.680131188771972e1, -1.328068155288572e1];
    const C: [f64; 6] = [
        -7.784894002430293e-3,
        -3.223964580411365e-1,
        -2.400758277161838,
        -2.549732539343734,
        4.374664141464968,
        2.938163982698783,
    ];
    const D: [f64; 4] = [7.784695709041462e-3, 3.224671290700398e-1, 2.445134137142996, 3.754408661907416];
    let pl = 0.02425;
    if p < pl {
        let q = (-2.0 * p.ln()).sqrt();
        (((((C[0] * q + C[1]) * q + C[2]) * q + C[3]) * q + C[4]) * q + C[5])
            / ((((D[0] * q + D[1]) * q + D[2]) * q + D[3]) * q + 1.0)
    } else if p <= 1.0 - pl {
        let q = p - 0.5;
        let r = q * q;
        (((((A[0] * r + A[1]) * r + A[2]) * r + A[3]) * r + A[4]) * r + A[5]) * q
            / (((((B[0] * r + B[1]) * r + B[2]) * r + B[3]) * r + B[4]) * r + 1.0)
    } else {
        -normal_quantile(1.0 - p)
    }
}
#[cfg(test)]
mod tests {
    use nalgebra::Vector3;

    use super::*;
    use crate::attitude::{quat_from_rotvec, quat_mul};
    use crate::testkit::sample_state;

    #[test]
    fn val_chi2_quantiles_against_tables() {
        // Reference values: scipy.stats.chi2.ppf (also cross-checked in tests/test_filters.py).
        let cases = [
            (0.99, 6.0, 16.811_893_829_770_927),
            (0.999, 6.0, 22.457_744_484_825_323),
            (0.95, 3.0, 7.814_727_903_251_179),
            (0.5, 1.0, 0.454_936_423_119_572),
            (0.025, 1200.0, 1_105.889_881_156_058),
            (0.975, 1200.0, 1_297.898_276_336_809_9),
            (0.001, 2.0, 0.002_001_000_667_167_068),
            (0.025, 600.0, 534.018_550_465_932_7),
        ];
        for (p, k, want) in cases {
            let got = chi2_quantile(p, k);
            assert!(((got - want) / want).abs() < 1e-10, "chi2_quantile({p}, {k}) = {got}, expected {want}");
            let back = chi2_cdf(got, k);
            assert!((back - p).abs() < 1e-12, "cdf(quantile) = {back}, expected {p}");
        }
        assert!(chi2_quantile(1.0, 6.0).is_nan() && chi2_quantile(0.5, 0.0).is_nan());
    }

    #[test]
    fn nees_of_exact_estimate_is_zero_and_scales() {
        let s = sample_state(Vector3::new(0.1, 0.0, 0.0));
        let p = ErrorMatrix::identity() * 0.01;
        assert!(nees(&s, &p, &s).unwrap() < 1e-25, "NEES of the truth itself should be ~0");
        let mut t = s;
        t.r_m.x += 0.1;
        t.q_obs_from_body = quat_mul(&s.q_obs_from_body, &quat_from_rotvec(&Vector3::new(0.0, 0.2, 0.0)));
        let n = nees(&s, &p, &t).unwrap();
        assert!((n - (0.01 + 0.04) / 0.01).abs() < 1e-9, "NEES = {n}");
        assert!(matches!(nees(&s, &(-p), &t), Err(FilterError::NotPositiveDefinite { .. })));
    }
}
