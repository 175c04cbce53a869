//! The discretisation of the error dynamics over one step (the paper's eqs. 29–30): the
//! state transition `Φ ≈ exp(F dt)` and the discrete process noise
//! `Qd = ∫₀^dt Φ(s) G Qc Gᵀ Φ(s)ᵀ ds`, from the column powers of the error-state Jacobian
//! `F` computed on its 3×3 block structure (no 12×12 products, no 24×24 exponential), and
//! the structured `Φ P Φᵀ`.
//!
//! * Process noise (the paper's eqs. 62–64): white force noise of PSD `Wc1` (N²·s, observer
//!   axes) on `v'`, white torque noise of PSD `Wc2` (N²·m²·s, body axes) on `ω'`,
//!   uncorrelated: [`ProcessNoise`](crate::filter::discretize::ProcessNoise).
//! * `Φ`: the series `Σ_{k ≤ PHI_ORDER} dt^k/k! F^k` on the `δθ, δω` columns (the `δr, δv`
//!   columns are exact): [`transition_and_noise`](crate::filter::discretize::transition_and_noise).
//! * `Qd`: the same powers, each row block kept to the same relative order: [`process_noise`](crate::filter::discretize::process_noise).
//!
//! Both are checked against a Van Loan 24×24 matrix exponential in the tests, and their
//! errors shown to shrink at the orders of the truncations.

use nalgebra::{Matrix3, SMatrix};

use crate::dynamics::{ErrorMatrix, Inputs, RigidBody, RigidState};
use crate::filter::config::FilterConfig;
use crate::linalg::{mirror_lower, symmetrize, zero};

/// The continuous noise intensities as the error dynamics see them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProcessNoise {
    /// PSD of the acceleration noise on `δv'`, observer axes: `Wc1 / m²` (m²/s³).
    pub accel_psd: Matrix3<f64>,
    /// PSD of the angular-acceleration noise on `δω'`, body axes: `J⁻¹ Wc2 J⁻¹` (rad²/s³).
    pub ang_accel_psd: Matrix3<f64>,
}

impl ProcessNoise {
    /// From the configured force and torque PSDs (eqs. 7, 9, 62–64).
    pub fn from_config(c: &FilterConfig) -> Self {
        let m = c.body.mass_kg();
        let jinv = c.body.inertia_inv();
        Self {
            accel_psd: c.force_psd_n2_s / (m * m),
            ang_accel_psd: symmetrize(&(jinv * c.torque_psd_n2m2_s * jinv.transpose())),
        }
    }
}

/// Order of the truncated series for `Φ = exp(F dt)` (see [`transition_and_noise`]).
pub const PHI_ORDER: usize = 3;

/// Terms beyond the first kept per row block of `Φ(s) B` inside the `Qd` integral (see
/// [`process_noise`]): each block's relative truncation error is `(|ω| s)^(QD_ORDER+1)`.
pub const QD_ORDER: usize = 2;

/// Powers of `F` the `Qd` series needs: up to `FIRST_NONZERO_W[δr] + QD_ORDER`.
const QD_POWERS: usize = 3 + QD_ORDER + 1;

/// A 12×3 column block of `F^k` as its four 3×3 row blocks `[δr, δv, δθ, δω]`.
type Col = [Matrix3<f64>; 4];

/// For the ω columns: the smallest `k` with `(F^k)[group, ω] ≠ 0`, per row group
/// `[δr, δv, δθ, δω]` (the chain `δω → δθ → δv → δr` of F). Tested in `jacobian_has_the_assumed_sparsity`.
const FIRST_NONZERO_W: [usize; 4] = [3, 2, 1, 0];

/// The non-trivial 3×3 blocks of the error-state Jacobian (`dynamics::error_jacobian`):
///
/// ```text
///        δr  δv  δθ  δω
/// δr' [  0   I   0   0 ]
/// δv' [  0   0   C   0 ]     C = −R(q)[f_B×]/m
/// δθ' [  0   0   W   I ]     W = −[ω×]
/// δω' [  0   0   D   E ]     D = J⁻¹[(Rᵀτ_O)×],  E = J⁻¹([(Jω)×] − [ω×]J)
/// ```
#[derive(Clone, Copy, Debug)]
struct JacobianBlocks {
    c: Matrix3<f64>,
    w: Matrix3<f64>,
    d: Matrix3<f64>,
    e: Matrix3<f64>,
    /// `C ≠ 0` (a body-frame force acts): attitude errors leak into `δv`, `δr`. Without it
    /// the `δr, δv` rows of every `F^k[:, θω]` are exactly zero and are skipped.
    coupled: bool,
    /// `D ≠ 0` (an observer-frame torque acts); skipped when zero, as it is for thrusters.
    has_d: bool,
}

impl JacobianBlocks {
    #[inline(always)]
    fn new(body: &RigidBody, state: &RigidState, u: &Inputs) -> Self {
        let f = body.error_jacobian(state, u);
        let c: Matrix3<f64> = f.fixed_view::<3, 3>(3, 6).into();
        let d: Matrix3<f64> = f.fixed_view::<3, 3>(9, 6).into();
        Self {
            c,
            w: f.fixed_view::<3, 3>(6, 6).into(),
            d,
            e: f.fixed_view::<3, 3>(9, 9).into(),
            coupled: c != zero::<3, 3>(),
            has_d: d != zero::<3, 3>(),
        }
    }

    /// `F X` for a 12×3 block `X`, using the sparsity above (when not `coupled`, `X`'s
    /// `δr, δv` rows are zero and stay zero).
    #[inline(always)]
    fn apply(&self, x: &Col) -> Col {
        let wt = self.w * x[2] + x[3];
        let wo = if self.has_d { self.d * x[2] + self.e * x[3] } else { self.e * x[3] };
        if self.coupled {
            [x[1], self.c * x[2], wt, wo]
        } else {
            [zero(), zero(), wt, wo]
        }
    }

    /// `[X, F X, F² X, …, F^(K−1) X]` for `X` = [`seed`]`(group)`, the columns of error group
    /// `group` (2: `δθ`, 3: `δω`).
    #[inline(always)]
    fn powers<const K: usize>(&self, group: usize) -> [Col; K] {
        self.powers_upto(group, K)
    }

    /// As [`JacobianBlocks::powers`] but only the first `n ≤ K` are computed (the rest zero).
    /// The first powers are written down rather than multiplied out: `F X` is column block
    /// `group` of `F`, and for `δω` also `F² X = [0, C, W + E, D + E²]`, so no product with a
    /// zero or identity block of the seed is evaluated (the same numbers as [`Self::apply`]).
    #[inline(always)]
    fn powers_upto<const K: usize>(&self, group: usize, n: usize) -> [Col; K] {
        let n = n.min(K);
        let mut p = [[zero(); 4]; K];
        p[0] = seed(group);
        let c = if self.coupled { self.c } else { zero() };
        let d = if self.has_d { self.d } else { zero() };
        let written = match group {
            2 if n > 1 => {
                p[1] = [zero(), c, self.w, d];
                2
            }
            3 if n > 2 => {
                p[1] = [zero(), zero(), Matrix3::identity(), self.e];
                p[2] = [zero(), c, self.w + self.e, d + self.e * self.e];
                3
            }
            _ => 1,
        };
        for k in written..n {
            p[k] = self.apply(&p[k - 1]);
        }
        p
    }

    /// How many ω-column powers the `Qd` series needs: up to `f_g + QD_ORDER` over the row
    /// groups present (all four when coupled, else `δθ, δω`).
    fn qd_powers_needed(&self) -> usize {
        let first_group = if self.coupled { 0 } else { 2 };
        FIRST_NONZERO_W[first_group] + QD_ORDER + 1
    }
}

/// The seed `F⁰ [cols of group g]` (identity in row block `g`).
fn seed(group: usize) -> Col {
    let mut c = [zero(); 4];
    c[group] = Matrix3::identity();
    c
}

/// `1/k!` for `k = 0..=9`.
const INV_FACT: [f64; 10] =
    [1.0, 1.0, 0.5, 1.0 / 6.0, 1.0 / 24.0, 1.0 / 120.0, 1.0 / 720.0, 1.0 / 5040.0, 1.0 / 40320.0, 1.0 / 362880.0];

/// `1 / (i! j! (i + j + 1))`: the `Qd` series coefficients without their `dt^(i+j+1)`.
const QD_COEF: [[f64; QD_POWERS]; QD_POWERS] = {
    let mut c = [[0.0; QD_POWERS]; QD_POWERS];
    let mut i = 0;
    while i < QD_POWERS {
        let mut j = 0;
        while j < QD_POWERS {
            c[i][j] = INV_FACT[i] * INV_FACT[j] / (i + j + 1) as f64;
            j += 1;
        }
        i += 1;
    }
    c
};

/// The discrete process noise `Qd = ∫₀^dt Φ(s) G Qc Gᵀ Φ(s)ᵀ ds` (eq. 29's noise term).
///
/// * Force channel (white acceleration `Qa` on `δv'`): exact,
///   `[[Qa dt³/3, Qa dt²/2], [Qa dt²/2, Qa dt]]` on `(δr, δv)`, since `F²` vanishes on the
///   `δv` columns.
/// * Torque channel (white angular acceleration `Qω` on `δω'`): `Φ(s) B = Σᵢ s^i/i! Bᵢ`,
///   `Bᵢ = F^i B` (the ω columns). Row block `g` of `Bᵢ` vanishes for `i < f_g`
///   ([`FIRST_NONZERO_W`]: the chain `δω → δθ → δv → δr`); keeping `i ∈ [f_g, f_g + K]`
///   (`K` = [`QD_ORDER`]) in every row block and integrating the product exactly,
///   `Qd[a, b] = Σᵢ Σⱼ dt^{i+j+1} / (i! j! (i+j+1)) Bᵢ[a] Qω Bⱼ[b]ᵀ`, gives every block the
///   same relative accuracy `(|ω| dt)^(K+1)`.
#[inline(always)]
fn noise_from_powers(b: &[Col; QD_POWERS], coupled: bool, noise: &ProcessNoise, dt_s: f64) -> ErrorMatrix {
    const K: usize = QD_ORDER;
    let mut dt_pow = [1.0; 2 * QD_POWERS];
    for k in 1..dt_pow.len() {
        dt_pow[k] = dt_pow[k - 1] * dt_s;
    }
    let coef = |i: usize, j: usize| dt_pow[i + j + 1] * QD_COEF[i][j];
    // Without a body force the δr, δv rows of every Bᵢ vanish: only δθ, δω blocks remain.
    let first_group = if coupled { 0 } else { 2 };
    // L[i][a] = Bᵢ[a] Qω
    let mut l = [[zero(); 4]; QD_POWERS];
    for ga in first_group..4 {
        let fa = FIRST_NONZERO_W[ga];
        for i in fa..=fa + K {
            l[i][ga] = b[i][ga] * noise.ang_accel_psd;
        }
    }
    let mut qd: ErrorMatrix = zero();
    for gb in first_group..4 {
        let fb = FIRST_NONZERO_W[gb];
        // G[i] = Σⱼ c_ij Bⱼ[b] for every i some a ≤ b needs: i ∈ [f_b, f_first + K]
        let i_max = FIRST_NONZERO_W[first_group] + K;
        let mut g = [zero(); QD_POWERS];
        for (i, gi) in g.iter_mut().enumerate().take(i_max + 1).skip(fb) {
            for (j, bj) in b.iter().enumerate().take(fb + K + 1).skip(fb) {
                *gi += bj[gb] * coef(i, j);
            }
        }
        for ga in first_group..=gb {
            let fa = FIRST_NONZERO_W[ga];
            let mut blk = zero();
            for i in fa..=fa + K {
                blk += l[i][ga] * g[i].transpose();
            }
            if ga == gb {
                blk = symmetrize(&blk);
            }
            qd.fixed_view_mut::<3, 3>(3 * ga, 3 * gb).copy_from(&blk);
            if ga != gb {
                qd.fixed_view_mut::<3, 3>(3 * gb, 3 * ga).copy_from(&blk.transpose());
            }
        }
    }
    let qa = &noise.accel_psd;
    let (dt, dt2, dt3) = (dt_s, dt_s * dt_s, dt_s * dt_s * dt_s);
    let mut rr = qd.fixed_view_mut::<3, 3>(0, 0);
    rr += qa * (dt3 / 3.0);
    let mut rv = qd.fixed_view_mut::<3, 3>(0, 3);
    rv += qa * (dt2 / 2.0);
    let mut vr = qd.fixed_view_mut::<3, 3>(3, 0);
    vr += qa * (dt2 / 2.0);
    let mut vv = qd.fixed_view_mut::<3, 3>(3, 3);
    vv += qa * dt;
    qd
}

/// The state transition matrix of one step, stored by its structure: `Φ = T + Φₐ [0 I]`
/// with `T = [[I, dt I, 0, 0], [0, I, 0, 0], 0, 0]` (the exact `δr, δv` columns) and `Φₐ`
/// the 12×6 `δθ, δω` columns.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition {
    /// Step length (s).
    pub dt_s: f64,
    /// Columns `δθ, δω` of `Φ` (12×6).
    pub att_cols: SMatrix<f64, 12, 6>,
}

impl Transition {
    /// The dense 12×12 `Φ`.
    pub fn matrix(&self) -> ErrorMatrix {
        let mut phi = ErrorMatrix::identity();
        phi.fixed_view_mut::<3, 3>(0, 3).copy_from(&(Matrix3::identity() * self.dt_s));
        phi.fixed_columns_mut::<6>(6).copy_from(&self.att_cols);
        phi
    }

    /// `Φ P Φᵀ`, using the structure: `M = Φ P = T P + Φₐ P[θω, :]`, then
    /// `M Φᵀ = M Tᵀ + M[:, θω] Φₐᵀ`, its lower triangle mirrored so that the result is
    /// exactly symmetric. When `Φₐ`'s `δr, δv` rows are zero (no body force) the products
    /// run over its `δθ, δω` rows only. The inner loops are fixed-length axpys down
    /// contiguous columns, which the compiler vectorises.
    pub fn propagate_covariance(&self, p: &ErrorMatrix) -> ErrorMatrix {
        if self.att_cols.data.0.iter().all(|col| col[..6].iter().all(|&v| v == 0.0)) {
            self.propagate_covariance_rows::<6>(p)
        } else {
            self.propagate_covariance_rows::<0>(p)
        }
    }

    /// [`Transition::propagate_covariance`] with `Φₐ` zero above row `R0`.
    #[inline(always)]
    #[allow(clippy::needless_range_loop)] // block-index arithmetic reads better with indices
    fn propagate_covariance_rows<const R0: usize>(&self, p: &ErrorMatrix) -> ErrorMatrix {
        let dt = self.dt_s;
        let a = &self.att_cols.data.0; // a[c][i] = Φₐ(i, c)
                                       // M = T P + Φₐ P[θω, :], column by column (T: δr ← δr + dt δv, δv ← δv, δθω ← 0).
        let mut m = [[0.0_f64; 12]; 12];
        for (mj, pj) in m.iter_mut().zip(p.data.0.iter()) {
            for i in 0..3 {
                mj[i] = pj[i] + dt * pj[3 + i];
                mj[3 + i] = pj[3 + i];
            }
            for (ac, &s) in a.iter().zip(&pj[6..]) {
                for (x, &y) in mj[R0..].iter_mut().zip(&ac[R0..]) {
                    *x += y * s;
                }
            }
        }
        // M Φᵀ: column j is M Tᵀ's column j plus Σ_c M[:, 6+c] Φₐ(j, c) (zero for j < R0).
        let mut out = zero::<12, 12>();
        let oc = &mut out.data.0;
        for j in 0..12 {
            let oj = &mut oc[j];
            match j {
                0..=2 => {
                    for i in 0..12 {
                        oj[i] = m[j][i] + dt * m[j + 3][i];
                    }
                }
                3..=5 => *oj = m[j],
                _ => {}
            }
            // (only the lower triangle, rounded out to 4×4 blocks, is needed: it is mirrored)
            if j >= R0 {
                match j / 4 {
                    0 => add_att_columns::<0>(a, &m, oj, j),
                    1 => add_att_columns::<4>(a, &m, oj, j),
                    _ => add_att_columns::<8>(a, &m, oj, j),
                }
            }
        }
        mirror_lower(oc);
        out
    }
}

/// `out_j[ROW0..] += Σ_c M[ROW0.., 6+c] Φₐ(j, c)`: the `Φₐᵀ` part of column `j` of `M Φᵀ`.
#[inline(always)]
fn add_att_columns<const ROW0: usize>(a: &[[f64; 12]; 6], m: &[[f64; 12]; 12], oj: &mut [f64; 12], j: usize) {
    for (ac, mc) in a.iter().zip(&m[6..]) {
        let f = ac[j];
        for (x, &y) in oj[ROW0..].iter_mut().zip(&mc[ROW0..]) {
            *x += y * f;
        }
    }
}

/// State transition `Φ ≈ exp(F dt)` (in its structured form, [`Transition`]) and discrete
/// process noise `Qd` of the error state over one step of `dt_s`, with `F` the Jacobian at
/// `state` and `u` (the paper's eqs. 29–30).
///
/// Both come from the column powers `F^k [δθ cols]`, `F^k [δω cols]`, computed with the block
/// sparsity of `F` (3×3 products only; no 12×12 products, no 24×24 exponential):
/// `Φ[:, θω] = Σ_{k ≤ PHI_ORDER} dt^k/k! F^k[:, θω]` with [`PHI_ORDER`] = 3; the `δr, δv`
/// columns of `Φ` are exact (`F²` vanishes on them); `Qd` as in [`process_noise`]. The
/// truncation errors are of order `(‖F‖ dt)⁴/4!` in `Φ` and, relative, `(‖F‖ dt)³` in `Qd`
/// ([`QD_ORDER`] = 2). Against a Van Loan 24×24 matrix exponential at dt = 10 ms (the
/// tests): `Φ` to 1.2e-11 and `Qd` to 1.2e-9 relative at |ω| = 0.1 rad/s, 1.4e-9 and 5e-8
/// at 1.4 rad/s.
#[allow(clippy::needless_range_loop)] // block-index arithmetic reads better with indices
#[inline(always)]
pub fn transition_and_noise(
    body: &RigidBody,
    state: &RigidState,
    u: &Inputs,
    noise: &ProcessNoise,
    dt_s: f64,
) -> (Transition, ErrorMatrix) {
    let blocks = JacobianBlocks::new(body, state, u);
    let a = blocks.powers::<{ PHI_ORDER + 1 }>(2);
    let b = blocks.powers_upto::<QD_POWERS>(3, blocks.qd_powers_needed().max(PHI_ORDER + 1));
    let mut att = [[zero(); 4]; 2];
    let mut c = 1.0;
    for k in 0..=PHI_ORDER {
        for g in 0..4 {
            att[0][g] += a[k][g] * c;
            att[1][g] += b[k][g] * c;
        }
        c *= dt_s / (k + 1) as f64;
    }
    let mut att_cols: SMatrix<f64, 12, 6> = zero();
    for g in 0..4 {
        att_cols.fixed_view_mut::<3, 3>(3 * g, 0).copy_from(&att[0][g]);
        att_cols.fixed_view_mut::<3, 3>(3 * g, 3).copy_from(&att[1][g]);
    }
    (Transition { dt_s, att_cols }, noise_from_powers(&b, blocks.coupled, noise, dt_s))
}

/// Discrete process noise `Qd` alone (the UKF's additive noise); identical to the `Qd` of
/// [`transition_and_noise`]. See `noise_from_powers` for the formula.
#[inline(always)]
pub fn process_noise(body: &RigidBody, state: &RigidState, u: &Inputs, noise: &ProcessNoise, dt_s: f64) -> ErrorMatrix {
    let blocks = JacobianBlocks::new(body, state, u);
    noise_from_powers(&blocks.powers_upto::<QD_POWERS>(3, blocks.qd_powers_needed()), blocks.coupled, noise, dt_s)
}
#[cfg(test)]
mod tests {
    use nalgebra::{SMatrix, Vector3};

    use super::*;
    use crate::testkit::{sample_state, spheres};

    /// `exp(M)` by scaling and squaring with a degree-24 Taylor series (test reference only).
    fn expm<const N: usize>(m: &SMatrix<f64, N, N>) -> SMatrix<f64, N, N> {
        let norm = m.abs().row_sum().max();
        let s = if norm > 0.5 { (norm / 0.5).log2().ceil() as i32 } else { 0 };
        let a = m / 2f64.powi(s);
        let mut term = SMatrix::<f64, N, N>::identity();
        let mut sum = term;
        for k in 1..=24 {
            term = term * a / k as f64;
            sum += term;
        }
        for _ in 0..s {
            sum = sum * sum;
        }
        sum
    }

    /// Van Loan (1978): with `M = [[−F, G Qc Gᵀ], [0, Fᵀ]] dt`, `exp(M) = [[·, Φ⁻¹ Qd], [0, Φᵀ]]`.
    fn van_loan(f: &ErrorMatrix, gqg: &ErrorMatrix, dt: f64) -> (ErrorMatrix, ErrorMatrix) {
        let mut m = SMatrix::<f64, 24, 24>::zeros();
        m.fixed_view_mut::<12, 12>(0, 0).copy_from(&(-f * dt));
        m.fixed_view_mut::<12, 12>(0, 12).copy_from(&(gqg * dt));
        m.fixed_view_mut::<12, 12>(12, 12).copy_from(&(f.transpose() * dt));
        let e = expm(&m);
        let phi: ErrorMatrix = e.fixed_view::<12, 12>(12, 12).transpose();
        let qd = phi * e.fixed_view::<12, 12>(0, 12);
        (phi, qd)
    }

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn jacobian_has_the_assumed_sparsity() {
        let body = spheres();
        let u = Inputs {
            force_body_n: Vector3::new(0.112, -0.05, 0.02),
            torque_body_nm: Vector3::new(0.01, 0.0, -0.004),
            force_obs_n: Vector3::new(1e-4, 2e-4, -1e-4),
            torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3),
        };
        let s = sample_state(Vector3::new(0.4, -0.3, 0.25));
        let f = body.error_jacobian(&s, &u);
        let b = JacobianBlocks::new(&body, &s, &u);
        // Rebuild F from the blocks and the structural identities; it must be F exactly.
        let mut g = ErrorMatrix::zeros();
        g.fixed_view_mut::<3, 3>(0, 3).copy_from(&Matrix3::identity());
        g.fixed_view_mut::<3, 3>(3, 6).copy_from(&b.c);
        g.fixed_view_mut::<3, 3>(6, 6).copy_from(&b.w);
        g.fixed_view_mut::<3, 3>(6, 9).copy_from(&Matrix3::identity());
        g.fixed_view_mut::<3, 3>(9, 6).copy_from(&b.d);
        g.fixed_view_mut::<3, 3>(9, 9).copy_from(&b.e);
        assert_eq!(f, g, "error_jacobian has blocks outside the structure transition_and_noise assumes");
        // and apply() is F X
        let x = SMatrix::<f64, 12, 3>::from_fn(|i, j| (i as f64 * 0.37 + j as f64 * 1.3).sin());
        let xb: Col = [0, 1, 2, 3].map(|g| x.fixed_rows::<3>(3 * g).into());
        let fx = f * x;
        let got = b.apply(&xb);
        for g in 0..4 {
            assert!((got[g] - fx.fixed_rows::<3>(3 * g)).abs().max() < 1e-15, "apply row block {g}");
        }
        // and the ω-column chain: (F^k)[g, ω] = 0 exactly for k < FIRST_NONZERO_W[g], nonzero at it
        let pw = b.powers::<5>(3);
        for g in 0..4 {
            for (k, pk) in pw.iter().enumerate() {
                let zero = pk[g] == Matrix3::zeros();
                assert_eq!(zero, k < FIRST_NONZERO_W[g], "(F^{k})[{g}, ω] zero = {zero}");
            }
        }
        // and the written-down first powers are the multiplied-out ones, bit for bit
        // (coupled, with an observer-frame torque, and without either)
        for blocks in [b, JacobianBlocks::new(&body, &s, &Inputs::default())] {
            for group in [2, 3] {
                let got = blocks.powers::<5>(group);
                let mut x = seed(group);
                for (k, pk) in got.iter().enumerate() {
                    assert_eq!(*pk, x, "power {k} of group {group}");
                    x = blocks.apply(&x);
                }
            }
        }
    }

    #[test]
    fn val_transition_and_noise_match_van_loan() {
        let body = spheres();
        let torque_psd = Matrix3::new(1e-7, 0.0, 1e-8, 0.0, 2e-7, 0.0, 1e-8, 0.0, 1.5e-7);
        let thrusting = Inputs {
            force_body_n: Vector3::new(0.112, -0.05, 0.02),
            torque_body_nm: Vector3::new(0.01, 0.0, -0.004),
            force_obs_n: Vector3::zeros(),
            torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3),
        };
        let coasting = Inputs { torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3), ..Inputs::default() };
        // With a zero force PSD the δr, δv blocks of Qd come from the torque channel alone
        // (through the thrust coupling C), so their relative accuracy is tested too.
        for force_psd in [Matrix3::new(4e-6, 1e-7, 0.0, 1e-7, 3e-6, 2e-7, 0.0, 2e-7, 5e-6), Matrix3::zeros()] {
            let noise = ProcessNoise::from_config(&FilterConfig::new(body, force_psd, torque_psd).unwrap());
            for u in [thrusting, coasting] {
                for (omega, dt) in [
                    (Vector3::new(0.1, -0.02, -0.0001), 0.01),
                    (Vector3::new(1.0, -0.6, 0.8), 0.01),
                    (Vector3::new(0.4, -0.3, 0.25), 0.05),
                ] {
                    let s = sample_state(omega);
                    let f = body.error_jacobian(&s, &u);
                    let mut gqg = ErrorMatrix::zeros();
                    gqg.fixed_view_mut::<3, 3>(3, 3).copy_from(&noise.accel_psd);
                    gqg.fixed_view_mut::<3, 3>(9, 9).copy_from(&noise.ang_accel_psd);
                    let (phi_ref, qd_ref) = van_loan(&f, &gqg, dt);
                    let (tr, qd) = transition_and_noise(&body, &s, &u, &noise, dt);
                    let phi = tr.matrix();
                    let e_phi = (phi - phi_ref).abs().max();
                    let mut pm = ErrorMatrix::from_fn(|i, j| ((i * 5 + j * 11) as f64).cos() * 1e-2);
                    pm = pm * pm.transpose() + ErrorMatrix::identity() * 1e-3;
                    let dense = phi * pm * phi.transpose();
                    let e_prop = (tr.propagate_covariance(&pm) - dense).abs().max() / dense.abs().max();
                    assert!(e_prop < 1e-14, "structured Φ P Φᵀ differs from dense by {e_prop:.3e}");
                    // Each element relative to its row's and column's variance scale.
                    let mut e_qd: f64 = 0.0;
                    for i in 0..12 {
                        for j in 0..12 {
                            let scale = (qd_ref[(i, i)] * qd_ref[(j, j)]).sqrt();
                            if scale > 0.0 {
                                e_qd = e_qd.max((qd[(i, j)] - qd_ref[(i, j)]).abs() / scale);
                            } else {
                                assert_eq!(qd[(i, j)], 0.0, "Qd[{i},{j}] should vanish like the reference's");
                            }
                        }
                    }
                    // Truncation bounds: the series tail Σ_{k>N} (‖F‖dt)^k/k! ≤ (‖F‖dt)^(N+1)/(N+1)! e^(‖F‖dt)
                    // with the induced ∞-norm (≥ 1: F has identity blocks), plus the reference's rounding.
                    let fdt = f.abs().column_sum().max().max(f.abs().transpose().column_sum().max()) * dt;
                    let tail = |n: usize| fdt.powi(n as i32 + 1) * INV_FACT[n + 1] * fdt.exp();
                    let tol_phi = 1e-13 + tail(PHI_ORDER);
                    let tol_qd = 1e-11 + 4.0 * tail(QD_ORDER) * (QD_ORDER + 1) as f64;
                    eprintln!("|ω| = {:.2}, dt = {dt}: Φ error {e_phi:.2e}, Qd relative error {e_qd:.2e}", omega.norm());
                    assert!(e_phi < tol_phi, "Φ vs Van Loan at ‖F‖dt = {fdt:.3e}: max error {e_phi:.3e} (tol {tol_phi:.1e})");
                    assert!(
                        e_qd < tol_qd,
                        "Qd vs Van Loan at ‖F‖dt = {fdt:.3e}: max relative error {e_qd:.3e} (tol {tol_qd:.1e})"
                    );
                    let qd_only = process_noise(&body, &s, &u, &noise, dt);
                    assert_eq!(qd_only, qd, "process_noise and transition_and_noise must agree exactly");
                }
            }
        }
    }

    /// The errors against Van Loan shrink at the orders of the truncations: by ~2^(N+1)
    /// when dt halves (a constant error, i.e. a wrong term, would not shrink).
    #[test]
    fn val_discretisation_converges_at_its_order() {
        let body = spheres();
        let noise =
            ProcessNoise::from_config(&FilterConfig::new(body, Matrix3::identity() * 4e-6, Matrix3::identity() * 1e-7).unwrap());
        let u = Inputs {
            force_body_n: Vector3::new(0.112, -0.05, 0.02),
            torque_obs_nm: Vector3::new(3e-3, -2e-3, 1e-3),
            ..Inputs::default()
        };
        let s = sample_state(Vector3::new(2.0, -1.5, 1.0));
        let f = body.error_jacobian(&s, &u);
        let mut gqg = ErrorMatrix::zeros();
        gqg.fixed_view_mut::<3, 3>(3, 3).copy_from(&noise.accel_psd);
        gqg.fixed_view_mut::<3, 3>(9, 9).copy_from(&noise.ang_accel_psd);
        let errors = |dt: f64| {
            let (phi_ref, qd_ref) = van_loan(&f, &gqg, dt);
            let (tr, qd) = transition_and_noise(&body, &s, &u, &noise, dt);
            let e_phi = (tr.matrix() - phi_ref).abs().max();
            let e_qd = ((qd - qd_ref).abs().max()) / qd_ref.abs().max();
            (e_phi, e_qd)
        };
        let (p1, q1) = errors(0.1);
        let (p2, q2) = errors(0.05);
        let (rp, rq) = (p1 / p2, q1 / q2);
        let want_p = 2f64.powi(PHI_ORDER as i32 + 1);
        assert!(
            rp > 0.6 * want_p && rp < 1.6 * want_p,
            "Φ error ratio for dt/2 should be ~{want_p}, got {rp:.2} ({p1:.2e} -> {p2:.2e})"
        );
        // Qd's error relative to Qd (which itself scales as dt): one order fewer than Φ(s)B's tail.
        let want_q = 2f64.powi(QD_ORDER as i32 + 1);
        assert!(
            rq > 0.6 * want_q && rq < 1.6 * want_q,
            "Qd relative error ratio for dt/2 should be ~{want_q}, got {rq:.2} ({q1:.2e} -> {q2:.2e})"
        );
    }
}
