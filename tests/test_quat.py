"""relnav.quat (numpy quaternion helpers) against scipy and the Rust core's conventions."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

import relnav
from relnav import quat


def test_val_rotvec_against_scipy():
    rng = np.random.default_rng(1)
    rv = rng.normal(size=(500, 3))
    rv *= (rng.uniform(0, np.pi - 1e-3, size=500) / np.linalg.norm(rv, axis=1))[:, None]
    xyzw = Rotation.from_rotvec(rv).as_quat()
    q = np.column_stack([xyzw[:, 3], xyzw[:, :3]])
    np.testing.assert_allclose(quat.rotvec_from_quat(q), rv, atol=1e-12)
    np.testing.assert_allclose(quat.rotvec_from_quat(-q), rv, atol=1e-12)


def test_val_quat_mul_against_scipy_composition():
    a, b = Rotation.random(50, random_state=3), Rotation.random(50, random_state=4)
    to_wxyz = lambda r: np.roll(r.as_quat(), 1, axis=1)  # noqa: E731
    prod = quat.quat_mul(to_wxyz(a), to_wxyz(b))
    ref = to_wxyz(a * b)
    np.testing.assert_allclose(quat.align_sign(prod, ref), ref, atol=1e-12)


def test_val_rotation_matrix_against_scipy_and_euler123_identity():
    r = Rotation.random(30, random_state=9)
    q = np.roll(r.as_quat(), 1, axis=1)
    np.testing.assert_allclose(quat.rotation_matrix(q), r.as_matrix(), atol=1e-12)
    np.testing.assert_allclose(quat.align_sign(quat.quat_from_matrix(r.as_matrix()), q), q, atol=1e-12)
    ang = np.random.default_rng(10).uniform(-1.4, 1.4, size=(30, 3))
    # eq. 85 = q_z(psi) q_y(theta) q_x(phi): extrinsic x-y-z in scipy's notation
    ref = np.roll(Rotation.from_euler("xyz", ang).as_quat(), 1, axis=1)
    np.testing.assert_allclose(quat.align_sign(quat.quat_from_euler123(*ang.T), ref), ref, atol=1e-12)


def test_kinematics_convention_matches_rust_propagator():
    """A constant body rate: the Rust propagator's q(t) equals q0 ⊗ exp(omega_b t)."""
    w = np.array([0.3, -0.2, 0.5])
    x0 = np.r_[np.zeros(6), quat.quat_from_rotvec(np.array([0.2, 0.1, -0.4])), w]
    # a sphere-like inertia keeps omega constant
    traj = relnav.propagate(x0, 0.01, 300, 1.0, np.eye(3) * 0.02)
    expected = quat.quat_mul(x0[6:10], quat.quat_from_rotvec(w * 3.0))
    np.testing.assert_allclose(quat.align_sign(traj[-1, 6:10], expected), expected, atol=1e-10)


def test_sign_continuous_matches_a_sequential_reference():
    rng = np.random.default_rng(11)
    # a slowly turning attitude with random sign flips and invalid rows
    base = quat.quat_from_rotvec(np.cumsum(rng.normal(scale=0.05, size=(400, 3)), axis=0))
    q = base * rng.choice([-1.0, 1.0], size=(400, 1))
    valid = rng.random(400) > 0.2
    q[~valid] = np.nan
    got = quat.sign_continuous(q, valid)
    prev = np.array([1.0, 0.0, 0.0, 0.0])
    for i in np.flatnonzero(valid):  # the obvious loop, as the reference
        expected = q[i] if q[i] @ prev >= 0 else -q[i]
        np.testing.assert_array_equal(got[i], expected)
        prev = expected
    assert np.all(np.isnan(got[~valid]))
