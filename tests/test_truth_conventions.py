"""The conventions between MuJoCo and relnav, checked against MuJoCo itself (not assumed).

- ``qpos[3:7]`` is ``q_obs_from_body`` scalar first: ``xmat = R(q)`` maps body vectors to world.
- ``qvel[0:3]`` is the world-frame velocity of the centre of mass, ``qvel[3:6]`` the body-frame
  angular velocity, and MuJoCo's kinematics are ``q' = ½ q ⊗ [0, ω_b]`` (right-multiplied).
- ``fullinertia`` takes the matrix elements of ``inertia_kg_m2`` (signs included).
- A thruster at ``p`` pushing along ``d`` gives the body force ``F d`` and torque ``p × F d``;
  ``xfrc_applied`` is a world-frame force and torque at the centre of mass.
- ``mujoco.rollout`` with relnav's control layout is step for step a plain ``mj_step`` loop.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import relnav
from conftest import SPHERES
from relnav import mjcf, thrusters
from relnav.scenario import scenario_from_dict
from relnav.quat import rotation_matrix
from relnav.truth import draft_wrench_obs

J_FULL = SPHERES.inertia_kg_m2.tolist()
# an attitude far from identity, so that body and world frames really differ
Q_TILTED = np.array([0.6, -0.3, 0.64, 0.36]) / np.linalg.norm([0.6, -0.3, 0.64, 0.36])


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """relnav's R(q) of (n, 4) quaternions, normalised first (midpoint sums are not unit)."""
    return rotation_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True))


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product, scalar first."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
    ])


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    angle = float(np.linalg.norm(rotvec))
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * rotvec / angle]


def scenario(**tables):
    raw = {"scenario": {"name": "conventions", "duration_s": 1.0, "dt_s": 0.01},
           "body": {"inertia_kg_m2": J_FULL}, "disturbance": {"enabled": False}}
    raw.update(tables)
    return scenario_from_dict(raw)


def model_and_data(sc, qpos: np.ndarray, qvel: np.ndarray):
    m = mjcf.build_model(sc)
    d = mujoco.MjData(m)
    d.qpos[:] = qpos
    d.qvel[:] = qvel
    mujoco.mj_forward(m, d)
    return m, d


def test_val_qpos_quaternion_rotates_body_into_world():
    sc = scenario()
    m, d = model_and_data(sc, np.r_[0.3, -0.2, 1.1, Q_TILTED], np.zeros(6))
    assert mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, mjcf.BODY_NAME) == 1
    xmat = d.xmat[1].reshape(3, 3)
    ours = rotation_matrices(Q_TILTED[None])[0]
    assert np.max(np.abs(xmat - ours)) < 1e-15, f"MuJoCo xmat differs from R(q): {np.max(np.abs(xmat - ours)):.3e}"
    # and R(q) is the active body -> world map q ⊗ [0, v] ⊗ q*
    v_b = np.array([0.2, -0.7, 0.4])
    rotated = quat_mul(quat_mul(Q_TILTED, np.r_[0.0, v_b]), Q_TILTED * [1, -1, -1, -1])[1:]
    assert np.max(np.abs(xmat @ v_b - rotated)) < 1e-15
    np.testing.assert_allclose(d.xpos[1], [0.3, -0.2, 1.1], atol=0, rtol=0)


def test_val_qvel_linear_is_world_frame_angular_is_body_frame():
    sc = scenario()
    v_world = np.array([0.05, -0.02, 0.01])
    w_body = np.array([0.3, -0.5, 0.2])
    m, d = model_and_data(sc, np.r_[1.0, 0.0, 0.0, Q_TILTED], np.r_[v_world, w_body])
    r = d.xmat[1].reshape(3, 3)
    world = np.zeros(6)  # [angular, linear] in world axes at the body origin
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, 1, world, 0)
    # mjOBJ_XBODY: the body's own (geometric) frame; mjOBJ_BODY would report the local
    # velocity in the principal inertial frame MuJoCo diagonalised into
    local = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_XBODY, 1, local, 1)
    assert np.max(np.abs(world[3:] - v_world)) < 1e-15, f"qvel[0:3] is not the world-frame velocity: {world[3:]}"
    assert np.max(np.abs(local[:3] - w_body)) < 1e-15, f"qvel[3:6] is not the body-frame rate: {local[:3]}"
    assert np.max(np.abs(world[:3] - r @ w_body)) < 1e-15
    # the frames really differ here, so the test could tell them apart
    assert np.linalg.norm(r @ w_body - w_body) > 0.1


def test_val_mujoco_kinematics_are_right_multiplied_body_rate(spheres):
    """About a principal axis the rate stays constant, so the exact attitude after t is
    q0 ⊗ exp(ω t) (body rate, right-multiplied); the left-multiplied exp(ω t) ⊗ q0 is far."""
    sc = scenario(body={"inertia_kg_m2": np.diag(np.diag(spheres.inertia_kg_m2)).tolist()})  # principal axes = body axes
    w_body = np.array([0.0, 0.0, 0.8])
    m, d = model_and_data(sc, np.r_[1.0, 0.0, 0.0, Q_TILTED], np.r_[0.0, 0.0, 0.0, w_body])
    for _ in range(100):
        mujoco.mj_step(m, d)
    t = 100 * sc.timing.dt_s
    right = quat_mul(Q_TILTED, quat_exp(w_body * t))
    left = quat_mul(quat_exp(w_body * t), Q_TILTED)
    q = d.qpos[3:7] * np.sign(d.qpos[3] * right[0])
    assert np.max(np.abs(q - right)) < 1e-12, f"MuJoCo attitude differs from q0 ⊗ exp(ω t) by {np.max(np.abs(q - right)):.3e}"
    assert np.max(np.abs(q - left)) > 0.1, "left and right multiplication should differ for this q0"
    assert np.max(np.abs(d.qvel[3:6] - w_body)) < 1e-13


def test_val_fullinertia_takes_matrix_elements_with_their_signs():
    sc = scenario()
    j = np.array(J_FULL)
    m, d = model_and_data(sc, np.r_[0.0, 0.0, 0.0, Q_TILTED], np.zeros(6))
    # MuJoCo diagonalises: J = R(iquat) diag(body_inertia) R(iquat)^T in body axes
    rot = rotation_matrices(m.body_iquat[1][None])[0]
    rebuilt = rot @ np.diag(m.body_inertia[1]) @ rot.T
    assert np.max(np.abs(rebuilt - j)) < 1e-15, f"compiled inertia differs from the scenario's by {np.max(np.abs(rebuilt - j)):.3e}"
    # the joint-space mass matrix of the free joint: m I (world), J (body axes)
    full = np.zeros((6, 6))
    mujoco.mj_fullM(m, d, full)
    assert np.max(np.abs(full[3:, 3:] - j)) < 1e-15, "rotational mass matrix should be J in body axes"
    assert np.max(np.abs(full[:3, :3] - sc.body.mass_kg * np.eye(3))) < 1e-15
    # with the products' signs flipped the tensor is measurably different (the test can fail)
    flipped = 2 * np.diag(np.diag(j)) - j
    assert np.max(np.abs(flipped - full[3:, 3:])) > 1e-4
    assert m.body_mass[1] == sc.body.mass_kg and np.all(m.body_ipos[1] == 0.0)


def test_val_thruster_wrench_is_p_cross_f_in_body_axes():
    """Each thruster alone, with the body tilted: MuJoCo's generalised actuator force is the
    world-frame force R F d and the body-frame torque p × F d (free-joint dof frames)."""
    sc = scenario()
    geo = sc.thrusters.geometry
    m, d = model_and_data(sc, np.r_[0.5, 0.0, 0.0, Q_TILTED], np.zeros(6))
    r = d.xmat[1].reshape(3, 3)
    for i in range(geo.count):
        d.ctrl[:] = 0.0
        d.ctrl[i] = 1.0
        mujoco.mj_forward(m, d)
        f_b = geo.force_n[i] * geo.directions[i]
        tau_b = np.cross(geo.positions_m[i], f_b)
        qfrc = d.qfrc_actuator
        assert np.max(np.abs(qfrc[:3] - r @ f_b)) < 1e-16, f"thruster {i}: force {qfrc[:3]} != R F d {r @ f_b}"
        assert np.max(np.abs(qfrc[3:] - tau_b)) < 1e-16, f"thruster {i}: torque {qfrc[3:]} != p x F d {tau_b}"
    # the wrench matrix read back from the compiled model is the geometry's
    a_model = mjcf.thruster_wrench_matrix(m)
    assert np.max(np.abs(a_model - geo.wrench_matrix())) < 1e-16


def test_val_xfrc_applied_is_world_frame_wrench_at_the_centre_of_mass():
    sc = scenario()
    j = np.array(J_FULL)
    m, d = model_and_data(sc, np.r_[0.5, 0.0, 0.0, Q_TILTED], np.zeros(6))
    f_w = np.array([1e-3, -2e-3, 5e-4])
    tau_w = np.array([2e-4, 1e-4, -3e-4])
    d.xfrc_applied[1] = np.r_[f_w, tau_w]
    mujoco.mj_forward(m, d)
    r = d.xmat[1].reshape(3, 3)
    # at rest there is no gyroscopic term: qacc = [f / m (world), J^-1 R^T tau (body)]
    assert np.max(np.abs(d.qacc[:3] - f_w / sc.body.mass_kg)) < 1e-16
    assert np.max(np.abs(d.qacc[3:] - np.linalg.solve(j, r.T @ tau_w))) < 1e-14


@pytest.mark.parametrize("config", ["configs/thruster_manoeuvre.toml", "configs/spin_x.toml"])
def test_rollout_equals_a_plain_mj_step_loop(config):
    """simulate_truth's rollout (controls and xfrc as one control vector) against writing
    ctrl and xfrc_applied by hand before each mj_step: identical to the last bit."""
    sc = relnav.load_scenario(config, {"scenario.duration_s": 10.0})
    run = relnav.simulate_truth(sc, seed=5)
    m = mjcf.build_model(sc)
    d = mujoco.MjData(m)
    d.qpos[:] = np.r_[sc.initial.r_m, sc.initial.q]
    d.qvel[:] = np.r_[sc.initial.v_m_s, sc.initial.omega_b_rad_s]
    on = thrusters.schedule_on(sc.thrusters.pulses, m.nu, sc.timing.steps, sc.timing.dt_s)
    f_obs, tau_obs = draft_wrench_obs(sc, 5)
    x = [np.r_[d.qpos[:3], d.qvel[:3], d.qpos[3:7], d.qvel[3:6]]]
    for k in range(sc.timing.steps):
        d.ctrl[:] = on[k]
        d.xfrc_applied[1] = np.r_[f_obs[k], tau_obs[k]]
        mujoco.mj_step(m, d)
        x.append(np.r_[d.qpos[:3], d.qvel[:3], d.qpos[3:7], d.qvel[3:6]])
    x = np.array(x)
    assert np.array_equal(run.x, x), f"rollout differs from the mj_step loop by {np.max(np.abs(run.x - x)):.3e}"
    assert np.array_equal(run.thruster_on, on)
    assert np.array_equal(run.disturbance_force_obs_n, f_obs)
