"""The filter API of issue 14 on the real extension: measurement covariances in observer
axes (``attitude_cov_frame``), filters that never abort a run (``reinit``, ``lost``), and the
MEKF's first-order mean propagation (``mekf_mean_propagation``).

The observer-frame results are checked against an independent form: the same filter driven
one step at a time with a body-frame R rotated here in numpy (its own quaternion → matrix
formula) with the filter's predicted attitude."""

from __future__ import annotations

import numpy as np
import pytest

import relnav
from relnav import quat
from bus_support import SD_OBS, SPHERES, X0_TUMBLE as X0, observer_stream

P0 = np.diag([1e-4] * 3 + [1e-3] * 3 + [1e-3] * 3 + [1e-4] * 3)
def run(kind: str, t, r, q, cov, **kw) -> dict:
    return relnav.run_filter(kind, t, r, q, cov, SPHERES.mass_kg, SPHERES.inertia_kg_m2, 1e-8, 1e-10, P0, **kw)


def rotation(qv: np.ndarray) -> np.ndarray:
    """Body → observer rotation matrix of a scalar-first unit quaternion (textbook form)."""
    w, x, y, z = qv / np.linalg.norm(qv)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


def to_body(cov_o: np.ndarray, qv: np.ndarray) -> np.ndarray:
    t = np.eye(6)
    t[3:, 3:] = rotation(qv).T
    return t @ cov_o @ t.T


@pytest.mark.parametrize("kind", ["mekf", "ukf"])
def test_observer_frame_equals_rotating_r_with_the_predicted_attitude(kind):
    t, r, q, cov, _ = observer_stream(150)
    out = run(kind, t, r, q, cov, attitude_cov_frame="observer")
    cls = relnav.Mekf if kind == "mekf" else relnav.Ukf
    x0 = relnav.init_from_measurement(r[0], q[0])
    f = cls(x0, P0, SPHERES.mass_kg, SPHERES.inertia_kg_m2, 1e-8, 1e-10, t0_s=t[0])
    g = cls(x0, P0, SPHERES.mass_kg, SPHERES.inertia_kg_m2, 1e-8, 1e-10, t0_s=t[0])
    for k in range(1, len(t)):
        f.predict_to(t[k])
        f.update(r[k], q[k], to_body(cov[k], f.state[6:10]))  # R rotated here, by hand
        g.process(t[k], r[k], q[k], cov[k], attitude_cov_frame="observer")
        np.testing.assert_allclose(out["states"][k], f.state, rtol=0, atol=1e-12)
        # (the UKF's sigma points amplify the last-bit differences of the two rotations)
        np.testing.assert_allclose(out["covariances"][k], f.covariance, rtol=1e-7, atol=1e-22)
        assert np.array_equal(g.state, out["states"][k]), "the class and run_filter are one code path"
    # and the frame matters: the same R taken as body-frame gives another result
    body = run(kind, t, r, q, cov)
    assert np.abs(body["states"][-1] - out["states"][-1]).max() > 1e-6
    # the body frame is today's meaning, bit for bit
    explicit = run(kind, t, r, q, cov, attitude_cov_frame="body")
    assert np.array_equal(explicit["states"].view(np.uint64), body["states"].view(np.uint64))


def attitude_nees(out: dict, truth: np.ndarray, start: int) -> float:
    """Mean NEES of the attitude block alone, from row ``start`` (error about the estimate)."""
    s, p, tr = out["states"][start:], out["covariances"][start:], truth[start:]
    dq = quat.quat_mul(quat.quat_conj(s[:, 6:10]), tr[:, 6:10])
    e = 2 * (dq * np.sign(dq[:, :1]))[:, 1:4]
    return float(np.mean([e[k] @ np.linalg.solve(p[k][6:9, 6:9], e[k]) for k in range(len(e))]))


def test_observer_frame_makes_the_attitude_consistent_with_observer_noise():
    """Noise drawn in observer axes, precise about the line of sight: described in observer
    axes the filter's attitude NEES is near its 3 dof (10 seeds; this noise-free tumble gives
    ~2.6 with body-frame noise and a body-frame R too); the same numbers taken as body-frame
    put the precise axis where it is not and the NEES is many times larger."""
    good, wrong = [], []
    for seed in range(10):
        t, r, q, cov, truth = observer_stream(1500, seed=seed)
        good.append(attitude_nees(run("mekf", t, r, q, cov, attitude_cov_frame="observer"), truth, 500))
        wrong.append(attitude_nees(run("mekf", t, r, q, cov, attitude_cov_frame="body"), truth, 500))
    assert 1.5 < np.mean(good) < 4.5, f"attitude NEES {np.mean(good):.2f} with the right frame"
    assert np.mean(wrong) > 4 * np.mean(good), f"attitude NEES {np.mean(wrong):.2f} with the wrong frame"


@pytest.mark.parametrize("kind", ["mekf", "ukf"])
def test_a_failed_step_loses_the_filter_and_the_next_row_restarts_it(kind):
    t, r, q, cov, truth = observer_stream(400, degenerate=range(200, 220))
    # the bare class raises on the first failure
    cls = relnav.Mekf if kind == "mekf" else relnav.Ukf
    f = cls(relnav.init_from_measurement(r[0], q[0]), P0, SPHERES.mass_kg, SPHERES.inertia_kg_m2, 1e-8, 1e-10, t0_s=t[0])
    with pytest.raises(ValueError, match="not positive definite"):
        for k in range(1, len(t)):
            f.process(t[k], r[k], q[k], cov[k], attitude_cov_frame="observer")
    w0 = np.array([0.1, -0.02, 0.0])
    out = run(kind, t, r, q, cov, attitude_cov_frame="observer", omega0_b_rad_s=w0)
    lost, reinit = np.flatnonzero(out["lost"]), np.flatnonzero(out["reinit"])
    assert out["reinit_count"] == len(reinit) >= 1, out["reinit_count"]
    assert np.array_equal(reinit, lost + 1), "every lost row is restarted at the next measurement"
    assert all(200 <= k < 220 for k in lost), f"lost at {lost}: only the degenerate rows can break the filter"
    assert np.isnan(out["states"][lost]).all() and np.isnan(out["covariances"][lost]).all()
    assert not out["updated"][lost].any() and not out["updated"][reinit].any() and np.isnan(out["nis"][reinit]).all()
    ok = ~out["lost"]
    assert np.isfinite(out["states"][ok]).all()
    for k in reinit:  # exactly a first start there: measured pose, v = 0, the configured rate, P0
        fresh = run(kind, t[k:], r[k:], q[k:], cov[k:], attitude_cov_frame="observer", omega0_b_rad_s=w0)
        assert np.array_equal(out["states"][k].view(np.uint64), fresh["states"][0].view(np.uint64))
        np.testing.assert_allclose(out["states"][k], relnav.init_from_measurement(r[k], q[k], w0), rtol=0, atol=1e-15)
        np.testing.assert_array_equal(out["covariances"][k], P0)
    err = np.linalg.norm(out["states"][-50:, 0:3] - truth[-50:, 0:3], axis=1)
    assert err.max() < 1e-3, f"back on the truth after the restarts: {err.max():.2e} m"


def test_missed_frames_of_a_lost_filter_have_no_estimate():
    t, r, q, cov, _ = observer_stream(400, degenerate=range(200, 220))
    base = run("ukf", t, r, q, cov, attitude_cov_frame="observer")
    k = int(np.flatnonzero(base["lost"])[0])
    valid = np.ones(len(t), dtype=bool)
    valid[k + 1 : k + 4] = False  # the frames after the failure are missed
    out = run("ukf", t, r, q, cov, attitude_cov_frame="observer", valid=valid)
    assert out["lost"][k : k + 4].all() and np.isnan(out["states"][k : k + 4]).all()
    assert out["reinit"][k + 4] and not out["lost"][k + 4]


def test_bad_input_still_raises_and_names_the_row():
    t, r, q, cov, _ = observer_stream(50)
    bad = cov.copy()
    bad[20, 2, 2] = -1.0
    with pytest.raises(ValueError, match=r"row 20 .*measurement covariance R"):
        run("mekf", t, r, q, bad)
    with pytest.raises(ValueError, match="attitude_cov_frame"):
        run("mekf", t, r, q, cov, attitude_cov_frame="camera")
    with pytest.raises(ValueError, match="mekf_mean_propagation"):
        run("mekf", t, r, q, cov, mekf_mean_propagation="euler")


def test_first_order_mean_propagation_is_the_mekfs_alone():
    t, r, q, cov, truth = observer_stream(300)
    rk4 = run("mekf", t, r, q, cov, attitude_cov_frame="observer")
    fo = run("mekf", t, r, q, cov, attitude_cov_frame="observer", mekf_mean_propagation="first_order")
    assert np.abs(fo["states"] - rk4["states"]).max() > 1e-9, "first order changes the MEKF"
    err = np.linalg.norm(fo["states"][-50:, 0:3] - truth[-50:, 0:3], axis=1)
    assert err.max() < 1e-3, "and it still tracks"
    u_rk4 = run("ukf", t, r, q, cov, attitude_cov_frame="observer")
    u_fo = run("ukf", t, r, q, cov, attitude_cov_frame="observer", mekf_mean_propagation="first_order")
    assert np.array_equal(u_rk4["states"].view(np.uint64), u_fo["states"].view(np.uint64)), "the UKF ignores it"
    # the classes take it too, and a bare prediction shows the first-order mean
    a = relnav.Mekf(X0, P0, SPHERES.mass_kg, SPHERES.inertia_kg_m2, 1e-8, 1e-10)
    b = relnav.Mekf(X0, P0, SPHERES.mass_kg, SPHERES.inertia_kg_m2, 1e-8, 1e-10, mekf_mean_propagation="first_order")
    a.predict(1.0)
    b.predict(1.0)
    ref = relnav.propagate(X0, 0.001, 1000, SPHERES.mass_kg, SPHERES.inertia_kg_m2)[-1]
    assert np.abs(a.state - ref).max() < 1e-12 < np.abs(b.state - ref).max()


def test_pcrb_rotates_an_observer_frame_r_with_the_true_attitude():
    t, r, q, cov, truth = observer_stream(200)
    x = np.vstack([X0, truth])[:200]
    valid = np.ones(200, dtype=bool)
    f_psd, t_psd = np.eye(3) * 1e-8, np.eye(3) * 1e-10
    args = (x, 0.01, SPHERES.mass_kg, SPHERES.inertia_kg_m2, f_psd, t_psd, P0)
    obs = relnav._relnav.pcrb_information(*args, cov[:200], valid, attitude_cov_frame="observer")
    body_cov = np.array([to_body(c, xk[6:10]) for c, xk in zip(cov[:200], x)])
    hand = relnav._relnav.pcrb_information(*args, body_cov, valid)
    np.testing.assert_allclose(obs[1:], hand[1:], rtol=1e-7)
    plain = relnav._relnav.pcrb_information(*args, cov[:200], valid)
    assert np.abs(plain[-1] - obs[-1]).max() > 1e-3 * np.abs(obs[-1]).max(), "the frame matters"
