//! Fixtures of the estimator's unit tests: a configuration, a pose stream, decoders.

use nalgebra::{Matrix3, Vector3};
use relnav_core::attitude::{quat_from_rotvec, quat_mul};
use relnav_core::propagate::rk4_step;
use relnav_core::{Inputs, RigidBody, RigidState, StateVector};
use relnav_wire::{
    decode, CameraPose, Configure, Estimate, FilterKind, InitMode, MeanPropagation, Message, RmekfNoise, Status, TargetId,
};

use crate::outlet::{OutChannel, Outgoing};
use crate::spheres::{SPHERES_INERTIA_KG_M2, SPHERES_MASS_KG};

/// Estimates per pose with [`configure`]: one per filter, all three run.
pub const FILTERS: usize = FilterKind::ALL.len();

pub fn name(s: &str) -> TargetId {
    TargetId::new(s).unwrap()
}

/// Target `t0`'s configuration, run 7, all three filters, no gate, 10 ms substeps.
pub fn configure(init: InitMode) -> Configure {
    let mut x0 = [0.0; 13];
    x0[0] = 1.0;
    x0[3] = -0.1;
    x0[9] = 1.0;
    x0[10] = 0.1;
    x0[11] = -0.02;
    let mut p0 = [0.0; 144];
    for (i, d) in [1e-2, 1e-2, 1e-2, 1e-3, 1e-3, 1e-3, 1e-2, 1e-2, 1e-2, 1e-4, 1e-4, 1e-4].iter().enumerate() {
        p0[i * 13] = *d;
    }
    let d3 = |v: f64| [v, 0.0, 0.0, 0.0, v, 0.0, 0.0, 0.0, v];
    Configure {
        target: name("t0"),
        run_id: 7,
        filters: 7,
        init,
        mean_propagation: MeanPropagation::Rk4,
        mass_kg: SPHERES_MASS_KG,
        inertia_kg_m2: SPHERES_INERTIA_KG_M2,
        force_psd_n2_s: d3(1e-8),
        torque_psd_n2m2_s: d3(1e-10),
        gate_probability: 0.0,
        max_substep_s: 0.01,
        t0_s: 0.0,
        x0,
        p0_12x12: p0,
        rmekf_dof: relnav_core::filter::config::DEFAULT_STUDENT_T_DOF,
        rmekf_r_is_covariance: false,
        rmekf_max_iterations: relnav_core::filter::config::DEFAULT_STUDENT_T_MAX_ITERATIONS as u8,
        rmekf_tolerance: relnav_core::filter::config::DEFAULT_STUDENT_T_TOLERANCE,
        rmekf_noise: RmekfNoise::StudentT,
        history_len: 0,
        rmekf_outlier_rate: relnav_core::filter::config::DEFAULT_OUTLIER_RATE,
        rmekf_outlier_factor: relnav_core::filter::config::DEFAULT_OUTLIER_FACTOR,
    }
}

/// The same configuration for another target and run.
pub fn configure_for(target: &str, run_id: u64) -> Configure {
    Configure { target: name(target), run_id, ..configure(InitMode::Given) }
}

/// Poses of target `t0`: a torque-free tumble with deterministic pseudo-noise, every 20 ms
/// (two substeps), the first at t = 0.02 s.
pub fn poses(n: usize) -> Vec<CameraPose> {
    let c = configure(InitMode::Given);
    let body = RigidBody::new(c.mass_kg, Matrix3::from_row_slice(&c.inertia_kg_m2)).unwrap();
    let mut x = StateVector::from_row_slice(&c.x0);
    let mut out = Vec::new();
    let mut cov = [0.0; 36];
    for i in 0..6 {
        cov[i * 7] = if i < 3 { 1e-6 } else { 1e-4 };
    }
    for k in 0..n {
        for _ in 0..2 {
            x = rk4_step(&body, &x, &Inputs::default(), 0.01);
        }
        let noise = |j: usize| ((k * 7 + j * 13) as f64 * 0.618).sin();
        let s = RigidState::from_vector(&x);
        let dq = quat_from_rotvec(&Vector3::new(noise(3), noise(4), noise(5)).scale(0.01));
        let q = quat_mul(&s.q_obs_from_body, &dq);
        out.push(CameraPose {
            target: name("t0"),
            seq: k as u64,
            t_s: 0.02 * (k + 1) as f64,
            r_m: [s.r_m.x + 1e-3 * noise(0), s.r_m.y + 1e-3 * noise(1), s.r_m.z + 1e-3 * noise(2)],
            q_obs_from_body: [q.w, q.i, q.j, q.k],
            cov_6x6: cov,
            force_body_n: [0.0; 3],
            torque_body_nm: [0.0; 3],
            cov_observer_frame: false,
        });
    }
    out
}

/// The same poses for another target.
pub fn poses_for(target: &str, n: usize) -> Vec<CameraPose> {
    poses(n).into_iter().map(|p| CameraPose { target: name(target), ..p }).collect()
}

pub fn estimates(outs: &[Outgoing], kind: FilterKind) -> Vec<Estimate> {
    outs.iter().filter(|o| o.channel == OutChannel::Estimate(kind)).map(|o| Estimate::decode(&o.bytes).unwrap()).collect()
}

pub fn statuses(outs: &[Outgoing]) -> Vec<Status> {
    outs.iter()
        .filter(|o| o.channel == OutChannel::Status)
        .map(|o| match decode(&o.bytes).unwrap() {
            Message::Status(s) => s,
            m => panic!("not a status: {m:?}"),
        })
        .collect()
}

pub fn last_status(outs: &[Outgoing]) -> Status {
    *statuses(outs).last().expect("a status")
}
