//! Bindings of the consistency helpers (`relnav_core::stats`) and of the two small pieces
//! the pipeline feeds the filters with: the start from a measured pose and the per-image
//! interval-mean inputs.

use nalgebra::Vector3;
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2};
use pyo3::prelude::*;
use relnav_core::filter::inputs::interval_mean_inputs;
use relnav_core::filter::measurement::init_state;
use relnav_core::stats;
use relnav_core::{ErrorMatrix, RigidState, StateVector, ERROR_DIM, STATE_DIM};

use crate::convert::{mask, rows3, vector, view1, view2, view3, BoolLike, F64Like};
use crate::error::{BindingError, BindingResult};
use crate::filters::{quat, state_array};
use crate::memory;

/// NEES of each row: `dx^T P^-1 dx` with `dx` the error state of the estimate against the
/// truth on `[dr, dv, dtheta, domega]` (12 dof; dtheta a body-frame rotation vector).
///
/// Arguments (arrays under the module's coercion rule):
///     states: (N, 13) estimates. covariances: (N, 12, 12). truth: (N, 13) true states.
///
/// Returns:
///     (N,) float64 array.
///
/// Raises:
///     ValueError: shapes that do not fit, a non-unit quaternion, a covariance that is not
///         positive definite (naming the row).
#[pyfunction]
pub fn nees<'py>(
    py: Python<'py>,
    states: F64Like<'py>,
    covariances: F64Like<'py>,
    truth: F64Like<'py>,
) -> BindingResult<Bound<'py, PyArray1<f64>>> {
    let s = view2("states", &states, None, STATE_DIM)?;
    let n = s.shape()[0];
    let c = view3("covariances", &covariances, Some(n), ERROR_DIM, ERROR_DIM)?;
    let t = view2("truth", &truth, Some(n), STATE_DIM)?;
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

/// Chi-square quantile (inverse CDF): the `x` with `P(X <= x) = p` for `dof` degrees of
/// freedom (the filters' gate is `chi2_quantile(p, 6)`). Matches scipy to 1e-10 relative.
///
/// Raises:
///     ValueError: unless 0 < p < 1 and dof > 0 (finite).
#[pyfunction]
pub fn chi2_quantile(p: f64, dof: f64) -> BindingResult<f64> {
    if !(p > 0.0 && p < 1.0 && dof > 0.0 && dof.is_finite()) {
        return Err(BindingError::Argument(format!("chi2_quantile needs 0 < p < 1 and dof > 0, got p = {p}, dof = {dof}")));
    }
    Ok(stats::chi2_quantile(p, dof))
}

/// The filters' initial state from a measured pose: `[r, 0, q, omega]` (13,).
///
/// Arguments (arrays under the module's coercion rule):
///     r_m: (3,) measured position, observer axes (m).
///     q: (4,) measured attitude `[w, x, y, z]`, unit to 1e-6 (renormalised).
///     omega_b_rad_s: (3,) body rate to start with (rad/s); None: zero.
///
/// Raises:
///     ValueError: a bad shape, a non-finite number, a non-unit quaternion.
#[pyfunction]
#[pyo3(signature = (r_m, q, omega_b_rad_s=None))]
pub fn init_from_measurement<'py>(
    py: Python<'py>,
    r_m: F64Like<'py>,
    q: F64Like<'py>,
    omega_b_rad_s: Option<F64Like<'py>>,
) -> BindingResult<Bound<'py, PyArray1<f64>>> {
    let w = omega_b_rad_s.as_ref().map(|w| vector::<3>("omega_b_rad_s", w)).transpose()?;
    let s = init_state(&vector::<3>("r_m", &r_m)?, &quat("q", &q)?, w)?;
    Ok(state_array(py, &s))
}

/// Per-image inputs for `run_filter` and the bus from a per-step input history.
///
/// Each image gets the mean of the inputs over the interval since the previous valid image
/// (impulse-preserving, so missed frames keep every thruster pulse;
/// `relnav_core::filter::inputs::interval_mean_inputs`).
///
/// Arguments (arrays under the module's coercion rule):
///     t_steps: (N,) step times (s), N >= 2, increasing.
///     u_steps: (N-1, 3) input held over `[t_steps[k], t_steps[k+1])` (any unit).
///     t_images: (M,) image times (s), within the steps.
///     valid: (M,) bool, False for a missed image; None: all valid.
///
/// Returns:
///     (M, 3) float64 array.
///
/// Raises:
///     ValueError: shapes that do not fit, times out of order or outside the steps.
///     MemoryError: the result would not fit in the memory available.
#[pyfunction]
#[pyo3(signature = (t_steps, u_steps, t_images, valid=None))]
pub fn interval_inputs<'py>(
    py: Python<'py>,
    t_steps: F64Like<'py>,
    u_steps: F64Like<'py>,
    t_images: F64Like<'py>,
    valid: Option<BoolLike<'py>>,
) -> BindingResult<Bound<'py, PyArray2<f64>>> {
    let ts: Vec<f64> = view1("t_steps", &t_steps, None)?.to_vec();
    let n = ts.len();
    if n < 2 {
        return Err(BindingError::Argument(format!("t_steps needs at least 2 times, got {n}")));
    }
    let u = rows3("u_steps", Some(&u_steps), n - 1)?;
    let ti: Vec<f64> = view1("t_images", &t_images, None)?.to_vec();
    let m = ti.len();
    let v = mask("valid", valid.as_ref(), m)?;
    let mut out = memory::filled("interval_inputs' result", m, Vector3::zeros())?;
    interval_mean_inputs(&ts, &u, &ti, &v, &mut out)?;
    Ok(Array2::from_shape_fn((m, 3), |(k, i)| out[k][i]).into_pyarray(py))
}
