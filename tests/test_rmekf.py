"""The robust MEKF (``"rmekf"``, issue 19) through the bindings: one update against a dense
numpy form of the variational-Bayes update (Student-t and the two-component outlier
mixture), the class against ``run_filter`` bit for bit, its settings validated, ν → ∞ and
a zero outlier rate as the MEKF, outliers down-weighted, and the filter on Student-t noise
against the MEKF (a small paired check; the campaigns are in docs/results/issue19)."""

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


def dense_innovation(x: np.ndarray, r_m, q) -> tuple[np.ndarray, np.ndarray]:
    """H formed (6, 12) and the innovation [r_m - r, GRP of q_est* q_meas]."""
    h = np.zeros((6, 12))
    h[np.arange(6), POSE] = 1.0
    qe = x[6:10]
    q = q if q @ qe >= 0 else -q
    return h, np.concatenate([r_m - x[:3], grp(quat_mul(quat_conj(qe), q))])


def dense_fixed_point(p: np.ndarray, h: np.ndarray, nu: np.ndarray, sigma: np.ndarray, w: float, next_w, iterations: int,
                      tol: float) -> float:
    """The VB alternation the textbook way: S, K and P+ by numpy inverses at R = sigma / w,
    beta = e' Sigma^-1 e + tr(Sigma^-1 H P+ H'), w <- next_w(beta), to the tolerance."""
    si = np.linalg.inv(sigma)
    for _ in range(iterations):
        s = h @ p @ h.T + sigma / w
        k = p @ h.T @ np.linalg.inv(s)
        post = (np.eye(12) - k @ h) @ p
        e = nu - h @ (k @ nu)
        w_new = next_w(e @ si @ e + np.trace(si @ h @ post @ h.T))
        done = abs(w_new - w) <= tol * w_new
        w = w_new
        if done:
            break
    return w


def dense_joseph_and_reset(x: np.ndarray, p: np.ndarray, h: np.ndarray, nu: np.ndarray, r_gain: np.ndarray,
                           r_noise: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The gain at R = r_gain, the Joseph form with the noise r_noise, then the reset."""
    k = p @ h.T @ np.linalg.inv(h @ p @ h.T + r_gain)
    a = np.eye(12) - k @ h
    p_new = a @ p @ a.T + k @ r_noise @ k.T
    dx = k @ nu
    qn = quat_mul(x[6:10], quat_from_grp(dx[6:9]))
    x_new = np.concatenate([x[:3] + dx[:3], x[3:6] + dx[3:6], qn / np.linalg.norm(qn), x[10:13] + dx[9:12]])
    return x_new, p_new


def dense_vb_update(x: np.ndarray, p: np.ndarray, r_m, q, R, dof: float, iterations: int, tol: float, r_is_cov: bool):
    """The VB Student-t update written the textbook way in 12 dimensions: the fixed point of
    w = (nu+6)/(nu+beta), the Joseph form at the posterior-mean noise, then the reset."""
    h, nu = dense_innovation(x, r_m, q)
    sigma = R * (dof - 2.0) / dof if r_is_cov else R
    w = dense_fixed_point(p, h, nu, sigma, 1.0, lambda beta: (dof + 6.0) / (dof + beta), iterations, tol)
    r_eff = sigma / w
    # the covariance: the Joseph form at the posterior-mean noise E[Sigma/lambda] = r_eff (nu+6)/(nu+4)
    x_new, p_new = dense_joseph_and_reset(x, p, h, nu, r_eff, r_eff * (dof + 6.0) / (dof + 4.0))
    return x_new, p_new, r_eff[0, 0] / R[0, 0]


def one_update_case(seed: int, scale: float):
    """A random P (12, 12), a diagonal R, the paper's x0 and a pose measurement off it by
    ``scale`` times a fixed (position, rotation) error: ``(x, P, R, r_m, q)``."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(12, 12)) * 1e-3
    p = a @ a.T + np.eye(12) * 1e-5
    R = np.diag([3e-6, 2e-6, 4e-6, 1e-4, 2e-4, 1e-4])
    x = PAPER_X0.copy()
    r_m = x[:3] + np.array([0.002, -0.001, 0.003]) * scale
    q = quat_mul(x[6:10], quat_from_rotvec(np.array([0.01, -0.005, 0.02]) * scale))
    return x, p, R, r_m, q


@pytest.mark.parametrize("scale", [0.3, 1.0, 8.0, 40.0])
def test_val_one_update_matches_a_dense_numpy_vb_update(scale):
    x, p, R, r_m, q = one_update_case(5, scale)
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


def class_equals_run_filter(seed: int, settings: dict):
    """``relnav.Rmekf`` stepped by hand against ``run_filter`` with the same settings (gated
    at 0.999), every row bit for bit; returns ``(t, r, q, run_filter's output, the class)``."""
    t, truth, r, q = make_run(seed, steps=400)
    out = run("rmekf", t, r, q, x0=PAPER_X0, gate_probability=0.999, **settings)
    f = relnav.Rmekf(PAPER_X0, P0, MASS, INERTIA, FORCE_PSD, TORQUE_PSD, gate_probability=0.999, **settings)
    for k in range(len(t)):
        nis, acc = f.process(t[k], r[k], q[k], R_WHITE)
        assert nis == out["nis"][k] and acc == out["accepted"][k]
        assert np.array_equal(f.state.view(np.uint64), out["states"][k].view(np.uint64)), k
        assert np.array_equal(f.covariance.view(np.uint64), out["covariances"][k].view(np.uint64)), k
    return t, r, q, out, f


def test_class_equals_run_filter_bit_for_bit_and_reports_r_scale():
    settings = dict(rmekf_dof=4.0, rmekf_r_is_covariance=True, rmekf_max_iterations=7, rmekf_tolerance=1e-4)
    t, r, q, out, f = class_equals_run_filter(3, settings)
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
        (dict(rmekf_noise="gauss"), ["rmekf_noise", "gauss", "mixture"]),
        (dict(rmekf_noise="mixture", rmekf_outlier_rate=1.0), ["rmekf_outlier_rate", "[0, 1)"]),
        (dict(rmekf_noise="mixture", rmekf_outlier_rate=-0.1), ["rmekf_outlier_rate"]),
        (dict(rmekf_noise="mixture", rmekf_outlier_factor=1.0), ["rmekf_outlier_factor", "> 1"]),
        (dict(rmekf_noise="mixture", rmekf_outlier_factor=float("inf")), ["rmekf_outlier_factor"]),
        (dict(rmekf_outlier_factor=0.5), ["rmekf_outlier_factor"]),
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


def dense_mixture_update(x: np.ndarray, p: np.ndarray, r_m, q, R, rate: float, factor: float, iterations: int, tol: float,
                         r_is_cov: bool):
    """The VB update with the two-component mixture prior (lambda = 1 or 1/factor, prior
    probabilities 1 - rate, rate), the textbook way in 12 dimensions: the discrete q(lambda)
    from the two Gaussian likelihood weights p(lambda) lambda^(m/2) exp(-lambda beta / 2),
    then the Joseph form at the posterior-mean noise Sigma E[1/lambda], then the reset."""
    h, nu = dense_innovation(x, r_m, q)
    sigma = R / (1.0 - rate + rate * factor) if r_is_cov else R
    lam = np.array([1.0, 1.0 / factor])
    prior = np.array([1.0 - rate, rate])
    post_lam = [prior]

    def next_w(beta: float) -> float:
        with np.errstate(divide="ignore"):  # log(0) for rate = 0
            log_g = np.log(prior) + 3.0 * np.log(lam) - lam * beta / 2.0
        g = np.exp(log_g - log_g.max())
        post_lam[0] = g / g.sum()
        return float(post_lam[0] @ lam)

    w = dense_fixed_point(p, h, nu, sigma, float(prior @ lam), next_w, iterations, tol)
    x_new, p_new = dense_joseph_and_reset(x, p, h, nu, sigma / w, sigma * (post_lam[0] @ (1.0 / lam)))
    return x_new, p_new, post_lam[0][1]


@pytest.mark.parametrize("scale", [0.3, 1.0, 3.0, 8.0, 40.0])
def test_val_one_mixture_update_matches_a_dense_numpy_vb_update(scale):
    x, p, R, r_m, q = one_update_case(6, scale)
    outlier_probs = []
    for rate, factor, r_is_cov in ((0.15, 25.0, False), (0.05, 5.0, False), (0.3, 100.0, True), (0.01, 1.5, True)):
        f = relnav.Rmekf(x, p, MASS, INERTIA, 0.0, 0.0, rmekf_noise="mixture", rmekf_outlier_rate=rate,
                         rmekf_outlier_factor=factor, rmekf_r_is_covariance=r_is_cov, rmekf_max_iterations=50,
                         rmekf_tolerance=1e-9)
        f.update(r_m, q, R)
        want_x, want_p, pi = dense_mixture_update(x, p, r_m, q, R, rate, factor, 50, 1e-9, r_is_cov)
        outlier_probs.append(pi)
        np.testing.assert_allclose(f.state, want_x, rtol=0, atol=1e-12)
        np.testing.assert_allclose(f.covariance, want_p, rtol=1e-9, atol=1e-18)
    # the sweep covers sure ordinary images, sure outliers and ambiguous ones
    if scale == 0.3:
        assert max(outlier_probs) < 0.35, outlier_probs
    if scale == 40.0:
        assert min(outlier_probs) > 0.999, outlier_probs


def test_mixture_limits_zero_rate_is_the_mekf_huge_innovation_gets_one_over_factor():
    t, truth, r, q = make_run(4, steps=500)
    mekf = run("mekf", t, r, q, x0=PAPER_X0)
    zero = run("rmekf", t, r, q, x0=PAPER_X0, rmekf_noise="mixture", rmekf_outlier_rate=0.0, rmekf_outlier_factor=25.0)
    for key in ("states", "covariances", "nis"):
        assert np.array_equal(zero[key], mekf[key]), key
    assert np.all(zero["r_scale"] == 1.0)
    # a few 1000-sigma position outliers: weight 1/factor (r_scale = factor), ordinary images ~1
    bad = np.arange(200, 500, 50)
    r2 = r.copy()
    r2[bad] += np.array([1000 * SIGMA_R, 0, 0])
    out = run("rmekf", t, r2, q, x0=PAPER_X0, rmekf_noise="mixture", rmekf_outlier_rate=0.15, rmekf_outlier_factor=25.0)
    np.testing.assert_allclose(out["r_scale"][bad], 25.0, rtol=1e-9)
    good = np.setdiff1d(np.arange(150, 500), bad)
    assert np.median(out["r_scale"][good]) < 1.1, np.median(out["r_scale"][good])


def test_mixture_class_equals_run_filter_bit_for_bit():
    settings = dict(rmekf_noise="mixture", rmekf_outlier_rate=0.15, rmekf_outlier_factor=25.0, rmekf_max_iterations=7,
                    rmekf_tolerance=1e-4)
    t, r, q, out, _ = class_equals_run_filter(5, settings)
    # the model matters: the Student-t default gives other numbers
    other = run("rmekf", t, r, q, x0=PAPER_X0, gate_probability=0.999)
    assert not np.array_equal(other["states"], out["states"])


def test_mixture_keys_load_validate_and_reach_the_filter():
    """``[filter] rmekf_noise / rmekf_outlier_rate / rmekf_outlier_factor``: read, validated
    at load time naming the key, and passed to the in-process run (a scenario run with the
    mixture equals run_filter called with the same settings on the same inputs)."""
    import re
    from pathlib import Path

    from relnav import runs
    from relnav.filter_settings import filter_kwargs

    configs = Path(__file__).resolve().parents[1] / "configs"
    over = {"filter.kinds": '["rmekf"]', "filter.rmekf_noise": '"mixture"', "filter.rmekf_outlier_rate": "0.15",
            "filter.rmekf_outlier_factor": "25.0", "scenario.duration_s": "2.0"}
    sc = relnav.load_scenario(configs / "robust.toml", overrides=over)
    f = sc.filter
    assert (f.rmekf_noise, f.rmekf_outlier_rate, f.rmekf_outlier_factor) == ("mixture", 0.15, 25.0)
    d = relnav.load_scenario(configs / "robust.toml").filter
    assert (d.rmekf_noise, d.rmekf_outlier_rate, d.rmekf_outlier_factor) == ("student_t", 0.05, 5.0)
    for key, value, words in [
        ("filter.rmekf_noise", '"gauss"', "filter.rmekf_noise = 'gauss'"),
        ("filter.rmekf_outlier_rate", "1.0", "filter.rmekf_outlier_rate = 1.0: expected a probability in [0, 1)"),
        ("filter.rmekf_outlier_rate", "-0.1", "filter.rmekf_outlier_rate = -0.1"),
        ("filter.rmekf_outlier_factor", "1.0", "filter.rmekf_outlier_factor = 1.0: expected a finite variance factor > 1"),
        ("filter.rmekf_outlier_factor", "true", "filter.rmekf_outlier_factor = True: expected a number"),
    ]:
        with pytest.raises(relnav.ConfigError, match=re.escape(words)):
            relnav.load_scenario(configs / "robust.toml", overrides={**over, key: value})
    truth = runs.simulate_truth(sc, seed=3)
    meas = runs.simulate_measurements(sc, truth, seed=3)
    fi = runs.filter_inputs(sc, truth, meas, runs.image_steps(truth, meas))
    track = runs.run_filters_inprocess(sc, fi)["rmekf"]
    kw = filter_kwargs(sc)
    start = runs._first_valid(fi, sc)
    sl = slice(start, None)
    direct = relnav.run_filter("rmekf", fi.t_s[sl], fi.r_m[sl], fi.q[sl], fi.cov[sl], force_body_n=fi.force_body_n[sl],
                               torque_body_nm=fi.torque_body_nm[sl], valid=fi.valid[sl],
                               omega0_b_rad_s=sc.filter.init_omega_b_rad_s, **kw)
    student = relnav.run_filter("rmekf", fi.t_s[sl], fi.r_m[sl], fi.q[sl], fi.cov[sl], force_body_n=fi.force_body_n[sl],
                                torque_body_nm=fi.torque_body_nm[sl], valid=fi.valid[sl],
                                omega0_b_rad_s=sc.filter.init_omega_b_rad_s, **{**kw, "rmekf_noise": "student_t"})
    assert np.array_equal(track.states[sl], direct["states"], equal_nan=True)
    assert not np.array_equal(direct["states"], student["states"]), "the mixture setting reached the filter"
