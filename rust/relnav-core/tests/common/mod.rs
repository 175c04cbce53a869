//! The one Rust test kit of relnav-core: fixtures (the SPHERES body, the paper's initial
//! state), a seeded random source, truth and measurement generation, and the benchmark
//! fixture. Compiled into the integration tests (`mod common;`), the benches and examples
//! (`#[path = "../tests/common/mod.rs"]`) and the crate's own unit tests (`lib.rs`, as
//! `testkit`), so every Rust test, bench and example uses these same definitions.
//!
//! Truth is the core propagator with optional white process noise (no MuJoCo here);
//! pose noise is Gaussian, composed as `q_meas = q_true ⊗ exp(n_θ)`.
#![allow(dead_code)] // each user takes what it needs

use nalgebra::{Matrix3, Quaternion, SMatrix, Vector3};
use relnav_core::attitude::{normalized, quat_from_rotvec, quat_mul};
use relnav_core::linalg::cholesky;
use relnav_core::propagate::rk4_step;
use relnav_core::{ErrorMatrix, ErrorVector, FilterConfig, Inputs, Matrix6, Measurement, RigidBody, RigidState, Vector6};

/// The SPHERES mass properties (plain numbers, shared with other crates' tests).
mod spheres;
pub use spheres::{SPHERES_INERTIA_KG_M2, SPHERES_MASS_KG};

/// SplitMix64 with Box–Muller normals: small, seeded, reproducible.
pub struct Rng {
    state: u64,
    spare: Option<f64>,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self { state: seed ^ 0x9E37_79B9_7F4A_7C15, spare: None }
    }
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    /// Uniform in (0, 1).
    pub fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    pub fn normal(&mut self) -> f64 {
        if let Some(s) = self.spare.take() {
            return s;
        }
        let (u1, u2) = (self.uniform(), self.uniform());
        let r = (-2.0 * u1.ln()).sqrt();
        let (s, c) = (2.0 * std::f64::consts::PI * u2).sin_cos();
        self.spare = Some(r * s);
        r * c
    }
    pub fn normal3(&mut self) -> Vector3<f64> {
        Vector3::new(self.normal(), self.normal(), self.normal())
    }
    /// A draw from N(0, C) given the lower Cholesky factor of C.
    pub fn gaussian6(&mut self, l: &Matrix6) -> Vector6 {
        l * Vector6::from_fn(|_, _| self.normal())
    }
}

/// The SPHERES satellite as a rigid body ([`SPHERES_MASS_KG`], [`SPHERES_INERTIA_KG_M2`]).
pub fn spheres() -> RigidBody {
    RigidBody::new(SPHERES_MASS_KG, Matrix3::from_row_slice(&SPHERES_INERTIA_KG_M2)).unwrap()
}

/// A generic tumbling state (not the paper's), for unit tests of single functions.
pub fn sample_state(omega_b_rad_s: Vector3<f64>) -> RigidState {
    RigidState {
        r_m: Vector3::new(1.0, 0.2, -0.3),
        v_m_s: Vector3::new(-0.1, 0.02, 0.01),
        q_obs_from_body: normalized(&Quaternion::new(0.3, -0.2, 0.9, 0.1)),
        omega_b_rad_s,
    }
}

/// The paper's initial state (eqs. 70–74, scalar-first quaternion).
pub fn paper_x0() -> RigidState {
    RigidState {
        r_m: Vector3::new(1.0, 0.0, 0.0),
        v_m_s: Vector3::new(-0.1, 0.0, 0.0),
        q_obs_from_body: Quaternion::new(0.0, 0.0, 0.0, 1.0),
        omega_b_rad_s: Vector3::new(0.1, -0.02, -0.0001),
    }
}

/// Truth at `t_k = k dt` (k = 0..=steps): RK4 with inputs `u(k)` plus, per step, a white
/// force (observer axes) and torque (body axes) of the given PSDs held over the step
/// (variance PSD/dt per axis, the discrete equivalent of the continuous noise).
#[allow(clippy::too_many_arguments)]
pub fn truth(
    body: &RigidBody,
    x0: &RigidState,
    dt: f64,
    steps: usize,
    u: impl Fn(usize) -> Inputs,
    force_psd: f64,
    torque_psd: f64,
    rng: &mut Rng,
) -> Vec<RigidState> {
    let mut out = Vec::with_capacity(steps + 1);
    let mut x = x0.to_vector();
    out.push(*x0);
    let (sf, st) = ((force_psd / dt).sqrt(), (torque_psd / dt).sqrt());
    for k in 0..steps {
        let mut uk = u(k);
        uk.force_obs_n += rng.normal3() * sf;
        uk.torque_body_nm += rng.normal3() * st;
        x = rk4_step(body, &x, &uk, dt);
        out.push(RigidState::from_vector(&x));
    }
    out
}

/// A Gaussian pose measurement of `truth` at `t_s` with covariance `cov`.
pub fn measure(truth: &RigidState, t_s: f64, cov: &Matrix6, rng: &mut Rng) -> Measurement {
    let l = cholesky(cov).unwrap();
    let n = rng.gaussian6(&l);
    let q = quat_mul(&truth.q_obs_from_body, &quat_from_rotvec(&Vector3::new(n[3], n[4], n[5])));
    // random sign: the filters must not care
    let q = if rng.uniform() < 0.5 { -q } else { q };
    Measurement::new(t_s, truth.r_m + Vector3::new(n[0], n[1], n[2]), q, *cov).unwrap()
}

/// Diagonal 6×6 covariance from 1-σ position (m) and attitude (rad).
pub fn pose_cov(sigma_r_m: f64, sigma_theta_rad: f64) -> Matrix6 {
    let (a, b) = (sigma_r_m * sigma_r_m, sigma_theta_rad * sigma_theta_rad);
    Matrix6::from_diagonal(&Vector6::new(a, a, a, b, b, b))
}

/// Diagonal P0 from 1-σ per error group.
pub fn p0(sr: f64, sv: f64, st: f64, sw: f64) -> ErrorMatrix {
    let mut d = ErrorVector::zeros();
    for i in 0..3 {
        d[i] = sr * sr;
        d[3 + i] = sv * sv;
        d[6 + i] = st * st;
        d[9 + i] = sw * sw;
    }
    ErrorMatrix::from_diagonal(&d)
}

// ---------------------------------------------------------------------------------------
// The benchmark fixture (benches/filters.rs, benches/propagate.rs, examples/step_counts.rs,
// examples/step_parts.rs): the paper's tumble, a filter configuration, and a fixed cycle of
// 200 measurements along the trajectory (not random: every iteration sees the same work).
// ---------------------------------------------------------------------------------------

/// The benchmarks' filter configuration (force PSD 1e-7 N²·s, torque PSD 1e-9 N²·m²·s).
pub fn bench_config() -> FilterConfig {
    FilterConfig::new(spheres(), Matrix3::identity() * 1e-7, Matrix3::identity() * 1e-9).unwrap()
}

/// The benchmarks' P0.
pub fn bench_p0() -> ErrorMatrix {
    let d = [1e-4, 1e-4, 1e-4, 4e-2, 4e-2, 4e-2, 1e-3, 1e-3, 1e-3, 0.09, 0.09, 0.09];
    ErrorMatrix::from_diagonal(&ErrorVector::from_column_slice(&d))
}

/// The paper's scenario: no thrust (its section 3 drops F_T, F_R).
pub fn coast() -> Inputs {
    Inputs::default()
}

/// Thrusting: a body force and torque, so that every block of the Jacobian is live.
pub fn thrust() -> Inputs {
    Inputs::body(Vector3::new(0.112, 0.0, 0.0), Vector3::new(0.0, 0.0, 0.0108))
}

/// 200 measurements at 100 Hz along the trajectory from [`paper_x0`] driven by `u`, with a
/// small deterministic wiggle.
pub fn bench_measurements(u: &Inputs) -> Vec<Measurement> {
    let b = spheres();
    let mut x = paper_x0().to_vector();
    let cov = SMatrix::<f64, 6, 6>::from_diagonal(&Vector6::from_column_slice(&[2.5e-5, 2.5e-5, 2.5e-5, 3e-4, 3e-4, 3e-4]));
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
