//! Criterion benchmarks of the filters: one 100 Hz step (predict 10 ms + update) of the
//! MEKF and the UKF, and the UKF's irreducible work, 25 bare RK4 steps, side by side; and
//! the options of issue 14: the update with an observer-frame R (rotated with the predicted
//! attitude) and the MEKF's first-order mean propagation.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use relnav_core::propagate::rk4_step;
use relnav_core::{CovFrame, Filter, FilterConfig, FilterError, Inputs, MeanPropagation, Measurement, Mekf, StateVector, Ukf};

/// The shared test kit (the benchmark fixture).
#[path = "../tests/common/mod.rs"]
mod common;
use common::{bench_config, bench_measurements, bench_p0, coast, paper_x0, spheres, thrust};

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

fn bench(c: &mut Criterion) {
    bench_step(c, "mekf_step_100hz_coast", coast(), Mekf::new);
    bench_step(c, "ukf_step_100hz_coast", coast(), Ukf::new);
    bench_step(c, "mekf_step_100hz_thrust", thrust(), Mekf::new);
    bench_step(c, "ukf_step_100hz_thrust", thrust(), Ukf::new);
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
