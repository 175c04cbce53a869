"""relnav.propagate (the Rust RK4 propagator through the bindings) against independent references."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

import relnav
from conftest import SPHERES

PAPER_X0 = np.array([1.0, 0, 0, -0.1, 0, 0, 0, 0, 0, 1, 0.1, -0.02, -0.0001])
MASS, J_FULL = SPHERES.mass_kg, SPHERES.inertia_kg_m2


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product, scalar first (written out independently of the Rust code)."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array(
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ]
    )


def rot(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def rhs(f_body=np.zeros(3), tau_body=np.zeros(3), f_obs=np.zeros(3), tau_obs=np.zeros(3)):
    jinv = np.linalg.inv(J_FULL)

    def f(_t: float, x: np.ndarray) -> np.ndarray:
        q = x[6:10]
        w = x[10:13]
        r = rot(q)
        qdot = 0.5 * quat_mul(q, np.concatenate([[0.0], w]))
        wdot = jinv @ (tau_body + r.T @ tau_obs - np.cross(w, J_FULL @ w))
        return np.concatenate([x[3:6], (r @ f_body + f_obs) / MASS, qdot, wdot])

    return f


def dop853(steps: int, dt: float, **inputs) -> np.ndarray:
    sol = solve_ivp(rhs(**inputs), (0.0, steps * dt), PAPER_X0, method="DOP853", rtol=1e-12, atol=1e-14,
                    t_eval=np.arange(steps + 1) * dt)
    ref = sol.y.T
    ref[:, 6:10] /= np.linalg.norm(ref[:, 6:10], axis=1, keepdims=True)
    return ref


def assert_close_to(traj: np.ndarray, ref: np.ndarray, tol: float) -> None:
    for name, sl, unit in (("position", slice(0, 3), "m"), ("velocity", slice(3, 6), "m/s"),
                           ("quaternion", slice(6, 10), ""), ("body rate", slice(10, 13), "rad/s")):
        err = float(np.max(np.abs(traj[:, sl] - ref[:, sl])))
        assert err < tol, f"{name} differs from DOP853 by {err:.3e} {unit}"


def test_shape_and_first_row():
    traj = relnav.propagate(PAPER_X0, 0.01, 2000, MASS, J_FULL)
    assert traj.shape == (2001, 13)
    assert traj.dtype == np.float64
    np.testing.assert_array_equal(traj[0], PAPER_X0)
    np.testing.assert_allclose(np.linalg.norm(traj[:, 6:10], axis=1), 1.0, atol=1e-15)


def test_val_constant_body_torque_against_dop853():
    """A constant body force and torque (a thruster pair held on), against scipy's DOP853 at
    rtol 1e-12: agree to 1e-9 over the paper's 20 s at dt = 0.01."""
    f_b = np.array([0.112, -0.05, 0.02])
    tau_b = np.array([1.0e-3, -4e-4, 2e-4])
    steps, dt = 2000, 0.01
    traj = relnav.propagate(PAPER_X0, dt, steps, MASS, J_FULL,
                            force_body_n=np.tile(f_b, (steps, 1)), torque_body_nm=np.tile(tau_b, (steps, 1)))
    # the torque spins the body up to ~1 rad/s: the attitude integration is exercised
    assert np.linalg.norm(traj[-1, 10:13]) > 0.5
    assert_close_to(traj, dop853(steps, dt, f_body=f_b, tau_body=tau_b), 1e-9)


def test_val_observer_frame_inputs_against_dop853():
    """Air-draft style inputs, fixed in observer axes while the body turns under them."""
    f_o = np.array([2e-3, -1e-3, 5e-4])
    tau_o = np.array([4e-4, -2e-4, 3e-4])
    steps, dt = 2000, 0.01
    traj = relnav.propagate(PAPER_X0, dt, steps, MASS, J_FULL,
                            force_obs_n=np.tile(f_o, (steps, 1)), torque_obs_nm=np.tile(tau_o, (steps, 1)))
    assert_close_to(traj, dop853(steps, dt, f_obs=f_o, tau_obs=tau_o), 1e-9)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"mass_kg": 0.0}, "mass_kg must be positive"),
        ({"dt_s": -0.01}, "dt_s must be positive"),
        ({"dt_s": float("nan")}, "dt_s must be positive"),
        ({"x0": PAPER_X0[:12]}, "x0 must have shape (13,)"),
        ({"x0": np.r_[PAPER_X0[:6], [0, 0, 0, 2.0], PAPER_X0[10:]]}, "unit norm"),
        ({"inertia_kg_m2": np.eye(2)}, "inertia_kg_m2 must have shape (3, 3)"),
        ({"inertia_kg_m2": np.diag([0.01, 0.01, 0.03])}, "triangle inequality"),
        ({"inertia_kg_m2": np.diag([0.01, -0.01, 0.01])}, "not positive definite"),
        ({"force_body_n": np.zeros((4, 3))}, "force_body_n must have shape (5, 3)"),
        ({"torque_body_nm": np.full((5, 3), np.inf)}, "torque_body_nm[0] must be finite"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, message):
    args = {"x0": PAPER_X0, "dt_s": 0.01, "steps": 5, "mass_kg": MASS, "inertia_kg_m2": J_FULL}
    args.update(kwargs)
    with pytest.raises(ValueError, match=None) as info:
        relnav.propagate(**args)
    assert message in str(info.value), str(info.value)
