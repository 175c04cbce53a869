//! Criterion benchmarks of the propagator: one RK4 step and a 2000-step propagation.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, Quaternion, Vector3};
use relnav_core::propagate::{propagate, rk4_step};
use relnav_core::{Inputs, RigidBody, RigidState, StateVector};

fn setup() -> (RigidBody, StateVector) {
    let body = RigidBody::new(
        4.616,
        Matrix3::new(0.0230, -0.0003, 0.0002, -0.0003, 0.0242, -0.0001, 0.0002, -0.0001, 0.0214),
    )
    .unwrap();
    let x0 = RigidState {
        r_m: Vector3::new(1.0, 0.0, 0.0),
        v_m_s: Vector3::new(-0.1, 0.0, 0.0),
        q_obs_from_body: Quaternion::new(0.0, 0.0, 0.0, 1.0),
        omega_b_rad_s: Vector3::new(0.1, -0.02, -0.0001),
    }
    .to_vector();
    (body, x0)
}

fn bench(c: &mut Criterion) {
    let (body, x0) = setup();
    let u = Inputs::body(Vector3::new(0.112, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0108));
    c.bench_function("rk4_step", |b| b.iter(|| rk4_step(&body, black_box(&x0), black_box(&u), 0.01)));
    let mut out = vec![StateVector::zeros(); 2001];
    c.bench_function("propagate_2000_steps", |b| {
        b.iter(|| propagate(&body, black_box(&x0), 0.01, |_| Inputs::default(), &mut out).unwrap())
    });
}

criterion_group!(benches, bench);
criterion_main!(benches);
