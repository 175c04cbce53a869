//! Criterion benchmarks of the filters: one 100 Hz step (predict 10 ms + update) of the
//! MEKF, the UKF and the robust MEKF (issue 19; also on Student-t measurements, where its
//! iterations work hardest, and with the outlier-mixture noise model), and the UKF's
//! irreducible work, 25 bare RK4 steps, side by side; and the options of issue 14: the
//! update with an observer-frame R (rotated with the predicted attitude) and the MEKF's
//! first-order mean propagation.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use relnav_core::propagate::rk4_step;
use relnav_core::{
    CovFrame, Filter, FilterConfig, FilterError, Inputs, MeanPropagation, Measurement, Mekf, OutlierMixture, Rmekf, RmekfNoise,
    StateVector, StudentT, Ukf,
};

/// The shared test kit (the benchmark fixture).
#[path = "../tests/common/mod.rs"]
mod common;
use common::{bench_config, bench_measurements, bench_p0, coast, paper_x0, spheres, thrust, Rng};

/// A filter's constructor (`Mekf::new`, `Ukf::new`).
type NewFilter<F> =
    fn(&relnav_core::FilterConfig, &relnav_core::RigidState, &relnav_core::ErrorMatrix, f64) -> Result<F, FilterError>;

/// One 100 Hz step: `process` (predict 10 ms with `u`, update, health check) of the filter
/// `new` builds from the fixture.
fn bench_step<F: Filter>(c: &mut Criterion, name: &str, u: Inputs, new: NewFilter<F>) {
    bench_step_with(c, name, u, new, &bench_config(), CovFrame::Body);
}

/// [`bench_step`] with another configuration and the measurements' covariance in `frame`
/// (the same numbers; in observer axes the update rotates them).
fn bench_step_with<F: Filter>(c: &mut Criterion, name: &str, u: Inputs, new: NewFilter<F>, cfg: &FilterConfig, frame: CovFrame) {
    let ms: Vec<Measurement> =
        bench_measurements(&u).into_iter().map(|m| Measurement { attitude_cov_frame: frame, ..m }).collect();
    bench_cycle(c, name, u, new, cfg, ms);
}

/// One `process` per iteration over the fixed cycle `ms`, restarting at its end.
fn bench_cycle<F: Filter>(c: &mut Criterion, name: &str, u: Inputs, new: NewFilter<F>, cfg: &FilterConfig, ms: Vec<Measurement>) {
    let start = new(cfg, &paper_x0(), &bench_p0(), 0.0).unwrap();
    let mut f = start.clone();
    let mut k = 0usize;
    c.bench_function(name, |b| {
        b.iter(|| {
            if k == ms.len() {
                f = start.clone();
                k = 0;
            }
            let r = f.process(black_box(&ms[k]), black_box(&u)).unwrap();
            k += 1;
            r
        })
    });
}

/// [`bench_measurements`] with a Student-t (ν = 3) position error of the measurements'
/// covariance added, seeded.
fn student_t_measurements(u: &Inputs) -> Vec<Measurement> {
    let mut rng = Rng::new(19);
    bench_measurements(u)
        .into_iter()
        .map(|m| {
            // λ ~ Gamma(3/2, 3/2) as a χ²₃ / 3; the draw scaled to unit variance: √((ν−2)/(ν λ))
            let lambda = (0..3).map(|_| rng.normal().powi(2)).sum::<f64>() / 3.0;
            let s = (1.0 / (3.0 * lambda)).sqrt();
            Measurement { r_m: m.r_m + rng.normal3() * (m.cov[(0, 0)].sqrt() * s), ..m }
        })
        .collect()
}

fn bench(c: &mut Criterion) {
    bench_step(c, "mekf_step_100hz_coast", coast(), Mekf::new);
    bench_step(c, "ukf_step_100hz_coast", coast(), Ukf::new);
    bench_step(c, "mekf_step_100hz_thrust", thrust(), Mekf::new);
    bench_step(c, "ukf_step_100hz_thrust", thrust(), Ukf::new);
    bench_step(c, "rmekf_step_100hz_coast", coast(), Rmekf::new);
    bench_step(c, "rmekf_step_100hz_thrust", thrust(), Rmekf::new);
    // the same cycle with heavy-tailed position noise added (Student-t, ν = 3, one scale per
    // image, σ = 5 mm: the measurements' own R), for the MEKF and the matched robust MEKF
    let heavy = student_t_measurements(&coast());
    let matched = bench_config()
        .with_student_t(StudentT { dof: 3.0, r_is_covariance: true, ..StudentT::default() })
        .expect("valid settings");
    bench_cycle(c, "mekf_step_100hz_coast_student_t", coast(), Mekf::new, &bench_config(), heavy.clone());
    bench_cycle(c, "rmekf_step_100hz_coast_student_t", coast(), Rmekf::new, &matched, heavy);
    // the outlier-mixture noise model (robust's Type I: 15 % at x25 variance) on the fixture
    let mixture = bench_config()
        .with_rmekf_noise(RmekfNoise::Mixture(OutlierMixture { rate: 0.15, factor: 25.0 }))
        .expect("valid settings");
    bench_step_with(c, "rmekf_mixture_step_100hz_coast", coast(), Rmekf::new, &mixture, CovFrame::Body);
    let first_order = bench_config().with_mean_propagation(MeanPropagation::FirstOrder);
    bench_step_with(c, "mekf_step_100hz_coast_observer_r", coast(), Mekf::new, &bench_config(), CovFrame::Observer);
    bench_step_with(c, "ukf_step_100hz_coast_observer_r", coast(), Ukf::new, &bench_config(), CovFrame::Observer);
    bench_step_with(c, "mekf_step_100hz_coast_first_order", coast(), Mekf::new, &first_order, CovFrame::Body);
    let b = spheres();
    let x: StateVector = paper_x0().to_vector();
    let u = thrust();
    let xs = [x; 25];
    c.bench_function("rk4_step_x25", |bn| {
        bn.iter(|| {
            let mut out = [StateVector::zeros(); 25];
            for (o, xi) in out.iter_mut().zip(black_box(&xs).iter()) {
                *o = rk4_step(&b, xi, black_box(&u), 0.01);
            }
            out
        })
    });
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(50).measurement_time(std::time::Duration::from_secs(3)).warm_up_time(std::time::Duration::from_secs(1));
    targets = bench
}
criterion_main!(benches);
