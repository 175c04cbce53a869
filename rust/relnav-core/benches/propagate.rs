//! Criterion benchmarks of the propagator: one RK4 step and a 2000-step propagation, on the
//! filter benchmark's fixture (`tests/common`).
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use relnav_core::propagate::{propagate, rk4_step};
use relnav_core::{Inputs, StateVector};

/// The shared test kit (the benchmark fixture).
#[path = "../tests/common/mod.rs"]
mod common;
use common::{paper_x0, spheres, thrust};

fn bench(c: &mut Criterion) {
    let (body, x0, u) = (spheres(), paper_x0().to_vector(), thrust());
    c.bench_function("rk4_step", |b| b.iter(|| rk4_step(&body, black_box(&x0), black_box(&u), 0.01)));
    let mut out = vec![StateVector::zeros(); 2001];
    c.bench_function("propagate_2000_steps", |b| {
        b.iter(|| propagate(&body, black_box(&x0), 0.01, |_| Inputs::default(), &mut out).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
