//! `relnav.run_filter`: one filter over a whole run of measurements in one call, GIL
//! released, driven through relnav-core's `Track` (the wrapper the estimator drives too).

use nalgebra::{Quaternion, Vector3};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use relnav_core::filter::config::DEFAULT_MAX_DT_S;
use relnav_core::{AnyFilter, Filter, FilterError, FilterKind, Inputs, Matrix6, Measurement, RigidState};
use relnav_core::{Track, TrackStart, TrackStep, ERROR_DIM, STATE_DIM};

use crate::convert::{mask, rows3, square, vector, view1, view2, BoolLike, F64Like};
use crate::error::{BindingError, BindingResult};
use crate::filters::{config, cov_frame, FilterSettings, DOF, ITERATIONS, OUTLIER_FACTOR, OUTLIER_RATE, TOLERANCE};
use crate::memory;

/// Run one filter over N measurements (GIL released).
///
/// Row k is the pose measured at `t_s[k]`; the inputs of row k are held over the interval
/// that ends at `t_s[k]`. Without `x0` the filter starts at row 0 from its measurement
/// (position and attitude measured, v = 0, omega = `omega0_b_rad_s` or 0, covariance P0);
/// with `x0` it starts at `t0_s` (default `t_s[0]`) and every row is an update. A row with
/// `valid[k]` False is a missed frame: the filter does not see it and the row reports a
/// prediction made on a copy. A step whose covariance fails its health check does not
/// raise: the filter is lost (that row and the rows until the next valid one have no
/// estimate, NaN) and restarts at the next valid row from its measurement with P0, exactly
/// as a first start (rate `omega0_b_rad_s`, else x0's, else 0).
///
/// Arguments (arrays under the module's coercion rule: anything numpy.asarray(a,
/// dtype=float64) takes; `valid` as bool):
///     kind: "mekf", "ukf" or "rmekf".
///     t_s: (N,) measurement times (s), non-decreasing.
///     r_m: (N, 3) measured positions, observer axes (m).
///     q: (N, 4) measured attitudes q_obs_from_body `[w, x, y, z]`, unit to 1e-6.
///     R: (6, 6) or (N, 6, 6) measurement covariance on `[r (m), dtheta (rad)]`.
///     mass_kg, inertia_kg_m2: the body the filter assumes (kg; (3, 3) kg m^2, body axes).
///     force_psd_n2_s, torque_psd_n2m2_s: the noise PSDs (Wc1 in N^2 s, observer axes;
///         Wc2 in N^2 m^2 s, body axes): a number, a (3,) diagonal or a (3, 3) matrix.
///     P0: (12, 12) initial covariance on `[dr, dv, dtheta, domega]`, also every restart's.
///     x0: (13,) initial state, or None (start from row 0's measurement).
///     t0_s: time of x0 (s), default `t_s[0]`.
///     omega0_b_rad_s: (3,) body rate of a start from a measurement (rad/s).
///     force_body_n, torque_body_nm: (N, 3) thruster force (N) and torque (N m), body axes.
///     valid: (N,) bool, False for a missed frame (row 0 must be valid without x0).
///     gate_probability: chi-square gate probability in (0, 1); None: no gate.
///     max_dt_s: longest prediction substep (s), default 0.01.
///     attitude_cov_frame: "body" (R's attitude block in body axes, `q_true = q_meas *
///         exp(dtheta)`) or "observer" (`q_true = exp(dtheta) * q_meas`; rotated with the
///         filter's predicted attitude).
///     mekf_mean_propagation: "rk4" or "first_order" (the MEKF's mean by one Euler step
///         per substep, the paper's eq. 30); the UKF ignores it.
///     rmekf_dof, rmekf_r_is_covariance, rmekf_max_iterations, rmekf_tolerance: the robust
///         MEKF's Student-t degrees of freedom (> 0; > 2 when R is taken as the noise's
///         covariance rather than its scale), iteration cap (1 to 100) and tolerance (in
///         (0, 1)); rmekf_noise "student_t" (default) or "mixture", the mixture's prior
///         outlier probability rmekf_outlier_rate in [0, 1) and its variance factor
///         rmekf_outlier_factor > 1 (defaults 0.05 and 5); the other filters ignore them.
///
/// Returns:
///     dict with "states" (N, 13), "covariances" (N, 12, 12), "nis" (N,) (NaN without an
///     update), "accepted" (N,) bool (applied, not gated out), "updated" (N,) bool (an
///     update was made), "reinit" (N,) bool (restarted at that row), "lost" (N,) bool (no
///     valid estimate at that row: NaN), "r_scale" (N,) (the factor the update multiplied R
///     by: 1 for the MEKF and the UKF, the robust MEKF's 1/E[lambda] (times the scale's
///     share of R, e.g. (nu - 2)/nu, when R is the covariance); NaN
///     without an update) and "reinit_count" (int).
///
/// Raises:
///     ValueError: a bad shape or value, or a bad measurement (naming the row).
///     MemoryError: the result would not fit in the memory available.
#[pyfunction]
#[pyo3(
    signature = (kind, t_s, r_m, q, R, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, P0, x0=None, t0_s=None, omega0_b_rad_s=None, force_body_n=None, torque_body_nm=None, valid=None, gate_probability=None, max_dt_s=DEFAULT_MAX_DT_S, attitude_cov_frame="body", mekf_mean_propagation="rk4", rmekf_dof=DOF, rmekf_r_is_covariance=false, rmekf_max_iterations=ITERATIONS, rmekf_tolerance=TOLERANCE, rmekf_noise="student_t", rmekf_outlier_rate=OUTLIER_RATE, rmekf_outlier_factor=OUTLIER_FACTOR),
    text_signature = "(kind, t_s, r_m, q, R, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, P0, x0=None, t0_s=None, omega0_b_rad_s=None, force_body_n=None, torque_body_nm=None, valid=None, gate_probability=None, max_dt_s=0.01, attitude_cov_frame='body', mekf_mean_propagation='rk4', rmekf_dof=20.0, rmekf_r_is_covariance=False, rmekf_max_iterations=10, rmekf_tolerance=0.001, rmekf_noise='student_t', rmekf_outlier_rate=0.05, rmekf_outlier_factor=5.0)"
)]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn run_filter<'py>(
    py: Python<'py>,
    kind: &str,
    t_s: F64Like<'py>,
    r_m: F64Like<'py>,
    q: F64Like<'py>,
    R: F64Like<'py>,
    mass_kg: f64,
    inertia_kg_m2: F64Like<'py>,
    force_psd_n2_s: &Bound<'py, PyAny>,
    torque_psd_n2m2_s: &Bound<'py, PyAny>,
    P0: F64Like<'py>,
    x0: Option<F64Like<'py>>,
    t0_s: Option<f64>,
    omega0_b_rad_s: Option<F64Like<'py>>,
    force_body_n: Option<F64Like<'py>>,
    torque_body_nm: Option<F64Like<'py>>,
    valid: Option<BoolLike<'py>>,
    gate_probability: Option<f64>,
    max_dt_s: f64,
    attitude_cov_frame: &str,
    mekf_mean_propagation: &str,
    rmekf_dof: f64,
    rmekf_r_is_covariance: bool,
    rmekf_max_iterations: i64,
    rmekf_tolerance: f64,
    rmekf_noise: &str,
    rmekf_outlier_rate: f64,
    rmekf_outlier_factor: f64,
) -> PyResult<Bound<'py, PyDict>> {
    let kind: FilterKind = kind.parse().map_err(BindingError::from)?;
    let frame = cov_frame(attitude_cov_frame)?;
    let cfg = FilterSettings {
        mass_kg,
        inertia_kg_m2,
        force_psd_n2_s,
        torque_psd_n2m2_s,
        gate_probability,
        max_dt_s,
        mekf_mean_propagation,
        rmekf_dof,
        rmekf_r_is_covariance,
        rmekf_max_iterations,
        rmekf_tolerance,
        rmekf_noise,
        rmekf_outlier_rate,
        rmekf_outlier_factor,
    }
    .config()?;
    let times = measurement_times(&t_s)?;
    let n = times.len();
    // the outputs: states, covariances (and the per-row measurements) before any of them
    memory::check_size("run_filter's result", n as u128, ((STATE_DIM + ERROR_DIM * ERROR_DIM + 36 + 8) * 8) as u128, 1)?;
    let ra = view2("r_m", &r_m, Some(n), 3)?;
    let qa = view2("q", &q, Some(n), 4)?;
    let valid = mask("valid", valid.as_ref(), n)?;
    let fb = rows3("force_body_n", force_body_n.as_ref(), n)?;
    let tb = rows3("torque_body_nm", torque_body_nm.as_ref(), n)?;
    let p0 = square::<12>("P0", &P0)?;
    let omega0 = omega0_b_rad_s.as_ref().map(|w| vector::<3>("omega0_b_rad_s", w)).transpose()?;
    let start: Option<RigidState> =
        x0.as_ref().map(|x| vector::<STATE_DIM>("x0", x).map(|v| RigidState::from_vector(&v))).transpose()?;
    if start.is_none() && !valid[0] {
        return Err(BindingError::Argument(
            "without x0 the filter starts from the first measurement, but valid[0] is False".into(),
        )
        .into());
    }
    // the rate of a (re)start from a measurement
    let omega0 = omega0.or(start.map(|s| s.omega_b_rad_s)).unwrap_or_else(Vector3::zeros);
    let meas = measurements(&times, &ra, &qa, &R, &valid, frame)?;
    let times: Vec<f64> = times.to_vec();

    let mut o = Out {
        states: memory::with_capacity("run_filter's states", n * STATE_DIM)?,
        covs: memory::with_capacity("run_filter's covariances", n * ERROR_DIM * ERROR_DIM)?,
        nis: vec![f64::NAN; n],
        r_scale: vec![f64::NAN; n],
        accepted: vec![false; n],
        updated: vec![false; n],
        reinit: vec![false; n],
        lost: vec![false; n],
    };
    let (out, reinit_count) = py.detach(move || -> BindingResult<(Out, u64)> {
        let row_err = |k: usize, e: FilterError| BindingError::Argument(format!("run_filter row {k} (t_s = {}): {e}", times[k]));
        let how = match start {
            Some(state) => TrackStart::Given { state, t0_s: t0_s.unwrap_or(times[0]) },
            None => TrackStart::FirstMeasurement,
        };
        let mut track = Track::new(kind, &cfg, how, &p0, omega0)?;
        for k in 0..n {
            let u = Inputs::body(fb[k], tb[k]);
            match &meas[k] {
                Some(m) => {
                    match track.process(m, &u).map_err(|e| row_err(k, e))? {
                        TrackStep::Updated(rep) => {
                            o.nis[k] = rep.nis;
                            o.r_scale[k] = rep.r_scale;
                            o.accepted[k] = rep.accepted;
                            o.updated[k] = true;
                        }
                        TrackStep::Reinitialised => o.reinit[k] = true,
                        TrackStep::Initialised | TrackStep::Lost(_) => {}
                    }
                    o.push(k, track.estimate());
                }
                None => {
                    let g = track.predicted(times[k], &u).map_err(|e| row_err(k, e))?;
                    o.push(k, g.as_ref());
                }
            }
        }
        Ok((o, track.reinitialisations()))
    })?;
    let shape_err = |e: numpy::ndarray::ShapeError| BindingError::Argument(format!("run_filter output: {e}"));
    let d = PyDict::new(py);
    d.set_item("states", Array2::from_shape_vec((n, STATE_DIM), out.states).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item("covariances", Array3::from_shape_vec((n, ERROR_DIM, ERROR_DIM), out.covs).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item("nis", Array1::from_vec(out.nis).into_pyarray(py))?;
    d.set_item("r_scale", Array1::from_vec(out.r_scale).into_pyarray(py))?;
    d.set_item("accepted", Array1::from_vec(out.accepted).into_pyarray(py))?;
    d.set_item("updated", Array1::from_vec(out.updated).into_pyarray(py))?;
    d.set_item("reinit", Array1::from_vec(out.reinit).into_pyarray(py))?;
    d.set_item("lost", Array1::from_vec(out.lost).into_pyarray(py))?;
    d.set_item("reinit_count", reinit_count)?;
    Ok(d)
}

/// The measurement times `t_s` (N,) of `run_filter` and `run_filter_late`, N >= 1.
pub(crate) fn measurement_times<'a>(t_s: &'a F64Like<'_>) -> BindingResult<numpy::ndarray::ArrayView1<'a, f64>> {
    let times = view1("t_s", t_s, None)?;
    if times.is_empty() {
        return Err(BindingError::Argument("t_s must have at least one measurement time".into()));
    }
    Ok(times)
}

/// The measurements of the valid rows (invalid rows may hold anything, e.g. NaN), with
/// `R` (6, 6) for all or (N, 6, 6) per row.
pub(crate) fn measurements(
    times: &numpy::ndarray::ArrayView1<'_, f64>,
    ra: &numpy::ndarray::ArrayView2<'_, f64>,
    qa: &numpy::ndarray::ArrayView2<'_, f64>,
    r: &F64Like<'_>,
    valid: &[bool],
    frame: relnav_core::CovFrame,
) -> BindingResult<Vec<Option<Measurement>>> {
    let n = times.len();
    let rc = r.as_array();
    let cov_at: Box<dyn Fn(usize) -> Matrix6> = match rc.shape() {
        [6, 6] => {
            let c = Matrix6::from_fn(|i, j| rc[[i, j]]);
            Box::new(move |_| c)
        }
        [m, 6, 6] if *m == n => Box::new(|k| Matrix6::from_fn(|i, j| rc[[k, i, j]])),
        other => return Err(BindingError::Argument(format!("R must have shape (6, 6) or ({n}, 6, 6), got {other:?}"))),
    };
    Ok((0..n)
        .map(|k| {
            valid[k].then(|| Measurement {
                t_s: times[k],
                r_m: Vector3::new(ra[[k, 0]], ra[[k, 1]], ra[[k, 2]]),
                q_obs_from_body: Quaternion::new(qa[[k, 0]], qa[[k, 1]], qa[[k, 2]], qa[[k, 3]]),
                cov: cov_at(k),
                attitude_cov_frame: frame,
            })
        })
        .collect())
}

/// Predictions of one filter from one estimate, as `run_filter` makes them on the rows
/// without a measurement (GIL released): for each `t_out[k]`, a copy of the filter at
/// `(x, P, t_s)` predicted to `t_out[k]` with the inputs of row k held.
///
/// With `start=False` the estimate is one the filter made itself (e.g. the estimator
/// published it): its bits are taken as they are (relnav-core `AnyFilter::resume`), so the
/// predictions equal those of the filter that made it bit for bit. With `start=True` it is a
/// run's initial state (x0, P0 at t0): the filter is built as a given start is
/// (`AnyFilter::new_kind`: q renormalised, P symmetrised), as `run_filter(x0=...)` starts.
///
/// Arguments (arrays under the module's coercion rule):
///     kind: "mekf", "ukf" or "rmekf".
///     x: (13,) the estimate's state; P: (12, 12) its covariance; t_s: its time (s).
///     t_out: (M,) times to predict to (s), each at or after `t_s`.
///     mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, max_dt_s,
///         mekf_mean_propagation: the filter's configuration, as for `run_filter`.
///     force_body_n, torque_body_nm: (M, 3) thrust held over each prediction (N, N m); None: 0.
///     start: the estimate is a run's initial state (see above).
///
/// Returns:
///     dict with "states" (M, 13), "covariances" (M, 12, 12) and "ok" (M,) bool (False: the
///     prediction failed its health check; that row has no estimate, NaN).
///
/// Raises:
///     ValueError: a bad shape or value, a time before `t_s` or beyond the longest prediction.
#[pyfunction]
#[pyo3(signature = (kind, x, P, t_s, t_out, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, force_body_n=None, torque_body_nm=None, max_dt_s=DEFAULT_MAX_DT_S, mekf_mean_propagation="rk4", start=false),
    text_signature = "(kind, x, P, t_s, t_out, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, force_body_n=None, torque_body_nm=None, max_dt_s=0.01, mekf_mean_propagation='rk4', start=False)")]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn predict_from<'py>(
    py: Python<'py>,
    kind: &str,
    x: F64Like<'py>,
    P: F64Like<'py>,
    t_s: f64,
    t_out: F64Like<'py>,
    mass_kg: f64,
    inertia_kg_m2: F64Like<'py>,
    force_psd_n2_s: &Bound<'py, PyAny>,
    torque_psd_n2m2_s: &Bound<'py, PyAny>,
    force_body_n: Option<F64Like<'py>>,
    torque_body_nm: Option<F64Like<'py>>,
    max_dt_s: f64,
    mekf_mean_propagation: &str,
    start: bool,
) -> PyResult<Bound<'py, PyDict>> {
    let kind: FilterKind = kind.parse().map_err(BindingError::from)?;
    // a prediction never reads the robust MEKF's noise model: its defaults
    let cfg = config(
        mass_kg,
        &inertia_kg_m2,
        force_psd_n2_s,
        torque_psd_n2m2_s,
        None,
        max_dt_s,
        mekf_mean_propagation,
        relnav_core::StudentT::default(),
        relnav_core::RmekfNoise::default(),
    )?;
    let x = vector::<STATE_DIM>("x", &x)?;
    let p = square::<12>("P", &P)?;
    let times: Vec<f64> = view1("t_out", &t_out, None)?.to_vec();
    let m = times.len();
    memory::check_size("predict_from's result", m as u128, ((STATE_DIM + ERROR_DIM * ERROR_DIM + 8) * 8) as u128, 1)?;
    let fb = rows3("force_body_n", force_body_n.as_ref(), m)?;
    let tb = rows3("torque_body_nm", torque_body_nm.as_ref(), m)?;
    let base = if start {
        AnyFilter::new_kind(kind, &cfg, &RigidState::from_vector(&x), &p, t_s)
    } else {
        AnyFilter::resume(kind, &cfg, &x, &p, t_s)
    }
    .map_err(BindingError::from)?;
    let mut o = Out {
        states: memory::with_capacity("predict_from's states", m * STATE_DIM)?,
        covs: memory::with_capacity("predict_from's covariances", m * ERROR_DIM * ERROR_DIM)?,
        nis: Vec::new(),
        r_scale: Vec::new(),
        accepted: Vec::new(),
        updated: Vec::new(),
        reinit: Vec::new(),
        lost: vec![false; m],
    };
    let out = py.detach(move || -> BindingResult<Out> {
        for k in 0..m {
            let u = Inputs::body(fb[k], tb[k]);
            // Track::predicted's steps: the input checks, then a copy predicted
            relnav_core::filter::substeps(base.time_s(), times[k], &u, cfg.max_dt_s)
                .map_err(|e| BindingError::Argument(format!("predict_from row {k} (t = {}): {e}", times[k])))?;
            let mut g = base.clone();
            let ok = g.predict_to(times[k], &u).is_ok();
            o.push(k, ok.then_some(&g));
        }
        Ok(o)
    })?;
    let shape_err = |e: numpy::ndarray::ShapeError| BindingError::Argument(format!("predict_from output: {e}"));
    let d = PyDict::new(py);
    d.set_item("states", Array2::from_shape_vec((m, STATE_DIM), out.states).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item("covariances", Array3::from_shape_vec((m, ERROR_DIM, ERROR_DIM), out.covs).map_err(shape_err)?.into_pyarray(py))?;
    let ok: Vec<bool> = out.lost.iter().map(|l| !l).collect();
    d.set_item("ok", Array1::from_vec(ok).into_pyarray(py))?;
    Ok(d)
}

/// What `run_filter` returns, row by row.
struct Out {
    /// (n, 13) row-major
    states: Vec<f64>,
    /// (n, 12, 12) row-major
    covs: Vec<f64>,
    nis: Vec<f64>,
    r_scale: Vec<f64>,
    accepted: Vec<bool>,
    updated: Vec<bool>,
    reinit: Vec<bool>,
    lost: Vec<bool>,
}

impl Out {
    /// Row `k`'s estimate, or NaN (no estimate: the row is lost).
    fn push(&mut self, k: usize, f: Option<&AnyFilter>) {
        match f {
            Some(f) => {
                self.states.extend_from_slice(f.state().to_vector().as_slice());
                self.covs.extend_from_slice(f.covariance().transpose().as_slice());
            }
            None => {
                self.states.extend_from_slice(&[f64::NAN; STATE_DIM]);
                self.covs.extend_from_slice(&[f64::NAN; ERROR_DIM * ERROR_DIM]);
                self.lost[k] = true;
            }
        }
    }
}
