"""MuJoCo truth (relnav.simulate_truth) against the Rust propagator (relnav.propagate), and
the momentum/energy bookkeeping of the truth runs.

MuJoCo's RK4 and relnav's RK4 integrate the same equations with the same held inputs but
are separate implementations (MuJoCo advances the free-joint quaternion its own way), so they
differ by the difference of their truncation errors: O(dt^4) globally, about 1e-15 for the
paper's slow tumble and 1e-11 rad for a 0.9 rad/s spin (shown converging at fourth order
below). When the propagator gets the drafts already rotated into body axes (the single
body-axes total the issue asks for), a second-order error of the midpoint rotation is added.
"""

from __future__ import annotations

import numpy as np
import pytest

import relnav
from relnav.quat import rotation_matrix
from relnav.truth import TruthRun

NO_DRAFTS = {"disturbance.enabled": False}


def rotation_matrices(q: np.ndarray) -> np.ndarray:
    """relnav's R(q) of (n, 4) quaternions, normalised first (midpoint sums are not unit)."""
    return rotation_matrix(q / np.linalg.norm(q, axis=-1, keepdims=True))


def attitude_angle(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Rotation angle (rad) between two (n, 4) attitude sequences, sign-insensitive."""
    w = np.sum(qa * qb, axis=1)
    v = qa[:, :1] * qb[:, 1:] - qb[:, :1] * qa[:, 1:] - np.cross(qa[:, 1:], qb[:, 1:])
    return 2 * np.arctan2(np.linalg.norm(v, axis=1), np.abs(w))


def errors(truth: np.ndarray, other: np.ndarray) -> dict[str, float]:
    return {
        "position_m": float(np.max(np.linalg.norm(truth[:, :3] - other[:, :3], axis=1))),
        "velocity_m_s": float(np.max(np.linalg.norm(truth[:, 3:6] - other[:, 3:6], axis=1))),
        "attitude_rad": float(np.max(attitude_angle(truth[:, 6:10], other[:, 6:10]))),
        "rate_rad_s": float(np.max(np.linalg.norm(truth[:, 10:] - other[:, 10:], axis=1))),
    }


def assert_agree(truth: np.ndarray, other: np.ndarray, tol: float, what: str) -> dict[str, float]:
    e = errors(truth, other)
    for name, value in e.items():
        assert value < tol, f"{what}: {name} differs from MuJoCo by {value:.3e} (tolerance {tol:.0e})"
    return e


def propagate_exact(sc, run: TruthRun) -> np.ndarray:
    """The propagator fed exactly what MuJoCo applied: thrust in body axes, drafts in observer axes."""
    return relnav.propagate(
        sc.initial.x0, sc.timing.dt_s, sc.timing.steps, run.mass_kg, run.inertia_kg_m2,
        force_body_n=run.thrust_force_body_n, torque_body_nm=run.thrust_torque_body_nm,
        force_obs_n=run.disturbance_force_obs_n, torque_obs_nm=run.disturbance_torque_obs_nm,
    )


def propagate_body_total(sc, run: TruthRun) -> np.ndarray:
    """The propagator fed only the body-axes totals."""
    return relnav.propagate(
        sc.initial.x0, sc.timing.dt_s, sc.timing.steps, run.mass_kg, run.inertia_kg_m2,
        force_body_n=run.force_body_n, torque_body_nm=run.torque_body_nm,
    )


# ---------------------------------------------------------------------------------------
# cross-validation
# ---------------------------------------------------------------------------------------


def test_val_torque_free_paper_scenario_matches_propagator():
    sc = relnav.load_scenario("configs/spin_x.toml", NO_DRAFTS)
    run = relnav.simulate_truth(sc)
    assert run.t.shape == (2001,) and run.x.shape == (2001, 13)
    assert run.force_body_n.shape == run.torque_body_nm.shape == (2000, 3)
    assert run.t[-1] == pytest.approx(20.0, abs=1e-12)
    assert not np.any(run.force_body_n) and not np.any(run.torque_body_nm)
    np.testing.assert_array_equal(run.x[0], sc.initial.x0)
    traj = relnav.propagate(sc.initial.x0, sc.timing.dt_s, sc.timing.steps, run.mass_kg, run.inertia_kg_m2)
    assert_agree(run.x, traj, 1e-8, "torque-free tumble, 20 s")
    # and the tumble really tumbles: the products of inertia make omega wander
    assert np.max(np.abs(run.x[:, 11] - run.x[0, 11])) > 1e-3


def test_val_thruster_manoeuvre_matches_propagator():
    sc = relnav.load_scenario("configs/thruster_manoeuvre.toml", NO_DRAFTS)
    run = relnav.simulate_truth(sc)
    # the manoeuvre happened: spun up to ~0.9 rad/s about z, pushed ~0.064 m/s along z
    assert run.x[-1, 12] > 0.8, f"spin-up should reach > 0.8 rad/s, got {run.x[-1, 12]:.3f}"
    assert run.x[-1, 5] > 0.05, f"burn should give > 0.05 m/s along z, got {run.x[-1, 5]:.4f}"
    assert not np.any(run.disturbance_force_obs_n)
    # without drafts the exact and the body-total feeds are the same thing
    np.testing.assert_array_equal(run.force_body_n, run.thrust_force_body_n)
    e = assert_agree(run.x, propagate_exact(sc, run), 1e-8, "thruster manoeuvre")
    assert e["attitude_rad"] < 1e-9, f"expected ~6e-11 rad of integrator difference, got {e['attitude_rad']:.3e}"


def test_val_manoeuvre_discrepancy_is_the_integrators_fourth_order_difference():
    """Halving dt shrinks the MuJoCo-propagator difference ~16x (measured 12x, then 21x):
    it is truncation error of two different fourth-order schemes, not a modelling error
    (which would not shrink with dt)."""
    e = []
    for dt in (0.01, 0.005):
        sc = relnav.load_scenario("configs/thruster_manoeuvre.toml", {**NO_DRAFTS, "scenario.dt_s": dt})
        run = relnav.simulate_truth(sc)
        e.append(errors(run.x, propagate_exact(sc, run))["attitude_rad"])
    assert e[0] / e[1] > 8.0, f"attitude difference {e[0]:.3e} -> {e[1]:.3e} should fall ~16x when dt halves"


def test_val_disturbed_run_matches_propagator():
    """Paper scenario with the default air drafts: the propagator fed the recorded inputs."""
    sc = relnav.load_scenario("configs/spin_x.toml")
    run = relnav.simulate_truth(sc, seed=11)
    # the drafts did something measurable (random walk in rate, ~2e-3 rad/s over 20 s)
    drift = relnav.propagate(sc.initial.x0, sc.timing.dt_s, sc.timing.steps, run.mass_kg, run.inertia_kg_m2)
    assert errors(run.x, drift)["rate_rad_s"] > 1e-4
    assert_agree(run.x, propagate_exact(sc, run), 1e-8, "disturbed run, exact two-frame feed")
    # body-axes totals only: the midpoint rotation of a world-fixed draft is O((|w| dt)^2)
    # wrong per step; at 0.1 rad/s that stays below 1e-8 (measured ~1e-9)
    assert_agree(run.x, propagate_body_total(sc, run), 1e-8, "disturbed run, body-axes totals")


def test_val_manoeuvre_with_drafts_matches_propagator():
    sc = relnav.load_scenario("configs/thruster_manoeuvre.toml")
    run = relnav.simulate_truth(sc, seed=3)
    assert np.any(run.disturbance_force_obs_n) and np.any(run.thrust_force_body_n)
    assert_agree(run.x, propagate_exact(sc, run), 1e-8, "manoeuvre with drafts, exact feed")
    # at 0.9 rad/s the body turns 9 mrad per step under the world-fixed draft: the
    # body-total feed is second-order worse (measured ~1e-8 rad, ~5e-9 m)
    assert_agree(run.x, propagate_body_total(sc, run), 1e-7, "manoeuvre with drafts, body-axes totals")


def test_val_body_total_feed_error_is_second_order():
    """A steady draft on a spinning body, body-axes totals only: the difference falls ~4x
    when dt halves (measured 4.0x), the signature of the midpoint rotation's O(dt^2) error."""
    steady = {"disturbance.force_intensity_n2_s": [0, 0, 0], "disturbance.torque_intensity_n2m2_s": [0, 0, 0],
              "disturbance.steady_force_obs_n": [1e-3, -5e-4, 2e-4],
              "disturbance.steady_torque_obs_nm": [2e-4, 1e-4, -1e-4]}
    e = []
    for dt in (0.01, 0.005):
        sc = relnav.load_scenario("configs/thruster_manoeuvre.toml", {**steady, "scenario.dt_s": dt})
        run = relnav.simulate_truth(sc)
        assert_agree(run.x, propagate_exact(sc, run), 1e-8, f"steady draft, exact feed, dt {dt}")
        e.append(errors(run.x, propagate_body_total(sc, run))["position_m"])
    assert 3.0 < e[0] / e[1] < 5.5, f"body-total position error {e[0]:.3e} -> {e[1]:.3e}: expected ~4x"


# ---------------------------------------------------------------------------------------
# momentum and energy bookkeeping (MuJoCo states only)
# ---------------------------------------------------------------------------------------


def momenta(run: TruthRun):
    x = run.x
    r = rotation_matrices(x[:, 6:10])
    w = x[:, 10:]
    p = run.mass_kg * x[:, 3:6]
    h_obs = np.einsum("kij,jl,kl->ki", r, run.inertia_kg_m2, w)
    e_rot = 0.5 * np.einsum("ki,ij,kj->k", w, run.inertia_kg_m2, w)
    e_trans = 0.5 * run.mass_kg * np.sum(x[:, 3:6] ** 2, axis=1)
    return p, h_obs, e_rot, e_trans


def test_val_torque_free_run_conserves_momentum_and_energy():
    sc = relnav.load_scenario("configs/spin_x.toml", NO_DRAFTS)
    p, h, e_rot, e_trans = momenta(relnav.simulate_truth(sc))
    dh = np.max(np.linalg.norm(h - h[0], axis=1)) / np.linalg.norm(h[0])
    de = np.max(np.abs(e_rot - e_rot[0])) / e_rot[0]
    assert dh < 1e-12, f"angular momentum (observer axes) relative drift {dh:.3e}"
    assert de < 1e-12, f"rotational energy relative drift {de:.3e}"
    assert np.max(np.abs(p - p[0])) < 1e-15 and np.max(np.abs(e_trans - e_trans[0])) < 1e-15


def test_val_pure_force_burn_changes_momentum_by_the_impulse_exactly():
    """Thrusters 0 and 2 (+x at z = +L and z = -L): a pure body-x force. With no rotation
    the world-frame impulse is R(q0) (2 F x) T, exact to rounding."""
    q0 = np.array([0.9, 0.1, -0.3, 0.2]) / np.linalg.norm([0.9, 0.1, -0.3, 0.2])
    over = {**NO_DRAFTS, "scenario.duration_s": 2.0, "initial.q": q0.tolist(), "initial.omega_b_rad_s": [0, 0, 0],
            "thrusters.firing": [{"thrusters": [0, 2], "start_s": 0.5, "duration_s": 1.0}]}
    sc = relnav.load_scenario("configs/spin_x.toml", over)
    run = relnav.simulate_truth(sc)
    p, h, e_rot, _ = momenta(run)
    impulse = rotation_matrices(q0[None])[0] @ np.array([2 * 0.112, 0.0, 0.0]) * 1.0
    assert np.max(np.abs(p[-1] - p[0] - impulse)) < 1e-14, f"momentum change {p[-1] - p[0]} != impulse {impulse}"
    assert np.max(np.abs(run.x[:, 10:])) < 1e-15, "a pure force must not spin the body"


def test_val_thrust_changes_momentum_and_energy_by_impulse_and_work():
    """Manoeuvre without drafts. Over a step the thrust is constant in body axes, so the
    world impulse is the integral of R(q(t)) F dt; the midpoint rule R(q_mid) F dt is wrong by
    at most dt^3/24 (|w_dot| + |w|^2) |F| per step, the tolerance used (a priori, from the
    run). Energies: work = integral of (w . tau + v . R F), trapezoid rule, O(dt^2)."""
    sc = relnav.load_scenario("configs/thruster_manoeuvre.toml", NO_DRAFTS)
    run = relnav.simulate_truth(sc)
    dt = run.dt_s
    x = run.x
    w, v = x[:, 10:], x[:, 3:6]
    p, h, e_rot, e_trans = momenta(run)
    r_mid = rotation_matrices(x[:-1, 6:10] + x[1:, 6:10])
    f_world = np.einsum("kij,kj->ki", r_mid, run.thrust_force_body_n)
    tau_world = np.einsum("kij,kj->ki", r_mid, run.thrust_torque_body_nm)
    w_norm = np.maximum(np.linalg.norm(w[:-1], axis=1), np.linalg.norm(w[1:], axis=1))
    w_dot = np.linalg.norm(np.diff(w, axis=0), axis=1) / dt
    per_step = dt**3 / 24 * (w_dot + w_norm**2) * 1.01
    bound_p = np.sum(per_step * np.linalg.norm(run.thrust_force_body_n, axis=1))
    bound_h = np.sum(per_step * np.linalg.norm(run.thrust_torque_body_nm, axis=1))

    dp_err = np.max(np.abs(p[-1] - p[0] - f_world.sum(axis=0) * dt))
    dh_err = np.max(np.abs(h[-1] - h[0] - tau_world.sum(axis=0) * dt))
    assert np.linalg.norm(p[-1] - p[0]) > 0.29, "the burn should change momentum by ~0.3 N s"
    assert dp_err < bound_p, f"momentum change misses the impulse by {dp_err:.3e} N s (bound {bound_p:.3e})"
    assert dh_err < bound_h, f"angular momentum change misses the angular impulse by {dh_err:.3e} (bound {bound_h:.3e})"

    work_rot = np.sum(run.thrust_torque_body_nm * (w[:-1] + w[1:]) / 2) * dt
    work_trans = np.sum(f_world * (v[:-1] + v[1:]) / 2) * dt
    de_rot, de_trans = e_rot[-1] - e_rot[0], e_trans[-1] - e_trans[0]
    # measured 2e-8 and 8e-9 relative; 1e-6 is far below one thrust pulse's work (~1e-4 relative)
    assert abs(de_rot - work_rot) < 1e-6 * abs(de_rot), f"rotational energy {de_rot:.9e} J vs work {work_rot:.9e} J"
    assert abs(de_trans - work_trans) < 1e-6 * abs(de_trans), f"kinetic energy {de_trans:.9e} J vs work {work_trans:.9e} J"
