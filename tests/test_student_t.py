"""The ``student_t`` camera (issue 19) and the Fisher information of its noise: the error is
multivariate Student-t with one shared scale per image and the reported covariance, drawn
from its own stream; the closed form ``(ν+n)/(ν+n+2) Σ⁻¹`` against the numerical
``relnav.fisher`` and against a Monte Carlo average of the score's outer product; the
bound's information factor."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import relnav
from relnav.bounds import bound_names, information_factors, student_t_information_factor
from relnav.fisher import student_t_fisher_factor, student_t_mixture_fisher_factor, type1_fisher_factor
from relnav.quat import quat_conj, quat_mul, rotvec_from_quat

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def pose_errors(overrides: dict[str, str], seed: int = 0, duration: float = 20.0):
    """Per image: the 6-vector error [r_true - r_meas, rotvec(q_meas* q_true)] (body axes),
    in units of the white sigmas, and the reported covariance."""
    sc = relnav.load_scenario(CONFIGS / "student_t.toml", overrides={"scenario.duration_s": str(duration),
                                                                     "camera.type2_rate": "0.0", **overrides})
    truth = relnav.simulate_truth(sc, seed=seed)
    meas = relnav.simulate_measurements(sc, truth, seed=seed)
    idx = np.rint(meas.t_s / truth.dt_s).astype(int)
    xt = truth.x[idx]
    dr = xt[:, :3] - meas.r_m
    dth = rotvec_from_quat(quat_mul(quat_conj(meas.q), xt[:, 6:10]))
    cam = sc.camera
    e = np.concatenate([dr / cam.white_sigma_position_m, dth / cam.white_sigma_attitude_rad], axis=1)
    return e, meas, sc


def test_val_student_t_camera_is_multivariate_t_of_the_reported_covariance():
    e, meas, sc = pose_errors({}, duration=400.0)  # 40 000 images
    n = len(e)
    # the reported covariance is the white model's, and it is the covariance of the error
    cam = sc.camera
    want = np.diag([cam.white_sigma_position_m**2] * 3 + [cam.white_sigma_attitude_rad**2] * 3)
    assert np.allclose(meas.cov, want)
    c = np.cov(e.T)
    # ν = 3: the variance has no finite variance itself; the sample covariance converges
    # slowly, so a loose check (a factor (ν−2)/ν = 1/3 off would be far outside it)
    assert np.all(np.abs(np.diag(c) - 1.0) < 0.25), np.diag(c)
    assert np.all(np.abs(c - np.diag(np.diag(c))) < 0.1)
    # one shared scale per image: |e|² in the scale's units (the covariance is ν/(ν−2) times
    # the scale) is 6 F(6, ν)
    rho = np.sum(e**2, axis=1) / ((3.0 - 2.0) / 3.0)
    ks = stats.kstest(rho / 6.0, stats.f(6, 3).cdf)
    assert ks.pvalue > 1e-3, f"|e|^2 is not 6 F(6, 3) (KS p = {ks.pvalue:.2e})"
    # ... which independent scales per component would not give (each component t, the sum not F)
    rng = np.random.default_rng(1)
    indep = rng.standard_t(3, size=(n, 6))
    assert stats.kstest(np.sum(indep**2, axis=1) / 6.0, stats.f(6, 3).cdf).pvalue < 1e-6
    # each component is a t with ν = 3 scaled to unit variance
    for k in range(6):
        p = stats.kstest(e[:, k] / np.sqrt(1.0 / 3.0), stats.t(3).cdf).pvalue
        assert p > 1e-3, f"component {k}: KS p = {p:.2e}"


def test_student_t_has_its_own_stream_and_composes_with_type1():
    e3, m3, _ = pose_errors({}, duration=10.0)
    e8, m8, _ = pose_errors({"camera.student_t_dof": "8.0"}, duration=10.0)
    # another ν changes each image's scale but not the direction of its Gaussian draw
    u3 = e3 / np.linalg.norm(e3, axis=1, keepdims=True)
    u8 = e8 / np.linalg.norm(e8, axis=1, keepdims=True)
    np.testing.assert_allclose(u3, u8, atol=1e-6)
    assert not np.allclose(np.linalg.norm(e3, axis=1), np.linalg.norm(e8, axis=1))
    # Type I on top: the flagged images' errors are sqrt(factor) times the plain ones
    e1, m1, _ = pose_errors({"camera.type1_rate": "0.3", "camera.type1_variance_factor": "9.0"}, duration=10.0)
    flagged = m1.outlier
    assert 0.2 < flagged.mean() < 0.4
    np.testing.assert_allclose(e1[flagged], 3.0 * e3[flagged], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(e1[~flagged], e3[~flagged], rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("dof", [2.5, 3.0, 5.0, 15.0])
@pytest.mark.parametrize("dim", [1, 2, 6])
def test_val_student_t_fisher_closed_form_numerical_and_monte_carlo(dof, dim):
    closed = student_t_fisher_factor(dof, dim)
    assert closed == pytest.approx((dof + dim) / (dof + dim + 2))
    numeric = student_t_mixture_fisher_factor(dof, [1.0], [1.0], dim)
    assert numeric == pytest.approx(closed, rel=1e-9)
    # Monte Carlo: the mean outer product of the score -(ν+n) x / (ν + |x|²) over t draws
    rng = np.random.default_rng(11)
    m = 400_000
    x = rng.standard_normal((m, dim)) / np.sqrt(rng.gamma(dof / 2, 2 / dof, m))[:, None]
    score = -(dof + dim) * x / (dof + np.sum(x**2, axis=1))[:, None]
    info = score.T @ score / m
    se = np.std(score[:, 0] ** 2) / np.sqrt(m)
    assert np.all(np.abs(np.diag(info) - closed) < 5 * se), (np.diag(info), closed, se)
    assert np.all(np.abs(info - np.diag(np.diag(info))) < 5 * se)


def test_student_t_mixture_fisher_factor_against_its_limits():
    # a mixture of one scale twice is the t itself; scaling the whole density by s divides c by s
    assert student_t_mixture_fisher_factor(4.0, [0.3, 0.7], [1.0, 1.0], 6) == pytest.approx(student_t_fisher_factor(4.0, 6))
    assert student_t_mixture_fisher_factor(4.0, [1.0], [4.0], 6) == pytest.approx(student_t_fisher_factor(4.0, 6) / 4)
    # ν → ∞: the Gaussian scale mixture of relnav.fisher (Type I)
    assert student_t_mixture_fisher_factor(1e6, [0.85, 0.15], [1.0, 25.0], 6) == pytest.approx(
        type1_fisher_factor(0.15, 25.0, 6), rel=1e-5)
    # Monte Carlo of a t mixture's score
    rng = np.random.default_rng(3)
    dof, dim, w, k = 3.0, 6, 0.2, 16.0
    m = 300_000
    s = np.where(rng.random(m) < w, k, 1.0)
    x = rng.standard_normal((m, dim)) * np.sqrt(s / rng.gamma(dof / 2, 2 / dof, m))[:, None]
    rho = np.sum(x**2, axis=1)
    a = 0.5 * (dof + dim)
    comp = np.stack([(1 - w) * (1 + rho / dof) ** -a, w * k ** (-dim / 2) * (1 + rho / (dof * k)) ** -a], 1)
    post = comp / comp.sum(1, keepdims=True)
    dlogf = post[:, 0] * -a / (dof + rho) + post[:, 1] * -a / (dof * k + rho)
    c_mc = 4 * np.mean(rho * dlogf**2) / dim
    se = 4 * np.std(rho * dlogf**2) / dim / np.sqrt(m)
    assert abs(student_t_mixture_fisher_factor(dof, [1 - w, w], [1.0, k], dim) - c_mc) < 5 * se


def test_bound_of_the_student_t_camera_uses_its_information():
    sc = relnav.load_scenario(CONFIGS / "student_t.toml")
    names = bound_names(sc)
    assert "simulated" in names and "Student-t" in names["simulated"]
    c = information_factors(sc, np.zeros(4, int))
    # against the inverse covariance: (ν+6)/(ν+8) · ν/(ν−2) = 9/11 · 3 for ν = 3
    np.testing.assert_allclose(c, 27.0 / 11.0)
    assert student_t_information_factor(3.0, 0.0, 5.0, 6) == pytest.approx(27.0 / 11.0)
    with_t1 = student_t_information_factor(3.0, 0.1, 9.0, 6)
    assert 1.0 < with_t1 < 27.0 / 11.0
