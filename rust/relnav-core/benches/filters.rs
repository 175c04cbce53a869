//! Criterion benchmarks of the filters: one 100 Hz step (predict 10 ms + update) of the
//! MEKF and the UKF, and the UKF's irreducible work, 25 bare RK4 steps, side by side.
use std::hint::black_box;

use criterion::{criterion_group, criterion_main, Criterion};
use nalgebra::{Matrix3, Quaternion, SMatrix, Vector3};
use relnav_core::attitude::{quat_from_rotvec, quat_mul};
use relnav_core::filter::{Filter, FilterConfig, Measurement};
use relnav_core::propagate::rk4_step;
use relnav_core::{ErrorMatrix, Inputs, Mekf, RigidBody, RigidState, StateVector, Ukf};

fn body() -> RigidBody {
    RigidBody::new(4.616, Matrix3::new(0.0230, -0.0003, 0.0002, -0.0003, 0.0242, -0.0001, 0.0002, -0.0001, 0.0214)).unwrap()
}

fn x0() -> RigidState {
    RigidState {
        r_m: Vector3::new(1.0, 0.0, 0.0),
        v_m_s: Vector3::new(-0.1, 0.0, 0.0),
        q_obs_from_body: Quaternion::new(0.0, 0.0, 0.0, 1.0),
        omega_b_rad_s: Vector3::new(0.1, -0.02, -0.0001),
    }
}

fn config() -> FilterConfig {
    FilterConfig::new(body(), Matrix3::identity() * 1e-7, Matrix3::identity() * 1e-9).unwrap()
}

fn p0() -> ErrorMatrix {
    let d = [1e-4, 1e-4, 1e-4, 4e-2, 4e-2, 4e-2, 1e-3, 1e-3, 1e-3, 0.09, 0.09, 0.09];
    ErrorMatrix::from_diagonal(&nalgebra::SVector::<f64, 12>::from_column_slice(&d))
}

/// A fixed cycle of 200 measurements along the trajectory driven by `u` (not random:
/// criterion's iterations then see the same work).
fn measurements(u: &Inputs) -> Vec<Measurement> {
    let b = body();
    let mut x = x0().to_vector();
    let cov = SMatrix::<f64, 6, 6>::from_diagonal(&nalgebra::SVector::<f64, 6>::from_column_slice(&[2.5e-5, 2.5e-5, 2.5e-5, 3e-4, 3e-4, 3e-4]));
    (1..=200)
        .map(|k| {
            x = rk4_step(&b, &x, u, 0.01);
            let s = RigidState::from_vector(&x);
            let wiggle = 1e-3 * (k as f64 * 0.7).sin();
            let q = quat_mul(&s.q_obs_from_body, &quat_from_rotvec(&Vector3::new(wiggle, -wiggle, 0.5 * wiggle)));
            Measurement::new(k as f64 * 0.01, s.r_m + Vector3::repeat(wiggle), q, cov).unwrap()
        })
        .collect()
}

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
    // The paper's scenario: no thrust (its section 3 drops F_T, F_R).
    let coast = Inputs::default();
    // Thrusting: a body force and torque, so that every block of the Jacobian is live.
    let thrust = Inputs::body(Vector3::new(0.112, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0108));
    bench_step::<Mekf>(c, "mekf_step_100hz_coast", coast);
    bench_step::<Ukf>(c, "ukf_step_100hz_coast", coast);
    bench_step::<Mekf>(c, "mekf_step_100hz_thrust", thrust);
    bench_step::<Ukf>(c, "ukf_step_100hz_thrust", thrust);
    let b = body();
    let x: StateVector = x0().to_vector();
    let u = thrust;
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
