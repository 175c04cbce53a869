"""Late and reordered images (camera.latency_s, camera.latency_jitter_s): with 0-50 ms of
delivery jitter at 100 Hz (images overtaking up to five others), the filters' estimates at
each image time equal those of processing in image-time order, bit for bit, for the MEKF,
the UKF and the robust MEKF; an image older than the history is refused with its reason."""

from __future__ import annotations

import numpy as np
import pytest

import logsim_support as ls


def _scenario(**camera: object):
    from relnav.scenario import scenario_from_dict

    return scenario_from_dict({"camera": {"model": "white", "latency_s": 0.02} | camera,
                               "body": {"mass_kg": ls.MASS_KG, "inertia_kg_m2": ls.INERTIA_KG_M2.tolist()}},
                              source="<test>")


def _measurements(sc, seconds: float = 4.0, seed: int = 0):
    from types import SimpleNamespace

    from relnav.camera import simulate_measurements

    t = np.arange(int(round(seconds / 0.01)) + 1) * 0.01
    m = ls.integrate(t, ls.tumbling_x0())
    return simulate_measurements(sc, SimpleNamespace(t=t, x=m.x), seed=seed)


def _kwargs(sc):
    from relnav.filter_settings import filter_kwargs

    kw = filter_kwargs(sc)
    kw["omega0_b_rad_s"] = sc.filter.init_omega_b_rad_s
    return kw


def test_the_camera_delivers_late_and_out_of_order():
    sc = _scenario(latency_jitter_s=0.05)
    meas = _measurements(sc)
    delay = meas.t_pub_s - meas.t_s
    assert np.all(delay >= 0.02) and np.all(delay < 0.07) and delay.std() > 0.01
    assert np.any(np.diff(meas.t_pub_s) < 0), "some images overtake others"
    plain = _measurements(_scenario(latency_jitter_s=0.0))
    np.testing.assert_array_equal(plain.r_m, meas.r_m)  # the jitter has its own random stream
    np.testing.assert_array_equal(plain.t_pub_s, meas.t_s + 0.02)


@pytest.mark.parametrize("kind", ["mekf", "ukf", "rmekf"])
@pytest.mark.parametrize("jitter_s", [0.0, 0.01, 0.05])
def test_late_images_give_the_in_order_estimates_bit_for_bit(kind: str, jitter_s: float):
    from relnav import _relnav
    from relnav.latency import run_late

    sc = _scenario(latency_jitter_s=jitter_s)
    meas = _measurements(sc, seed=3)
    kw = _kwargs(sc)
    v = meas.valid
    cov = np.where(v[:, None, None], meas.cov, np.eye(6))
    rows = np.flatnonzero(v)
    ref = _relnav.run_filter(kind, meas.t_s[rows], meas.r_m[rows], meas.q[rows], cov[rows], **kw)
    late = run_late(kind, meas.t_s, meas.r_m, meas.q, cov, meas.t_pub_s, v, history_len=16, **kw)
    if jitter_s > 0.01:
        assert late["refiltered"].max() >= 3, "images were reordered"
    assert not late["refused"].any()
    np.testing.assert_array_equal(late["states"][rows], ref["states"])
    np.testing.assert_array_equal(late["covariances"][rows], ref["covariances"])
    np.testing.assert_array_equal(late["nis"][rows], ref["nis"])
    # what is published on each delivery: the estimate at the newest image time so far,
    # which is the in-order one whenever every earlier image has arrived
    arrived = late["arrival_rows"]
    np.testing.assert_array_equal(late["current_t_s"], np.maximum.accumulate(meas.t_s[arrived]))
    pos = np.searchsorted(rows, arrived)  # index among the valid rows
    complete = np.maximum.accumulate(pos) == np.arange(len(pos))  # rows 0..newest all in
    assert complete.sum() > len(pos) // 4
    newest = np.maximum.accumulate(pos)[complete]
    np.testing.assert_array_equal(late["current_states"][complete], ref["states"][newest])


def test_an_image_older_than_the_history_is_refused_with_its_reason():
    from relnav.latency import run_late

    sc = _scenario()
    meas = _measurements(sc, 1.0)
    v = meas.valid
    cov = np.where(v[:, None, None], meas.cov, np.eye(6))
    t_pub = meas.t_s.copy()
    t_pub[20] = meas.t_s[60]  # image 20 delivered 0.4 s late, after 40 newer ones
    late = run_late("mekf", meas.t_s, meas.r_m, meas.q, cov, t_pub, v, history_len=16, **_kwargs(sc))
    assert late["refused"][20] and late["refused"].sum() == 1
    (row, why), = late["refusals"]
    assert row == 20 and "older than the late-measurement history" in why and "16 entries" in why
    assert np.all(np.isnan(late["states"][20]))
    ok = run_late("mekf", meas.t_s, meas.r_m, meas.q, cov, t_pub, v, history_len=64, **_kwargs(sc))
    assert not ok["refused"].any()
    with pytest.raises(ValueError, match="history length must be at least 1"):
        run_late("mekf", meas.t_s, meas.r_m, meas.q, cov, t_pub, v, history_len=0, **_kwargs(sc))
