//! The runs that used to abort (issue 14, point 6), through relnav-core's `Track`: each
//! makes a bare filter fail (shown first, so that the scenario is real), and each completes
//! as a track, the failure reported as a lost row and a restart from the next measurement.
//! Also the observer-frame measurement covariance (`CovFrame::Observer`) against a Monte
//! Carlo of the residual it describes.

/// The shared test kit (fixtures, seeded noise, truth and measurements).
mod common;

use common::*;
use nalgebra::{Matrix3, UnitQuaternion, Vector3};
use relnav_core::attitude::{quat_conj, quat_from_rotvec, quat_mul, rotation_matrix};
use relnav_core::filter::gate::LOCKOUT_MAX_INFLATION;
use relnav_core::filter::update::innovation;
use relnav_core::linalg::cholesky;
use relnav_core::stats::error_state;
use relnav_core::{
    AnyFilter, CovFrame, ErrorMatrix, Filter, FilterConfig, FilterKind, Inputs, Matrix6, Measurement, RigidState, Track,
    TrackStart, TrackStep, Vector6,
};

const DT: f64 = 0.01;

fn config(force_psd: f64, torque_psd: f64) -> FilterConfig {
    FilterConfig::new(spheres(), Matrix3::identity() * force_psd, Matrix3::identity() * torque_psd).unwrap()
}

/// What a track did over a run: the steps, and the estimate after each (None: lost).
struct TrackRun {
    steps: Vec<TrackStep>,
    est: Vec<Option<(RigidState, ErrorMatrix)>>,
}

fn run_track(kind: FilterKind, cfg: &FilterConfig, ms: &[Measurement], p0: &ErrorMatrix) -> TrackRun {
    let mut t = Track::new(kind, cfg, TrackStart::FirstMeasurement, p0, Vector3::zeros()).unwrap();
    let mut run = TrackRun { steps: vec![], est: vec![] };
    for m in ms {
        run.steps.push(t.process(m, &Inputs::default()).expect("good input is never an error"));
        run.est.push(t.estimate().map(|f| (f.state(), f.covariance())));
    }
    assert_eq!(t.failures(), run.steps.iter().filter(|s| matches!(s, TrackStep::Lost(_))).count() as u64);
    assert_eq!(t.reinitialisations(), run.steps.iter().filter(|s| matches!(s, TrackStep::Reinitialised)).count() as u64);
    run
}

/// Index of the first measurement a bare filter (started like the track) fails on.
fn bare_failure(kind: FilterKind, cfg: &FilterConfig, ms: &[Measurement], p0: &ErrorMatrix) -> Option<usize> {
    let mut f = AnyFilter::from_measurement(kind, cfg, &ms[0], p0, None).unwrap();
    ms.iter().skip(1).position(|m| f.process(m, &Inputs::default()).is_err()).map(|k| k + 1)
}

/// A track through a failure: lost exactly where the bare filter failed, restarted at the
/// next measurement, and every other row a finite estimate; the end close to the truth.
fn check_survives(kind: FilterKind, run: &TrackRun, failed_at: usize, truth: &[RigidState], label: &str) {
    assert!(matches!(run.steps[failed_at], TrackStep::Lost(_)), "{label} {kind}: lost at {failed_at}");
    assert!(run.est[failed_at].is_none(), "{label} {kind}: no estimate on the lost row");
    assert_eq!(run.steps[failed_at + 1], TrackStep::Reinitialised, "{label} {kind}: restart at the next measurement");
    for (k, e) in run.est.iter().enumerate() {
        if let Some((s, p)) = e {
            assert!(s.to_vector().iter().chain(p.iter()).all(|v| v.is_finite()), "{label} {kind}: row {k} not finite");
        } else {
            assert!(matches!(run.steps[k], TrackStep::Lost(_)), "{label} {kind}: row {k} has no estimate but was not lost");
        }
    }
    let (s, _) = run.est.last().unwrap().as_ref().expect("an estimate at the end");
    let e = error_state(s, truth.last().unwrap());
    assert!(e.fixed_rows::<3>(0).norm() < 0.05, "{label} {kind}: final position error {:.3e} m", e.fixed_rows::<3>(0).norm());
}

/// A pose measured with noise drawn in observer axes: `[e_r, δθ_o] ~ N(0, R_o)`,
/// `r_true = r_meas + e_r`, `q_true = exp(δθ_o) ⊗ q_meas`.
fn observer_measurement(x: &RigidState, t_s: f64, r_o: &Matrix6, rng: &mut Rng) -> Measurement {
    let e = rng.gaussian6(&cholesky(r_o).unwrap());
    let q_meas = quat_mul(&quat_conj(&quat_from_rotvec(&Vector3::new(e[3], e[4], e[5]))), &x.q_obs_from_body);
    Measurement::in_frame(t_s, x.r_m - Vector3::new(e[0], e[1], e[2]), q_meas, *r_o, CovFrame::Observer).unwrap()
}

/// Measurements along the paper's tumble (truth with process noise of `q_scale` × the
/// defaults), the camera's covariance in observer axes (`CovFrame::Observer`): σ_r = 0.1 mm,
/// tilts 1 mrad, roll about the line of sight (observer x) of variance `roll_var(k)`.
fn observer_frame_run(
    q_scale: f64,
    steps: usize,
    seed: u64,
    roll_var: impl Fn(usize) -> f64,
) -> (Vec<RigidState>, Vec<Measurement>) {
    let mut rng = Rng::new(seed);
    let truth = truth(&spheres(), &paper_x0(), DT, steps, |_| Inputs::default(), 1e-8 * q_scale, 1e-10 * q_scale, &mut rng);
    let ms = truth
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let r_o = Matrix6::from_diagonal(&Vector6::new(1e-8, 1e-8, 1e-8, roll_var(k), 1e-6, 1e-6));
            observer_measurement(x, k as f64 * DT, &r_o, &mut rng)
        })
        .collect();
    (truth, ms)
}

/// No process noise in the filter (the `disturbance.enabled = false` case of the issue,
/// where the PSDs were multiplied by the truth's flag): P collapses in the unmeasured
/// directions, and a very precise roll (variance 1e-18 rad² for 1 s from t = 10 s) breaks its
/// definiteness (over that 1 s stretch a restarted filter may fail again: each restart and
/// failure is a row of the track); with the nominal process noise the same measurements do
/// not break the filters.
#[test]
fn process_noise_zero_collapses_p_and_the_track_survives() {
    let roll = |k: usize| if (1000..1100).contains(&k) { 1e-18 } else { 1.6e-9 };
    let p0 = p0(0.01, 0.2, 0.05, 0.3);
    let (truth, ms) = observer_frame_run(0.0, 2000, 5, roll);
    let cfg = config(0.0, 0.0);
    for kind in FilterKind::ALL {
        let run = run_track(kind, &cfg, &ms, &p0);
        match bare_failure(kind, &cfg, &ms, &p0) {
            Some(k) => check_survives(kind, &run, k, &truth, "Q = 0"),
            // the robust MEKF's covariance (its noise at the posterior mean, never below
            // R/E[λ]) stays definite here: its run must then simply complete without a loss
            None if kind == FilterKind::Rmekf => {
                assert!(run.steps.iter().all(|s| !matches!(s, TrackStep::Lost(_))), "{kind}: lost without a bare failure")
            }
            None => panic!("{kind}: Q = 0 no longer breaks the bare filter; pick a harder case"),
        }
    }
    // the cause is Q = 0: with the nominal process noise the bare filters get through
    let (_, ms) = observer_frame_run(1.0, 2000, 5, roll);
    for kind in FilterKind::ALL {
        assert_eq!(bare_failure(kind, &config(1e-8, 1e-10), &ms, &p0), None, "{kind} with Q");
    }
}

/// The range going to ~0 (the seed 14 at t = 10 s): the camera's roll variance
/// about the line of sight falls to ~1e-24 rad² for a few frames, far below what the
/// update resolves against the prior; the filters' process noise is the nominal one.
#[test]
fn range_to_zero_roll_variance_1e_minus_24_and_the_track_survives() {
    let degenerate = 500..505;
    let (truth, ms) = observer_frame_run(1.0, 1000, 14, |k| if degenerate.contains(&k) { 1e-24 } else { 1.6e-9 });
    let cfg = config(1e-8, 1e-10);
    let p0 = p0(0.01, 0.2, 0.05, 0.3);
    for kind in FilterKind::ALL {
        let run = run_track(kind, &cfg, &ms, &p0);
        match bare_failure(kind, &cfg, &ms, &p0) {
            Some(k) => {
                assert!(degenerate.contains(&k), "{kind}: failed at {k}, not on the degenerate measurements");
                check_survives(kind, &run, k, &truth, "roll 1e-24");
            }
            None => panic!("{kind}: a roll variance of 1e-24 no longer breaks the bare filter"),
        }
    }
}

/// A 1 s burst of attitudes flipped by 180° with the gate on: the gate rejects the first
/// ten, then the lock-out recovery applies them, then rejects the good ones after the
/// burst and recovers again. The recovery's inflation of P is bounded
/// (`LOCKOUT_MAX_INFLATION`), so P never grows by more than that per recovery update, no
/// filter fails, and the track completes back on the truth. The camera is the precise one of
/// the paper's regime (σ_r = 0.1 mm, σ_θ = 20 µrad), where the unbounded rule asked for ~1e9.
#[test]
fn flipped_attitude_burst_with_gating_inflates_p_boundedly_and_completes() {
    let mut rng = Rng::new(3);
    let steps = 1500;
    let truth = truth(&spheres(), &paper_x0(), DT, steps, |_| Inputs::default(), 1e-8, 1e-10, &mut rng);
    let r = pose_cov(1e-4, 2e-5);
    let flip = quat_from_rotvec(&Vector3::new(0.0, 0.0, std::f64::consts::PI));
    let burst = 500..600;
    let ms: Vec<Measurement> = truth
        .iter()
        .enumerate()
        .map(|(k, x)| {
            let m = measure(x, k as f64 * DT, &r, &mut rng);
            if burst.contains(&k) {
                Measurement::new(m.t_s, m.r_m, quat_mul(&m.q_obs_from_body, &flip), r).unwrap()
            } else {
                m
            }
        })
        .collect();
    let cfg = config(1e-8, 1e-10).with_gate(Some(0.99)).unwrap();
    let p0 = p0(0.01, 0.2, 0.05, 0.3);
    for kind in FilterKind::ALL {
        let run = run_track(kind, &cfg, &ms, &p0);
        // P's growth from one measurement to the next: the prediction adds little; a
        // recovery at most LOCKOUT_MAX_INFLATION (the old rule, NIS / 6, was ~1e10 here)
        let mut worst = 0.0_f64;
        for w in run.est.windows(2) {
            if let [Some((_, a)), Some((_, b))] = w {
                worst = worst.max(b.trace() / a.trace());
            }
        }
        assert!(worst <= 1.1 * LOCKOUT_MAX_INFLATION, "{kind}: P grew ×{worst:.3e} in one step");
        // bounded, the recovery does not break the filter either (with the old rule, NIS / 6,
        // P grew ×8e8 in one step and the MEKF then failed its health check)
        let lost = run.steps.iter().filter(|s| matches!(s, TrackStep::Lost(_))).count();
        assert_eq!(lost, 0, "{kind}: the bounded recovery must not break the filter");
        let gated = run.steps.iter().filter(|s| matches!(s, TrackStep::Updated(r) if !r.accepted)).count();
        assert!(gated >= 10, "{kind}: the gate must have refused the burst's start ({gated} refused)");
        let (s, _) = run.est.last().unwrap().as_ref().expect("an estimate at the end");
        let e = error_state(s, truth.last().unwrap());
        assert!(
            e.fixed_rows::<3>(6).norm() < 0.1,
            "{kind}: attitude not recovered after the burst: {:.3e} rad",
            e.fixed_rows::<3>(6).norm()
        );
    }
}

/// `CovFrame::Observer`: noise drawn in observer axes (`q_true = exp(δθ_o) ⊗ q_meas`,
/// correlated with the position noise) gives a body-frame residual whose sample covariance
/// is `T R_o Tᵀ` (`Measurement::body_covariance` at the filter's attitude), and plainly not
/// `R_o` itself.
#[test]
fn observer_frame_covariance_matches_the_residual_monte_carlo() {
    let q_true = UnitQuaternion::from_euler_angles(0.7, -0.4, 2.1).into_inner();
    let est = RigidState {
        r_m: Vector3::new(1.0, 0.2, -0.1),
        v_m_s: Vector3::zeros(),
        q_obs_from_body: q_true,
        omega_b_rad_s: Vector3::zeros(),
    };
    // anisotropic in observer axes (roll about x 25× tighter than the tilts), r–θ correlated
    let sd = Vector6::new(2e-3, 3e-3, 4e-3, 1e-3, 2.5e-2, 2e-2);
    let mut corr = Matrix6::identity();
    corr[(1, 5)] = 0.6;
    corr[(5, 1)] = 0.6;
    corr[(0, 4)] = -0.4;
    corr[(4, 0)] = -0.4;
    let r_o = Matrix6::from_fn(|i, j| corr[(i, j)] * sd[i] * sd[j]);
    let mut rng = Rng::new(99);
    let n = 200_000;
    let mut sum = Matrix6::zeros();
    let mut mean = Vector6::zeros();
    for _ in 0..n {
        let nu = innovation(&est, &observer_measurement(&est, 0.0, &r_o, &mut rng));
        mean += nu;
        sum += nu * nu.transpose();
    }
    mean /= n as f64;
    let sample = sum / n as f64 - mean * mean.transpose();
    let m = Measurement::in_frame(0.0, est.r_m, q_true, r_o, CovFrame::Observer).unwrap();
    let want = m.body_covariance(&q_true);
    // an independent form of T R_o Tᵀ: the dense product
    let mut t = Matrix6::identity();
    t.fixed_view_mut::<3, 3>(3, 3).copy_from(&rotation_matrix(&q_true).transpose());
    let dense = t * r_o * t.transpose();
    assert!((want - dense).abs().max() < 1e-18, "body_covariance ≠ T R Tᵀ: {:.3e}", (want - dense).abs().max());
    assert_eq!(want, want.transpose(), "exactly symmetric");
    // each element within 5 standard errors of the sample (σ(c_ij) = √((c_ii c_jj + c_ij²)/n))
    for i in 0..6 {
        for j in 0..6 {
            let se = ((want[(i, i)] * want[(j, j)] + want[(i, j)].powi(2)) / n as f64).sqrt();
            let d = (sample[(i, j)] - want[(i, j)]).abs();
            assert!(
                d < 5.0 * se + 1e-12 * want[(i, i)].max(want[(j, j)]),
                "R_b[{i},{j}]: sample {:.4e}, rotated {:.4e}",
                sample[(i, j)],
                want[(i, j)]
            );
        }
    }
    // and R_o as it stands would be badly wrong in the attitude block
    let att = |a: &Matrix6| a.fixed_view::<3, 3>(3, 3).into_owned();
    assert!((att(&sample) - att(&r_o)).abs().max() > 100.0 * (att(&sample) - att(&want)).abs().max());
    // the body frame leaves R as it is, bit for bit
    let b = Measurement::new(0.0, est.r_m, q_true, r_o).unwrap();
    assert_eq!(b.body_covariance(&q_true), r_o);
    // and the residual's mean is zero (no bias from the rotation)
    for i in 0..6 {
        assert!(mean[i].abs() < 5.0 * (want[(i, i)] / n as f64).sqrt(), "mean[{i}] = {:.3e}", mean[i]);
    }
}
