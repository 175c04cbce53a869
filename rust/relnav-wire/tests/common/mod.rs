//! Sample messages shared by the wire tests.
#![allow(dead_code)]

use relnav_wire::*;

/// The SPHERES mass properties of the Rust test kit (relnav-core's `tests/common`).
#[path = "../../../relnav-core/tests/common/spheres.rs"]
mod spheres;
use spheres::{SPHERES_INERTIA_KG_M2, SPHERES_MASS_KG};

pub fn target(name: &str) -> TargetId {
    TargetId::new(name).expect("valid test target")
}

/// A unit quaternion from four arbitrary numbers (not all zero).
pub fn unit(q: [f64; 4]) -> [f64; 4] {
    let n = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    [q[0] / n, q[1] / n, q[2] / n, q[3] / n]
}

/// A symmetric positive-definite N×N matrix, row-major: diag(d) + small symmetric coupling.
pub fn spd<const N: usize>(d: f64) -> Vec<f64> {
    let mut m = vec![0.0; N * N];
    for i in 0..N {
        m[i * N + i] = d * (1.0 + i as f64 * 0.1);
        for j in 0..i {
            let c = d * 0.01 * ((i + j) as f64).sin();
            m[i * N + j] = c;
            m[j * N + i] = c;
        }
    }
    m
}

pub fn pose() -> CameraPose {
    let mut cov = [0.0; 36];
    cov.copy_from_slice(&spd::<6>(1e-4));
    CameraPose {
        target: target("spheres-1"),
        seq: 7,
        t_s: 0.07,
        r_m: [1.0, -0.0, 2.5e-310],
        q_obs_from_body: unit([0.1, -0.2, 0.3, 0.9]),
        cov_6x6: cov,
        force_body_n: [0.112, 0.0, -0.112],
        torque_body_nm: [0.0, 0.0108, 0.0],
        cov_observer_frame: true,
    }
}

pub fn estimate() -> Estimate {
    let mut cov = [0.0; 144];
    cov.copy_from_slice(&spd::<12>(1e-3));
    let q = unit([0.5, 0.5, -0.5, 0.4]);
    let mut state = [0.0; 13];
    for (i, s) in state.iter_mut().enumerate() {
        *s = i as f64 * 0.1 - 0.3;
    }
    state[6..10].copy_from_slice(&q);
    Estimate {
        target: target("t0"),
        filter: FilterKind::Ukf,
        accepted: true,
        initialised: false,
        failed: false,
        reinitialised: true,
        filter_lost: false,
        revision: false,
        late: true,
        seq: 123_456_789_012,
        t_s: 12.34,
        state,
        cov_12x12: cov,
        nis: 5.9,
        received: 1000,
        rejected: 3,
        lost: 1,
        gated: 2,
        compute_ns: 4321,
    }
}

pub fn configure() -> Configure {
    let mut p0 = [0.0; 144];
    p0.copy_from_slice(&spd::<12>(0.01));
    let mut x0 = [0.0; 13];
    x0[0] = 1.0;
    x0[3] = -0.1;
    x0[9] = 1.0;
    x0[10] = 0.1;
    Configure {
        target: target("T_2"),
        run_id: 42,
        filters: 7,
        init: InitMode::FromFirstMeasurement,
        mean_propagation: MeanPropagation::FirstOrder,
        mass_kg: SPHERES_MASS_KG,
        inertia_kg_m2: SPHERES_INERTIA_KG_M2,
        force_psd_n2_s: [1e-8, 0.0, 0.0, 0.0, 1e-8, 0.0, 0.0, 0.0, 1e-8],
        torque_psd_n2m2_s: [1e-10, 0.0, 0.0, 0.0, 1e-10, 0.0, 0.0, 0.0, 1e-10],
        gate_probability: 0.999,
        max_substep_s: 0.01,
        t0_s: 0.0,
        x0,
        p0_12x12: p0,
        rmekf_dof: 3.5,
        rmekf_r_is_covariance: true,
        rmekf_max_iterations: 12,
        rmekf_tolerance: 1e-4,
        rmekf_noise: RmekfNoise::Mixture,
        history_len: 64,
        rmekf_outlier_rate: 0.15,
        rmekf_outlier_factor: 25.0,
    }
}

pub fn end_of_run() -> EndOfRun {
    EndOfRun { target: target("t0"), run_id: 9, sent: 2001, shutdown: true }
}

pub fn status() -> Status {
    let mut s = Status::new(target("t0"), 9, RunPhase::Finished);
    s.received = 2001;
    s.rejected = 1;
    s.lost = 0;
    s.missing = 0;
    s.gated_mekf = 3;
    s.gated_ukf = 4;
    s.filter_errors = 0;
    s.rejected_by_reason[8] = 1;
    s.rejected_by_reason[Reason::QueueFull.code()] = 2;
    s
}

pub fn all_messages() -> Vec<Message> {
    vec![
        Message::CameraPose(pose()),
        Message::Estimate(estimate()),
        Message::Configure(configure()),
        Message::EndOfRun(end_of_run()),
        Message::Status(status()),
    ]
}
