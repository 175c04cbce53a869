//! Bindings of `relnav_core::propagate`.

use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray2};
use pyo3::prelude::*;
use relnav_core::propagate::propagate as core_propagate;
use relnav_core::{Inputs, RigidBody, StateVector, STATE_DIM};

use crate::convert::{matrix3, rows3, vector, F64Like};
use crate::error::BindingResult;
use crate::memory;

/// Dead reckoning: propagate a state over `steps` fixed RK4 steps with known inputs.
///
/// Arguments (arrays under the module's coercion rule: anything `numpy.asarray(a,
/// dtype=float64)` takes):
///     x0: (13,) initial state `[r (m, observer axes), v (m/s), q (w, x, y, z;
///         q_obs_from_body), omega (rad/s, body axes)]`.
///     dt_s: step length (s), > 0.
///     steps: number of steps, >= 0.
///     mass_kg: mass (kg), > 0.
///     inertia_kg_m2: (3, 3) inertia about the centre of mass, body axes (kg m^2).
///     force_body_n, torque_body_nm: (steps, 3) thruster force (N) and torque (N m), body
///         axes, row k held over step k; None: zero.
///     force_obs_n, torque_obs_nm: (steps, 3) the same in observer axes (air drafts).
///
/// Returns:
///     (steps + 1, 13) float64 array; row 0 is `x0` with its quaternion renormalised.
///
/// Raises:
///     ValueError: a bad shape, a non-physical body, a non-unit quaternion, a
///         non-finite number, `dt_s <= 0`.
///     MemoryError: the result would not fit in the memory available (checked before
///         anything is allocated).
#[pyfunction]
#[pyo3(signature = (x0, dt_s, steps, mass_kg, inertia_kg_m2, force_body_n=None, torque_body_nm=None, force_obs_n=None, torque_obs_nm=None))]
#[allow(clippy::too_many_arguments)]
pub fn propagate<'py>(
    py: Python<'py>,
    x0: F64Like<'py>,
    dt_s: f64,
    steps: u64,
    mass_kg: f64,
    inertia_kg_m2: F64Like<'py>,
    force_body_n: Option<F64Like<'py>>,
    torque_body_nm: Option<F64Like<'py>>,
    force_obs_n: Option<F64Like<'py>>,
    torque_obs_nm: Option<F64Like<'py>>,
) -> BindingResult<Bound<'py, PyArray2<f64>>> {
    let x0: StateVector = vector::<STATE_DIM>("x0", &x0)?;
    let body = RigidBody::new(mass_kg, matrix3("inertia_kg_m2", &inertia_kg_m2)?)?;
    // The trajectory is built once as states and once as the returned array.
    let rows = u128::from(steps) + 1;
    memory::check_size("propagate's trajectory", rows, (STATE_DIM * 8) as u128, 2)?;
    let steps = usize::try_from(steps).expect("checked against the address space above");
    let given = |a: &Option<F64Like<'py>>, name: &str| a.as_ref().map(|a| rows3(name, Some(a), steps)).transpose();
    let (fb, tb, fo, to) = (
        given(&force_body_n, "force_body_n")?,
        given(&torque_body_nm, "torque_body_nm")?,
        given(&force_obs_n, "force_obs_n")?,
        given(&torque_obs_nm, "torque_obs_nm")?,
    );
    let mut out: Vec<StateVector> = memory::filled("propagate's trajectory", steps + 1, StateVector::zeros())?;
    let traj = py.detach(move || -> BindingResult<Vec<StateVector>> {
        let at = |v: &Option<Vec<nalgebra::Vector3<f64>>>, k: usize| v.as_ref().map_or_else(nalgebra::Vector3::zeros, |v| v[k]);
        let inputs = |k: usize| Inputs {
            force_body_n: at(&fb, k),
            torque_body_nm: at(&tb, k),
            force_obs_n: at(&fo, k),
            torque_obs_nm: at(&to, k),
        };
        core_propagate(&body, &x0, dt_s, inputs, &mut out)?;
        Ok(out)
    })?;
    let mut flat: Vec<f64> = memory::with_capacity("propagate's result", (steps + 1) * STATE_DIM)?;
    for x in &traj {
        flat.extend_from_slice(x.as_slice());
    }
    drop(traj);
    let arr = Array2::from_shape_vec((steps + 1, STATE_DIM), flat).expect("(steps + 1) * 13 elements");
    Ok(arr.into_pyarray(py))
}
