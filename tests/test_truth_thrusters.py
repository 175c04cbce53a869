"""Thruster geometry, the mixer and firing schedules (relnav.thrusters)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.optimize import lsq_linear

import relnav
from relnav import thrusters as thr


def test_spheres_layout_is_six_opposed_pairs_at_the_moment_arm():
    geo = thr.spheres_geometry()
    assert geo.count == 12
    np.testing.assert_array_equal(geo.force_n, np.full(12, 0.112))
    np.testing.assert_allclose(np.linalg.norm(geo.directions, axis=1), 1.0, rtol=0, atol=1e-15)
    for pair in range(6):
        a, b = 2 * pair, 2 * pair + 1
        d = geo.directions[a]
        assert np.array_equal(geo.directions[b], -d), f"pair {pair}: thrusters {a}, {b} should push opposite ways"
        # same line of action: the positions differ only along the push direction
        gap = geo.positions_m[b] - geo.positions_m[a]
        assert np.linalg.norm(np.cross(gap, d)) < 1e-15, f"pair {pair}: lines of action differ"
        # distance from the centre of mass to the line of action is the moment arm
        arm = np.linalg.norm(np.cross(geo.positions_m[a], d))
        assert arm == pytest.approx(0.0965, abs=1e-15), f"pair {pair}: moment arm {arm}"


def test_wrench_matrix_columns_are_force_and_p_cross_f():
    geo = thr.spheres_geometry(force_n=0.2, moment_arm_m=0.05)
    a = geo.wrench_matrix()
    assert a.shape == (6, 12)
    assert np.linalg.matrix_rank(a) == 6, "the 12 thrusters must control all six axes"
    for i in range(12):
        f = 0.2 * geo.directions[i]
        np.testing.assert_array_equal(a[:3, i], f)
        np.testing.assert_allclose(a[3:, i], np.cross(geo.positions_m[i], f), rtol=0, atol=1e-17)
    # the documented table: thruster 0 gives (0, +L, 0) F, thruster 8 gives (+L, 0, 0) F
    np.testing.assert_allclose(a[3:, 0], [0, 0.05 * 0.2, 0], atol=1e-17)
    np.testing.assert_allclose(a[3:, 8], [0.05 * 0.2, 0, 0], atol=1e-17)


def test_mixer_pure_force_and_pure_torque_use_the_expected_thrusters():
    geo = thr.spheres_geometry()
    u = thr.mix(geo, [0.1, 0, 0], [0, 0, 0])
    expect = np.zeros(12)
    expect[[0, 2]] = 0.1 / (2 * 0.112)
    np.testing.assert_allclose(u, expect, atol=1e-12)
    u = thr.mix(geo, [0, 0, 0], [0, 0, 0.01])
    expect = np.zeros(12)
    expect[[4, 7]] = 0.01 / (2 * 0.112 * 0.0965)
    np.testing.assert_allclose(u, expect, atol=1e-12)
    np.testing.assert_array_equal(thr.mix(geo, [0, 0, 0], [0, 0, 0]), np.zeros(12))


def test_val_mixer_against_bounded_least_squares():
    """Random feasible requests (seeded): the mixer reproduces the wrench exactly within the
    valve bounds, as scipy's bounded least squares does, and never uses more fuel."""
    geo = thr.spheres_geometry()
    a = geo.wrench_matrix()
    rng = np.random.default_rng(42)
    for _ in range(50):
        u_true = rng.uniform(0, 1, 12) * (rng.uniform(size=12) < 0.5)
        w = a @ u_true
        u = thr.mix(geo, w[:3], w[3:])
        assert np.all(u >= 0) and np.all(u <= 1)
        assert np.max(np.abs(a @ u - w)) < 1e-12, f"mixer misses the wrench by {np.max(np.abs(a @ u - w)):.3e}"
        ref = lsq_linear(a, w, bounds=(0, 1), tol=1e-12)
        assert np.max(np.abs(a @ ref.x - w)) < 1e-7  # the reference solver stops at ~1e-9
        assert u.sum() <= min(u_true.sum(), ref.x.sum()) + 1e-9, "the mixer should use the least fuel"


def test_mixer_rejects_what_the_thrusters_cannot_give():
    geo = thr.spheres_geometry()
    with pytest.raises(thr.MixerError, match="cannot be produced"):
        thr.mix(geo, [0.3, 0, 0], [0, 0, 0])  # two thrusters give at most 0.224 N
    # a geometry with all thrusters along +x cannot push along y at all
    line = thr.ThrusterGeometry(np.zeros((2, 3)), np.array([[1.0, 0, 0], [1.0, 0, 0]]), np.full(2, 0.1))
    with pytest.raises(thr.MixerError):
        thr.mix(line, [0, 0.01, 0], [0, 0, 0])


def test_manoeuvre_pulses_round_to_whole_steps_and_realise_the_request():
    geo = thr.spheres_geometry()
    m = thr.Manoeuvre(1.0, 2.0, np.zeros(3), np.array([0.0, 0.0, 0.01]))
    pulses = thr.manoeuvre_pulses(geo, m, control_period_s=0.2, dt_s=0.01)
    assert len(pulses) == 10  # one pulse of thrusters 4 and 7 per 0.2 s period
    for k, p in enumerate(pulses):
        assert p.thrusters == (4, 7)
        assert p.start_s == pytest.approx(1.0 + 0.2 * k, abs=1e-12)
        assert p.duration_s == pytest.approx(0.09, abs=1e-12)  # round(0.4627 * 20) = 9 steps
    on = thr.schedule_on(pulses, 12, 400, 0.01)
    achieved = (on @ geo.wrench_matrix().T)[100:300].mean(axis=0)
    # the rounding error is at most F L dt / period per thruster, 2 thrusters here
    assert abs(achieved[5] - 0.01) <= 2 * 0.112 * 0.0965 * 0.01 / 0.2
    assert np.max(np.abs(achieved[:5])) < 1e-15
    assert not on[:100].any() and not on[300:].any()


def test_schedule_is_step_aligned_and_on_off():
    fs = [thr.Firing((0, 1), 0.1, 0.05), thr.Firing((1,), 0.12, 0.1)]
    on = thr.schedule_on(fs, 12, 50, 0.01)
    assert set(np.unique(on)) == {0.0, 1.0}
    np.testing.assert_array_equal(np.flatnonzero(on[:, 0]), np.arange(10, 15))
    np.testing.assert_array_equal(np.flatnonzero(on[:, 1]), np.arange(10, 22))  # overlap: still just open
    with pytest.raises(ValueError, match="whole number of steps"):
        thr.schedule_on([thr.Firing((0,), 0.105, 0.05)], 12, 50, 0.01)
    with pytest.raises(ValueError, match="inside the run"):
        thr.schedule_on([thr.Firing((0,), 0.4, 0.2)], 12, 50, 0.01)


def test_manoeuvre_config_resolves_into_pulses_and_truth_records_them():
    sc = relnav.load_scenario("configs/thruster_manoeuvre.toml", {"disturbance.enabled": False})
    t = sc.thrusters
    assert len(t.manoeuvres) == 2 and len(t.firings) == 1
    assert t.pulses[0] == thr.Firing((8, 11), 4.0, 0.1)
    run = relnav.simulate_truth(sc)
    on = run.thruster_on
    assert on.shape == (2000, 12)
    # the kick: exactly thrusters 8 and 11 over steps 400..409
    np.testing.assert_array_equal(np.flatnonzero(on[400:410].any(axis=0)), [8, 11])
    assert on[400:410, [8, 11]].all()
    # the burn along +z: thrusters 8 and 10 (+z at y = +L and -L), 0.1 / 0.224 of each period
    np.testing.assert_array_equal(np.flatnonzero(on[600:900].any(axis=0)), [8, 10])
    assert on[600:900, 8].mean() == pytest.approx(round(0.1 / 0.224 * 20) / 20, abs=1e-12)
    # body-frame thrust as recorded: the burn is a pure +z force
    np.testing.assert_allclose(run.thrust_torque_body_nm[600:900], 0.0, atol=1e-17)
    assert np.all(run.thrust_force_body_n[600:900, :2] == 0.0)
