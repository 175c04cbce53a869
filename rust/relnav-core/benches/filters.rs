//! Criterion benchmarks of the filters: one 100 Hz step (predict 10 ms + update) of the
//! MEKF and the UKF, and the UKF's irreducible work, 25 bare RK4 steps, side by side.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use relnav_core::filter::Filter;
use relnav_core::propagate::rk4_step;
use relnav_core::{Inputs, Mekf, StateVector, Ukf};

mod common;
use common::{body, coast, config, measurements, p0, thrust, x0};

/// One 100 Hz step: `process` (predict 10 ms with `u`, update, health check).
fn bench_step<F: Filter>(c: &mut Criterion, name: &str, u: Inputs) {
    let ms = measurements(&u);
    let start = F::new(&config(), &x0(), &p0(), 0.0).unwrap();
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
    bench_step::<Mekf>(c, "mekf_step_100hz_coast", coast());
    bench_step::<Ukf>(c, "ukf_step_100hz_coast", coast());
    bench_step::<Mekf>(c, "mekf_step_100hz_thrust", thrust());
    bench_step::<Ukf>(c, "ukf_step_100hz_thrust", thrust());
    let b = body();
    let x: StateVector = x0().to_vector();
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
