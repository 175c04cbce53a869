//! Bindings of `relnav_core::propagate`.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2, PyReadonlyArray1, PyReadonlyArray2};
use pyo3::prelude::*;
use relnav_core::propagate::propagate as core_propagate;
use relnav_core::{Inputs, RigidBody, StateVector, STATE_DIM};

use crate::convert::{matrix3, rows3, vector};
use crate::error::BindingResult;

/// Propagate `x0 = [r, v, q(w,x,y,z), omega]` over `steps` RK4 steps of `dt_s`.
///
/// Inputs are held over each step: `force_body_n`/`torque_body_nm` in body axes and
/// `force_obs_n`/`torque_obs_nm` in observer axes, each `(steps, 3)` or `None` (zero).
/// Returns a `(steps + 1, 13)` array whose first row is `x0` (quaternion renormalised).
#[pyfunction]
#[pyo3(signature = (x0, dt_s, steps, mass_kg, inertia_kg_m2, force_body_n=None, torque_body_nm=None, force_obs_n=None, torque_obs_nm=None))]
#[allow(clippy::too_many_arguments)]
pub fn propagate<'py>(
    py: Python<'py>,
    x0: PyReadonlyArray1<'py, f64>,
    dt_s: f64,
    steps: usize,
    mass_kg: f64,
    inertia_kg_m2: PyReadonlyArray2<'py, f64>,
    force_body_n: Option<PyReadonlyArray2<'py, f64>>,
    torque_body_nm: Option<PyReadonlyArray2<'py, f64>>,
    force_obs_n: Option<PyReadonlyArray2<'py, f64>>,
    torque_obs_nm: Option<PyReadonlyArray2<'py, f64>>,
) -> BindingResult<Bound<'py, PyArray2<f64>>> {
    let x0: StateVector = vector::<STATE_DIM>("x0", &x0)?;
    let body = RigidBody::new(mass_kg, matrix3("inertia_kg_m2", &inertia_kg_m2)?)?;
    let fb = rows3("force_body_n", force_body_n.as_ref(), steps)?;
    let tb = rows3("torque_body_nm", torque_body_nm.as_ref(), steps)?;
    let fo = rows3("force_obs_n", force_obs_n.as_ref(), steps)?;
    let to = rows3("torque_obs_nm", torque_obs_nm.as_ref(), steps)?;
    let traj = py.detach(move || -> BindingResult<Vec<StateVector>> {
        let mut out = vec![StateVector::zeros(); steps + 1];
        let inputs = |k: usize| Inputs { force_body_n: fb[k], torque_body_nm: tb[k], force_obs_n: fo[k], torque_obs_nm: to[k] };
        core_propagate(&body, &x0, dt_s, inputs, &mut out)?;
        Ok(out)
    })?;
    let arr = Array2::from_shape_fn((steps + 1, STATE_DIM), |(k, i)| traj[k][i]);
    Ok(arr.into_pyarray(py))
}
