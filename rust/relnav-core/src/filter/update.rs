//! The measurement update both filters share (the paper's eqs. 18, 19, 42–44).
//!
//! The pose measurement is linear in the error state (`H` a row selection,
//! [`POSE_ROWS`](crate::filter::measurement::POSE_ROWS)), so one update serves both filters: for the UKF the unscented
//! measurement prediction, innovation covariance and cross covariance equal `H P⁻ Hᵀ + R`
//! and `P⁻ Hᵀ` exactly. In order:
//!
//! ```text
//! q_meas ← −q_meas if q_meas · q̂⁻ < 0                      sign flip
//! ν  = [r_meas − r̂⁻, g(q̂⁻* ⊗ q_meas)]                      eq. 18, GRP (a = 1, f = 4)
//! S  = H P⁻ Hᵀ + R,  NIS = νᵀ S⁻¹ ν                        gate against χ²₆(p)
//! K  = P⁻ Hᵀ S⁻¹,  δx = K ν                                eqs. 42–43
//! P⁺ = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ                    Joseph form of eq. 44
//! x̂ ← x̂ ⊞ δx (q̂ ← q̂ ⊗ δq(a)), a ← 0                       reset, eq. 19
//! ```
//!
//! followed by the covariance health check of `P⁺`. `S` is factorised once (Cholesky); the
//! NIS, the gain and the Joseph sum reuse the factor; `P⁺` is exactly symmetric by
//! construction (its lower triangle is evaluated and mirrored).

use nalgebra::{SMatrix, Vector3};

use crate::attitude::{grp_from_quat, quat_conj, quat_from_grp, quat_mul, sign_continuous};
use crate::dynamics::{eidx, ErrorMatrix, ErrorVector, RigidState};
use crate::error::{FilterError, ModelError};
use crate::filter::gate::{lockout_inflation, Gate};
use crate::filter::health::health_factor;
use crate::filter::measurement::{Matrix6, Measurement, Vector6, MEAS_DIM, POSE_ROWS};
use crate::filter::{UpdateReport, GRP_A, GRP_F};
use crate::linalg::{check_finite, cholesky, forward_substitute, inverse_diagonal, mirror_lower, symmetrize, zero};

/// The innovation `ν = [r_meas − r̂, g(q̂* ⊗ q_meas)]` (the paper's eq. 18, written as a
/// body-frame error), after flipping `q_meas` to the side of `q̂` (`q_meas · q̂ ≥ 0`).
pub fn innovation(est: &RigidState, m: &Measurement) -> Vector6 {
    let q_meas = sign_continuous(&(m.q_obs_from_body / m.q_obs_from_body.norm()), &est.q_obs_from_body);
    let dq = quat_mul(&quat_conj(&est.q_obs_from_body), &q_meas);
    let g = grp_from_quat(&dq, GRP_A, GRP_F);
    let dr = m.r_m - est.r_m;
    Vector6::new(dr.x, dr.y, dr.z, g.x, g.y, g.z)
}

/// Result of [`linear_update`].
pub struct LinearUpdate {
    /// The error-state correction `K ν` (zero if rejected).
    pub dx: ErrorVector,
    /// Updated covariance (the prior if rejected).
    pub p: ErrorMatrix,
    /// `νᵀ S⁻¹ ν`.
    pub nis: f64,
    /// Whether applied.
    pub accepted: bool,
    /// The factor `R` was multiplied by (1 for the linear update, and when rejected).
    pub r_scale: f64,
}

/// What the update needs from a pose innovation: `B = P Hᵀ` (12×6), `S = H P Hᵀ + R`,
/// its lower Cholesky factor `L` and the NIS `νᵀ S⁻¹ ν = |L⁻¹ ν|²`.
pub(crate) struct InnovationStatistics {
    pub b: SMatrix<f64, 12, 6>,
    pub s: Matrix6,
    pub l: Matrix6,
    pub nis: f64,
}

/// [`InnovationStatistics`] of a pose innovation (`H` is a row selection, never formed).
#[inline(always)]
pub(crate) fn innovation_statistics(p: &ErrorMatrix, nu: &Vector6, r: &Matrix6) -> Result<InnovationStatistics, FilterError> {
    // P Hᵀ (12×6) and H P Hᵀ (6×6): column/row selection.
    let mut b: SMatrix<f64, 12, 6> = zero();
    for (j, &c) in POSE_ROWS.iter().enumerate() {
        b.data.0[j] = p.data.0[c];
    }
    let mut s = *r;
    for (i, &ri) in POSE_ROWS.iter().enumerate() {
        for j in 0..6 {
            s[(i, j)] += b[(ri, j)];
        }
    }
    let s = symmetrize(&s);
    let l = cholesky(&s)
        .ok_or(FilterError::NotPositiveDefinite { what: "innovation covariance S", min_diagonal: s.diagonal().min() })?;
    // NIS = |y|² with L y = ν
    let nis = forward_substitute(&l, &inverse_diagonal(&l), nu).norm_squared();
    if !nis.is_finite() {
        return Err(ModelError::NonFinite { what: "NIS", index: 0, value: nis }.into());
    }
    Ok(InnovationStatistics { b, s, l, nis })
}

/// The gain `K = B S⁻¹` from `S = L Lᵀ`, by two triangular solves on whole 12-long columns
/// (`Y Lᵀ = B`, then `K L = Y`), which vectorise down the columns; no `S⁻¹` is formed.
#[inline(always)]
#[allow(clippy::needless_range_loop)] // triangular index ranges read clearest with indices
fn gain(b: &SMatrix<f64, 12, 6>, l: &Matrix6) -> SMatrix<f64, 12, 6> {
    let lc = &l.data.0; // lc[c][m] = L(m, c)
    let mut k = b.data.0; // k[c][i] = K(i, c), first Y
                          // column c of B = Σ_{m ≤ c} Y[:, m] L(c, m)
    for c in 0..MEAS_DIM {
        for m in 0..c {
            let (f, ym) = (lc[m][c], k[m]);
            for (x, y) in k[c].iter_mut().zip(ym) {
                *x -= y * f;
            }
        }
        let inv = 1.0 / lc[c][c];
        k[c].iter_mut().for_each(|x| *x *= inv);
    }
    // column c of Y = Σ_{m ≥ c} K[:, m] L(m, c)
    for c in (0..MEAS_DIM).rev() {
        for m in c + 1..MEAS_DIM {
            let (f, km) = (lc[c][m], k[m]);
            for (x, y) in k[c].iter_mut().zip(km) {
                *x -= y * f;
            }
        }
        let inv = 1.0 / lc[c][c];
        k[c].iter_mut().for_each(|x| *x *= inv);
    }
    SMatrix::from_array_storage(nalgebra::ArrayStorage(k))
}

/// The Joseph form `P⁺ = (I − K H) P (I − K H)ᵀ + K R Kᵀ` for any gain `K`, given
/// `B = P Hᵀ` and `S = H P Hᵀ + R`. Multiplied out it is
/// `P − K Bᵀ − B Kᵀ + K S Kᵀ = P + D Kᵀ − K Bᵀ` with `D = K S − B`; relnav evaluates that
/// on the lower triangle rounded out to 2×2 blocks (column pieces of even fixed length,
/// which vectorise into whole two-lane registers; the measurements behind that choice are
/// in docs/filters.md) and mirrors it, so `P⁺` is exactly symmetric. Nothing here assumes
/// `K` is optimal: a gain error `δK` changes `P⁺` by `δK S δKᵀ` only (second order), which is the
/// property the Joseph form is chosen for (`D` ≈ 0 for the optimal gain, and carries its
/// rounding).
#[inline(always)]
pub(crate) fn joseph_update(p: &ErrorMatrix, k: &SMatrix<f64, 12, 6>, b: &SMatrix<f64, 12, 6>, s: &Matrix6) -> ErrorMatrix {
    // D = K S − B, column by column (12-long axpys)
    let (kc, sc) = (&k.data.0, &s.data.0);
    let d = SMatrix::from_array_storage(nalgebra::ArrayStorage(std::array::from_fn(|c| {
        let mut col = b.data.0[c].map(|v| -v);
        for (km, &f) in kc.iter().zip(&sc[c]) {
            for (x, &y) in col.iter_mut().zip(km) {
                *x += y * f;
            }
        }
        col
    })));
    let mut out = *p;
    joseph_block::<0>(&d, k, b, &mut out);
    joseph_block::<2>(&d, k, b, &mut out);
    joseph_block::<4>(&d, k, b, &mut out);
    joseph_block::<6>(&d, k, b, &mut out);
    joseph_block::<8>(&d, k, b, &mut out);
    joseph_block::<10>(&d, k, b, &mut out);
    mirror_lower(&mut out.data.0);
    out
}

/// [`joseph_update`]'s `out += D Kᵀ − K Bᵀ` on columns `R0..R0 + 2`, rows `R0..` (the lower
/// triangle rounded out to 2×2 blocks; the rest is mirrored afterwards).
#[inline(always)]
fn joseph_block<const R0: usize>(
    d: &SMatrix<f64, 12, 6>,
    k: &SMatrix<f64, 12, 6>,
    b: &SMatrix<f64, 12, 6>,
    out: &mut ErrorMatrix,
) {
    let (dc, kc, bc) = (&d.data.0, &k.data.0, &b.data.0); // column-major: x[c][i] = X(i, c)
    for j in R0..R0 + 2 {
        let oj = &mut out.data.0[j];
        for c in 0..MEAS_DIM {
            let (kj, bj) = (kc[c][j], bc[c][j]);
            for ((x, &dv), &kv) in oj[R0..].iter_mut().zip(&dc[c][R0..]).zip(&kc[c][R0..]) {
                *x += dv * kj - kv * bj;
            }
        }
    }
}

/// The Kalman update with the linear pose measurement (the paper's eqs. 42–44):
/// `S = H P Hᵀ + R`, `NIS = νᵀ S⁻¹ ν`, gate, `K = P Hᵀ S⁻¹`, `δx = K ν`, and the Joseph form
/// (see `joseph_update`), exactly symmetric.
#[inline(always)]
pub fn linear_update(p: &ErrorMatrix, nu: &Vector6, r: &Matrix6, gate: Option<f64>) -> Result<LinearUpdate, FilterError> {
    let st = innovation_statistics(p, nu, r)?;
    if let Some(g) = gate {
        if st.nis > g {
            return Ok(LinearUpdate { dx: zero(), p: *p, nis: st.nis, accepted: false, r_scale: 1.0 });
        }
    }
    Ok(apply_update(p, nu, &st, &st.s, st.nis, 1.0))
}

/// The gain and correction (eqs. 42–43) from the statistics `st` of the `R` the gain is
/// computed with, and the Joseph form (eq. 44) for the noise covariance `R_n` given as
/// `s_noise = H P Hᵀ + R_n` (`st.s` itself, the optimal gain's own, in the linear update);
/// `nis` and `r_scale` are reported as given.
#[inline(always)]
pub(crate) fn apply_update(
    p: &ErrorMatrix,
    nu: &Vector6,
    st: &InnovationStatistics,
    s_noise: &Matrix6,
    nis: f64,
    r_scale: f64,
) -> LinearUpdate {
    // K = P Hᵀ S⁻¹ (eq. 42)
    let k = gain(&st.b, &st.l);
    let dx = k * nu;
    LinearUpdate { dx, p: joseph_update(p, &k, &st.b, s_noise), nis, accepted: true, r_scale }
}

/// The reset (the paper's eq. 19): add the correction `δx = [δr, δv, a, δω]` to `s`, the
/// attitude multiplicatively, `q ← q ⊗ δq(a)` with the GRP (`a = 1, f = 4`) error quaternion.
#[inline(always)]
pub(crate) fn reset(s: &RigidState, dx: &ErrorVector) -> RigidState {
    let a: Vector3<f64> = dx.fixed_rows::<3>(eidx::THETA.start).into();
    let q = quat_mul(&s.q_obs_from_body, &quat_from_grp(&a, GRP_A, GRP_F));
    RigidState {
        r_m: s.r_m + dx.fixed_rows::<3>(eidx::R.start),
        v_m_s: s.v_m_s + dx.fixed_rows::<3>(eidx::V.start),
        q_obs_from_body: q / q.norm(),
        omega_b_rad_s: s.omega_b_rad_s + dx.fixed_rows::<3>(eidx::W.start),
    }
}

/// The update all filters share (`m` validated, at time `t_s`): innovation with the sign
/// flip, `update` (the MEKF's and UKF's [`linear_update`], or the robust MEKF's
/// Student-t update, called as `update(P⁻, ν, R, gate)`), [`reset`], health check of the
/// resulting P; then, and only if every step succeeded, the new state, covariance and gate
/// record are written in place.
/// Returns the report and the lower Cholesky factor of the new P (the health check's; the
/// UKF reuses it for its next sigma points).
#[inline(always)]
pub(crate) fn correct_shared(
    state: &mut RigidState,
    p: &mut ErrorMatrix,
    t_s: f64,
    m: &Measurement,
    gate: &mut Gate,
    update: impl FnOnce(&ErrorMatrix, &Vector6, &Matrix6, Option<f64>) -> Result<LinearUpdate, FilterError>,
) -> Result<(UpdateReport, ErrorMatrix), FilterError> {
    let nu = innovation(state, m);
    // R in the filter's error-state axes: rotated with the predicted attitude if the
    // camera gave it in observer axes (measurement module doc), as it is otherwise.
    let r = m.body_covariance(&state.q_obs_from_body);
    let threshold = gate.threshold();
    let up = if gate.locked_out() {
        // Lock-out recovery (gate module doc): the prediction is the suspect, so its
        // covariance is inflated, by at most LOCKOUT_MAX_INFLATION, towards the point where
        // this innovation is consistent (NIS = m), then the measurement is applied ungated.
        let nis = innovation_statistics(p, &nu, &r)?.nis;
        update(&(*p * lockout_inflation(nis)), &nu, &r, None)?
    } else {
        update(p, &nu, &r, threshold)?
    };
    let new_state = if up.accepted { reset(state, &up.dx) } else { *state };
    check_finite("state after update", &new_state.to_vector())?;
    let chol = health_factor("P after update", &up.p)?;
    gate.record(up.nis);
    *state = new_state;
    *p = up.p;
    let report =
        UpdateReport { t_s, nis: up.nis, accepted: up.accepted, gate_threshold: threshold, innovation: nu, r_scale: up.r_scale };
    Ok((report, chol))
}
#[cfg(test)]
mod tests {
    use nalgebra::SMatrix;

    use super::*;
    use crate::attitude::quat_from_rotvec;
    use crate::testkit::sample_state;

    #[test]
    fn linear_update_joseph_equals_textbook_form() {
        // For the optimal gain, the Joseph form equals (I − K H) P; compare against a direct
        // dense evaluation with H formed explicitly.
        let mut p = ErrorMatrix::from_fn(|i, j| ((i * 7 + j * 3) as f64).sin() * 1e-3);
        p = p * p.transpose() + ErrorMatrix::identity() * 1e-4;
        let r = Matrix6::from_diagonal(&Vector6::new(1e-4, 2e-4, 1e-4, 3e-4, 1e-4, 2e-4));
        let nu = Vector6::new(0.01, -0.02, 0.005, 0.01, 0.0, -0.01);
        let up = linear_update(&p, &nu, &r, None).unwrap();
        let mut h = SMatrix::<f64, 6, 12>::zeros();
        for (i, &c) in POSE_ROWS.iter().enumerate() {
            h[(i, c)] = 1.0;
        }
        let s = h * p * h.transpose() + r;
        let k = p * h.transpose() * s.try_inverse().unwrap();
        let a = ErrorMatrix::identity() - k * h;
        let joseph = a * p * a.transpose() + k * r * k.transpose();
        assert!((up.p - joseph).abs().max() < 1e-15, "Joseph form mismatch {:.3e}", (up.p - joseph).abs().max());
        assert!((up.p - a * p).abs().max() < 1e-12, "optimal gain: Joseph = (I − KH)P");
        assert!((up.dx - k * nu).abs().max() < 1e-15);
        let nis = nu.dot(&(s.try_inverse().unwrap() * nu));
        assert!((up.nis - nis).abs() < 1e-9 * nis);
        // gated out: nothing changes
        let g = linear_update(&p, &nu, &r, Some(nis * 0.5)).unwrap();
        assert!(!g.accepted && g.p == p && g.dx == ErrorVector::zeros());
    }

    #[test]
    fn joseph_update_holds_for_any_gain() {
        // The expanded evaluation must equal the dense Joseph product for a gain that is
        // not the optimal one (that is what the Joseph form is for), and be exactly symmetric.
        let mut p = ErrorMatrix::from_fn(|i, j| ((i * 5 + j * 11) as f64).cos() * 1e-3);
        p = p * p.transpose() + ErrorMatrix::identity() * 1e-4;
        let r = Matrix6::from_diagonal(&Vector6::new(2e-4, 1e-4, 3e-4, 1e-4, 2e-4, 1e-4));
        let mut h = SMatrix::<f64, 6, 12>::zeros();
        for (i, &c) in POSE_ROWS.iter().enumerate() {
            h[(i, c)] = 1.0;
        }
        let b = p * h.transpose();
        let s = h * p * h.transpose() + r;
        let k_opt = b * s.try_inverse().unwrap();
        let k = k_opt + SMatrix::<f64, 12, 6>::from_fn(|i, j| 0.05 * ((i + 2 * j) as f64).sin());
        let a = ErrorMatrix::identity() - k * h;
        let dense = a * p * a.transpose() + k * r * k.transpose();
        let got = joseph_update(&p, &k, &b, &s);
        let err = (got - dense).abs().max() / dense.abs().max();
        assert!(err < 1e-13, "joseph_update differs from (I−KH)P(I−KH)ᵀ + KRKᵀ by {err:.3e} (relative)");
        assert_eq!(got, got.transpose(), "joseph_update must be exactly symmetric");
        // and the suboptimal gain gives a larger covariance than the optimal one, by δK S δKᵀ
        let dk = k - k_opt;
        let excess = got - joseph_update(&p, &k_opt, &b, &s) - dk * s * dk.transpose();
        assert!(
            excess.abs().max() < 1e-13 * dense.abs().max(),
            "P⁺(K) − P⁺(K*) should be δK S δKᵀ, off by {:.3e}",
            excess.abs().max()
        );
    }

    #[test]
    fn innovation_flips_quaternion_sign() {
        let s = sample_state(Vector3::zeros());
        let dq = quat_from_rotvec(&Vector3::new(0.01, -0.02, 0.03));
        let qm = quat_mul(&s.q_obs_from_body, &dq);
        let m1 = Measurement::new(0.0, s.r_m, qm, Matrix6::identity()).unwrap();
        let m2 = Measurement::new(0.0, s.r_m, -qm, Matrix6::identity()).unwrap();
        let a = innovation(&s, &m1);
        let b = innovation(&s, &m2);
        assert_eq!(a, b, "q and −q must give the same residual");
        let th = Vector3::new(a[3], a[4], a[5]);
        let want = Vector3::new(0.01, -0.02, 0.03);
        // |g| = 4 tan(|δθ|/4) = |δθ| (1 + |δθ|²/48 + ...)
        assert!((th - want).norm() < want.norm().powi(3) / 40.0, "GRP(a=1,f=4) ≈ δθ, got {th:?}");
    }
}
