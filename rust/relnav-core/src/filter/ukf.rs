//! The multiplicative unscented Kalman filter: USQUE (Crassidis & Markley 2003) on the full
//! 13-state (the paper's section 6).
//!
//! # Algorithm
//!
//! The estimate is `x̂ = [r̂, v̂, q̂, ω̂]` with covariance `P` of the error state
//! `δx = [δr, δv, g, δω]`, `g` the generalized Rodrigues parameters (`a = 1, f = 4`,
//! `g = 4 δq_v / (1 + δq_w) ≈ δθ`) of the error quaternion, `q_true = q̂ ⊗ δq(g)`.
//! With `n = 12` and `λ` = [`UKF_LAMBDA`](crate::filter::ukf::UKF_LAMBDA), one prediction over `dt`:
//!
//! ```text
//! L      = chol(P),  σ_j = ±√(n+λ) L e_j                              24 directions
//! χ₀     = x̂;  χ_j = x̂ ⊞ σ_j:  r̂+δr, v̂+δv, q̂ ⊗ δq(g), ω̂+δω        sigma states (25)
//! χ_i⁻   = RK4(χ_i, u, dt)                                             full nonlinear dynamics, each
//! g_i    = GRP(q₀⁻* ⊗ q_i⁻)                                            about the propagated centre
//! ḡ      = Σ W_i g_i;  x̂⁻ = Σ W_i χ_i⁻ (r, v, ω);  q̂⁻ = q₀⁻ ⊗ δq(ḡ)     eq. 50 with a centre point
//! e_i    = [r_i − r̂⁻, v_i − v̂⁻, g_i − ḡ, ω_i − ω̂⁻]
//! P⁻     = Σ W_i e_i e_iᵀ + Qd                                         eq. 51
//! ```
//!
//! with weights `W₀ = λ/(n+λ)`, `W_i = 1/(2(n+λ))`. As in USQUE, the attitude deviations
//! are taken about the propagated centre `q₀⁻`; the reported mean `q̂⁻` differs from it by
//! `ḡ`, which is second order in σ (the propagated sigma set is symmetric about the centre
//! to first order), so re-expressing the deviations about `q̂⁻` would change `P⁻` only at
//! that order, for 25 more quaternion products per step.
//!
//! The configuration's `mean_propagation` is the MEKF's and is ignored here: the sigma
//! points go through the full nonlinear model by RK4 because that is what an unscented
//! transform is for; an Euler step would make this a different, less accurate UKF rather
//! than the paper's, and one configuration serves both filters (a scenario's `[filter]`
//! table, the bus's `Configure`), so refusing it would refuse the MEKF's setting too.
//!
//! `Qd` is the same discretised process noise as the MEKF's (`filter::discretize::process_noise`),
//! added after the transform: the noise is additive white acceleration, so it need not be
//! sampled.
//!
//! The update is the MEKF's (`filter::update::linear_update`, Joseph form): the pose measurement is
//! `[r, GRP(q̂⁻* ⊗ q)]` in the error coordinates of each sigma point, i.e. linear in them, so
//! the unscented measurement prediction, innovation covariance and cross covariance equal
//! `H P⁻ Hᵀ + R` and `P⁻ Hᵀ` exactly, and redrawing sigma points would change nothing (the
//! paper's section 6 makes the same observation). After the update the attitude error is
//! folded into `q̂` and reset to zero (eq. 19).
//!
//! # Weights for n = 12
//!
//! The classic choice `κ = 3 − n` (matching the Gaussian's fourth moment) gives
//! `λ = −9`, `W₀ = −3`: `P⁻` is then a difference of PSD terms and can lose positive
//! definiteness, and the scaled transform with a small `α` makes `W₀ ≈ −10⁶` with severe
//! cancellation. relnav takes `λ = 1`: every weight is positive (`W₀ = 1/13`,
//! `W_i = 1/26`), so `P⁻` is a sum of PSD terms plus `Qd ⪰ 0`; the 24 directions span the
//! error space and the propagation is invertible, so `P⁻` is positive definite whenever `P`
//! was, by construction. The price is sigma points at `√13 ≈ 3.6 σ` instead of
//! `√3 σ`, i.e. an over-weighted fourth moment; over a 10 ms step the dynamics are mildly
//! nonlinear, so this costs nothing measurable (the Monte Carlo NEES tests show it).
//! The attitude spread `3.6 σ_θ` must stay below π (GRPs wrap at 180° of error).

use nalgebra::Vector3;

use crate::attitude::{grp_from_quat, quat_conj, quat_from_grp, quat_mul, Quat};
use crate::dynamics::{eidx, idx};
use crate::dynamics::{ErrorMatrix, Inputs, RigidState, StateVector};
use crate::error::FilterError;
use crate::filter::common::{common_accessors, Common};
use crate::filter::config::FilterConfig;
use crate::filter::discretize::process_noise;
use crate::filter::health::health_factor;
use crate::filter::measurement::Measurement;
use crate::filter::{Filter, FilterKind, UpdateReport, GRP_A, GRP_F};
use crate::linalg::{cholesky, mirror_lower};
use crate::propagate::rk4_step;

/// Error-state dimension `n`.
const N: usize = 12;
/// Where `r, v, q, ω` start in the flat state (`dynamics::idx`).
const XR: usize = idx::R.start;
/// See [`XR`].
const XV: usize = idx::V.start;
/// See [`XR`].
const XQ: usize = idx::Q.start;
/// See [`XR`].
const XW: usize = idx::W.start;
/// Where `δr, δv, δθ (as GRP), δω` start in the error state (`dynamics::eidx`).
const ER: usize = eidx::R.start;
/// See [`ER`].
const EV: usize = eidx::V.start;
/// See [`ER`].
const ETH: usize = eidx::THETA.start;
/// See [`ER`].
const EW: usize = eidx::W.start;
/// Number of sigma points `2n + 1`.
pub const SIGMA_POINTS: usize = 2 * N + 1;
/// The sigma-point parameter `λ` (see the module doc: all weights positive).
pub const UKF_LAMBDA: f64 = 1.0;

/// The multiplicative UKF (USQUE). Build with [`Ukf::new`] (or, chosen at run time,
/// [`crate::filter::any::AnyFilter`]).
#[derive(Clone, Debug)]
pub struct Ukf {
    c: Common,
    /// Lower Cholesky factor of `P` when known (from the last health check); the next
    /// prediction's sigma points reuse it. Identical to recomputing it, so results do not
    /// depend on whether it is cached.
    chol: Option<ErrorMatrix>,
}

/// Sigma points padded to an even count (the Gram sum runs in two-lane partial sums).
const SIGMA_PAD: usize = SIGMA_POINTS + 1;

/// The weighted deviations `√Wᵢ eᵢ` by component: `e[k][i]` is component `k` of sigma point
/// `i` (the last column a zero pad).
type Deviations = [[f64; SIGMA_PAD]; N];

/// `P += Σᵢ (√Wᵢ eᵢ)(√Wᵢ eᵢ)ᵀ` for a symmetric `P`: each element of the lower triangle is one
/// dot product of two components' deviations over the sigma points, in two interleaved
/// partial sums (the two lanes of a vector register), then the triangle is mirrored, so `P`
/// stays exactly symmetric. 78 dot products of 26 instead of 144 axpys of 25.
#[inline]
fn gram_add(e: &Deviations, p: &mut ErrorMatrix) {
    let pc = &mut p.data.0;
    for j in 0..N {
        for r in j..N {
            let mut acc = [0.0_f64; 2];
            for (a, b) in e[r].chunks_exact(2).zip(e[j].chunks_exact(2)) {
                acc[0] += a[0] * b[0];
                acc[1] += a[1] * b[1];
            }
            pc[j][r] += acc[0] + acc[1];
        }
    }
    mirror_lower(pc);
}

/// The sigma pair `x ⊞ (±δx)` on the flat state: additive in `r, v, ω`, `q ⊗ δq(±g)` in the
/// attitude, with `δq(−g) = δq(g)*` (the GRP map is odd in `g`), so one error quaternion
/// serves both points.
#[inline]
fn boxplus_pair(x: &StateVector, dx: &[f64; N]) -> [StateVector; 2] {
    let (q, dq) = (quat_of(x), quat_from_grp(&Vector3::new(dx[ETH], dx[ETH + 1], dx[ETH + 2]), GRP_A, GRP_F));
    let qs = [quat_mul(&q, &dq), quat_mul(&q, &quat_conj(&dq))];
    let mut out = [*x; 2];
    for (o, (sign, qk)) in out.iter_mut().zip([(1.0, &qs[0]), (-1.0, &qs[1])]) {
        for i in 0..3 {
            o[XR + i] += sign * dx[ER + i];
            o[XV + i] += sign * dx[EV + i];
            o[XW + i] += sign * dx[EW + i];
        }
        set_quat(o, qk);
    }
    out
}

/// The attitude quaternion of a flat state.
#[inline]
fn quat_of(x: &StateVector) -> Quat {
    Quat::new(x[XQ], x[XQ + 1], x[XQ + 2], x[XQ + 3])
}

/// Write the attitude quaternion of a flat state.
#[inline]
fn set_quat(x: &mut StateVector, q: &Quat) {
    x[XQ] = q.w;
    x[XQ + 1] = q.i;
    x[XQ + 2] = q.j;
    x[XQ + 3] = q.k;
}

impl Ukf {
    /// A UKF at time `t0_s` with estimate `state` and error covariance `p0` (on
    /// `[δr, δv, δθ, δω]`, δθ in rad). Validates all four arguments.
    pub fn new(config: &FilterConfig, state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<Self, FilterError> {
        Ok(Self { c: Common::new(config, state, p0, t0_s)?, chol: None })
    }

    /// A UKF continuing from an estimate of a UKF, bit for bit ([`crate::AnyFilter::resume`]).
    pub fn resume(config: &FilterConfig, x: &StateVector, p: &ErrorMatrix, t_s: f64) -> Result<Self, FilterError> {
        Ok(Self { c: Common::resume(config, x, p, t_s)?, chol: None })
    }
}

impl Filter for Ukf {
    fn kind(&self) -> FilterKind {
        FilterKind::Ukf
    }

    fn step_to(&mut self, t_end_s: f64, u: &Inputs) -> Result<(), FilterError> {
        let c = &self.c;
        let dt = c.step_length(t_end_s)?;
        let body = &c.config.body;
        let lam = UKF_LAMBDA;
        let w0 = lam / (N as f64 + lam);
        let wi = 0.5 / (N as f64 + lam);

        // Sigma directions: ±√(n+λ) columns of chol(P) (the health check's factor if fresh).
        let fresh;
        let l = match &self.chol {
            Some(l) => l,
            None => {
                fresh = cholesky(&c.p).ok_or(FilterError::NotPositiveDefinite {
                    what: "P before sigma points",
                    min_diagonal: c.p.diagonal().min(),
                })?;
                &fresh
            }
        };
        let scale = (N as f64 + lam).sqrt();
        let cols: [[f64; N]; N] = std::array::from_fn(|j| l.data.0[j].map(|v| v * scale));

        // Sigma states, each through the full nonlinear dynamics (RK4).
        let x0 = c.state.to_vector();
        // (χ₀ = x̂, χ_j = x̂ ⊞ σ_j, χ_{n+j} = x̂ ⊞ (−σ_j), built and propagated in place)
        let mut prop = [x0; SIGMA_POINTS];
        for (j, col) in cols.iter().enumerate() {
            [prop[1 + j], prop[1 + N + j]] = boxplus_pair(&x0, col);
        }
        for x in prop.iter_mut() {
            *x = rk4_step(body, x, u, dt);
        }

        // Attitude of each propagated sigma point as GRPs about the propagated centre q₀⁻.
        let q_ref_conj = quat_conj(&quat_of(&prop[0]));
        let mut g = [Vector3::zeros(); SIGMA_POINTS];
        for (gi, x) in g.iter_mut().zip(&prop).skip(1) {
            *gi = grp_from_quat(&quat_mul(&q_ref_conj, &quat_of(x)), GRP_A, GRP_F);
        }
        // Mean (eq. 50 with a centre weight): linear parts and the GRP mean.
        let mut lin = prop[0] * w0;
        let mut g_mean = Vector3::zeros();
        for (x, gi) in prop.iter().zip(g.iter()).skip(1) {
            lin += x * wi;
            g_mean += gi * wi;
        }
        let q_mean = quat_mul(&quat_of(&prop[0]), &quat_from_grp(&g_mean, GRP_A, GRP_F));
        let q_mean = q_mean / q_mean.norm();

        // Weighted deviations, one row per sigma point: P⁻ = Σ Wᵢ eᵢ eᵢᵀ + Qd (eq. 51).
        let (sw0, swi) = (w0.sqrt(), wi.sqrt());
        let mut e: Deviations = [[0.0; SIGMA_PAD]; N];
        for (i, (x, gi)) in prop.iter().zip(&g).enumerate() {
            let sw = if i == 0 { sw0 } else { swi };
            for k in 0..3 {
                e[ER + k][i] = (x[XR + k] - lin[XR + k]) * sw;
                e[EV + k][i] = (x[XV + k] - lin[XV + k]) * sw;
                e[ETH + k][i] = (gi[k] - g_mean[k]) * sw;
                e[EW + k][i] = (x[XW + k] - lin[XW + k]) * sw;
            }
        }
        let mut p = process_noise(body, &c.state, u, &c.noise, dt);
        gram_add(&e, &mut p);
        // (P's finiteness is part of the health check that ends every predict_to/process)

        let mut x = lin;
        set_quat(&mut x, &q_mean);
        self.c.commit_prediction(t_end_s, &x, p)?;
        self.chol = None;
        Ok(())
    }

    fn correct(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError> {
        // The measurement is linear in the error coordinates: the shared update is exact.
        let (report, chol) = self.c.correct(m)?;
        self.chol = Some(chol);
        Ok(report)
    }

    fn check_health(&mut self) -> Result<(), FilterError> {
        self.chol = Some(health_factor("P after predict", &self.c.p)?);
        Ok(())
    }

    common_accessors!();
}
