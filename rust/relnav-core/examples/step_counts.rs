//! A fixed amount of filter work, for instruction counting with callgrind (noise-free on a
//! shared machine, unlike wall time): `cargo build --release -p relnav-core --example
//! step_counts` then `valgrind --tool=callgrind target/release/examples/step_counts mekf 2000`.
//! Runs `steps` 100 Hz steps (predict 10 ms + update) of the chosen filter, or as many 25-point
//! batches of bare RK4 steps (`rk4x25`), along the criterion benchmark's trajectory, and
//! prints the mean wall time per step (for quick A/B checks; criterion gives the numbers).
use std::hint::black_box;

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

fn run<F: Filter>(u: Inputs, steps: usize) {
    let b = body();
    let cfg = FilterConfig::new(b, Matrix3::identity() * 1e-7, Matrix3::identity() * 1e-9).unwrap();
    let d = [1e-4, 1e-4, 1e-4, 4e-2, 4e-2, 4e-2, 1e-3, 1e-3, 1e-3, 0.09, 0.09, 0.09];
    let p0 = ErrorMatrix::from_diagonal(&nalgebra::SVector::<f64, 12>::from_column_slice(&d));
    let cov = SMatrix::<f64, 6, 6>::from_diagonal(&nalgebra::SVector::<f64, 6>::from_column_slice(&[2.5e-5, 2.5e-5, 2.5e-5, 3e-4, 3e-4, 3e-4]));
    let mut x = x0().to_vector();
    let ms: Vec<Measurement> = (1..=200)
        .map(|k| {
            x = rk4_step(&b, &x, &u, 0.01);
            let s = RigidState::from_vector(&x);
            let w = 1e-3 * (k as f64 * 0.7).sin();
            let q = quat_mul(&s.q_obs_from_body, &quat_from_rotvec(&Vector3::new(w, -w, 0.5 * w)));
            Measurement::new(k as f64 * 0.01, s.r_m + Vector3::repeat(w), q, cov).unwrap()
        })
        .collect();
    let start = F::new(&cfg, &x0(), &p0, 0.0).unwrap();
    let mut f = start.clone();
    for i in 0..steps {
        if i % ms.len() == 0 {
            f = start.clone();
        }
        black_box(f.process(black_box(&ms[i % ms.len()]), black_box(&u)).unwrap());
    }
    black_box(f.state());
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let what = args.get(1).map(String::as_str).unwrap_or("mekf");
    let steps: usize = args.get(2).and_then(|s| s.parse().ok()).unwrap_or(2000);
    let thrust = args.get(3).map(|s| s == "thrust").unwrap_or(false);
    let u = if thrust { Inputs::body(Vector3::new(0.112, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0108)) } else { Inputs::default() };
    let t0 = std::time::Instant::now();
    match what {
        "mekf" => run::<Mekf>(u, steps),
        "ukf" => run::<Ukf>(u, steps),
        "rk4x25" => {
            let b = body();
            let xs: [StateVector; 25] = [x0().to_vector(); 25];
            for _ in 0..steps {
                let mut out = [StateVector::zeros(); 25];
                for (o, xi) in out.iter_mut().zip(black_box(&xs).iter()) {
                    *o = rk4_step(&b, xi, black_box(&u), 0.01);
                }
                black_box(out);
            }
        }
        other => panic!("unknown workload {other:?} (mekf, ukf, rk4x25)"),
    }
    println!("{what} {} ns/step", t0.elapsed().as_nanos() as f64 / steps as f64);
}
