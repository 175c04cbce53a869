//! The multiplicative extended Kalman filter (the paper's section 5).
//!
//! # Algorithm
//!
//! The estimate is the full state `x̂ = [r̂, v̂, q̂, ω̂]`; the filter's uncertainty is the
//! covariance `P` of a 12-element error state `δx = [δr, δv, a, δω]` whose attitude part
//! `a` is a three-parameter error about `q̂`: `q_true = q̂ ⊗ δq(a)`. The paper uses the
//! modified Rodrigues parameters `p = δq_v / (1 + δq_w)` (section 5.1); relnav uses
//! `a = 4p`, i.e. the generalized Rodrigues parameters with `a = 1, f = 4`, which are MRPs
//! scaled so that `a = 4 tan(|δθ|/4) δθ/|δθ| = δθ + O(|δθ|³)` (`δθ` the rotation vector). The scaling is a linear change
//! of the error coordinates, under which the Kalman filter is invariant; it just makes `P`
//! come out directly in the interface's `δθ` units (the paper's MRP covariances are `1/16`
//! of these in the attitude block). The error is reset to zero after every update, which
//! keeps it far from the MRP singularity at 360°.
//!
//! Predict over `dt` (eqs. 29–30), from the estimate at the start of the step:
//!
//! ```text
//! x̂⁻ = RK4(x̂, u, dt)                      full nonlinear dynamics, eqs. 6–9 (or Euler, below)
//! F   = ∂δx'/∂δx at (x̂, u)                 analytic, full inertia tensor (dynamics::error_jacobian)
//! Φ   ≈ exp(F dt),  Qd = ∫ Φ G Qc Gᵀ Φᵀ     truncated series on the block structure of F
//! P⁻  = Φ P Φᵀ + Qd                        exactly symmetric: Φ P Φᵀ's lower triangle is mirrored
//! ```
//!
//! Update with a pose measurement `y = [r, q]` (eq. 13) of covariance `R`:
//!
//! ```text
//! q_meas ← −q_meas if q_meas · q̂⁻ < 0                              sign flip
//! ν  = [r_meas − r̂⁻,  4 MRP(q̂⁻* ⊗ q_meas)]                         eq. 18 (body-frame error)
//! S  = H P⁻ Hᵀ + R,  H = [I 0 0 0; 0 0 I 0]
//! NIS = νᵀ S⁻¹ ν  → gate against χ²₆(p) if configured (reject: keep the prediction)
//! K  = P⁻ Hᵀ S⁻¹                                                    eq. 42
//! δx = K ν                                                          eq. 43
//! P⁺ = (I − K H) P⁻ (I − K H)ᵀ + K R Kᵀ                            Joseph form of eq. 44 (exactly symmetric)
//! r̂ += δr,  v̂ += δv,  q̂ ← q̂ ⊗ δq(a),  ω̂ += δω,  a ← 0            reset, eq. 19
//! ```
//!
//! The paper's own update (eq. 44, `(I − KH)P`) gave its author numerical stability issues
//! (the sentence is cut in the extracted text); the Joseph form is a sum of PSD terms for any
//! gain. The reset leaves `P` as it is
//! (its Jacobian is `I − ½[a×]`, a second-order correction that is the usual practice to drop).
//!
//! # Mean propagation: RK4 or first order
//!
//! By default the mean goes through RK4 (fourth order, ~1e-10 against MuJoCo's truth over
//! the paper's 20 s). The paper's eq. 30, `x_k = A_d x_{k−1} + w_k`, suggests its MEKF
//! propagated the mean to first order; [`MeanPropagation::FirstOrder`](crate::filter::config::MeanPropagation::FirstOrder) replicates that as
//! one explicit Euler step of the full nonlinear model per substep,
//!
//! ```text
//! r += v dt,  v += a dt,  q ← normalise(q + ½ q ⊗ [0, ω] dt),  ω += ω̇ dt
//! ```
//!
//! (`propagate::euler_step`), with `Φ`, `Qd` and `P⁻` exactly as above. Its local error is
//! `O(dt²)` per step (global `O(dt)`): at 1 rad/s and 10 ms about `½ |ω|² dt² ≈ 5e-5` rad of
//! attitude per step, which the filter does not model. It is a replication choice, not an
//! improvement (docs/filters.md).
//!
//! The shared parts are `filter::discretize` (`Φ`, `Qd`, `Φ P Φᵀ`) and `filter::update`;
//! where a step's time goes is measured by `examples/step_parts.rs` (docs/filters.md).

use crate::dynamics::{ErrorMatrix, Inputs, RigidState, StateVector};
use crate::error::FilterError;
use crate::filter::common::{common_accessors, Common};
use crate::filter::config::{FilterConfig, MeanPropagation};
use crate::filter::discretize::transition_and_noise;
use crate::filter::health::check_covariance;
use crate::filter::measurement::Measurement;
use crate::filter::{Filter, FilterKind, UpdateReport};
use crate::propagate::{euler_step, rk4_step};

/// The multiplicative EKF. Build with [`Mekf::new`] (or, chosen at run time,
/// [`crate::filter::any::AnyFilter`]).
#[derive(Clone, Debug)]
pub struct Mekf {
    c: Common,
}

impl Mekf {
    /// A MEKF at time `t0_s` with estimate `state` and error covariance `p0` (on
    /// `[δr, δv, δθ, δω]`, δθ in rad). Validates all four arguments.
    pub fn new(config: &FilterConfig, state: &RigidState, p0: &ErrorMatrix, t0_s: f64) -> Result<Self, FilterError> {
        Ok(Self { c: Common::new(config, state, p0, t0_s)? })
    }

    /// A MEKF continuing from an estimate of a MEKF, bit for bit ([`crate::AnyFilter::resume`]).
    pub fn resume(config: &FilterConfig, x: &StateVector, p: &ErrorMatrix, t_s: f64) -> Result<Self, FilterError> {
        Ok(Self { c: Common::resume(config, x, p, t_s)? })
    }
}

/// The MEKF's prediction step (module doc) on the shared state `c`, to `t_end_s` with `u`
/// held; also the robust MEKF's (`filter::rmekf`).
#[inline(always)]
pub(crate) fn predict_step(c: &mut Common, t_end_s: f64, u: &Inputs) -> Result<(), FilterError> {
    let dt = c.step_length(t_end_s)?;
    let body = &c.config.body;
    // Φ and Qd at the start of the step (eqs. 29–30)
    let (phi, qd) = transition_and_noise(body, &c.state, u, &c.noise, dt);
    // the mean through the full nonlinear dynamics (eqs. 6–9): RK4, or one Euler step
    let x = match c.config.mean_propagation {
        MeanPropagation::Rk4 => rk4_step(body, &c.state.to_vector(), u, dt),
        MeanPropagation::FirstOrder => euler_step(body, &c.state.to_vector(), u, dt),
    };
    // P⁻ = Φ P Φᵀ + Qd (both exactly symmetric by construction, so the sum is too)
    let p = phi.propagate_covariance(&c.p) + qd;
    // (P's finiteness is part of the health check that ends every predict_to/process)
    c.commit_prediction(t_end_s, &x, p)
}

impl Filter for Mekf {
    fn kind(&self) -> FilterKind {
        FilterKind::Mekf
    }

    fn step_to(&mut self, t_end_s: f64, u: &Inputs) -> Result<(), FilterError> {
        predict_step(&mut self.c, t_end_s, u)
    }

    fn correct(&mut self, m: &Measurement) -> Result<UpdateReport, FilterError> {
        // sign flip, residual (eq. 18), eqs. 42–44 in Joseph form, reset (eq. 19), health
        self.c.correct(m).map(|(report, _)| report)
    }

    fn check_health(&mut self) -> Result<(), FilterError> {
        check_covariance("P after predict", &self.c.p)
    }

    common_accessors!();
}

#[cfg(test)]
mod tests {
    use nalgebra::Matrix3;

    use super::*;
    use crate::testkit::{bench_p0, paper_x0, spheres, thrust};

    /// `FirstOrder`: the MEKF's predicted mean over 2 s differs from the RK4 one by an error
    /// that halves with the substep (first order), its covariance is the same (Φ and Qd do
    /// not depend on the choice), and the default is RK4 bit for bit.
    #[test]
    fn first_order_mean_propagation_is_first_order_and_leaves_p_alone() {
        let base = FilterConfig::new(spheres(), Matrix3::identity() * 1e-8, Matrix3::identity() * 1e-10).unwrap();
        assert_eq!(base.mean_propagation, MeanPropagation::Rk4);
        let predict = |mp: MeanPropagation, dt: f64| {
            let cfg = base.with_mean_propagation(mp).with_max_dt(dt).unwrap();
            let mut f = Mekf::new(&cfg, &paper_x0(), &bench_p0(), 0.0).unwrap();
            f.predict_to(2.0, &thrust()).unwrap();
            f
        };
        let (rk4, rk4_fine) = (predict(MeanPropagation::Rk4, 0.01), predict(MeanPropagation::Rk4, 0.0025));
        assert!((rk4.state().to_vector() - rk4_fine.state().to_vector()).norm() < 1e-9, "RK4 is converged at 10 ms");
        let errs: Vec<f64> = [0.02, 0.01, 0.005]
            .iter()
            .map(|&dt| (predict(MeanPropagation::FirstOrder, dt).state().to_vector() - rk4_fine.state().to_vector()).norm())
            .collect();
        for w in errs.windows(2) {
            let ratio = w[0] / w[1];
            assert!((1.8..2.2).contains(&ratio), "first-order error ratio for dt/2 = {ratio:.3} ({errs:?})");
        }
        let fo = predict(MeanPropagation::FirstOrder, 0.01);
        // P differs only through the state Φ is evaluated at, not through the mean's rule
        let dp = (fo.covariance() - rk4.covariance()).abs().max() / rk4.covariance().abs().max();
        assert!(dp < 1e-3, "P should be nearly the same, differs by {dp:.2e}");
        assert_eq!(predict(MeanPropagation::Rk4, 0.01).state(), rk4.state());
    }
}
