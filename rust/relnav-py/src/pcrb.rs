//! Bindings of `relnav_core::pcrb`.

use nalgebra::Quaternion;
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray3};
use pyo3::prelude::*;
use relnav_core::filter::measurement::observer_to_body;
use relnav_core::pcrb::{information_along, BoundModel};
use relnav_core::{CovFrame, ErrorMatrix, Inputs, Matrix6, RigidBody, StateVector, STATE_DIM};

use crate::convert::{mask, matrix3, psd3, rows3, square, view2, view3, BoolLike, F64Like};
use crate::error::{BindingError, BindingResult};
use crate::filters::cov_frame;
use crate::memory;

/// PCRB information `J_k` along one truth trajectory (covariance form, `relnav_core::pcrb`).
///
/// Arguments (arrays under the module's coercion rule):
///     x_true: (N, 13) the true state every `dt_s`, N >= 1.
///     dt_s: the truth's step (s).
///     mass_kg, inertia_kg_m2: the true mass (kg) and (3, 3) inertia (kg m^2).
///     force_psd_n2_s, torque_psd_n2m2_s: the TRUE noise intensities: a number, a (3,)
///         diagonal or a (3, 3) matrix (N^2 s, observer axes; N^2 m^2 s, body axes).
///     p0: (12, 12) the prior covariance at step `start` on `[dr, dv, dtheta, domega]`.
///     meas_cov: (N, 6, 6) the measurement covariance at each step on `[r (m),
///         dtheta (rad)]`, used where `meas_valid`.
///     meas_valid: (N,) bool.
///     start: the step the bound starts from (the filters' first measurement).
///     force_body_n, torque_body_nm: (N-1, 3) the known thruster inputs, body axes.
///     attitude_cov_frame: "body" or "observer": the axes of `meas_cov`'s attitude block;
///         "observer" is rotated into body axes with the TRUE attitude of each step.
///
/// Returns:
///     (N, 12, 12) float64 array; rows before `start` are zero.
///
/// Raises:
///     ValueError: a bad shape or value, a covariance that is not positive definite.
///     MemoryError: the result would not fit in the memory available.
#[pyfunction]
#[pyo3(signature = (x_true, dt_s, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, p0, meas_cov, meas_valid, start=0, force_body_n=None, torque_body_nm=None, attitude_cov_frame="body"))]
#[allow(clippy::too_many_arguments)]
pub fn pcrb_information<'py>(
    py: Python<'py>,
    x_true: F64Like<'py>,
    dt_s: f64,
    mass_kg: f64,
    inertia_kg_m2: F64Like<'py>,
    force_psd_n2_s: &Bound<'py, PyAny>,
    torque_psd_n2m2_s: &Bound<'py, PyAny>,
    p0: F64Like<'py>,
    meas_cov: F64Like<'py>,
    meas_valid: BoolLike<'py>,
    start: usize,
    force_body_n: Option<F64Like<'py>>,
    torque_body_nm: Option<F64Like<'py>>,
    attitude_cov_frame: &str,
) -> BindingResult<Bound<'py, PyArray3<f64>>> {
    let frame = cov_frame(attitude_cov_frame)?;
    let x = view2("x_true", &x_true, None, STATE_DIM)?;
    let n = x.shape()[0];
    if n == 0 {
        return Err(BindingError::Argument("x_true must have at least one row".into()));
    }
    // J for every step, built once as matrices and once as the returned array
    memory::check_size("pcrb_information's result", n as u128, 144 * 8, 2)?;
    let truth: Vec<StateVector> = x.outer_iter().map(|r| StateVector::from_iterator(r.iter().copied())).collect();
    let body = RigidBody::new(mass_kg, matrix3("inertia_kg_m2", &inertia_kg_m2)?)?;
    let model = BoundModel::new(body, psd3("force_psd_n2_s", force_psd_n2_s)?, psd3("torque_psd_n2m2_s", torque_psd_n2m2_s)?)?;
    let p0m: ErrorMatrix = square::<12>("p0", &p0)?;
    let rc = view3("meas_cov", &meas_cov, Some(n), 6, 6)?;
    let valid = mask("meas_valid", Some(&meas_valid), n)?;
    // R in body axes at each step: rotated with the true attitude for an observer-frame R
    let body_cov = |k: usize, r: Matrix6| match frame {
        CovFrame::Body => r,
        CovFrame::Observer => {
            let x = &truth[k];
            observer_to_body(&r, &Quaternion::new(x[6], x[7], x[8], x[9]))
        }
    };
    let rs: Vec<Option<Matrix6>> =
        (0..n).map(|k| valid[k].then(|| body_cov(k, Matrix6::from_fn(|i, j| rc[[k, i, j]])))).collect();
    let steps = n - 1;
    let fb = rows3("force_body_n", force_body_n.as_ref(), steps)?;
    let tb = rows3("torque_body_nm", torque_body_nm.as_ref(), steps)?;
    let info = py.detach(move || -> BindingResult<Vec<ErrorMatrix>> {
        Ok(information_along(&model, &truth, dt_s, start, &p0m, |k| Inputs::body(fb[k], tb[k]), |k| rs[k])?)
    })?;
    let arr = Array3::from_shape_fn((n, 12, 12), |(k, i, j)| info[k][(i, j)]);
    Ok(arr.into_pyarray(py))
}
