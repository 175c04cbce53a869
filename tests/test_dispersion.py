"""[dispersion]: validation, reproducible per-item streams, what the truth applies, and what
the filters know (relnav.dispersion, relnav.truth, relnav.runs)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from relnav import dispersion as disp
from relnav import thrusters as thr
from relnav.quat import rotation_matrix
from relnav.runs import filter_inputs, image_steps, known_thrust, run_once
from relnav.scenario import ConfigError, scenario_from_dict
from relnav.camera import simulate_measurements
from relnav.truth import dispersed_scenario, simulate_truth

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def _raw(name: str = "thruster_manoeuvre") -> dict:
    return tomllib.loads((CONFIGS / f"{name}.toml").read_text())


def _with(dispersion: dict, name: str = "thruster_manoeuvre", **filter_keys: object):
    raw = _raw(name)
    raw["dispersion"] = dispersion
    raw.setdefault("filter", {}).update(filter_keys)
    return scenario_from_dict(raw, source=f"{name}.toml")


# -- validation ------------------------------------------------------------------------


@pytest.mark.parametrize(
    "table, fragment",
    [
        ({"initial": {"r_mm": {"sigma": 1.0}}}, "unknown key(s) dispersion.initial.r_mm"),
        ({"inital": {}}, "unknown key(s) dispersion.inital"),
        ({"initial": {"r_m": {"sigma": 0.01, "range": [0, 1]}}}, "dispersion.initial.r_m: expected exactly one of"),
        ({"initial": {"r_m": {}}}, "dispersion.initial.r_m: expected exactly one of"),
        ({"initial": {"r_m": {"sigma": -0.1}}}, "dispersion.initial.r_m.sigma = -0.1"),
        ({"initial": {"r_m": {"sigma": 0.0}}}, "dispersion.initial.r_m.sigma = 0.0: expected a positive"),
        ({"initial": {"r_m": {"sigma": [0.1, 0.2]}}}, "dispersion.initial.r_m.sigma = [0.1, 0.2]: expected a 3-element"),
        ({"initial": {"r_m": {"range": [0.1, -0.1]}}}, "dispersion.initial.r_m.range = [0.1, -0.1]: expected [LO, HI]"),
        ({"initial": {"r_m": {"sigma": 0.1, "skew": 1}}}, "unknown key(s) dispersion.initial.r_m.skew"),
        ({"thrusters": {"valve_delay_s": {"sigma": 0.01}}}, "dispersion.thrusters.valve_delay_s.sigma = 0.01: expected draws that stay >= 0"),
        ({"thrusters": {"valve_delay_s": {"range": [-0.01, 0.01]}}}, "dispersion.thrusters.valve_delay_s.range"),
        ({"thrusters": {"force_scale": {"sigma": [0.1] * 11}}}, "dispersion.thrusters.force_scale.sigma"),
        ({"body": {"mass_kg": {"range": [-5.0, 0.0]}}}, "dispersion.body.mass_kg: can draw a mass of"),
        ({"body": {"principal_moments_kg_m2": {"sigma": 0.005}}}, "dispersion.body.principal_moments_kg_m2: can draw"),
        ({"body": {"mass_kg": 0.1}}, "[dispersion.body.mass_kg] must be a table"),
    ],
)
def test_bad_dispersion_tables_are_refused_with_their_key_path(table, fragment):
    with pytest.raises(ConfigError) as e:
        _with(table)
    assert fragment in str(e.value), str(e.value)
    assert str(e.value).startswith("thruster_manoeuvre.toml: ")


def test_no_dispersion_table_means_no_dispersion_and_the_nominal_truth():
    sc = scenario_from_dict(_raw(), source="t.toml")
    assert not sc.dispersion.active
    truth = simulate_truth(sc, seed=3)
    assert truth.dispersion == {}
    np.testing.assert_array_equal(truth.thruster_on, truth.commanded_on)


# -- draws -----------------------------------------------------------------------------


ALL = {
    "initial": {"r_m": {"sigma": 0.01}, "v_m_s": {"sigma": [0.001, 0.002, 0.003]}, "attitude_rad": {"sigma": 0.02},
                "omega_b_rad_s": {"range": [-0.01, 0.01]}},
    "body": {"mass_kg": {"sigma": 0.05}, "principal_moments_kg_m2": {"sigma": 0.0003},
             "principal_axes_rad": {"sigma": 0.02}},
    "thrusters": {"force_scale": {"sigma": 0.05}, "misalignment_rad": {"sigma": 0.02},
                  "valve_delay_s": {"range": [0.0, 0.02]}, "min_impulse_bit_n_s": {"range": [0.0, 0.002]}},
}


def test_draws_depend_only_on_the_seed_and_each_item_has_its_own_stream():
    sc_all = _with(ALL)
    sc_one = _with({"thrusters": {"force_scale": {"sigma": 0.05}}})
    n = sc_all.thrusters.geometry.count
    a = disp.draw(sc_all.dispersion, 7, n).values
    b = disp.draw(sc_all.dispersion, 7, n).values
    one = disp.draw(sc_one.dispersion, 7, n).values
    assert set(a) == set(disp.ITEM_KEYS)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    # the same item drawn alone gets exactly the same numbers as with every other item on
    np.testing.assert_array_equal(one["thrusters.force_scale"], a["thrusters.force_scale"])
    other = disp.draw(sc_all.dispersion, 8, n).values
    assert not np.array_equal(other["thrusters.force_scale"], a["thrusters.force_scale"])
    assert a["thrusters.force_scale"].shape == (12, 1)
    assert a["thrusters.misalignment_rad"].shape == (12, 2)
    assert a["initial.r_m"].shape == (3,)


def test_gaussian_draws_are_truncated_at_three_sigma_with_the_truncated_law_moments():
    sc = _with({"initial": {"r_m": {"sigma": [0.01, 0.02, 0.04], "mean": 0.5}}})
    d = np.array([disp.draw(sc.dispersion, s, 12).values["initial.r_m"] for s in range(4000)])
    sig = np.array([0.01, 0.02, 0.04])
    assert np.all(np.abs(d - 0.5) <= 3 * sig)
    want_sd = stats.truncnorm(-3, 3).std() * sig  # scipy's truncated normal, an independent form
    np.testing.assert_allclose(d.std(axis=0), want_sd, rtol=0.05)
    np.testing.assert_allclose(d.mean(axis=0), 0.5, atol=4 * sig.max() / np.sqrt(4000))
    uniform = _with({"initial": {"omega_b_rad_s": {"range": [-0.2, 0.1]}}}).dispersion
    u = np.array([disp.draw(uniform, s, 12).values["initial.omega_b_rad_s"] for s in range(2000)])
    assert u.min() >= -0.2 and u.max() <= 0.1
    assert stats.kstest(u.ravel(), stats.uniform(-0.2, 0.3).cdf).pvalue > 1e-3


def test_camera_and_draft_streams_do_not_change_with_the_dispersion():
    nominal = scenario_from_dict(_raw(), source="t.toml")
    dispersed = _with({"thrusters": {"force_scale": {"sigma": 0.05}}})
    a, b = simulate_truth(nominal, 4), simulate_truth(dispersed, 4)
    np.testing.assert_array_equal(a.disturbance_force_obs_n, b.disturbance_force_obs_n)
    ma, mb = simulate_measurements(nominal, a, 4), simulate_measurements(dispersed, b, 4)
    # the euler camera adds its noise to the truth: the same noise on different truths
    np.testing.assert_array_equal(ma.valid, mb.valid)
    np.testing.assert_array_equal(ma.outlier, mb.outlier)
    np.testing.assert_allclose(ma.r_m - a.x[image_steps(a, ma), :3], mb.r_m - b.x[image_steps(b, mb), :3],
                               rtol=0, atol=1e-12)


# -- the truth -------------------------------------------------------------------------


def test_truth_applies_the_dispersed_initial_state_and_mass_properties():
    sc = _with(ALL)
    truth = simulate_truth(sc, seed=11)
    v = truth.dispersion
    ini = sc.initial
    np.testing.assert_allclose(truth.x[0, 0:3], ini.r_m + v["initial.r_m"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(truth.x[0, 3:6], ini.v_m_s + v["initial.v_m_s"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(truth.x[0, 10:13], ini.omega_b_rad_s + v["initial.omega_b_rad_s"], rtol=0, atol=1e-15)
    # attitude: the rotation from the nominal to the true initial attitude, in body axes
    r_nom, r_true = rotation_matrix(ini.q), rotation_matrix(truth.x[0, 6:10])
    rel = r_nom.T @ r_true
    angle = np.arccos(np.clip((np.trace(rel) - 1) / 2, -1, 1))
    assert angle == pytest.approx(np.linalg.norm(v["initial.attitude_rad"]), rel=1e-9)
    assert truth.mass_kg == pytest.approx(sc.body.mass_kg + v["body.mass_kg"][0], rel=1e-15)
    eig_nom, axes_nom = np.linalg.eigh(sc.body.inertia_kg_m2)
    eig_true, axes_true = np.linalg.eigh(truth.inertia_kg_m2)
    np.testing.assert_allclose(eig_true, np.sort(eig_nom + v["body.principal_moments_kg_m2"]), rtol=1e-12)
    # the principal axes turned by |principal_axes_rad| (each axis moves by at most that)
    turn = np.linalg.norm(v["body.principal_axes_rad"])
    cosines = np.abs(np.sum(axes_nom * axes_true, axis=0))
    assert np.all(np.arccos(np.clip(cosines, -1, 1)) <= turn + 1e-9)
    # the model MuJoCo ran has that mass
    from relnav import mjcf
    import mujoco

    m = mujoco.MjModel.from_xml_string(mjcf.mjcf_xml(dispersed_scenario(sc, disp.draw(sc.dispersion, 11, 12))))
    assert float(m.body_mass[1]) == pytest.approx(truth.mass_kg, rel=1e-12)


def test_truth_thrust_is_the_dispersed_force_and_direction_while_the_filters_get_the_commanded():
    sc = _with({"thrusters": {"force_scale": {"sigma": 0.05}, "misalignment_rad": {"sigma": 0.03}}})
    nominal = scenario_from_dict(_raw(), source="t.toml")
    truth = simulate_truth(sc, seed=5)
    scale = 1 + truth.dispersion["thrusters.force_scale"][:, 0]
    tilt = truth.dispersion["thrusters.misalignment_rad"]
    geo = nominal.thrusters.geometry
    # by hand: each thruster's direction tilted by |tilt|, its force scaled
    from relnav import mjcf
    import mujoco

    m = mujoco.MjModel.from_xml_string(mjcf.mjcf_xml(dispersed_scenario(sc, disp.draw(sc.dispersion, 5, 12))))
    a = mjcf.thruster_wrench_matrix(m)
    f_cols = a[:3].T
    np.testing.assert_allclose(np.linalg.norm(f_cols, axis=1), geo.force_n * scale, rtol=1e-12)
    cos = np.sum(f_cols / np.linalg.norm(f_cols, axis=1)[:, None] * geo.directions, axis=1)
    np.testing.assert_allclose(np.arccos(np.clip(cos, -1, 1)), np.linalg.norm(tilt, axis=1), rtol=1e-6, atol=1e-9)
    # the truth's applied thrust is that matrix times the (unchanged) commands
    np.testing.assert_allclose(truth.thrust_force_body_n, truth.commanded_on @ f_cols, rtol=0, atol=1e-15)
    # the filters know the commanded thrust through the nominal geometry
    f_known, tau_known = known_thrust(sc, truth)
    nominal_truth = simulate_truth(nominal, seed=5)
    np.testing.assert_array_equal(f_known, nominal_truth.thrust_force_body_n)
    np.testing.assert_array_equal(tau_known, nominal_truth.thrust_torque_body_nm)
    assert np.max(np.abs(f_known - truth.thrust_force_body_n)) > 1e-3
    # ... unless told the applied one (the oracle)
    oracle = _with({"thrusters": {"force_scale": {"sigma": 0.05}}}, actuator_knowledge="applied")
    t2 = simulate_truth(oracle, seed=5)
    np.testing.assert_array_equal(known_thrust(oracle, t2)[0], t2.thrust_force_body_n)
    meas = simulate_measurements(sc, truth, seed=5)
    fi = filter_inputs(sc, truth, meas, image_steps(truth, meas))
    # the interval means of the known thrust carry the commanded impulse
    assert np.sum(fi.force_body_n[:-1] * 0.01) == pytest.approx(np.sum(f_known[: len(fi.force_body_n) - 1] * 0.01), rel=1e-9)


def test_valve_delay_keeps_the_impulse_and_the_minimum_impulse_bit_drops_short_pulses():
    on = np.zeros((20, 2))
    on[2:6, 0] = 1.0   # 4 steps of 0.01 s at 0.1 N: 0.004 N s
    on[10:11, 1] = 1.0  # 1 step: 0.001 N s
    force = np.array([0.1, 0.1])
    out = thr.actuated_on(on, 0.01, force, valve_delay_s=np.array([0.0025, 0.0]),
                          min_impulse_bit_n_s=np.array([0.0, 0.0015]))
    want = np.zeros(20)
    want[2], want[3:6], want[6] = 0.75, 1.0, 0.25
    np.testing.assert_allclose(out[:, 0], want, atol=1e-12)
    np.testing.assert_array_equal(out[:, 1], 0.0)  # below the minimum impulse bit: no firing
    # a pulse delayed past the end is cut there
    end = thr.actuated_on(on[:7], 0.01, force, valve_delay_s=np.array([0.02, 0.0]))
    assert np.sum(end[:, 0]) == pytest.approx(3.0)
    assert thr.actuated_on(on, 0.01, force) is on


def test_valve_delay_reaches_mujoco_and_delays_the_spin_up():
    sc = _with({"thrusters": {"valve_delay_s": {"range": [0.049, 0.05]}}})
    truth = simulate_truth(sc, seed=2)
    nominal = simulate_truth(scenario_from_dict(_raw(), source="t.toml"), seed=2)
    np.testing.assert_allclose(np.sum(truth.thruster_on, axis=0), np.sum(nominal.thruster_on, axis=0), atol=1e-9)
    k_first = int(np.flatnonzero(np.any(nominal.thruster_on > 0, axis=1))[0])
    assert np.all(truth.thruster_on[k_first:k_first + 4] == 0)  # 40 ms < 49 ms of delay
    # before the spin-up the two truths agree; after, the delayed one lags
    assert np.max(np.abs(truth.x[:k_first, 10:13] - nominal.x[:k_first, 10:13])) < 1e-12
    k = k_first + 4
    assert nominal.x[k, 12] > truth.x[k, 12] + 1e-2


def test_filters_keep_the_nominal_mass_unless_configured():
    sc = _with({"body": {"mass_kg": {"range": [0.5, 0.6]}}})
    from relnav.filter_settings import filter_kwargs as _filter_kwargs

    assert _filter_kwargs(sc)["mass_kg"] == sc.body.mass_kg
    sc2 = _with({"body": {"mass_kg": {"range": [0.5, 0.6]}}}, mass_kg=5.0,
                inertia_kg_m2=[[0.03, 0, 0], [0, 0.03, 0], [0, 0, 0.03]])
    kw = _filter_kwargs(sc2)
    assert kw["mass_kg"] == 5.0
    np.testing.assert_array_equal(kw["inertia_kg_m2"], np.diag([0.03, 0.03, 0.03]))
    with pytest.raises(ConfigError, match="filter.inertia_kg_m2"):
        _with({}, inertia_kg_m2=[[0.03, 0, 0], [0, 0.01, 0], [0, 0, 0.01]])
    with pytest.raises(ConfigError, match="filter.actuator_knowledge"):
        _with({}, actuator_knowledge="perfect")


def test_unknown_thrust_errors_cost_the_filters_and_the_oracle_recovers_them():
    """A 10 % force error the filters do not know biases the velocity after the burn; told
    the applied thrust (the oracle), the same trial's error is back near the nominal one."""
    big = {"thrusters": {"force_scale": {"range": [0.10, 0.1001]}}}
    unknown = run_once(_with(big), seed=1)
    oracle = run_once(_with(big, actuator_knowledge="applied"), seed=1)
    sel = unknown.t_s >= 9.0
    e_unknown = np.sqrt(np.mean(unknown.errors("mekf")[sel, 3:6] ** 2))
    e_oracle = np.sqrt(np.mean(oracle.errors("mekf")[sel, 3:6] ** 2))
    assert e_unknown > 1.5 * e_oracle, (e_unknown, e_oracle)
    np.testing.assert_array_equal(unknown.truth.x, oracle.truth.x)
