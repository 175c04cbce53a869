"""The filters through the Python bindings: API, bad input, the batch call, the chi-square
quantile against scipy, convergence on the paper's scenario, tracking a thrusting MuJoCo
truth. The Monte Carlo consistency test is in ``test_filters_mc.py``, the ``[filter]``
configuration in ``test_filters_config.py``.

Truth here is either MuJoCo (``relnav.simulate_truth``) with the camera's ``white`` model, or
the core propagator with seeded white process noise and seeded Gaussian pose noise composed as
``q_meas = q_true ⊗ exp(n)`` (``make_run``), whichever the test needs.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

import relnav
from conftest import SPHERES
from relnav.quat import quat_from_rotvec, quat_mul

# The [disturbance] and [camera] white defaults.
FORCE_PSD = 1e-8
TORQUE_PSD = 1e-10
SIGMA_R = 0.002
SIGMA_TH = 0.02
DT = 0.01
PAPER_X0 = np.array([1.0, 0, 0, -0.1, 0, 0, 0, 0, 0, 1.0, 0.1, -0.02, -0.0001])
MASS, INERTIA = SPHERES.mass_kg, SPHERES.inertia_kg_m2
R_WHITE = np.diag([SIGMA_R**2] * 3 + [SIGMA_TH**2] * 3)
P0 = np.diag([0.01**2] * 3 + [0.2**2] * 3 + [0.05**2] * 3 + [0.3**2] * 3)


def make_run(seed: int, steps: int = 2000, x0: np.ndarray = PAPER_X0, force_body=None, torque_body=None):
    """Truth (steps+1, 13) from relnav.propagate with white force (observer axes) and torque
    (body axes) noise of the default PSDs, and white pose measurements at every step."""
    rng = np.random.default_rng(seed)
    f_obs = rng.normal(0.0, np.sqrt(FORCE_PSD / DT), (steps, 3))
    tau = rng.normal(0.0, np.sqrt(TORQUE_PSD / DT), (steps, 3))
    if torque_body is not None:
        tau = tau + torque_body
    truth = relnav.propagate(x0, DT, steps, MASS, INERTIA, force_body_n=force_body, torque_body_nm=tau, force_obs_n=f_obs)
    t = np.arange(steps + 1) * DT
    r = truth[:, :3] + rng.normal(0.0, SIGMA_R, (steps + 1, 3))
    q = quat_mul(truth[:, 6:10], quat_from_rotvec(rng.normal(0.0, SIGMA_TH, (steps + 1, 3))))
    q *= np.where(rng.random(steps + 1) < 0.5, -1.0, 1.0)[:, None]  # either sign: the filters must not care
    return t, truth, r, q


def run(kind: str, t, r, q, **kw):
    return relnav.run_filter(kind, t, r, q, R_WHITE, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, P0, **kw)


# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("dof", [1, 2, 3, 6, 12, 600, 1200])
@pytest.mark.parametrize("p", [0.001, 0.025, 0.5, 0.95, 0.975, 0.99, 0.999])
def test_val_chi2_quantile_matches_scipy(p: float, dof: int) -> None:
    got = relnav.chi2_quantile(p, dof)
    want = chi2.ppf(p, dof)
    assert abs(got - want) <= 1e-10 * want, f"chi2_quantile({p}, {dof}) = {got!r}, scipy {want!r}"


def test_init_from_measurement() -> None:
    q = quat_from_rotvec(np.array([0.1, -0.2, 0.3]))
    x = relnav.init_from_measurement(np.array([1.0, 2.0, 3.0]), q)
    np.testing.assert_array_equal(x[:3], [1, 2, 3])
    np.testing.assert_array_equal(x[3:6], 0.0)
    np.testing.assert_allclose(x[6:10], q, atol=1e-15)
    np.testing.assert_array_equal(x[10:], 0.0)
    x = relnav.init_from_measurement(np.zeros(3), q, omega_b_rad_s=np.array([0.1, 0, 0]))
    assert x[10] == 0.1
    with pytest.raises(ValueError, match="unit norm"):
        relnav.init_from_measurement(np.zeros(3), 2 * q)


@pytest.mark.parametrize("kind", ["mekf", "ukf"])
def test_paper_scenario_white_mujoco_converges(kind: str) -> None:
    """MuJoCo truth of the paper's scenario, the camera's white model with 5 % dropouts, the
    filter started from the first measurement: after 5 s the position and attitude errors
    are well below the measurement noise, v and omega small, and the errors inside ±3σ."""
    sc = relnav.load_scenario("configs/spin_x.toml", {"camera.model": "white", "camera.type1_rate": 0.0, "camera.type2_rate": 0.05})
    truth = relnav.simulate_truth(sc, seed=3)
    ms = relnav.simulate_measurements(sc, truth, seed=3)
    f_psd, t_psd = sc.filter.psds(sc.disturbance)
    out = relnav.run_filter(kind, ms.t_s, ms.r_m, ms.q, ms.cov, sc.body.mass_kg, sc.body.inertia_kg_m2, f_psd, t_psd,
                            sc.filter.p0(), valid=ms.valid)
    x = truth.x[np.searchsorted(truth.t, ms.t_s)]
    e = out["states"] - x
    after = ms.t_s >= 5.0
    rms = lambda a: float(np.sqrt(np.mean(np.sum(a[after] ** 2, axis=1))))  # noqa: E731
    sig = np.sqrt(np.diagonal(out["covariances"], axis1=1, axis2=2))
    # r, theta: half the 3-axis measurement noise; v, omega: not measured, bounds well below P0's
    assert rms(e[:, 0:3]) < 0.5 * np.sqrt(3) * sc.camera.white_sigma_position_m, f"{kind}: RMS r error {rms(e[:, 0:3]):.2e} m"
    assert rms(e[:, 3:6]) < 2e-3, f"{kind}: RMS v error {rms(e[:, 3:6]):.2e} m/s"
    assert rms(e[:, 10:13]) < 0.02, f"{kind}: RMS omega error {rms(e[:, 10:13]):.2e} rad/s"
    dth = 2 * quat_mul(out["states"][:, 6:10] * [1, -1, -1, -1], x[:, 6:10])
    dth = dth[:, 1:] * np.sign(dth[:, :1])
    assert rms(dth) < 0.5 * np.sqrt(3) * sc.camera.white_sigma_attitude_rad, f"{kind}: RMS attitude error {rms(dth):.2e} rad"
    err = np.concatenate([e[:, 0:6], dth, e[:, 10:13]], axis=1)
    inside = np.mean(np.abs(err[after]) < 3 * sig[after])
    assert inside > 0.98, f"{kind}: fraction of errors inside ±3σ should be ~0.997, got {inside:.4f}"
    assert not out["updated"][0] and out["updated"][1:].sum() == ms.valid[1:].sum()


def test_paper_scenario_mekf_and_ukf_agree() -> None:
    """On the same data the filters differ by far less than they know the state: over a
    10 ms step the dynamics are nearly linear at the filters' σ, so linearisation and the
    unscented transform agree to terms of order σ² × curvature. Tolerance: 5 % of σ after
    3 s (the Rust test `mekf_and_ukf_agree_on_paper_scenario` checks the same with its own
    truth)."""
    t, truth, r, q = make_run(7)
    a, b = run("mekf", t, r, q), run("ukf", t, r, q)
    sd = np.sqrt(np.diagonal(a["covariances"], axis1=1, axis2=2))
    d = a["states"] - b["states"]
    d = np.concatenate([d[:, 0:6], 2 * d[:, 7:10] * np.sign(a["states"][:, 6:7]), d[:, 10:13]], axis=1)
    worst = float(np.max(np.abs(d[300:]) / sd[300:]))
    assert worst < 0.05, f"MEKF vs UKF: worst difference {worst:.3e} σ"
    ratio = np.diagonal(a["covariances"], axis1=1, axis2=2) / np.diagonal(b["covariances"], axis1=1, axis2=2)
    assert np.max(np.abs(ratio[300:] - 1)) < 0.02, f"variances differ by {np.max(np.abs(ratio[300:] - 1)):.3e}"


@pytest.mark.parametrize("kind", ["mekf", "ukf"])
def test_run_filter_is_the_class_driver_bit_for_bit(kind: str) -> None:
    """run_filter, the Mekf/Ukf classes and (through relnav-core) the estimator all call
    Filter::process: irregular intervals, a 0.5 s gap, missed frames, thrust and gating give
    the same bits either way."""
    rng = np.random.default_rng(5)
    n = 300
    t = np.cumsum(rng.uniform(0.004, 0.03, n))
    t[150:] += 0.5
    steps = int(np.ceil(t[-1] / DT)) + 1
    tt, truth, _, _ = make_run(5, steps=steps)
    xt = np.array([np.interp(t, tt, truth[:, i]) for i in range(13)]).T
    xt[:, 6:10] /= np.linalg.norm(xt[:, 6:10], axis=1, keepdims=True)
    r = xt[:, :3] + rng.normal(0, SIGMA_R, (n, 3))
    q = quat_mul(xt[:, 6:10], quat_from_rotvec(rng.normal(0, SIGMA_TH, (n, 3))))
    valid = rng.random(n) > 0.1
    valid[0] = True
    fb = rng.normal(0, 0.05, (n, 3))
    tb = rng.normal(0, 0.002, (n, 3))
    out = relnav.run_filter(kind, t, r, q, R_WHITE, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, P0, force_body_n=fb, torque_body_nm=tb,
                            valid=valid, gate_probability=0.999)
    cls = relnav.Mekf if kind == "mekf" else relnav.Ukf
    f = cls(relnav.init_from_measurement(r[0], q[0]), P0, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, gate_probability=0.999, t0_s=t[0])
    assert f.kind == kind and f.time_s == t[0]
    np.testing.assert_array_equal(out["states"][0], f.state)
    for k in range(1, n):
        if not valid[k]:
            assert not out["updated"][k] and np.isnan(out["nis"][k])
            continue
        nis, acc = f.process(t[k], r[k], q[k], R_WHITE, fb[k], tb[k])
        assert f.time_s == t[k]
        assert nis == out["nis"][k] and acc == out["accepted"][k], f"row {k}"
        np.testing.assert_array_equal(out["states"][k], f.state, err_msg=f"row {k}")
        np.testing.assert_array_equal(out["covariances"][k], f.covariance, err_msg=f"row {k}")
    # a missed row reports the prediction to its time, without changing the filter
    k = int(np.flatnonzero(~valid)[-1])
    g = cls(relnav.init_from_measurement(r[0], q[0]), P0, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, gate_probability=0.999, t0_s=t[0])
    for j in range(1, k):
        if valid[j]:
            g.process(t[j], r[j], q[j], R_WHITE, fb[j], tb[j])
    g.predict_to(t[k], fb[k], tb[k])
    np.testing.assert_array_equal(out["states"][k], g.state)


def test_predict_and_update_methods() -> None:
    """predict(dt) substeps at max_dt_s; update works at the current time; NEES of the truth."""
    t, truth, r, q = make_run(2, steps=10)
    f = relnav.Ukf(truth[0], P0, MASS, INERTIA, FORCE_PSD, np.eye(3) * TORQUE_PSD, max_dt_s=0.004)
    assert f.predict(0.01) == 3, "0.01 s in substeps of at most 0.004 s"
    assert f.time_s == pytest.approx(0.01, abs=1e-17)
    nis, accepted = f.update(r[1], q[1], R_WHITE)
    assert accepted and 0 < nis < 50
    assert f.state.shape == (13,) and f.covariance.shape == (12, 12)
    np.testing.assert_array_equal(f.covariance, f.covariance.T)
    assert np.all(np.linalg.eigvalsh(f.covariance) > 0)
    assert f.nees(truth[1]) > 0
    p = relnav.nees(f.state[None], f.covariance[None], truth[1][None])
    assert p[0] == f.nees(truth[1])


def test_thrust_inputs_track_a_thrusting_mujoco_truth() -> None:
    """MuJoCo truth of configs/thruster_manoeuvre.toml (spin-up, a kick, a burn) with white
    measurements and 5 % missed frames. Given the thruster inputs (the per-image interval
    means, so missed frames keep every pulse) both filters stay consistent (mean NEES near
    12); without them they lag the manoeuvres by orders of magnitude more."""
    sc = relnav.load_scenario("configs/thruster_manoeuvre.toml", {"camera.model": "white", "camera.type1_rate": 0.0, "camera.type2_rate": 0.05})
    truth = relnav.simulate_truth(sc, seed=1)
    ms = relnav.simulate_measurements(sc, truth, seed=1)
    assert np.any(truth.thrust_force_body_n != 0) and np.any(truth.thrust_torque_body_nm != 0)
    f_psd, t_psd = sc.filter.psds(sc.disturbance)
    fb = relnav.interval_inputs(truth.t, truth.thrust_force_body_n, ms.t_s, ms.valid)
    tb = relnav.interval_inputs(truth.t, truth.thrust_torque_body_nm, ms.t_s, ms.valid)
    x = truth.x[np.searchsorted(truth.t, ms.t_s)]
    after = ms.t_s >= 1.0
    for kind in ("mekf", "ukf"):
        args = (kind, ms.t_s, ms.r_m, ms.q, ms.cov, sc.body.mass_kg, sc.body.inertia_kg_m2, f_psd, t_psd, sc.filter.p0())
        with_u = relnav.run_filter(*args, valid=ms.valid, force_body_n=fb, torque_body_nm=tb)
        without = relnav.run_filter(*args, valid=ms.valid)
        nees = relnav.nees(with_u["states"], with_u["covariances"], x)[after]
        # one run, errors correlated over ~1 s: a wide but failing-able band around 12
        assert 8.0 < nees.mean() < 16.0, f"{kind}: mean NEES with inputs {nees.mean():.2f}, expected ~12"
        rms = lambda o, sl: float(np.sqrt(np.mean(np.sum((o["states"] - x)[after][:, sl] ** 2, axis=1))))  # noqa: E731
        for name, sl, factor in (("r", slice(0, 3), 20.0), ("v", slice(3, 6), 20.0), ("omega", slice(10, 13), 10.0)):
            a, b = rms(with_u, sl), rms(without, sl)
            assert b > factor * a, f"{kind}: RMS {name} error {a:.2e} with inputs vs {b:.2e} without (expected > {factor}x)"


def test_gating_in_run_filter_reports_rejections() -> None:
    """Injected 10σ outliers are rejected and reported, good rows mostly accepted."""
    t, truth, r, q = make_run(9)
    bad = np.zeros(len(t), bool)
    bad[300::50] = True
    r = r.copy()
    r[bad] = truth[bad, :3] + 10 * SIGMA_R * np.sqrt(3) * np.array([1.0, 0, 0])
    out = run("mekf", t, r, q, gate_probability=0.99)
    assert not np.any(out["accepted"][bad]), "every 10σ outlier must be gated out"
    good = ~bad
    good[:300] = False
    rejected = 1 - out["accepted"][good].mean()
    n = good.sum()
    assert abs(rejected - 0.01) < 4 * np.sqrt(0.01 * 0.99 / n), f"good rows rejected at {rejected:.4f}, expected 0.01"
    assert np.all(out["nis"][bad] > relnav.chi2_quantile(0.99, 6))
    ungated = run("mekf", t, r, q)
    assert ungated["accepted"][1:].all(), "gating is off by default"


# --- bad arguments ---------------------------------------------------------------------


def test_bad_arguments_raise_value_error() -> None:
    t, truth, r, q = make_run(1, steps=20)
    x0 = truth[0]
    with pytest.raises(ValueError, match="unknown filter kind"):
        run("ekf", t, r, q)
    with pytest.raises(ValueError, match=r"r_m must have shape \(21, 3\)"):
        run("mekf", t, r[:-1], q)
    with pytest.raises(ValueError, match=r"R must have shape"):
        relnav.run_filter("ukf", t, r, q, np.eye(5), MASS, INERTIA, FORCE_PSD, TORQUE_PSD, P0)
    with pytest.raises(ValueError, match="P0 is not positive definite"):
        relnav.run_filter("ukf", t, r, q, R_WHITE, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, -P0)
    with pytest.raises(ValueError, match="gate_probability"):
        run("mekf", t, r, q, gate_probability=1.5)
    with pytest.raises(ValueError, match="force_psd_n2_s"):
        relnav.run_filter("mekf", t, r, q, R_WHITE, MASS, INERTIA, -1.0, TORQUE_PSD, P0)
    with pytest.raises(ValueError, match="mass_kg"):
        relnav.run_filter("mekf", t, r, q, R_WHITE, -1.0, INERTIA, FORCE_PSD, TORQUE_PSD, P0)
    bad_r = r.copy()
    bad_r[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"row 7 .*measurement r_m\[1\] must be finite"):
        run("mekf", t, bad_r, q)
    valid = np.ones(len(t), bool)
    valid[7] = False
    out = run("mekf", t, bad_r, q, valid=valid)  # a missed row may hold anything
    assert np.all(np.isfinite(out["states"]))
    valid[0] = False
    with pytest.raises(ValueError, match=r"valid\[0\] is False"):
        run("mekf", t, r, q, valid=valid)
    back = t.copy()
    back[10] = back[8]
    with pytest.raises(ValueError, match="row 10 .*time went backwards"):
        run("ukf", back, r, q)
    with pytest.raises(ValueError, match="unit norm"):
        run("ukf", t, r, q * 1.5)
    f = relnav.Mekf(x0, P0, MASS, INERTIA, FORCE_PSD, TORQUE_PSD)
    with pytest.raises(ValueError, match=r"x0 must have shape \(13,\)"):
        relnav.Mekf(x0[:12], P0, MASS, INERTIA, FORCE_PSD, TORQUE_PSD)
    with pytest.raises(ValueError, match=r"P0 must have shape \(12, 12\)"):
        relnav.Mekf(x0, P0[:6, :6], MASS, INERTIA, FORCE_PSD, TORQUE_PSD)
    with pytest.raises(ValueError, match="torque_psd_n2m2_s must be a number"):
        relnav.Mekf(x0, P0, MASS, INERTIA, FORCE_PSD, "big")
    with pytest.raises(ValueError, match=r"got shape \(2,\)"):
        relnav.Mekf(x0, P0, MASS, INERTIA, FORCE_PSD, np.ones(2))
    with pytest.raises(ValueError, match="time step must be positive"):
        f.predict(0.0)
    with pytest.raises(ValueError, match="time went backwards"):
        f.predict_to(-1.0)
    state, cov = f.state, f.covariance
    with pytest.raises(ValueError, match="measurement covariance R is not positive definite"):
        f.update(r[0], q[0], -R_WHITE)
    with pytest.raises(ValueError, match=r"R must have shape \(6, 6\)"):
        f.update(r[0], q[0], R_WHITE[:3, :3])
    with pytest.raises(ValueError, match="force_body_n must have shape"):
        f.predict(0.01, force_body_n=np.ones(2))
    np.testing.assert_array_equal(f.state, state)
    np.testing.assert_array_equal(f.covariance, cov)
    with pytest.raises(ValueError, match="chi2_quantile needs"):
        relnav.chi2_quantile(1.0, 6)
    with pytest.raises(ValueError, match=r"covariances must have shape \(2, 12, 12\), got \(3, 12, 12\)"):
        relnav.nees(truth[:2], np.stack([P0] * 3), truth[:2])
    with pytest.raises(ValueError, match="time stamp must be finite"):
        relnav.interval_inputs(t, np.zeros((20, 3)), np.array([np.nan]))
