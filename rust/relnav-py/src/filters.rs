//! Bindings of `relnav_core::filter` and `relnav_core::stats`: the `Mekf` and `Ukf` classes, the batch
//! `run_filter`, and the consistency helpers (`nees`, `chi2_quantile`,
//! `init_from_measurement`). Conversion and delegation only: every filter step is
//! `relnav_core::filter::Filter::process` / `predict_to`, the same calls the estimator makes.

use nalgebra::{Matrix3, Quaternion, Vector3};
use numpy::ndarray::{Array1, Array2, Array3};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArrayDyn};
use pyo3::prelude::*;
use pyo3::types::PyDict;
use relnav_core::filter::config::DEFAULT_MAX_DT_S;
use relnav_core::filter::inputs::interval_mean_inputs;
use relnav_core::filter::measurement::init_state;
use relnav_core::stats;
use relnav_core::{AnyFilter, CovFrame, Filter, FilterConfig, FilterError, FilterKind, Matrix6, MeanPropagation, Measurement};
use relnav_core::{ErrorMatrix, Inputs, RigidBody, RigidState, StateVector, ERROR_DIM, STATE_DIM};
use relnav_core::{Track, TrackStart, TrackStep};

use crate::convert::{matrix3, square, vector};
use crate::error::{BindingError, BindingResult};

/// A noise intensity given as a scalar (`s I`), a (3,) diagonal or a (3, 3) matrix.
fn psd3(name: &str, obj: &Bound<'_, PyAny>) -> BindingResult<Matrix3<f64>> {
    if let Ok(s) = obj.extract::<f64>() {
        return Ok(Matrix3::identity() * s);
    }
    let arr: PyReadonlyArrayDyn<'_, f64> =
        obj.extract().map_err(|_| BindingError::Argument(format!("{name} must be a number, a (3,) or a (3, 3) float array")))?;
    let a = arr.as_array();
    match a.shape() {
        [3] => Ok(Matrix3::from_diagonal(&Vector3::new(a[[0]], a[[1]], a[[2]]))),
        [3, 3] => Ok(Matrix3::from_fn(|i, j| a[[i, j]])),
        other => Err(BindingError::Argument(format!("{name} must be a number, a (3,) or a (3, 3) array, got shape {other:?}"))),
    }
}

/// `"body"` or `"observer"`: the axes of a measurement covariance's attitude block.
pub(crate) fn cov_frame(name: &str) -> BindingResult<CovFrame> {
    Ok(name.parse::<CovFrame>()?)
}

/// `"rk4"` or `"first_order"`: the MEKF's mean propagation (the UKF ignores it).
pub(crate) fn mean_propagation(name: &str) -> BindingResult<MeanPropagation> {
    Ok(name.parse::<MeanPropagation>()?)
}

/// An optional (3,) input vector (`None`: zero).
fn input3(name: &str, a: Option<&PyReadonlyArray1<'_, f64>>) -> BindingResult<Vector3<f64>> {
    match a {
        Some(a) => vector::<3>(name, a),
        None => Ok(Vector3::zeros()),
    }
}

/// The body-frame thruster inputs of a `predict`/`predict_to`/`process` call (zero if not given).
fn body_inputs(
    force_body_n: Option<&PyReadonlyArray1<'_, f64>>,
    torque_body_nm: Option<&PyReadonlyArray1<'_, f64>>,
) -> BindingResult<Inputs> {
    Ok(Inputs::body(input3("force_body_n", force_body_n)?, input3("torque_body_nm", torque_body_nm)?))
}

/// A (4,) `[w, x, y, z]` array as a quaternion (validated by the core).
fn quat(name: &str, a: &PyReadonlyArray1<'_, f64>) -> BindingResult<Quaternion<f64>> {
    let v = vector::<4>(name, a)?;
    Ok(Quaternion::new(v[0], v[1], v[2], v[3]))
}

#[allow(clippy::too_many_arguments)]
fn config(
    mass_kg: f64,
    inertia_kg_m2: &PyReadonlyArray2<'_, f64>,
    force_psd_n2_s: &Bound<'_, PyAny>,
    torque_psd_n2m2_s: &Bound<'_, PyAny>,
    gate_probability: Option<f64>,
    max_dt_s: f64,
    mekf_mean_propagation: &str,
) -> BindingResult<FilterConfig> {
    let body = RigidBody::new(mass_kg, matrix3("inertia_kg_m2", inertia_kg_m2)?)?;
    Ok(FilterConfig::new(body, psd3("force_psd_n2_s", force_psd_n2_s)?, psd3("torque_psd_n2m2_s", torque_psd_n2m2_s)?)?
        .with_gate(gate_probability)?
        .with_max_dt(max_dt_s)?
        .with_mean_propagation(mean_propagation(mekf_mean_propagation)?))
}

fn state_array<'py>(py: Python<'py>, s: &RigidState) -> Bound<'py, PyArray1<f64>> {
    Array1::from_iter(s.to_vector().iter().copied()).into_pyarray(py)
}

fn matrix_array<'py>(py: Python<'py>, p: &ErrorMatrix) -> Bound<'py, PyArray2<f64>> {
    Array2::from_shape_fn((ERROR_DIM, ERROR_DIM), |(i, j)| p[(i, j)]).into_pyarray(py)
}

/// The methods shared by `Mekf` and `Ukf`, which differ only in their kind.
macro_rules! filter_class {
    ($name:ident, $kind:expr, $doc:literal) => {
        #[doc = $doc]
        #[pyclass(module = "relnav._relnav")]
        pub struct $name {
            inner: AnyFilter,
        }

        #[pymethods]
        impl $name {
            /// `x0` (13,) `[r, v, q(w,x,y,z), omega]`; `P0` (12, 12) on `[dr, dv, dtheta, domega]`;
            /// the PSDs (the paper's Wc1, Wc2) as a number, (3,) or (3, 3).
            #[new]
            #[pyo3(signature = (x0, P0, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, gate_probability=None, max_dt_s=DEFAULT_MAX_DT_S, t0_s=0.0, mekf_mean_propagation="rk4"))]
            #[allow(non_snake_case, clippy::too_many_arguments)]
            fn new(
                x0: PyReadonlyArray1<'_, f64>,
                P0: PyReadonlyArray2<'_, f64>,
                mass_kg: f64,
                inertia_kg_m2: PyReadonlyArray2<'_, f64>,
                force_psd_n2_s: &Bound<'_, PyAny>,
                torque_psd_n2m2_s: &Bound<'_, PyAny>,
                gate_probability: Option<f64>,
                max_dt_s: f64,
                t0_s: f64,
                mekf_mean_propagation: &str,
            ) -> BindingResult<Self> {
                let cfg = config(mass_kg, &inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, gate_probability, max_dt_s, mekf_mean_propagation)?;
                let x: StateVector = vector::<STATE_DIM>("x0", &x0)?;
                let p0 = square::<12>("P0", &P0)?;
                Ok(Self { inner: AnyFilter::new_kind($kind, &cfg, &RigidState::from_vector(&x), &p0, t0_s)? })
            }

            /// Predict by `dt_s` with the body-frame thruster inputs held (substeps of at most
            /// `max_dt_s`); returns the number of substeps.
            #[pyo3(signature = (dt_s, force_body_n=None, torque_body_nm=None))]
            fn predict(
                &mut self,
                py: Python<'_>,
                dt_s: f64,
                force_body_n: Option<PyReadonlyArray1<'_, f64>>,
                torque_body_nm: Option<PyReadonlyArray1<'_, f64>>,
            ) -> BindingResult<usize> {
                let u = body_inputs(force_body_n.as_ref(), torque_body_nm.as_ref())?;
                let f = &mut self.inner;
                Ok(py.detach(|| f.predict(dt_s, &u))?)
            }

            /// Predict to the absolute time `t_s` (as `predict`).
            #[pyo3(signature = (t_s, force_body_n=None, torque_body_nm=None))]
            fn predict_to(
                &mut self,
                py: Python<'_>,
                t_s: f64,
                force_body_n: Option<PyReadonlyArray1<'_, f64>>,
                torque_body_nm: Option<PyReadonlyArray1<'_, f64>>,
            ) -> BindingResult<usize> {
                let u = body_inputs(force_body_n.as_ref(), torque_body_nm.as_ref())?;
                let f = &mut self.inner;
                Ok(py.detach(|| f.predict_to(t_s, &u))?)
            }

            /// Update with a pose measurement at the filter's current time: `r_m` (3,),
            /// `q` (4,) `[w, x, y, z]`, `R` (6, 6) on `[r (m), dtheta (rad)]`, its attitude
            /// block in the axes `attitude_cov_frame` names. Returns `(nis, accepted)`.
            #[pyo3(signature = (r_m, q, R, attitude_cov_frame="body"))]
            #[allow(non_snake_case)]
            fn update(&mut self, r_m: PyReadonlyArray1<'_, f64>, q: PyReadonlyArray1<'_, f64>, R: PyReadonlyArray2<'_, f64>, attitude_cov_frame: &str) -> BindingResult<(f64, bool)> {
                let m = Measurement { t_s: self.inner.time_s(), r_m: vector::<3>("r_m", &r_m)?, q_obs_from_body: quat("q", &q)?, cov: square::<6>("R", &R)?, attitude_cov_frame: cov_frame(attitude_cov_frame)? };
                let rep = self.inner.update(&m)?;
                Ok((rep.nis, rep.accepted))
            }

            /// The driver: predict to `t_s` with the inputs held, then update
            /// (`relnav_core::filter::Filter::process`). Returns `(nis, accepted)`.
            #[pyo3(signature = (t_s, r_m, q, R, force_body_n=None, torque_body_nm=None, attitude_cov_frame="body"))]
            #[allow(non_snake_case, clippy::too_many_arguments)]
            fn process(
                &mut self,
                t_s: f64,
                r_m: PyReadonlyArray1<'_, f64>,
                q: PyReadonlyArray1<'_, f64>,
                R: PyReadonlyArray2<'_, f64>,
                force_body_n: Option<PyReadonlyArray1<'_, f64>>,
                torque_body_nm: Option<PyReadonlyArray1<'_, f64>>,
                attitude_cov_frame: &str,
            ) -> BindingResult<(f64, bool)> {
                let u = body_inputs(force_body_n.as_ref(), torque_body_nm.as_ref())?;
                let m = Measurement { t_s, r_m: vector::<3>("r_m", &r_m)?, q_obs_from_body: quat("q", &q)?, cov: square::<6>("R", &R)?, attitude_cov_frame: cov_frame(attitude_cov_frame)? };
                let rep = self.inner.process(&m, &u)?;
                Ok((rep.nis, rep.accepted))
            }

            /// NEES of the current estimate against a true state `x_true` (13,).
            fn nees(&self, x_true: PyReadonlyArray1<'_, f64>) -> BindingResult<f64> {
                let t = RigidState::validated(&vector::<STATE_DIM>("x_true", &x_true)?)?;
                Ok(stats::nees(&self.inner.state(), &self.inner.covariance(), &t)?)
            }

            /// The estimate (13,) `[r, v, q(w,x,y,z), omega]`.
            #[getter]
            fn state<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray1<f64>> {
                state_array(py, &self.inner.state())
            }

            /// The error covariance (12, 12) on `[dr, dv, dtheta, domega]`.
            #[getter]
            fn covariance<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
                matrix_array(py, &self.inner.covariance())
            }

            /// Time of the estimate (s).
            #[getter]
            fn time_s(&self) -> f64 {
                self.inner.time_s()
            }

            /// `"mekf"` or `"ukf"`.
            #[getter]
            fn kind(&self) -> &'static str {
                self.inner.kind().name()
            }
        }
    };
}

filter_class!(Mekf, FilterKind::Mekf, "The multiplicative EKF of relnav-core (see docs/filters.md).");
filter_class!(Ukf, FilterKind::Ukf, "The multiplicative UKF (USQUE) of relnav-core (see docs/filters.md).");

/// Run a filter over whole arrays (GIL released); see `_relnav.pyi` for the arguments.
///
/// Row `k` is the measurement at `t_s[k]`; the inputs of row `k` are held over the interval
/// that ends at `t_s[k]`. Without `x0` the filter starts at row 0 from its measurement
/// (`init_from_measurement`, `omega0_b_rad_s` or zero); with `x0` it starts at `t0_s`
/// (default `t_s[0]`) and processes every row. A row with `valid[k] = False` is a missed
/// frame: the filter does not see it (as the estimator process would not) and the row
/// reports a prediction made on a copy. The filter is a `relnav_core::Track`: a step that
/// fails its health check marks it lost (rows NaN, `lost`) until the next valid row, where
/// it restarts from that measurement with `P0` (`reinit`); restarts take the rate
/// `omega0_b_rad_s`, else `x0`'s, else zero.
#[pyfunction]
#[pyo3(signature = (kind, t_s, r_m, q, R, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, P0, x0=None, t0_s=None, omega0_b_rad_s=None, force_body_n=None, torque_body_nm=None, valid=None, gate_probability=None, max_dt_s=DEFAULT_MAX_DT_S, attitude_cov_frame="body", mekf_mean_propagation="rk4"))]
#[allow(non_snake_case, clippy::too_many_arguments)]
pub fn run_filter<'py>(
    py: Python<'py>,
    kind: &str,
    t_s: PyReadonlyArray1<'py, f64>,
    r_m: PyReadonlyArray2<'py, f64>,
    q: PyReadonlyArray2<'py, f64>,
    R: PyReadonlyArrayDyn<'py, f64>,
    mass_kg: f64,
    inertia_kg_m2: PyReadonlyArray2<'py, f64>,
    force_psd_n2_s: &Bound<'py, PyAny>,
    torque_psd_n2m2_s: &Bound<'py, PyAny>,
    P0: PyReadonlyArray2<'py, f64>,
    x0: Option<PyReadonlyArray1<'py, f64>>,
    t0_s: Option<f64>,
    omega0_b_rad_s: Option<PyReadonlyArray1<'py, f64>>,
    force_body_n: Option<PyReadonlyArray2<'py, f64>>,
    torque_body_nm: Option<PyReadonlyArray2<'py, f64>>,
    valid: Option<PyReadonlyArray1<'py, bool>>,
    gate_probability: Option<f64>,
    max_dt_s: f64,
    attitude_cov_frame: &str,
    mekf_mean_propagation: &str,
) -> PyResult<Bound<'py, PyDict>> {
    let kind: FilterKind = kind.parse().map_err(BindingError::from)?;
    let frame = cov_frame(attitude_cov_frame)?;
    let cfg =
        config(mass_kg, &inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, gate_probability, max_dt_s, mekf_mean_propagation)?;
    let times = t_s.as_array();
    let n = times.len();
    if n == 0 {
        return Err(BindingError::Argument("t_s must have at least one measurement time".into()).into());
    }
    let ra = r_m.as_array();
    if ra.shape() != [n, 3] {
        return Err(BindingError::Argument(format!("r_m must have shape ({n}, 3), got {:?}", ra.shape())).into());
    }
    let qa = q.as_array();
    if qa.shape() != [n, 4] {
        return Err(BindingError::Argument(format!("q must have shape ({n}, 4), got {:?}", qa.shape())).into());
    }
    let rc = R.as_array();
    let cov_at: Box<dyn Fn(usize) -> Matrix6> = match rc.shape() {
        [6, 6] => {
            let c = Matrix6::from_fn(|i, j| rc[[i, j]]);
            Box::new(move |_| c)
        }
        [m, 6, 6] if *m == n => {
            let all: Vec<Matrix6> = (0..n).map(|k| Matrix6::from_fn(|i, j| rc[[k, i, j]])).collect();
            Box::new(move |k| all[k])
        }
        other => return Err(BindingError::Argument(format!("R must have shape (6, 6) or ({n}, 6, 6), got {other:?}")).into()),
    };
    let valid: Vec<bool> = match valid {
        Some(v) => {
            let v = v.as_array();
            if v.len() != n {
                return Err(BindingError::Argument(format!("valid must have shape ({n},), got ({},)", v.len())).into());
            }
            v.to_vec()
        }
        None => vec![true; n],
    };
    let fb = crate::convert::rows3("force_body_n", force_body_n.as_ref(), n)?;
    let tb = crate::convert::rows3("torque_body_nm", torque_body_nm.as_ref(), n)?;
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
    // Measurements of the valid rows (invalid rows may hold anything, e.g. NaN).
    let meas: Vec<Option<Measurement>> = (0..n)
        .map(|k| {
            valid[k].then(|| Measurement {
                t_s: times[k],
                r_m: Vector3::new(ra[[k, 0]], ra[[k, 1]], ra[[k, 2]]),
                q_obs_from_body: Quaternion::new(qa[[k, 0]], qa[[k, 1]], qa[[k, 2]], qa[[k, 3]]),
                cov: cov_at(k),
                attitude_cov_frame: frame,
            })
        })
        .collect();
    let times: Vec<f64> = times.to_vec();
    drop(cov_at);

    struct Out {
        /// (n, 13) row-major
        states: Vec<f64>,
        /// (n, 12, 12) row-major
        covs: Vec<f64>,
        nis: Vec<f64>,
        accepted: Vec<bool>,
        updated: Vec<bool>,
        reinit: Vec<bool>,
        lost: Vec<bool>,
    }
    impl Out {
        /// The row's estimate, or NaN (no estimate: the row is lost).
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
    let (out, reinit_count) = py.detach(move || -> BindingResult<(Out, u64)> {
        let mut o = Out {
            states: Vec::with_capacity(n * STATE_DIM),
            covs: Vec::with_capacity(n * ERROR_DIM * ERROR_DIM),
            nis: vec![f64::NAN; n],
            accepted: vec![false; n],
            updated: vec![false; n],
            reinit: vec![false; n],
            lost: vec![false; n],
        };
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
    d.set_item("accepted", Array1::from_vec(out.accepted).into_pyarray(py))?;
    d.set_item("updated", Array1::from_vec(out.updated).into_pyarray(py))?;
    d.set_item("reinit", Array1::from_vec(out.reinit).into_pyarray(py))?;
    d.set_item("lost", Array1::from_vec(out.lost).into_pyarray(py))?;
    d.set_item("reinit_count", reinit_count)?;
    Ok(d)
}

/// NEES of each row: `states` (N, 13), `covariances` (N, 12, 12), `truth` (N, 13).
#[pyfunction]
pub fn nees<'py>(
    py: Python<'py>,
    states: PyReadonlyArray2<'py, f64>,
    covariances: numpy::PyReadonlyArray3<'py, f64>,
    truth: PyReadonlyArray2<'py, f64>,
) -> BindingResult<Bound<'py, PyArray1<f64>>> {
    let (s, c, t) = (states.as_array(), covariances.as_array(), truth.as_array());
    let n = s.shape()[0];
    if s.shape() != [n, STATE_DIM] || t.shape() != [n, STATE_DIM] || c.shape() != [n, ERROR_DIM, ERROR_DIM] {
        return Err(BindingError::Argument(format!(
            "nees needs states (N, 13), covariances (N, 12, 12), truth (N, 13); got {:?}, {:?}, {:?}",
            s.shape(),
            c.shape(),
            t.shape()
        )));
    }
    let rows: Vec<(StateVector, ErrorMatrix, StateVector)> = (0..n)
        .map(|k| {
            (
                StateVector::from_fn(|i, _| s[[k, i]]),
                ErrorMatrix::from_fn(|i, j| c[[k, i, j]]),
                StateVector::from_fn(|i, _| t[[k, i]]),
            )
        })
        .collect();
    let out = py.detach(move || -> BindingResult<Vec<f64>> {
        rows.iter()
            .enumerate()
            .map(|(k, (x, p, xt))| {
                let est = RigidState::validated(x).map_err(|e| BindingError::Argument(format!("nees row {k}: states: {e}")))?;
                let tru = RigidState::validated(xt).map_err(|e| BindingError::Argument(format!("nees row {k}: truth: {e}")))?;
                stats::nees(&est, p, &tru).map_err(|e| BindingError::Argument(format!("nees row {k}: {e}")))
            })
            .collect()
    })?;
    Ok(Array1::from_vec(out).into_pyarray(py))
}

/// Chi-square quantile (inverse CDF) of `p` with `dof` degrees of freedom.
#[pyfunction]
pub fn chi2_quantile(p: f64, dof: f64) -> BindingResult<f64> {
    if !(p > 0.0 && p < 1.0 && dof > 0.0 && dof.is_finite()) {
        return Err(BindingError::Argument(format!("chi2_quantile needs 0 < p < 1 and dof > 0, got p = {p}, dof = {dof}")));
    }
    Ok(stats::chi2_quantile(p, dof))
}

/// The initial state from a measured pose: `[r, 0, q, omega0]` (13,).
#[pyfunction]
#[pyo3(signature = (r_m, q, omega_b_rad_s=None))]
pub fn init_from_measurement<'py>(
    py: Python<'py>,
    r_m: PyReadonlyArray1<'py, f64>,
    q: PyReadonlyArray1<'py, f64>,
    omega_b_rad_s: Option<PyReadonlyArray1<'py, f64>>,
) -> BindingResult<Bound<'py, PyArray1<f64>>> {
    let w = omega_b_rad_s.as_ref().map(|w| vector::<3>("omega_b_rad_s", w)).transpose()?;
    let s = init_state(&vector::<3>("r_m", &r_m)?, &quat("q", &q)?, w)?;
    Ok(state_array(py, &s))
}

/// The per-image inputs for `run_filter`/the bus from a per-step history: `u_steps` (N-1, 3)
/// held over `[t_steps[k], t_steps[k+1])`; for each image the mean over the interval since
/// the previous valid image (`relnav_core::filter::inputs::interval_mean_inputs`).
#[pyfunction]
#[pyo3(signature = (t_steps, u_steps, t_images, valid=None))]
pub fn interval_inputs<'py>(
    py: Python<'py>,
    t_steps: PyReadonlyArray1<'py, f64>,
    u_steps: PyReadonlyArray2<'py, f64>,
    t_images: PyReadonlyArray1<'py, f64>,
    valid: Option<PyReadonlyArray1<'py, bool>>,
) -> BindingResult<Bound<'py, PyArray2<f64>>> {
    let ts: Vec<f64> = t_steps.as_array().to_vec();
    let n = ts.len();
    if n < 2 {
        return Err(BindingError::Argument(format!("t_steps needs at least 2 times, got {n}")));
    }
    let u = crate::convert::rows3("u_steps", Some(&u_steps), n - 1)?;
    let ti: Vec<f64> = t_images.as_array().to_vec();
    let m = ti.len();
    let v: Vec<bool> = match valid {
        Some(v) if v.as_array().len() == m => v.as_array().to_vec(),
        Some(v) => return Err(BindingError::Argument(format!("valid must have shape ({m},), got ({},)", v.as_array().len()))),
        None => vec![true; m],
    };
    let mut out = vec![Vector3::zeros(); m];
    interval_mean_inputs(&ts, &u, &ti, &v, &mut out)?;
    Ok(Array2::from_shape_fn((m, 3), |(k, i)| out[k][i]).into_pyarray(py))
}

/// Register the classes and functions of this module.
pub fn register(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Mekf>()?;
    m.add_class::<Ukf>()?;
    m.add_function(wrap_pyfunction!(run_filter, m)?)?;
    m.add_function(wrap_pyfunction!(nees, m)?)?;
    m.add_function(wrap_pyfunction!(chi2_quantile, m)?)?;
    m.add_function(wrap_pyfunction!(init_from_measurement, m)?)?;
    m.add_function(wrap_pyfunction!(interval_inputs, m)?)?;
    Ok(())
}
