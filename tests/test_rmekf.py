"""The robust MEKF (``"rmekf"``, issue 19) through the bindings: one update against a dense
numpy form of the variational-Bayes Student-t update, the class against ``run_filter`` bit
for bit, its settings validated, ν → ∞ as the MEKF, outliers down-weighted, and the filter
on Student-t noise against the MEKF (a small paired check; the campaigns are in
docs/results/issue19)."""

from __future__ import annotations

import numpy as np
import pytest

import relnav
from relnav.quat import quat_conj, quat_from_rotvec, quat_mul
from test_filters import DT, FORCE_PSD, INERTIA, MASS, P0, PAPER_X0, R_WHITE, SIGMA_R, SIGMA_TH, TORQUE_PSD, make_run, run

POSE = [0, 1, 2, 6, 7, 8]


def grp(dq: np.ndarray) -> np.ndarray:
    """GRP (a = 1, f = 4) of a unit quaternion on the q_w >= 0 side: 4 q_v / (1 + q_w)."""
    dq = dq if dq[0] >= 0 else -dq
    return 4.0 * dq[1:] / (1.0 + dq[0])


def quat_from_grp(g: np.ndarray) -> np.ndarray:
    n2 = g @ g
    w = (16.0 - n2) / (16.0 + n2)
    return np.concatenate([[w], g * (1.0 + w) / 4.0])


def dense_vb_update(x: np.ndarray, p: np.ndarray, r_m, q, R, dof: float, iterations: int, tol: float, r_is_cov: bool):
    """The VB Student-t update written the textbook way in 12 dimensions: H formed, S, K and
    P+ by numpy inverses, beta = e' Sigma^-1 e + tr(Sigma^-1 H P+ H'), the Joseph form at
    the posterior-mean noise, then the reset."""
    h = np.zeros((6, 12))
    h[np.arange(6), POSE] = 1.0
    qe = x[6:10]
    q = q if q @ qe >= 0 else -q
    nu = np.concatenate([r_m - x[:3], grp(quat_mul(quat_conj(qe), q))])
    sigma = R * (dof - 2.0) / dof if r_is_cov else R
    si = np.linalg.inv(sigma)
    w = 1.0
    for _ in range(iterations):
        s = h @ p @ h.T + sigma / w
        k = p @ h.T @ np.linalg.inv(s)
        post = (np.eye(12) - k @ h) @ p
        e = nu - h @ (k @ nu)
        w_new = (dof + 6.0) / (dof + e @ si @ e + np.trace(si @ h @ post @ h.T))
        done = abs(w_new - w) <= tol * w_new
        w = w_new
        if done:
            break
    r_eff = sigma / w
    s = h @ p @ h.T + r_eff
    k = p @ h.T @ np.linalg.inv(s)
    a = np.eye(12) - k @ h
    # the covariance: the Joseph form at the posterior-mean noise E[Sigma/lambda] = r_eff (nu+6)/(nu+4)
    p_new = a @ p @ a.T + k @ (r_eff * (dof + 6.0) / (dof + 4.0)) @ k.T
    dx = k @ nu
    qn = quat_mul(qe, quat_from_grp(dx[6:9]))
    x_new = np.concatenate([x[:3] + dx[:3], x[3:6] + dx[3:6], qn / np.linalg.norm(qn), x[10:13] + dx[9:12]])
    return x_new, p_new, r_eff[0, 0] / R[0, 0]


@pytest.mark.parametrize("scale", [0.3, 1.0, 8.0, 40.0])
def test_val_one_update_matches_a_dense_numpy_vb_update(scale):
    rng = np.random.default_rng(5)
    a = rng.normal(size=(12, 12)) * 1e-3
    p = a @ a.T + np.eye(12) * 1e-5
    R = np.diag([3e-6, 2e-6, 4e-6, 1e-4, 2e-4, 1e-4])
    x = PAPER_X0.copy()
    r_m = x[:3] + np.array([0.002, -0.001, 0.003]) * scale
    q = quat_mul(x[6:10], quat_from_rotvec(np.array([0.01, -0.005, 0.02]) * scale))
    for dof, r_is_cov in ((3.0, True), (6.0, True), (1.5, False), (20.0, False)):
        f = relnav.Rmekf(x, p, MASS, INERTIA, 0.0, 0.0, rmekf_dof=dof, rmekf_r_is_covariance=r_is_cov,
                         rmekf_max_iterations=50, rmekf_tolerance=1e-9)
        f.update(r_m, q, R)
        want_x, want_p, _ = dense_vb_update(x, p, r_m, q, R, dof, 50, 1e-9, r_is_cov)
        np.testing.assert_allclose(f.state, want_x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.covariance, want_p, rtol=1e-9, atol=1e-18)
    # ... and it is not the MEKF's update (for a large innovation, far from it)
    m = relnav.Mekf(x, p, MASS, INERTIA, 0.0, 0.0)
    m.update(r_m, q, R)
    moved = np.abs(f.state - m.state).max()
    assert moved > (1e-6 if scale > 1 else 1e-9), f"rmekf equals the MEKF at ×{scale} ({moved:.2e})"


def test_class_equals_run_filter_bit_for_bit_and_reports_r_scale():
    t, truth, r, q = make_run(3, steps=400)
    settings = dict(rmekf_dof=4.0, rmekf_r_is_covariance=True, rmekf_max_iterations=7, rmekf_tolerance=1e-4)
    out = run("rmekf", t, r, q, x0=PAPER_X0, gate_probability=0.999, **settings)
    f = relnav.Rmekf(PAPER_X0, P0, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, gate_probability=0.999, **settings)
    for k in range(len(t)):
        nis, acc = f.process(t[k], r[k], q[k], R_WHITE)
        assert nis == out["nis"][k] and acc == out["accepted"][k]
        assert np.array_equal(f.state.view(np.uint64), out["states"][k].view(np.uint64)), k
        assert np.array_equal(f.covariance.view(np.uint64), out["covariances"][k].view(np.uint64)), k
    assert f.kind == "rmekf"
    assert np.all(out["r_scale"] > 0) and np.ptp(out["r_scale"]) > 0.1, "E[λ] follows the innovation"
    # the MEKF and the UKF report R unscaled
    for kind in ("mekf", "ukf"):
        assert np.all(run(kind, t[:50], r[:50], q[:50], x0=PAPER_X0)["r_scale"] == 1.0)
    # the settings matter: another ν gives other numbers
    other = run("rmekf", t, r, q, x0=PAPER_X0, gate_probability=0.999, rmekf_dof=30.0)
    assert not np.array_equal(other["states"], out["states"])


@pytest.mark.parametrize(
    "kw, words",
    [
        (dict(rmekf_dof=2.0, rmekf_r_is_covariance=True), ["rmekf_dof", "> 2", "rmekf_r_is_covariance"]),
        (dict(rmekf_dof=0.0), ["rmekf_dof", "> 0"]),
        (dict(rmekf_dof=float("nan")), ["rmekf_dof"]),
        (dict(rmekf_max_iterations=0), ["rmekf_max_iterations", "1 to 100"]),
        (dict(rmekf_max_iterations=101), ["rmekf_max_iterations"]),
        (dict(rmekf_max_iterations=-3), ["rmekf_max_iterations", "-3"]),
        (dict(rmekf_tolerance=0.0), ["rmekf_tolerance", "(0, 1)"]),
        (dict(rmekf_tolerance=1.5), ["rmekf_tolerance"]),
    ],
)
def test_bad_settings_name_the_setting(kw, words):
    t, _, r, q = make_run(1, steps=5)
    for call in (
        lambda: run("rmekf", t, r, q, **kw),
        lambda: relnav.Rmekf(PAPER_X0, P0, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, **kw),
        lambda: relnav.Mekf(PAPER_X0, P0, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, **kw),
    ):
        with pytest.raises(ValueError) as e:
            call()
        assert all(w in str(e.value) for w in words), str(e.value)
    with pytest.raises(ValueError, match="rmekf"):
        run("rmekf2", t, r, q)


def test_large_dof_is_the_mekf_and_outliers_are_down_weighted():
    t, truth, r, q = make_run(8, steps=600)
    mekf = run("mekf", t, r, q)
    big = run("rmekf", t, r, q, rmekf_dof=1e9)
    np.testing.assert_allclose(big["states"], mekf["states"], rtol=0, atol=1e-9)
    # ten 30σ position outliers: the MEKF is pulled by each, the rmekf hardly
    bad = np.arange(300, 600, 30)
    r2 = r.copy()
    r2[bad] += np.array([30 * SIGMA_R, 0, 0])
    m2, rm2 = run("mekf", t, r2, q), run("rmekf", t, r2, q, rmekf_dof=4.0, rmekf_r_is_covariance=True)
    assert np.all(rm2["r_scale"][bad] > 20), rm2["r_scale"][bad]
    good = np.setdiff1d(np.arange(250, 601), bad)
    assert np.median(rm2["r_scale"][good]) < 1.0, "a typical image gets R below nominal (the t core is narrower)"
    jump_m = np.abs(m2["states"][bad, 0] - truth[bad, 0]).mean()
    jump_r = np.abs(rm2["states"][bad, 0] - truth[bad, 0]).mean()
    assert jump_r < 0.25 * jump_m, f"outlier pull: rmekf {jump_r:.2e} m, mekf {jump_m:.2e} m"


def student_t_run(seed: int, steps: int, dof: float):
    """make_run's truth with a multivariate Student-t pose error (one scale per image) of
    covariance R_WHITE."""
    t, truth, _, _ = make_run(seed, steps=steps)
    rng = np.random.default_rng(1000 + seed)
    lam = rng.gamma(dof / 2.0, 2.0 / dof, len(t))
    z = rng.normal(size=(len(t), 6)) * np.sqrt((dof - 2.0) / dof / lam)[:, None]
    r = truth[:, :3] + z[:, :3] * SIGMA_R
    q = quat_mul(truth[:, 6:10], quat_from_rotvec(z[:, 3:] * SIGMA_TH))
    return t, truth, r, q


def test_val_rmekf_beats_the_mekf_on_student_t_noise():
    """20 paired runs, ν = 3 (propagator truth, Student-t pose noise of the reported
    covariance): the matched rmekf's position and attitude RMS after 5 s are on average
    below 0.9 of the MEKF's (measured ~0.7–0.8)."""
    ratios = []
    for seed in range(20):
        t, truth, r, q = student_t_run(seed, 1000, 3.0)
        errs = {}
        for kind, kw in (("mekf", {}), ("rmekf", dict(rmekf_dof=3.0, rmekf_r_is_covariance=True))):
            out = run(kind, t, r, q, x0=PAPER_X0, **kw)
            late = slice(500, None)
            pos = np.sqrt(np.mean((out["states"][late, :3] - truth[late, :3]) ** 2))
            dq = quat_mul(quat_conj(out["states"][late, 6:10]), truth[late, 6:10])
            att = np.sqrt(np.mean(4 * np.sum(dq[:, 1:] ** 2, axis=1)))
            errs[kind] = (pos, att)
        ratios.append([errs["rmekf"][i] / errs["mekf"][i] for i in range(2)])
    ratios = np.array(ratios)
    mean = ratios.mean(axis=0)
    print(f"rmekf/mekf RMS ratio (position, attitude): {mean}")
    assert np.all(mean < 0.9), f"rmekf/mekf RMS ratio (position, attitude) {mean}"
