//! Bindings of `relnav_core::pcrb`.

use nalgebra::{Quaternion, Vector3};
use numpy::ndarray::Array3;
use numpy::{IntoPyArray, PyArray3, PyReadonlyArray1, PyReadonlyArray2, PyReadonlyArray3};
use pyo3::prelude::*;
use relnav_core::filter::measurement::observer_to_body;
use relnav_core::pcrb::{information_along, BoundModel};
use relnav_core::{CovFrame, ErrorMatrix, Inputs, Matrix6, RigidBody, StateVector, STATE_DIM};

use crate::convert::{matrix3, rows3, square};
use crate::error::{BindingError, BindingResult};
use crate::filters::cov_frame;

/// PCRB information `J_k` (N, 12, 12) along one truth trajectory (covariance form).
///
/// `x_true` (N, 13) truth every `dt_s`; `meas_cov` (N, 6, 6) the pose-measurement covariance
/// at each step on `[r, dtheta]`, used where `meas_valid` (N,) is true; `p0` (12, 12) the prior
/// at step `start`; `force_psd_n2_s`/`torque_psd_n2m2_s` (3, 3) the TRUE noise intensities;
/// `force_body_n`/`torque_body_nm` (N-1, 3) the known inputs. Rows before `start` are zero.
/// `attitude_cov_frame="observer"`: `meas_cov`'s attitude block is in observer axes and is
/// rotated into body axes with the TRUE attitude of each step.
#[pyfunction]
#[pyo3(signature = (x_true, dt_s, mass_kg, inertia_kg_m2, force_psd_n2_s, torque_psd_n2m2_s, p0, meas_cov, meas_valid, start=0, force_body_n=None, torque_body_nm=None, attitude_cov_frame="body"))]
#[allow(clippy::too_many_arguments)]
pub fn pcrb_information<'py>(
    py: Python<'py>,
    x_true: PyReadonlyArray2<'py, f64>,
    dt_s: f64,
    mass_kg: f64,
    inertia_kg_m2: PyReadonlyArray2<'py, f64>,
    force_psd_n2_s: PyReadonlyArray2<'py, f64>,
    torque_psd_n2m2_s: PyReadonlyArray2<'py, f64>,
    p0: PyReadonlyArray2<'py, f64>,
    meas_cov: PyReadonlyArray3<'py, f64>,
    meas_valid: PyReadonlyArray1<'py, bool>,
    start: usize,
    force_body_n: Option<PyReadonlyArray2<'py, f64>>,
    torque_body_nm: Option<PyReadonlyArray2<'py, f64>>,
    attitude_cov_frame: &str,
) -> BindingResult<Bound<'py, PyArray3<f64>>> {
    let frame = cov_frame(attitude_cov_frame)?;
    let x = x_true.as_array();
    let n = x.shape()[0];
    if x.shape() != [n, STATE_DIM] || n == 0 {
        return Err(BindingError::Argument(format!("x_true must have shape (N, 13) with N >= 1, got {:?}", x.shape())));
    }
    let truth: Vec<StateVector> = x.outer_iter().map(|r| StateVector::from_iterator(r.iter().copied())).collect();
    let body = RigidBody::new(mass_kg, matrix3("inertia_kg_m2", &inertia_kg_m2)?)?;
    let model =
        BoundModel::new(body, matrix3("force_psd_n2_s", &force_psd_n2_s)?, matrix3("torque_psd_n2m2_s", &torque_psd_n2m2_s)?)?;
    let p0m: ErrorMatrix = square::<12>("p0", &p0)?;
    let rc = meas_cov.as_array();
    if rc.shape() != [n, 6, 6] {
        return Err(BindingError::Argument(format!("meas_cov must have shape ({n}, 6, 6), got {:?}", rc.shape())));
    }
    let valid = meas_valid.as_array();
    if valid.len() != n {
        return Err(BindingError::Argument(format!("meas_valid must have shape ({n},), got ({},)", valid.len())));
    }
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
    let fb: Vec<Vector3<f64>> = rows3("force_body_n", force_body_n.as_ref(), steps)?;
    let tb: Vec<Vector3<f64>> = rows3("torque_body_nm", torque_body_nm.as_ref(), steps)?;
    let info = py.detach(move || -> BindingResult<Vec<ErrorMatrix>> {
        Ok(information_along(&model, &truth, dt_s, start, &p0m, |k| Inputs::body(fb[k], tb[k]), |k| rs[k])?)
    })?;
    let arr = Array3::from_shape_fn((n, 12, 12), |(k, i, j)| info[k][(i, j)]);
    Ok(arr.into_pyarray(py))
}
