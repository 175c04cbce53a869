"""The camera's observer-frame covariance through the filters, against an independent
form: the filter classes stepped from Python, each R rotated into body axes with the
filter's own predicted attitude in numpy before a body-frame update."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav import _relnav
from relnav.quat import rotation_matrix
from relnav.filter_settings import filter_kwargs
from relnav.runs import filter_inputs, image_steps, run_once

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


@pytest.mark.parametrize("kind", ["mekf", "ukf"])
def test_run_filter_observer_frame_equals_rotation_by_the_prediction(kind):
    sc = relnav.load_scenario(CONFIGS / "spin_x.toml", {"scenario.duration_s": 2.0, "camera.type2_rate": 0.0})
    truth = relnav.simulate_truth(sc, seed=3)
    meas = relnav.simulate_measurements(sc, truth, seed=3)
    assert meas.cov_frame == "observer"
    fi = filter_inputs(sc, truth, meas, image_steps(truth, meas))
    kw = filter_kwargs(sc)
    assert kw["attitude_cov_frame"] == "observer"
    out = _relnav.run_filter(kind, fi.t_s, fi.r_m, fi.q, fi.cov, **kw)
    cls = _relnav.Mekf if kind == "mekf" else _relnav.Ukf
    f = cls(_relnav.init_from_measurement(fi.r_m[0], fi.q[0]), kw["P0"], kw["mass_kg"], kw["inertia_kg_m2"],
            kw["force_psd_n2_s"], kw["torque_psd_n2m2_s"], t0_s=float(fi.t_s[0]))
    for k in range(1, len(fi.t_s)):
        f.predict_to(float(fi.t_s[k]))
        rot = np.eye(6)
        rot[3:, 3:] = rotation_matrix(f.state[6:10][None])[0].T  # dtheta_b = R_pred^T dtheta_o
        r_body = rot @ fi.cov[k] @ rot.T
        f.update(fi.r_m[k], fi.q[k], 0.5 * (r_body + r_body.T))
        np.testing.assert_allclose(out["states"][k], f.state, rtol=0, atol=1e-12)
        np.testing.assert_allclose(out["covariances"][k], f.covariance, rtol=1e-9, atol=1e-18)


def test_observer_and_measured_body_runs_differ_and_both_complete():
    """The artefact is still selectable, and it is a different filter input."""
    a = run_once(relnav.load_scenario(CONFIGS / "spin_x.toml", {"scenario.duration_s": 2.0}), seed=1)
    b = run_once(relnav.load_scenario(CONFIGS / "spin_x.toml", {"scenario.duration_s": 2.0,
                                                                 "camera.covariance_frame": "measured_body"}), seed=1)
    assert a.meas.cov_frame == "observer" and b.meas.cov_frame == "body"
    np.testing.assert_array_equal(a.meas.q, b.meas.q)  # the same draws
    ea, eb = a.tracks["mekf"].states, b.tracks["mekf"].states
    assert np.all(np.isfinite(ea[1:])) and np.all(np.isfinite(eb[1:]))
    assert np.max(np.abs(ea[1:] - eb[1:])) > 1e-6


@pytest.mark.slow
def test_bus_run_equals_in_process_with_the_observer_frame_and_first_order(tmp_path):
    """runs.run_once through the real estimator process on loopback gives the in-process
    estimates bit for bit at every measurement, with the camera's observer-frame R and the
    first-order MEKF mean (both passed on the bus by runs.run_filters_bus)."""
    from bus_support import connected_bus, running_estimator

    sc = relnav.load_scenario(CONFIGS / "spin_x.toml", {"scenario.duration_s": 2.0,
                                                         "filter.mekf_mean_propagation": "first_order"})
    ref = run_once(sc, seed=5)
    with running_estimator(tmp_path) as (_, ep), connected_bus(ep) as b:
        via_bus = run_once(sc, seed=5, bus=b)
    rows = ref.meas_step[ref.meas.valid]
    for kind in ("mekf", "ukf"):
        np.testing.assert_array_equal(via_bus.tracks[kind].states[rows], ref.tracks[kind].states[rows])
        np.testing.assert_array_equal(via_bus.tracks[kind].covariances[rows], ref.tracks[kind].covariances[rows])
