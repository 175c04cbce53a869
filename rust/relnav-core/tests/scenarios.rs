//! Scenario tests of both filters through the public API: truth from the core propagator
//! with white process noise, Gaussian pose measurements, all seeded (the kit in
//! `tests/common`). Each scenario runs the MEKF and the UKF through [`AnyFilter`], the type
//! the estimator and the bindings hold, so the same code path is tested.

/// The shared test kit (fixtures, seeded noise, truth and measurements).
mod common;

use common::*;
use nalgebra::{Matrix3, Vector3};
use relnav_core::attitude::{quat_from_rotvec, quat_mul};
use relnav_core::filter::gate::GATE_LOCKOUT_REJECTIONS;
use relnav_core::propagate::rk4_step;
use relnav_core::stats::error_state;
use relnav_core::{
    AnyFilter, ErrorMatrix, Filter, FilterConfig, FilterError, FilterKind, Inputs, Matrix6, Measurement, Mekf, ModelError,
    RigidState, Ukf, UpdateReport,
};

/// The scenario defaults (`[disturbance]`, `[camera]` white model): Wc1, Wc2, σ_r, σ_θ.
const FORCE_PSD: f64 = 1e-8;
const TORQUE_PSD: f64 = 1e-10;
const SIGMA_R: f64 = 0.002;
const SIGMA_TH: f64 = 0.02;
const DT: f64 = 0.01;

fn config() -> FilterConfig {
    FilterConfig::new(spheres(), Matrix3::identity() * FORCE_PSD, Matrix3::identity() * TORQUE_PSD).unwrap()
}

fn meas_cov() -> Matrix6 {
    pose_cov(SIGMA_R, SIGMA_TH)
}

fn p0_default() -> ErrorMatrix {
    // the [filter] defaults
    p0(0.01, 0.2, 0.05, 0.3)
}

struct Run {
    truth: Vec<RigidState>,
    est: Vec<RigidState>,
    cov: Vec<ErrorMatrix>,
    reports: Vec<UpdateReport>,
}

/// `F` over the paper's scenario (20 s, 100 Hz), started from the first measurement.
fn run_paper(kind: FilterKind, seed: u64) -> Run {
    let mut rng = Rng::new(seed);
    let truth = truth(&spheres(), &paper_x0(), DT, 2000, |_| Inputs::default(), FORCE_PSD, TORQUE_PSD, &mut rng);
    let ms: Vec<Measurement> = truth.iter().enumerate().map(|(k, x)| measure(x, k as f64 * DT, &meas_cov(), &mut rng)).collect();
    let mut f = AnyFilter::from_measurement(kind, &config(), &ms[0], &p0_default(), None).unwrap();
    let mut run = Run { truth: truth.clone(), est: vec![f.state()], cov: vec![f.covariance()], reports: vec![] };
    for m in &ms[1..] {
        run.reports.push(f.process(m, &Inputs::default()).unwrap());
        run.est.push(f.state());
        run.cov.push(f.covariance());
    }
    run
}

fn rms(run: &Run, group: usize, from: usize) -> f64 {
    let n = run.est.len() - from;
    let ss: f64 =
        (from..run.est.len()).map(|k| error_state(&run.est[k], &run.truth[k]).fixed_rows::<3>(3 * group).norm_squared()).sum();
    (ss / n as f64).sqrt()
}

fn converges(kind: FilterKind) {
    let run = run_paper(kind, 11);
    let after = 500; // 5 s
                     // Bounds: the measurement noise per axis (√3 σ for the 3-vector) for r and θ, which the
                     // filter must beat by smoothing; for v and ω (not measured) a tenth of their P0 σ.
    let bounds = [("r", SIGMA_R * 3f64.sqrt()), ("v", 0.02), ("θ", SIGMA_TH * 3f64.sqrt()), ("ω", 0.03)];
    for (g, (label, bound)) in bounds.iter().enumerate() {
        let e = rms(&run, g, after);
        assert!(e < 0.5 * bound, "{kind}: RMS {label} error after 5 s should be below {:.2e}, got {e:.3e}", 0.5 * bound);
    }
    let (mut inside, mut total) = (0usize, 0usize);
    for k in after..run.est.len() {
        let e = error_state(&run.est[k], &run.truth[k]);
        for i in 0..12 {
            total += 1;
            inside += usize::from(e[i].abs() < 3.0 * run.cov[k][(i, i)].sqrt());
        }
    }
    let frac = inside as f64 / total as f64;
    assert!(frac > 0.98, "{kind}: fraction of errors inside ±3σ should be ~0.997, got {frac:.4}");
}

/// A filter started 5 cm off with a confident P0 fails the gate on every good
/// measurement; without lock-out recovery it would coast away for ever. It must reject
/// exactly GATE_LOCKOUT_REJECTIONS, then take measurements ungated until they fall inside
/// the gate again, and converge.
fn recovers_from_gate_lockout(kind: FilterKind) {
    let cfg = config().with_gate(Some(0.999)).unwrap();
    let truth = paper_x0();
    let start = RigidState { r_m: truth.r_m + Vector3::new(0.05, 0.0, 0.0), ..truth };
    let mut f = AnyFilter::new_kind(kind, &cfg, &start, &p0(1e-4, 1e-3, 0.05, 0.01), 0.0).unwrap();
    let mut rng = Rng::new(11);
    let mut s = truth;
    let body = spheres();
    let mut accepted = Vec::new();
    for k in 1..=300 {
        s = RigidState::from_vector(&rk4_step(&body, &s.to_vector(), &Inputs::default(), 0.01));
        let m = measure(&s, k as f64 * 0.01, &meas_cov(), &mut rng);
        accepted.push(f.process(&m, &Inputs::default()).unwrap().accepted);
    }
    let first = accepted.iter().position(|&a| a).unwrap();
    assert_eq!(first, GATE_LOCKOUT_REJECTIONS as usize, "{kind}: should reject exactly the lock-out count first, took {first}");
    let err = (f.state().r_m - s.r_m).norm();
    assert!(err < 5.0 * SIGMA_R, "{kind}: should have recovered, position error {err:.3e} m");
    let late = accepted[200..].iter().filter(|&&a| a).count();
    assert!(late >= 95, "{kind}: after recovery good measurements pass the gate, {late}/100 did");
}

#[test]
fn mekf_recovers_from_gate_lockout() {
    recovers_from_gate_lockout(FilterKind::Mekf);
}

#[test]
fn ukf_recovers_from_gate_lockout() {
    recovers_from_gate_lockout(FilterKind::Ukf);
}

#[test]
fn rmekf_recovers_from_gate_lockout() {
    recovers_from_gate_lockout(FilterKind::Rmekf);
}

#[test]
fn mekf_converges_on_paper_scenario() {
    converges(FilterKind::Mekf);
}

#[test]
fn ukf_converges_on_paper_scenario() {
    converges(FilterKind::Ukf);
}

#[test]
fn rmekf_converges_on_paper_scenario() {
    converges(FilterKind::Rmekf);
}

/// On the same data the two filters must agree far better than either knows the state:
/// over 10 ms the dynamics are nearly linear at the filters' uncertainty, so the
/// linearisation (MEKF) and the unscented transform (UKF) differ only by terms of order
/// σ² × curvature. Tolerance: 5 % of the filter's own 1-σ in every component, after
/// convergence; covariances within 2 %.
#[test]
fn mekf_and_ukf_agree_on_paper_scenario() {
    let a = run_paper(FilterKind::Mekf, 5);
    let b = run_paper(FilterKind::Ukf, 5);
    let mut worst: f64 = 0.0;
    let mut worst_cov: f64 = 0.0;
    for k in 300..a.est.len() {
        let d = error_state(&a.est[k], &b.est[k]);
        for i in 0..12 {
            worst = worst.max(d[i].abs() / a.cov[k][(i, i)].sqrt());
            worst_cov = worst_cov.max((a.cov[k][(i, i)] / b.cov[k][(i, i)] - 1.0).abs());
        }
    }
    assert!(worst < 0.05, "MEKF and UKF estimates should differ by < 5 % of σ, worst {worst:.3e} σ");
    assert!(worst_cov < 0.02, "MEKF and UKF variances should agree to 2 %, worst {worst_cov:.3e}");
}

/// One prediction from the same state and a small P: the UKF's sigma-point covariance
/// must reproduce the MEKF's Φ P Φᵀ + Qd (exact for the linearised dynamics) to
/// O(σ) relative: with σ ~ 1e-4 that is ~1e-4.
#[test]
fn val_ukf_prediction_matches_linearised_covariance_for_small_p() {
    let s = RigidState { omega_b_rad_s: Vector3::new(0.6, -0.4, 0.3), ..paper_x0() };
    let mut p = ErrorMatrix::from_fn(|i, j| ((i * 7 + j * 3) as f64).sin() * 1e-5);
    p = p * p.transpose() + ErrorMatrix::identity() * 1e-8;
    let u = Inputs::body(Vector3::new(0.112, 0.0, -0.05), Vector3::new(0.0, 0.004, 0.0));
    let mut m = Mekf::new(&config(), &s, &p, 0.0).unwrap();
    let mut k = Ukf::new(&config(), &s, &p, 0.0).unwrap();
    m.predict(0.01, &u).unwrap();
    k.predict(0.01, &u).unwrap();
    let (pm, pk) = (m.covariance(), k.covariance());
    let mut worst: f64 = 0.0;
    for i in 0..12 {
        for j in 0..12 {
            worst = worst.max((pm[(i, j)] - pk[(i, j)]).abs() / (pm[(i, i)] * pm[(j, j)]).sqrt());
        }
    }
    assert!(worst < 2e-4, "UKF vs linearised predicted covariance: worst relative difference {worst:.3e}");
    let d = error_state(&m.state(), &k.state());
    assert!(d.norm() < 1e-8, "predicted means should agree to second order, differ by {:.3e}", d.norm());
}

/// The driver's time sequence (module doc): substeps of max_dt, the last shorter,
/// the time exactly the measurement's, and the same bits as calling step_to by hand.
fn time_driver(kind: FilterKind) {
    let cfg = config();
    let mut rng = Rng::new(3);
    let s0 = paper_x0();
    let mut f = AnyFilter::new_kind(kind, &cfg, &s0, &p0_default(), 0.3).unwrap();
    let mut g = f.clone();
    let t_m = 0.3 + 0.105; // a gap: 10 full substeps and one of 5 ms
    let m = measure(&s0, t_m, &meas_cov(), &mut rng);
    let u = Inputs::body(Vector3::new(0.05, 0.0, 0.0), Vector3::zeros());
    let n = f.predict_to(t_m, &u).unwrap();
    assert_eq!(n, 11, "0.105 s in substeps of 0.01 s");
    assert_eq!(f.time_s(), t_m, "predict_to must land exactly on the requested time");
    for k in 1..11 {
        g.step_to(0.3 + k as f64 * 0.01, &u).unwrap();
    }
    g.step_to(t_m, &u).unwrap();
    assert_eq!(f.state(), g.state(), "predict_to must be exactly the documented step_to sequence");
    assert_eq!(f.covariance(), g.covariance());
    // process == predict_to + update, bit for bit
    let mut h = AnyFilter::new_kind(kind, &cfg, &s0, &p0_default(), 0.3).unwrap();
    let rep_h = h.process(&m, &u).unwrap();
    let rep_f = f.update(&m).unwrap();
    assert_eq!(rep_h, rep_f);
    assert_eq!(h.state(), f.state());
    assert_eq!(h.covariance(), f.covariance());
    // a span that is a whole number of substeps up to rounding is not split into a sliver
    let mut a = AnyFilter::new_kind(kind, &cfg, &s0, &p0_default(), 0.3).unwrap();
    assert_eq!(a.predict_to(0.31, &u).unwrap(), 1, "0.31 - 0.3 = 0.010000000000000009 is one substep");
    assert_eq!(a.predict_to(0.31, &u).unwrap(), 0, "no time, no step");
}

#[test]
fn mekf_time_driver() {
    time_driver(FilterKind::Mekf);
}

#[test]
fn ukf_time_driver() {
    time_driver(FilterKind::Ukf);
}

#[test]
fn rmekf_time_driver() {
    time_driver(FilterKind::Rmekf);
}

/// Bad input is a typed error naming the problem, and the filter is left exactly as it was.
fn bad_input_leaves_filter_unchanged(kind: FilterKind) {
    let mut rng = Rng::new(4);
    let s0 = paper_x0();
    let mut f = AnyFilter::new_kind(kind, &config(), &s0, &p0_default(), 0.0).unwrap();
    f.process(&measure(&s0, 0.01, &meas_cov(), &mut rng), &Inputs::default()).unwrap();
    let (x, p, t) = (f.state(), f.covariance(), f.time_s());
    let good = measure(&s0, 0.02, &meas_cov(), &mut rng);
    let unchanged = |f: &AnyFilter, what: &str| {
        assert_eq!(f.state(), x, "{what}: state changed");
        assert_eq!(f.covariance(), p, "{what}: covariance changed");
        assert_eq!(f.time_s(), t, "{what}: time changed");
    };
    let mut m = good;
    m.r_m.y = f64::NAN;
    assert!(matches!(
        f.process(&m, &Inputs::default()),
        Err(FilterError::Model(ModelError::NonFinite { what: "measurement r_m", index: 1, .. }))
    ));
    unchanged(&f, "NaN position");
    let mut m = good;
    m.q_obs_from_body *= 1.01;
    assert!(matches!(f.process(&m, &Inputs::default()), Err(FilterError::Model(ModelError::QuaternionNotUnit { .. }))));
    unchanged(&f, "non-unit quaternion");
    let mut m = good;
    m.cov[(4, 4)] = -1.0;
    assert!(matches!(
        f.process(&m, &Inputs::default()),
        Err(FilterError::NotPositiveDefinite { what: "measurement covariance R", .. })
    ));
    unchanged(&f, "indefinite R");
    let mut m = good;
    m.t_s = 0.005;
    let e = f.process(&m, &Inputs::default()).unwrap_err();
    assert!(matches!(e, FilterError::TimeWentBackwards { .. }) && e.to_string().contains("0.005"), "{e}");
    unchanged(&f, "time backwards");
    assert!(matches!(f.update(&good), Err(FilterError::TimeMismatch { .. })), "update away from the filter time");
    unchanged(&f, "update at the wrong time");
    let u = Inputs::body(Vector3::new(f64::INFINITY, 0.0, 0.0), Vector3::zeros());
    assert!(matches!(f.process(&good, &u), Err(FilterError::Model(ModelError::NonFinite { what: "force_body_n", .. }))));
    unchanged(&f, "infinite force");
    let e = f.predict(-0.01, &Inputs::default()).unwrap_err();
    assert!(matches!(e, FilterError::Model(ModelError::NonPositiveDt { what: "time step", .. })), "{e}");
    // the text the Python side matches on (tests/test_filters.py, tests/test_pcrb.py)
    assert_eq!(e.to_string(), "time step must be positive and finite, got dt = -0.01 s");
    assert!(matches!(f.predict_to(f64::NAN, &Inputs::default()), Err(FilterError::BadTime(_))));
    assert!(matches!(f.predict_to(1e9, &Inputs::default()), Err(FilterError::GapTooLong { .. })));
    unchanged(&f, "bad prediction times");
    // a measurement whose innovation is astronomically large still gives a finite result
    // or a typed error, never NaN
    let mut m = good;
    m.r_m = Vector3::new(1e150, 0.0, 0.0);
    match f.clone().process(&m, &Inputs::default()) {
        Ok(r) => assert!(r.nis.is_finite()),
        Err(e) => assert!(!e.to_string().is_empty()),
    }
    // and the good one still works
    f.process(&good, &Inputs::default()).unwrap();
    // bad initial conditions
    let mut bad_p0 = p0_default();
    bad_p0[(0, 1)] = 1.0;
    assert!(matches!(AnyFilter::new_kind(kind, &config(), &s0, &bad_p0, 0.0), Err(FilterError::NotSymmetric { what: "P0", .. })));
    let neg_p0 = -p0_default();
    assert!(matches!(
        AnyFilter::new_kind(kind, &config(), &s0, &neg_p0, 0.0),
        Err(FilterError::NotPositiveDefinite { what: "P0", .. })
    ));
    let mut bad_s = s0;
    bad_s.q_obs_from_body *= 2.0;
    assert!(matches!(
        AnyFilter::new_kind(kind, &config(), &bad_s, &p0_default(), 0.0),
        Err(FilterError::Model(ModelError::QuaternionNotUnit { .. }))
    ));
}

#[test]
fn mekf_bad_input_leaves_filter_unchanged() {
    bad_input_leaves_filter_unchanged(FilterKind::Mekf);
}

#[test]
fn ukf_bad_input_leaves_filter_unchanged() {
    bad_input_leaves_filter_unchanged(FilterKind::Ukf);
}

#[test]
fn rmekf_bad_input_leaves_filter_unchanged() {
    bad_input_leaves_filter_unchanged(FilterKind::Rmekf);
}

/// Gating at p = 0.99: of good measurements a fraction 1 − p is rejected (the NIS of a
/// consistent filter is χ²₆); injected outliers (a 10σ position or attitude jump) all are.
fn gating(kind: FilterKind) {
    let p_gate = 0.99;
    let cfg = config().with_gate(Some(p_gate)).unwrap();
    let mut rng = Rng::new(21);
    let steps = 20_000;
    let x0 = RigidState { v_m_s: Vector3::zeros(), ..paper_x0() };
    let truth = truth(&spheres(), &x0, DT, steps, |_| Inputs::default(), FORCE_PSD, TORQUE_PSD, &mut rng);
    let m0 = measure(&truth[0], 0.0, &meas_cov(), &mut rng);
    let mut f = AnyFilter::from_measurement(kind, &cfg, &m0, &p0_default(), None).unwrap();
    let (mut good, mut good_rejected, mut bad, mut bad_rejected) = (0usize, 0usize, 0usize, 0usize);
    for (k, x) in truth.iter().enumerate().skip(1) {
        let mut m = measure(x, k as f64 * DT, &meas_cov(), &mut rng);
        let outlier = k > 500 && rng.uniform() < 0.05;
        if outlier {
            if rng.uniform() < 0.5 {
                m.r_m += rng.normal3().normalize() * (10.0 * SIGMA_R * 3f64.sqrt());
            } else {
                let kick = quat_from_rotvec(&(rng.normal3().normalize() * (10.0 * SIGMA_TH * 3f64.sqrt())));
                m.q_obs_from_body = quat_mul(&m.q_obs_from_body, &kick);
            }
        }
        let rep = f.process(&m, &Inputs::default()).unwrap();
        assert_eq!(rep.gate_threshold, cfg.gate_threshold());
        if k > 500 {
            if outlier {
                bad += 1;
                bad_rejected += usize::from(!rep.accepted);
            } else {
                good += 1;
                good_rejected += usize::from(!rep.accepted);
            }
        }
    }
    let rate = good_rejected as f64 / good as f64;
    let sd = ((1.0 - p_gate) * p_gate / good as f64).sqrt();
    assert!(
        (rate - (1.0 - p_gate)).abs() < 4.0 * sd,
        "{kind}: good measurements rejected at {rate:.4}, expected {:.4} ± {:.4} (4σ)",
        1.0 - p_gate,
        4.0 * sd
    );
    assert_eq!(bad_rejected, bad, "{kind}: every 10σ outlier must be rejected ({bad_rejected} of {bad})");
}

#[test]
fn mekf_gating_rejects_outliers_and_keeps_good_measurements() {
    gating(FilterKind::Mekf);
}

#[test]
fn ukf_gating_rejects_outliers_and_keeps_good_measurements() {
    gating(FilterKind::Ukf);
}

#[test]
fn rmekf_gating_rejects_outliers_and_keeps_good_measurements() {
    gating(FilterKind::Rmekf);
}

/// 10⁶ steps (2.8 h at 100 Hz) with outliers (5 % Type I at 5× variance, which the
/// gate mostly lets through, and 1 % 30σ position jumps, which it rejects) and dropouts
/// (10 % missed frames and a 2 s gap every 1000 s): every step passes the health check
/// (process would return an error), P stays well conditioned and the error bounded.
fn million_steps(kind: FilterKind) {
    let steps = 1_000_000usize;
    let cfg = config().with_gate(Some(0.9999)).unwrap();
    let body = spheres();
    let mut rng = Rng::new(99);
    let mut x = RigidState { v_m_s: Vector3::zeros(), ..paper_x0() }.to_vector();
    let (sf, st) = ((FORCE_PSD / DT).sqrt(), (TORQUE_PSD / DT).sqrt());
    let m0 = measure(&RigidState::from_vector(&x), 0.0, &meas_cov(), &mut rng);
    let mut f = AnyFilter::from_measurement(kind, &cfg, &m0, &p0_default(), None).unwrap();
    let (mut processed, mut worst_err, mut min_eig, mut max_eig) = (0usize, 0.0_f64, f64::INFINITY, 0.0_f64);
    for k in 1..=steps {
        let u = Inputs { force_obs_n: rng.normal3() * sf, torque_body_nm: rng.normal3() * st, ..Inputs::default() };
        x = rk4_step(&body, &x, &u, DT);
        let t = k as f64 * DT;
        let in_gap = (k % 100_000) < 200;
        if in_gap || rng.uniform() < 0.1 {
            continue;
        }
        let truth = RigidState::from_vector(&x);
        let u_draw = rng.uniform();
        let cov = if u_draw < 0.05 { meas_cov() * 5.0 } else { meas_cov() };
        let mut m = measure(&truth, t, &cov, &mut rng);
        m.cov = meas_cov();
        if u_draw > 0.99 {
            m.r_m += rng.normal3() * (30.0 * SIGMA_R);
        }
        if let Err(e) = f.process(&m, &Inputs::default()) {
            panic!("{kind}: step {k} (t = {t} s): {e}");
        }
        processed += 1;
        if k % 10_000 == 0 {
            let e = error_state(&f.state(), &truth);
            let p = f.covariance();
            worst_err = worst_err.max((0..12).map(|i| e[i].abs() / p[(i, i)].sqrt()).fold(0.0, f64::max));
            let eig = p.symmetric_eigenvalues();
            min_eig = min_eig.min(eig.min());
            max_eig = max_eig.max(eig.max());
        }
    }
    assert!(processed > 850_000, "{kind}: processed {processed}");
    assert!(min_eig > 0.0, "{kind}: smallest eigenvalue of P seen {min_eig:.3e}");
    assert!(max_eig / min_eig < 1e12, "{kind}: P condition number grew to {:.3e}", max_eig / min_eig);
    eprintln!("{kind}: {processed} updates, worst checkpoint error {worst_err:.2} σ, eig(P) in [{min_eig:.3e}, {max_eig:.3e}]");
    assert!(worst_err < 6.0, "{kind}: estimation error at the checkpoints reached {worst_err:.2} σ");
}

#[test]
fn mekf_covariance_healthy_over_a_million_steps() {
    million_steps(FilterKind::Mekf);
}

#[test]
fn ukf_covariance_healthy_over_a_million_steps() {
    million_steps(FilterKind::Ukf);
}

#[test]
fn rmekf_covariance_healthy_over_a_million_steps() {
    million_steps(FilterKind::Rmekf);
}
