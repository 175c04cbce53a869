"""relnav.fisher: the Fisher information of the simulated measurement noise, against a
Monte-Carlo estimate of E[∇log p ∇log pᵀ] with the score from scipy's densities."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special, stats

from relnav.fisher import euler_tilt_fisher_truncated, scale_mixture_fisher_factor, type1_fisher_factor


def mixture_logpdf(x: np.ndarray, cov: np.ndarray, rate: float, factor: float) -> np.ndarray:
    """log of rate N(0, factor cov) + (1 - rate) N(0, cov), by scipy."""
    a = stats.multivariate_normal(np.zeros(len(cov)), factor * cov).logpdf(x) + math.log(rate)
    b = stats.multivariate_normal(np.zeros(len(cov)), cov).logpdf(x) + math.log1p(-rate)
    return special.logsumexp(np.stack([a, b]), axis=0)


def test_gaussian_has_factor_one_and_no_type1_is_gaussian():
    assert scale_mixture_fisher_factor([1.0], [1.0], 6) == pytest.approx(1.0, abs=1e-10)
    assert scale_mixture_fisher_factor([1.0], [4.0], 3) == pytest.approx(0.25, rel=1e-9)
    assert type1_fisher_factor(0.0, 5.0, 6) == 1.0
    assert type1_fisher_factor(1.0, 5.0, 6) == 0.2


@pytest.mark.parametrize("dim", [1, 6])
def test_type1_fisher_factor_matches_monte_carlo_score(dim):
    """c Σ⁻¹ against the sample mean of score scoreᵀ (score by central differences of the
    scipy mixture log-density), within 4 standard errors per element, on a correlated Σ."""
    rate, factor = 0.05, 5.0
    c = type1_fisher_factor(rate, factor, dim)
    assert 0.85 < c < 1.0, f"the Type I mixture has less information than the Gaussian: c = {c}"
    rng = np.random.default_rng(19)
    a = rng.normal(size=(dim, dim))
    cov = a @ a.T + dim * np.eye(dim)
    n = 40_000
    scale = np.where(rng.random(n) < rate, math.sqrt(factor), 1.0)
    x = scale[:, None] * rng.multivariate_normal(np.zeros(dim), cov, size=n)
    h = 1e-5 * math.sqrt(float(np.min(np.diag(cov))))
    score = np.empty_like(x)
    for i in range(dim):
        e = np.zeros(dim)
        e[i] = h
        score[:, i] = (mixture_logpdf(x + e, cov, rate, factor) - mixture_logpdf(x - e, cov, rate, factor)) / (2 * h)
    outer = score[:, :, None] * score[:, None, :]
    est = outer.mean(axis=0)
    se = outer.std(axis=0, ddof=1) / math.sqrt(n)
    want = c * np.linalg.inv(cov)
    z = np.abs(est - want) / se
    assert np.all(z < 4.0), f"max |MC - c Σ⁻¹| = {z.max():.1f} standard errors (c = {c:.5f})"
    # and the Gaussian value is excluded: the reduction is real, not within the noise
    white = score @ np.linalg.cholesky(cov)  # the score of the whitened noise
    per = np.sum(white**2, axis=1) / dim
    ratio, se_ratio = float(per.mean()), float(per.std(ddof=1)) / math.sqrt(n)
    assert abs(ratio - c) < 4 * se_ratio and (1.0 - ratio) > 4 * se_ratio, (
        f"whitened information {ratio:.4f} ± {se_ratio:.4f}: expected c = {c:.4f}, below 1")


def test_shared_scale_information_depends_on_dimension():
    """One scale per image: more components reveal the scale, so less is lost in 6-d."""
    c1, c6 = type1_fisher_factor(0.05, 5.0, 1), type1_fisher_factor(0.05, 5.0, 6)
    assert c1 < c6 < 1.0


def test_euler_tilt_fisher_information_is_unbounded():
    """The truncated information grows like log(1/eps) without limit (module doc)."""
    vals = [euler_tilt_fisher_truncated(eps) for eps in (1e-2, 1e-4, 1e-6, 1e-8)]
    steps = np.diff(vals)
    assert np.all(steps > 0)
    # equal increments per decade pair: linear in log(1/eps), i.e. divergent
    np.testing.assert_allclose(steps, steps[0], rtol=1e-3)
