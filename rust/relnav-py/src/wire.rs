//! Bindings of `relnav-wire`: the one encoder and decoder of the bus messages, for Python.
//!
//! Encoders take numpy arrays and return `bytes`; `wire_decode` returns a dict with numpy
//! arrays. With `validate=True` (the default) an encoder decodes its own output and raises
//! `ValueError` naming the offending field, so a bad message is caught where it is made;
//! tests that need malformed messages pass `validate=False`.

use numpy::ndarray::{Array1, Array2};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict, PyList};
use relnav_wire::{
    decode, field_offsets, CameraPose, Configure, EndOfRun, Estimate, FilterKind, InitMode, Kind, MeanPropagation, Message,
    RmekfNoise as WireNoise, RunPhase, Status, TargetId, REASON_NAMES,
};

use relnav_core::{CovFrame, MeanPropagation as CoreMean, RmekfNoise};

use crate::convert::{array, row_major, view1, view2, view3, F64Like};
use crate::error::{BindingError, BindingResult};
use crate::filters::{
    cov_frame, mean_propagation, rmekf_noise, student_t, DOF, ITERATIONS, OUTLIER_FACTOR, OUTLIER_RATE, TOLERANCE,
};
use crate::memory;

fn optional3(name: &str, a: Option<&F64Like<'_>>) -> BindingResult<[f64; 3]> {
    match a {
        Some(a) => array::<3>(name, a),
        None => Ok([0.0; 3]),
    }
}

fn target(name: &str) -> BindingResult<TargetId> {
    Ok(TargetId::new(name)?)
}

fn checked(bytes: Vec<u8>, validate: bool) -> BindingResult<Vec<u8>> {
    if validate {
        decode(&bytes)?;
    }
    Ok(bytes)
}

fn filter_kind(name: &str) -> BindingResult<FilterKind> {
    FilterKind::from_name(name)
        .ok_or_else(|| BindingError::Argument(format!("filter must be \"mekf\", \"ukf\" or \"rmekf\", got {name:?}")))
}

/// Encode one camera pose measurement (456 bytes, docs/wire.md).
///
/// Arguments (arrays under the module's coercion rule):
///     target: target id, 1-31 characters of `[A-Za-z0-9_-]`.
///     seq: sequence number (0 for the first pose after a configure).
///     t_s: image time (s).
///     r_m: (3,) measured position, observer axes (m).
///     q_obs_from_body: (4,) measured attitude `[w, x, y, z]`, unit to 1e-6.
///     cov_6x6: (6, 6) covariance on `[r (m), dtheta (rad)]`, symmetric positive definite.
///     force_body_n, torque_body_nm: (3,) thrust held over the interval ending at this
///         image, body axes (N, N m); None: zero.
///     validate: decode the result back and raise if it is malformed.
///     attitude_cov_frame: "body" or "observer": the axes of `cov_6x6`'s attitude block.
///
/// Returns:
///     bytes.
///
/// Raises:
///     ValueError: a bad shape or target; with `validate`, a message the decoder refuses
///         (the reason in brackets, e.g. `[non_finite]`).
#[pyfunction]
#[pyo3(signature = (target, seq, t_s, r_m, q_obs_from_body, cov_6x6, force_body_n=None, torque_body_nm=None, validate=true, attitude_cov_frame="body"))]
#[allow(clippy::too_many_arguments)]
pub fn wire_encode_camera_pose<'py>(
    py: Python<'py>,
    target: &str,
    seq: u64,
    t_s: f64,
    r_m: F64Like<'py>,
    q_obs_from_body: F64Like<'py>,
    cov_6x6: F64Like<'py>,
    force_body_n: Option<F64Like<'py>>,
    torque_body_nm: Option<F64Like<'py>>,
    validate: bool,
    attitude_cov_frame: &str,
) -> BindingResult<Bound<'py, PyBytes>> {
    let observer = cov_frame(attitude_cov_frame)? == CovFrame::Observer;
    let p = CameraPose {
        target: self::target(target)?,
        seq,
        t_s,
        r_m: array::<3>("r_m", &r_m)?,
        q_obs_from_body: array::<4>("q_obs_from_body", &q_obs_from_body)?,
        cov_6x6: row_major::<36>("cov_6x6", 6, &cov_6x6)?,
        force_body_n: optional3("force_body_n", force_body_n.as_ref())?,
        torque_body_nm: optional3("torque_body_nm", torque_body_nm.as_ref())?,
        cov_observer_frame: observer,
    };
    Ok(PyBytes::new(py, &checked(p.encode(), validate)?))
}

/// Encode a whole run of camera poses at once, sequence numbers `seq0, seq0 + 1, ...`.
///
/// Arguments as `wire_encode_camera_pose`, one row per pose: `t_s` (n,), `r_m` (n, 3),
/// `q_obs_from_body` (n, 4), `cov_6x6` (n, 6, 6), inputs (n, 3) or None; every pose is
/// validated (GIL released).
///
/// Returns:
///     list of n bytes objects.
///
/// Raises:
///     ValueError: a bad shape or target, or a pose the decoder refuses (naming its index).
///     MemoryError: the encodings would not fit in the memory available.
#[pyfunction]
#[pyo3(signature = (target, t_s, r_m, q_obs_from_body, cov_6x6, force_body_n=None, torque_body_nm=None, seq0=0, attitude_cov_frame="body"))]
#[allow(clippy::too_many_arguments)]
pub fn wire_encode_camera_poses<'py>(
    py: Python<'py>,
    target: &str,
    t_s: F64Like<'py>,
    r_m: F64Like<'py>,
    q_obs_from_body: F64Like<'py>,
    cov_6x6: F64Like<'py>,
    force_body_n: Option<F64Like<'py>>,
    torque_body_nm: Option<F64Like<'py>>,
    seq0: u64,
    attitude_cov_frame: &str,
) -> PyResult<Bound<'py, PyList>> {
    let tgt = self::target(target)?;
    let observer = cov_frame(attitude_cov_frame)? == CovFrame::Observer;
    let t = view1("t_s", &t_s, None)?;
    let n = t.len();
    let r = view2("r_m", &r_m, Some(n), 3)?;
    let q = view2("q_obs_from_body", &q_obs_from_body, Some(n), 4)?;
    let c = view3("cov_6x6", &cov_6x6, Some(n), 6, 6)?;
    let f = force_body_n.as_ref().map(|a| view2("force_body_n", a, Some(n), 3)).transpose()?;
    let tq = torque_body_nm.as_ref().map(|a| view2("torque_body_nm", a, Some(n), 3)).transpose()?;
    // the poses, then their encodings (456 bytes each) and Python's bytes objects
    memory::check_size("wire_encode_camera_poses' result", n as u128, 456 * 3, 1)?;
    let mut poses = memory::with_capacity("wire_encode_camera_poses' poses", n)?;
    for k in 0..n {
        let mut cov = [0.0; 36];
        for i in 0..6 {
            for j in 0..6 {
                cov[i * 6 + j] = c[[k, i, j]];
            }
        }
        poses.push(CameraPose {
            target: tgt,
            seq: seq0 + k as u64,
            t_s: t[k],
            r_m: [r[[k, 0]], r[[k, 1]], r[[k, 2]]],
            q_obs_from_body: [q[[k, 0]], q[[k, 1]], q[[k, 2]], q[[k, 3]]],
            cov_6x6: cov,
            force_body_n: f.as_ref().map_or([0.0; 3], |f| [f[[k, 0]], f[[k, 1]], f[[k, 2]]]),
            torque_body_nm: tq.as_ref().map_or([0.0; 3], |a| [a[[k, 0]], a[[k, 1]], a[[k, 2]]]),
            cov_observer_frame: observer,
        });
    }
    let encoded = py.detach(move || -> BindingResult<Vec<Vec<u8>>> {
        poses
            .iter()
            .enumerate()
            .map(|(k, p)| {
                let b = p.encode();
                decode(&b).map_err(|e| BindingError::Argument(format!("pose {k}: {e}")))?;
                Ok(b)
            })
            .collect()
    })?;
    let items: Vec<Bound<'py, PyBytes>> = encoded.iter().map(|b| PyBytes::new(py, b)).collect();
    PyList::new(py, items)
}

/// Encode a filter configuration for one target (1592 bytes; it starts the target's run).
///
/// Arguments (arrays under the module's coercion rule):
///     target: target id. run_id: the caller's run id, echoed by every status.
///     mass_kg: mass (kg). inertia_kg_m2: (3, 3) inertia, body axes (kg m^2).
///     force_psd_n2_s, torque_psd_n2m2_s: (3, 3) noise PSDs (N^2 s; N^2 m^2 s).
///     x0: (13,) initial state (with init="first_measurement" only its rate x0[10:13] is used).
///     p0: (12, 12) initial covariance, also every restart's.
///     t0_s: time of x0 (s), for init="given".
///     init: "given" (start from x0 at t0_s) or "first_measurement".
///     filters: a subset of ["mekf", "ukf", "rmekf"].
///     gate_probability: chi-square gate probability in (0, 1); None or 0: no gate.
///     max_substep_s: longest prediction substep (s).
///     validate: decode the result back and raise if it is malformed.
///     mekf_mean_propagation: "rk4" or "first_order" (the UKF ignores it).
///     rmekf_dof, rmekf_r_is_covariance, rmekf_max_iterations, rmekf_tolerance: the robust
///     MEKF's settings (as
///         relnav.run_filter's); sent whichever filters run.
///     rmekf_noise: "student_t" or "mixture"; rmekf_outlier_rate, rmekf_outlier_factor: the
///         mixture's prior outlier probability in [0, 1) and variance factor > 1, sent (and
///         checked) whatever the model.
///     history_len: late poses: how many of the newest poses the estimator keeps to re-filter
///         a late one from (0: none, a late pose is refused; the estimator caps it,
///         `--max-history-len`).
///
/// Returns:
///     bytes.
///
/// Raises:
///     ValueError: a bad shape, name or value; with `validate`, a message the decoder refuses.
#[pyfunction]
#[pyo3(
    signature = (target, run_id, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, x0, p0, t0_s=0.0, init="given", filters=vec!["mekf".to_string(), "ukf".to_string()], gate_probability=None, max_substep_s=0.01, validate=true, mekf_mean_propagation="rk4", rmekf_dof=DOF, rmekf_r_is_covariance=false, rmekf_max_iterations=ITERATIONS, rmekf_tolerance=TOLERANCE, rmekf_noise="student_t", rmekf_outlier_rate=OUTLIER_RATE, rmekf_outlier_factor=OUTLIER_FACTOR, history_len=0),
    text_signature = "(target, run_id, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, x0, p0, t0_s=0.0, init='given', filters=['mekf', 'ukf'], gate_probability=None, max_substep_s=0.01, validate=True, mekf_mean_propagation='rk4', rmekf_dof=20.0, rmekf_r_is_covariance=False, rmekf_max_iterations=10, rmekf_tolerance=0.001, rmekf_noise='student_t', rmekf_outlier_rate=0.05, rmekf_outlier_factor=5.0, history_len=0)"
)]
#[allow(clippy::too_many_arguments)]
pub fn wire_encode_configure<'py>(
    py: Python<'py>,
    target: &str,
    run_id: u64,
    mass_kg: f64,
    inertia_kg_m2: F64Like<'py>,
    force_psd_n2_s: F64Like<'py>,
    torque_psd_n2m2_s: F64Like<'py>,
    x0: F64Like<'py>,
    p0: F64Like<'py>,
    t0_s: f64,
    init: &str,
    filters: Vec<String>,
    gate_probability: Option<f64>,
    max_substep_s: f64,
    validate: bool,
    mekf_mean_propagation: &str,
    rmekf_dof: f64,
    rmekf_r_is_covariance: bool,
    rmekf_max_iterations: i64,
    rmekf_tolerance: f64,
    rmekf_noise: &str,
    rmekf_outlier_rate: f64,
    rmekf_outlier_factor: f64,
    history_len: u16,
) -> BindingResult<Bound<'py, PyBytes>> {
    let t = student_t(rmekf_dof, rmekf_r_is_covariance, rmekf_max_iterations, rmekf_tolerance)?;
    t.validate()?;
    let noise = match self::rmekf_noise(rmekf_noise, rmekf_outlier_rate, rmekf_outlier_factor)? {
        RmekfNoise::StudentT => WireNoise::StudentT,
        RmekfNoise::Mixture(_) => WireNoise::Mixture,
    };
    let mean_propagation = match mean_propagation(mekf_mean_propagation)? {
        CoreMean::Rk4 => MeanPropagation::Rk4,
        CoreMean::FirstOrder => MeanPropagation::FirstOrder,
    };
    let init = match init {
        "given" => InitMode::Given,
        "first_measurement" => InitMode::FromFirstMeasurement,
        other => return Err(BindingError::Argument(format!("init must be \"given\" or \"first_measurement\", got {other:?}"))),
    };
    let mut mask = 0u8;
    for f in &filters {
        mask |= filter_kind(f)?.bit();
    }
    let c = Configure {
        target: self::target(target)?,
        run_id,
        filters: mask,
        init,
        mean_propagation,
        mass_kg,
        inertia_kg_m2: row_major::<9>("inertia_kg_m2", 3, &inertia_kg_m2)?,
        force_psd_n2_s: row_major::<9>("force_psd_n2_s", 3, &force_psd_n2_s)?,
        torque_psd_n2m2_s: row_major::<9>("torque_psd_n2m2_s", 3, &torque_psd_n2m2_s)?,
        gate_probability: gate_probability.unwrap_or(0.0),
        max_substep_s,
        t0_s,
        x0: array::<13>("x0", &x0)?,
        p0_12x12: row_major::<144>("p0", 12, &p0)?,
        rmekf_dof: t.dof,
        rmekf_r_is_covariance: t.r_is_covariance,
        rmekf_max_iterations: t.max_iterations as u8,
        rmekf_tolerance: t.tolerance,
        rmekf_noise: noise,
        history_len,
        rmekf_outlier_rate,
        rmekf_outlier_factor,
    };
    Ok(PyBytes::new(py, &checked(c.encode(), validate)?))
}

/// Encode an end of run (64 bytes): `sent` payloads were put on the target's pose key in
/// run `run_id`; with `shutdown` the estimator exits once the run's final status is out.
/// Returns bytes; raises ValueError for a bad target.
#[pyfunction]
#[pyo3(signature = (target, run_id, sent, shutdown=false))]
pub fn wire_encode_end_of_run<'py>(
    py: Python<'py>,
    target: &str,
    run_id: u64,
    sent: u64,
    shutdown: bool,
) -> BindingResult<Bound<'py, PyBytes>> {
    let e = EndOfRun { target: self::target(target)?, run_id, sent, shutdown };
    Ok(PyBytes::new(py, &e.encode()))
}

/// Encode an estimate (1368 bytes; the estimator's output, here for tests and benchmarks).
///
/// Arguments: `target`, `filter` ("mekf" or "ukf"), `seq`, `t_s` (s), `state` (13,),
/// `covariance` (12, 12), `nis`, `accepted`, `validate` (decode back and raise if
/// malformed). Returns bytes; raises ValueError for a bad shape, name or message.
#[pyfunction]
#[pyo3(signature = (target, filter, seq, t_s, state, covariance, nis=0.0, accepted=true, validate=true))]
#[allow(clippy::too_many_arguments)]
pub fn wire_encode_estimate<'py>(
    py: Python<'py>,
    target: &str,
    filter: &str,
    seq: u64,
    t_s: f64,
    state: F64Like<'py>,
    covariance: F64Like<'py>,
    nis: f64,
    accepted: bool,
    validate: bool,
) -> BindingResult<Bound<'py, PyBytes>> {
    let e = Estimate {
        target: self::target(target)?,
        filter: filter_kind(filter)?,
        accepted,
        initialised: false,
        failed: false,
        reinitialised: false,
        filter_lost: false,
        revision: false,
        late: false,
        seq,
        t_s,
        state: array::<13>("state", &state)?,
        cov_12x12: row_major::<144>("covariance", 12, &covariance)?,
        nis,
        received: 0,
        rejected: 0,
        lost: 0,
        gated: 0,
        compute_ns: 0,
    };
    Ok(PyBytes::new(py, &checked(e.encode(), validate)?))
}

fn phase_name(p: RunPhase) -> &'static str {
    match p {
        RunPhase::Configured => "configured",
        RunPhase::Finished => "finished",
        RunPhase::ConfigRefused => "config_refused",
        RunPhase::Refused => "refused",
    }
}

/// Decode and validate one message (docs/wire.md).
///
/// Returns:
///     dict: `"kind"` ("camera_pose", "estimate", "configure", "end_of_run", "status"),
///     `"target"`, and the message's fields by name (arrays for vectors and matrices; a
///     pose's `"attitude_cov_frame"`, an estimate's flags `"accepted"`, `"initialised"`,
///     `"failed"`, `"reinitialised"`, `"filter_lost"`, `"revision"`, `"late"`, a configure's
///     `"mekf_mean_propagation"`, a status's counters, `"rejected_by_reason"` and `"reason"`
///     (the refusal a `config_refused` or `refused` status answers, else None)).
///
/// Raises:
///     ValueError: a malformed message, naming what is wrong and ending in its reason code
///         in brackets (e.g. `[truncated]`).
#[pyfunction]
pub fn wire_decode<'py>(py: Python<'py>, data: &[u8]) -> PyResult<Bound<'py, PyDict>> {
    let msg = decode(data).map_err(BindingError::from)?;
    let d = PyDict::new(py);
    let set = |k: &str, v: Bound<'py, PyAny>| d.set_item(k, v);
    let v1 = |a: &[f64]| Array1::from(a.to_vec()).into_pyarray(py).into_any();
    let m2 = |a: &[f64], n: usize| Array2::from_shape_vec((n, n), a.to_vec()).expect("n*n elements").into_pyarray(py).into_any();
    set("kind", msg.kind().name().into_pyobject(py)?.into_any())?;
    set("target", msg.target().as_str().into_pyobject(py)?.into_any())?;
    match msg {
        Message::CameraPose(p) => {
            set("seq", p.seq.into_pyobject(py)?.into_any())?;
            set("t_s", p.t_s.into_pyobject(py)?.into_any())?;
            set("r_m", v1(&p.r_m))?;
            set("q_obs_from_body", v1(&p.q_obs_from_body))?;
            set("cov_6x6", m2(&p.cov_6x6, 6))?;
            set("force_body_n", v1(&p.force_body_n))?;
            set("torque_body_nm", v1(&p.torque_body_nm))?;
            let frame = if p.cov_observer_frame { CovFrame::Observer } else { CovFrame::Body };
            set("attitude_cov_frame", frame.name().into_pyobject(py)?.into_any())?;
        }
        Message::Estimate(e) => {
            set("filter", e.filter.name().into_pyobject(py)?.into_any())?;
            set("accepted", pyo3::types::PyBool::new(py, e.accepted).to_owned().into_any())?;
            set("initialised", pyo3::types::PyBool::new(py, e.initialised).to_owned().into_any())?;
            set("failed", pyo3::types::PyBool::new(py, e.failed).to_owned().into_any())?;
            set("reinitialised", pyo3::types::PyBool::new(py, e.reinitialised).to_owned().into_any())?;
            set("filter_lost", pyo3::types::PyBool::new(py, e.filter_lost).to_owned().into_any())?;
            set("revision", pyo3::types::PyBool::new(py, e.revision).to_owned().into_any())?;
            set("late", pyo3::types::PyBool::new(py, e.late).to_owned().into_any())?;
            set("seq", e.seq.into_pyobject(py)?.into_any())?;
            set("t_s", e.t_s.into_pyobject(py)?.into_any())?;
            set("state", v1(&e.state))?;
            set("covariance", m2(&e.cov_12x12, 12))?;
            set("nis", e.nis.into_pyobject(py)?.into_any())?;
            for (k, v) in [
                ("received", e.received),
                ("rejected", e.rejected),
                ("lost", e.lost),
                ("gated", e.gated),
                ("compute_ns", e.compute_ns),
            ] {
                set(k, v.into_pyobject(py)?.into_any())?;
            }
        }
        Message::Configure(c) => {
            set("run_id", c.run_id.into_pyobject(py)?.into_any())?;
            let names: Vec<&str> = FilterKind::ALL.iter().filter(|k| c.runs(**k)).map(|k| k.name()).collect();
            set("filters", PyList::new(py, names)?.into_any())?;
            let init = match c.init {
                InitMode::Given => "given",
                InitMode::FromFirstMeasurement => "first_measurement",
            };
            set("init", init.into_pyobject(py)?.into_any())?;
            let mean = match c.mean_propagation {
                MeanPropagation::Rk4 => CoreMean::Rk4,
                MeanPropagation::FirstOrder => CoreMean::FirstOrder,
            };
            set("mekf_mean_propagation", mean.name().into_pyobject(py)?.into_any())?;
            set("mass_kg", c.mass_kg.into_pyobject(py)?.into_any())?;
            set("inertia_kg_m2", m2(&c.inertia_kg_m2, 3))?;
            set("force_psd_n2_s", m2(&c.force_psd_n2_s, 3))?;
            set("torque_psd_n2m2_s", m2(&c.torque_psd_n2m2_s, 3))?;
            let gate = if c.gate_probability > 0.0 {
                c.gate_probability.into_pyobject(py)?.into_any()
            } else {
                py.None().into_bound(py)
            };
            set("gate_probability", gate)?;
            set("max_substep_s", c.max_substep_s.into_pyobject(py)?.into_any())?;
            set("t0_s", c.t0_s.into_pyobject(py)?.into_any())?;
            set("x0", v1(&c.x0))?;
            set("p0", m2(&c.p0_12x12, 12))?;
            set("rmekf_dof", c.rmekf_dof.into_pyobject(py)?.into_any())?;
            set("rmekf_r_is_covariance", pyo3::types::PyBool::new(py, c.rmekf_r_is_covariance).to_owned().into_any())?;
            set("rmekf_max_iterations", c.rmekf_max_iterations.into_pyobject(py)?.into_any())?;
            set("rmekf_tolerance", c.rmekf_tolerance.into_pyobject(py)?.into_any())?;
            let noise = match c.rmekf_noise {
                WireNoise::StudentT => "student_t",
                WireNoise::Mixture => "mixture",
            };
            set("rmekf_noise", noise.into_pyobject(py)?.into_any())?;
            set("rmekf_outlier_rate", c.rmekf_outlier_rate.into_pyobject(py)?.into_any())?;
            set("rmekf_outlier_factor", c.rmekf_outlier_factor.into_pyobject(py)?.into_any())?;
            set("history_len", c.history_len.into_pyobject(py)?.into_any())?;
        }
        Message::EndOfRun(e) => {
            set("run_id", e.run_id.into_pyobject(py)?.into_any())?;
            set("sent", e.sent.into_pyobject(py)?.into_any())?;
            set("shutdown", pyo3::types::PyBool::new(py, e.shutdown).to_owned().into_any())?;
        }
        Message::Status(s) => status_into(py, &d, &s)?,
    }
    Ok(d)
}

fn status_into<'py>(py: Python<'py>, d: &Bound<'py, PyDict>, s: &Status) -> PyResult<()> {
    d.set_item("run_id", s.run_id)?;
    d.set_item("phase", phase_name(s.phase))?;
    // the refusal a `config_refused` or `refused` status answers; None on the others
    d.set_item("reason", (s.reason != 0).then(|| REASON_NAMES[usize::from(s.reason)]))?;
    for (k, v) in [
        ("received", s.received),
        ("rejected", s.rejected),
        ("lost", s.lost),
        ("missing", s.missing),
        ("gated_mekf", s.gated_mekf),
        ("gated_ukf", s.gated_ukf),
        ("filter_errors", s.filter_errors),
        ("reinitialised_mekf", s.reinitialised_mekf),
        ("reinitialised_ukf", s.reinitialised_ukf),
    ] {
        d.set_item(k, v)?;
    }
    let by = PyDict::new(py);
    for (name, n) in REASON_NAMES.iter().zip(s.rejected_by_reason.iter()) {
        if *n > 0 {
            by.set_item(*name, *n)?;
        }
    }
    d.set_item("rejected_by_reason", by)?;
    Ok(())
}

/// Decode and validate many estimates at once (GIL released).
///
/// Returns:
///     dict of arrays: `"seq"` (n,), `"t_s"`, `"state"` (n, 13), `"covariance"`
///     (n, 12, 12), `"nis"`, `"accepted"`, `"initialised"`, `"failed"`, `"reinitialised"`,
///     `"filter_lost"`, `"revision"`, `"late"`, `"compute_ns"`, plus `"target"` and `"filter"` lists.
///
/// Raises:
///     ValueError: naming the first malformed payload (by index) and its reason.
#[pyfunction]
pub fn wire_decode_estimates<'py>(py: Python<'py>, payloads: Vec<Vec<u8>>) -> PyResult<Bound<'py, PyDict>> {
    let decoded = py.detach(move || -> BindingResult<Vec<Estimate>> {
        payloads
            .iter()
            .enumerate()
            .map(|(i, b)| Estimate::decode(b).map_err(|e| BindingError::Argument(format!("estimate {i}: {e} [{}]", e.reason()))))
            .collect()
    })?;
    let n = decoded.len();
    let d = PyDict::new(py);
    let col = |f: &dyn Fn(&Estimate) -> f64| Array1::from_iter(decoded.iter().map(f)).into_pyarray(py);
    d.set_item("seq", Array1::from_iter(decoded.iter().map(|e| e.seq)).into_pyarray(py))?;
    d.set_item("t_s", col(&|e| e.t_s))?;
    d.set_item("nis", col(&|e| e.nis))?;
    d.set_item("compute_ns", Array1::from_iter(decoded.iter().map(|e| e.compute_ns)).into_pyarray(py))?;
    d.set_item("accepted", Array1::from_iter(decoded.iter().map(|e| e.accepted)).into_pyarray(py))?;
    d.set_item("initialised", Array1::from_iter(decoded.iter().map(|e| e.initialised)).into_pyarray(py))?;
    d.set_item("failed", Array1::from_iter(decoded.iter().map(|e| e.failed)).into_pyarray(py))?;
    d.set_item("reinitialised", Array1::from_iter(decoded.iter().map(|e| e.reinitialised)).into_pyarray(py))?;
    d.set_item("filter_lost", Array1::from_iter(decoded.iter().map(|e| e.filter_lost)).into_pyarray(py))?;
    d.set_item("revision", Array1::from_iter(decoded.iter().map(|e| e.revision)).into_pyarray(py))?;
    d.set_item("late", Array1::from_iter(decoded.iter().map(|e| e.late)).into_pyarray(py))?;
    let states = Array2::from_shape_fn((n, 13), |(k, i)| decoded[k].state[i]);
    d.set_item("state", states.into_pyarray(py))?;
    let covs = numpy::ndarray::Array3::from_shape_fn((n, 12, 12), |(k, i, j)| decoded[k].cov_12x12[i * 12 + j]);
    d.set_item("covariance", covs.into_pyarray(py))?;
    d.set_item("target", decoded.iter().map(|e| e.target.as_str().to_string()).collect::<Vec<_>>())?;
    d.set_item("filter", decoded.iter().map(|e| e.filter.name()).collect::<Vec<_>>())?;
    Ok(d)
}

/// The header-checked kind of a message and, for an estimate, its filter and sequence
/// number, without validating the body (that is `wire_decode`'s job). Cheap enough for a
/// Zenoh callback.
///
/// Returns:
///     (kind, filter or None, seq or None).
///
/// Raises:
///     ValueError: a header the decoder refuses (magic, version, kind, length).
#[pyfunction]
pub fn wire_peek(data: &[u8]) -> BindingResult<(&'static str, Option<&'static str>, Option<u64>)> {
    let kind = relnav_wire::peek_kind(data)?;
    if kind != Kind::Estimate {
        return Ok((kind.name(), None, None));
    }
    let off = |name: &str| field_offsets(kind).iter().find(|f| f.0 == name).map(|f| f.1).unwrap_or(0);
    let filter = match data[off("filter")] {
        1 => Some(FilterKind::Mekf.name()),
        2 => Some(FilterKind::Ukf.name()),
        4 => Some(FilterKind::Rmekf.name()),
        _ => None,
    };
    let s = off("seq");
    let mut seq = [0u8; 8];
    seq.copy_from_slice(&data[s..s + 8]);
    Ok((kind.name(), filter, Some(u64::from_le_bytes(seq))))
}

fn kind_from_name(name: &str) -> BindingResult<Kind> {
    Kind::ALL
        .into_iter()
        .find(|k| k.name() == name)
        .ok_or_else(|| BindingError::Argument(format!("unknown message kind {name:?}")))
}

/// Length in bytes of a message of `kind` (`"camera_pose"`, `"estimate"`, `"configure"`,
/// `"end_of_run"`, `"status"`), header included. Raises ValueError for an unknown kind.
#[pyfunction]
pub fn wire_message_len(kind: &str) -> BindingResult<usize> {
    Ok(kind_from_name(kind)?.message_len())
}

/// `[(field, offset, length), ...]` of a kind's byte layout, offsets in bytes from the
/// message start (the header is bytes 0..8; docs/wire.md). Raises ValueError for an
/// unknown kind.
#[pyfunction]
pub fn wire_field_offsets(kind: &str) -> BindingResult<Vec<(&'static str, usize, usize)>> {
    Ok(field_offsets(kind_from_name(kind)?).to_vec())
}

/// Register the wire functions and constants on the module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("WIRE_VERSION", relnav_wire::VERSION)?;
    m.add("WIRE_REASONS", REASON_NAMES.to_vec())?;
    m.add_function(wrap_pyfunction!(wire_encode_camera_pose, m)?)?;
    m.add_function(wrap_pyfunction!(wire_encode_camera_poses, m)?)?;
    m.add_function(wrap_pyfunction!(wire_encode_configure, m)?)?;
    m.add_function(wrap_pyfunction!(wire_encode_end_of_run, m)?)?;
    m.add_function(wrap_pyfunction!(wire_encode_estimate, m)?)?;
    m.add_function(wrap_pyfunction!(wire_decode, m)?)?;
    m.add_function(wrap_pyfunction!(wire_peek, m)?)?;
    m.add_function(wrap_pyfunction!(wire_decode_estimates, m)?)?;
    m.add_function(wrap_pyfunction!(wire_message_len, m)?)?;
    m.add_function(wrap_pyfunction!(wire_field_offsets, m)?)?;
    Ok(())
}
