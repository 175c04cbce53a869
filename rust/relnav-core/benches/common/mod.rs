//! The fixture the benchmarks (`benches/filters.rs`, `benches/propagate.rs`) and the timing
//! examples (`examples/step_counts.rs`, `examples/step_parts.rs`) share: the SPHERES body, the paper's tumble, a filter
//! configuration, and a fixed cycle of 200 measurements along the trajectory (not random:
//! every iteration sees the same work).
#![allow(dead_code)] // each user takes what it needs

use nalgebra::{Matrix3, Quaternion, SMatrix, Vector3};
use relnav_core::attitude::{quat_from_rotvec, quat_mul};
use relnav_core::filter::{FilterConfig, Measurement};
use relnav_core::propagate::rk4_step;
use relnav_core::{ErrorMatrix, Inputs, RigidBody, RigidState};

pub fn body() -> RigidBody {
    RigidBody::new(4.616, Matrix3::new(0.0230, -0.0003, 0.0002, -0.0003, 0.0242, -0.0001, 0.0002, -0.0001, 0.0214)).unwrap()
}

pub fn x0() -> RigidState {
    RigidState {
        r_m: Vector3::new(1.0, 0.0, 0.0),
        v_m_s: Vector3::new(-0.1, 0.0, 0.0),
        q_obs_from_body: Quaternion::new(0.0, 0.0, 0.0, 1.0),
        omega_b_rad_s: Vector3::new(0.1, -0.02, -0.0001),
    }
}

pub fn config() -> FilterConfig {
    FilterConfig::new(body(), Matrix3::identity() * 1e-7, Matrix3::identity() * 1e-9).unwrap()
}

pub fn p0() -> ErrorMatrix {
    let d = [1e-4, 1e-4, 1e-4, 4e-2, 4e-2, 4e-2, 1e-3, 1e-3, 1e-3, 0.09, 0.09, 0.09];
    ErrorMatrix::from_diagonal(&nalgebra::SVector::<f64, 12>::from_column_slice(&d))
}

/// The paper's scenario: no thrust (its section 3 drops F_T, F_R).
pub fn coast() -> Inputs {
    Inputs::default()
}

/// Thrusting: a body force and torque, so that every block of the Jacobian is live.
pub fn thrust() -> Inputs {
    Inputs::body(Vector3::new(0.112, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0108))
}

/// 200 measurements at 100 Hz along the trajectory driven by `u`, with a small wiggle.
pub fn measurements(u: &Inputs) -> Vec<Measurement> {
    let b = body();
    let mut x = x0().to_vector();
    let cov = SMatrix::<f64, 6, 6>::from_diagonal(&nalgebra::SVector::<f64, 6>::from_column_slice(&[
        2.5e-5, 2.5e-5, 2.5e-5, 3e-4, 3e-4, 3e-4,
    ]));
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
