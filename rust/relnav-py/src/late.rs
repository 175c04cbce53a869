//! `relnav.run_filter_late`: one filter over measurements that arrive out of image-time
//! order (a late camera), through relnav-core's `LateTrack` (bounded history, re-filtered
//! from a late image's time), GIL released.

use nalgebra::Vector3;
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::IntoPyArray;
use pyo3::prelude::*;
use pyo3::types::PyDict;
use relnav_core::filter::config::DEFAULT_MAX_DT_S;
use relnav_core::filter::late::{LateError, LateTrack, Settled};
use relnav_core::{Filter, FilterKind, Inputs, Track, TrackStart, TrackStep, ERROR_DIM, STATE_DIM};

use crate::convert::{rows3, square, vector, view1, view2, F64Like};
use crate::error::{BindingError, BindingResult};
use crate::filters::{cov_frame, FilterSettings, DOF, ITERATIONS, OUTLIER_FACTOR, OUTLIER_RATE, TOLERANCE};
use crate::memory;
use crate::run::{measurement_times, measurements};

/// Run one filter over N measurements that arrive in the order `arrival` (GIL released).
///
/// Rows are in image-time order (`t_s` non-decreasing) as for `run_filter`; `arrival` (N,)
/// is a permutation of `0..N`: the rows in the order the filter receives them. A row that
/// arrives after a later image is inserted at its image time and the rows after it are
/// filtered again (`docs/filters.md`, "Late measurements"), within a history of
/// `history_len` rows; a row older than the history reaches is refused (its reason in
/// "refusals"). The filter starts from the first row it takes (as `run_filter` without x0).
///
/// Arguments as `run_filter`'s (the same names and units), plus:
///     arrival: (N,) int, the arrival order.
///     history_len: the number of measurements kept for re-filtering (>= 1).
///
/// Returns:
///     dict with, per row in image-time order, the final estimate at its image time (after
///     every re-filtering): "states" (N, 13), "covariances" (N, 12, 12), "nis" (N,),
///     "accepted" (N,) bool, "updated" (N,) bool, "refused" (N,) bool (NaN estimates);
///     per arrival k (in arrival order): "current_t_s" (N,) and "current_states" (N, 13),
///     the estimate at the newest image time after the k-th arrival (what is published),
///     "refiltered" (N,) int (the rows filtered again for it); "refusals": list of
///     (row, reason).
///
/// Raises:
///     ValueError: a bad shape or value, or a bad measurement (naming the row).
#[pyfunction]
#[pyo3(
    signature = (kind, t_s, r_m, q, R, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, P0, arrival, history_len, omega0_b_rad_s=None, force_body_n=None, torque_body_nm=None, gate_probability=None, max_dt_s=DEFAULT_MAX_DT_S, attitude_cov_frame="body", mekf_mean_propagation="rk4", rmekf_dof=DOF, rmekf_r_is_covariance=false, rmekf_max_iterations=ITERATIONS, rmekf_tolerance=TOLERANCE, rmekf_noise="student_t", rmekf_outlier_rate=OUTLIER_RATE, rmekf_outlier_factor=OUTLIER_FACTOR),
    text_signature = "(kind, t_s, r_m, q, R, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, P0, arrival, history_len, omega0_b_rad_s=None, force_body_n=None, torque_body_nm=None, gate_probability=None, max_dt_s=0.01, attitude_cov_frame='body', mekf_mean_propagation='rk4', rmekf_dof=20.0, rmekf_r_is_covariance=False, rmekf_max_iterations=10, rmekf_tolerance=0.001, rmekf_noise='student_t', rmekf_outlier_rate=0.05, rmekf_outlier_factor=5.0)"
)]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn run_filter_late<'py>(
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
    arrival: F64Like<'py>,
    history_len: usize,
    omega0_b_rad_s: Option<F64Like<'py>>,
    force_body_n: Option<F64Like<'py>>,
    torque_body_nm: Option<F64Like<'py>>,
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
    memory::check_size("run_filter_late's result", n as u128, ((2 * STATE_DIM + ERROR_DIM * ERROR_DIM + 36 + 8) * 8) as u128, 1)?;
    let ra = view2("r_m", &r_m, Some(n), 3)?;
    let qa = view2("q", &q, Some(n), 4)?;
    let order = permutation(&view1("arrival", &arrival, Some(n))?)?;
    let valid = vec![true; n];
    let meas = measurements(&times, &ra, &qa, &R, &valid, frame)?;
    let fb = rows3("force_body_n", force_body_n.as_ref(), n)?;
    let tb = rows3("torque_body_nm", torque_body_nm.as_ref(), n)?;
    let p0 = square::<12>("P0", &P0)?;
    let omega0 = omega0_b_rad_s.as_ref().map(|w| vector::<3>("omega0_b_rad_s", w)).transpose()?.unwrap_or_else(Vector3::zeros);
    let times: Vec<f64> = times.to_vec();
    let track = Track::new(kind, &cfg, TrackStart::FirstMeasurement, &p0, omega0).map_err(BindingError::from)?;
    let mut late = LateTrack::new(track, history_len).map_err(|e| BindingError::Argument(e.to_string()))?;
    let out = py.detach(move || -> BindingResult<LateOut> {
        let mut o = LateOut::new(n)?;
        for (a, &k) in order.iter().enumerate() {
            let m = meas[k].as_ref().expect("all rows valid");
            match late.process(m, &Inputs::body(fb[k], tb[k]), k as u64) {
                Ok((step, settled)) => {
                    o.refiltered[a] = step.refiltered as i64;
                    if let Some(s) = settled {
                        o.settle(&s);
                    }
                }
                Err(LateError::Filter(e)) => {
                    return Err(BindingError::Argument(format!("run_filter_late row {k} (t_s = {}): {e}", times[k])))
                }
                Err(e) => {
                    o.refused[k] = true;
                    o.refusals.push((k, format!("row {k} (t_s = {}): {e}", times[k])));
                }
            }
            o.current_t_s[a] = late.newest_s();
            if let Some(f) = late.current().estimate() {
                o.current[a * STATE_DIM..(a + 1) * STATE_DIM].copy_from_slice(f.state().to_vector().as_slice());
            }
        }
        for s in late.drain() {
            o.settle(&s);
        }
        Ok(o)
    })?;
    let shape_err = |e: numpy::ndarray::ShapeError| BindingError::Argument(format!("run_filter_late output: {e}"));
    let d = PyDict::new(py);
    d.set_item("states", Array2::from_shape_vec((n, STATE_DIM), out.states).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item("covariances", Array3::from_shape_vec((n, ERROR_DIM, ERROR_DIM), out.covs).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item("nis", Array1::from_vec(out.nis).into_pyarray(py))?;
    d.set_item("accepted", Array1::from_vec(out.accepted).into_pyarray(py))?;
    d.set_item("updated", Array1::from_vec(out.updated).into_pyarray(py))?;
    d.set_item("refused", Array1::from_vec(out.refused).into_pyarray(py))?;
    d.set_item("current_t_s", Array1::from_vec(out.current_t_s).into_pyarray(py))?;
    d.set_item("current_states", Array2::from_shape_vec((n, STATE_DIM), out.current).map_err(shape_err)?.into_pyarray(py))?;
    d.set_item("refiltered", Array1::from_vec(out.refiltered).into_pyarray(py))?;
    d.set_item("refusals", out.refusals)?;
    Ok(d)
}

/// `arrival` as row indices, checked to be a permutation of `0..n`.
fn permutation(a: &numpy::ndarray::ArrayView1<'_, f64>) -> BindingResult<Vec<usize>> {
    let n = a.len();
    let mut seen = vec![false; n];
    let mut out = Vec::with_capacity(n);
    for (i, &v) in a.iter().enumerate() {
        let k = v as usize;
        if v.fract() != 0.0 || v < 0.0 || k >= n || seen[k] {
            return Err(BindingError::Argument(format!("arrival must be a permutation of 0..{n}: arrival[{i}] = {v}")));
        }
        seen[k] = true;
        out.push(k);
    }
    Ok(out)
}

/// What `run_filter_late` returns.
struct LateOut {
    states: Vec<f64>,
    covs: Vec<f64>,
    nis: Vec<f64>,
    accepted: Vec<bool>,
    updated: Vec<bool>,
    refused: Vec<bool>,
    current_t_s: Vec<f64>,
    current: Vec<f64>,
    refiltered: Vec<i64>,
    refusals: Vec<(usize, String)>,
}

impl LateOut {
    fn new(n: usize) -> BindingResult<Self> {
        Ok(Self {
            states: memory::filled("run_filter_late's states", n * STATE_DIM, f64::NAN)?,
            covs: memory::filled("run_filter_late's covariances", n * ERROR_DIM * ERROR_DIM, f64::NAN)?,
            nis: vec![f64::NAN; n],
            accepted: vec![false; n],
            updated: vec![false; n],
            refused: vec![false; n],
            current_t_s: vec![f64::NAN; n],
            current: memory::filled("run_filter_late's current states", n * STATE_DIM, f64::NAN)?,
            refiltered: vec![0; n],
            refusals: Vec::new(),
        })
    }

    fn settle(&mut self, s: &Settled) {
        let k = s.tag as usize;
        if let TrackStep::Updated(rep) = &s.step {
            self.nis[k] = rep.nis;
            self.accepted[k] = rep.accepted;
            self.updated[k] = true;
        }
        if let Some(f) = s.after.estimate() {
            self.states[k * STATE_DIM..(k + 1) * STATE_DIM].copy_from_slice(f.state().to_vector().as_slice());
            self.covs[k * ERROR_DIM * ERROR_DIM..(k + 1) * ERROR_DIM * ERROR_DIM]
                .copy_from_slice(f.covariance().transpose().as_slice());
        }
    }
}
