"""relnav.metrics (and the NEES the runs use) against scipy and the published χ² band values."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

import relnav
from relnav import metrics, quat


def test_error_state_recovers_injected_errors():
    rng = np.random.default_rng(5)
    x = np.zeros((20, 13))
    x[:, 6:10] = np.roll(Rotation.random(20, random_state=6).as_quat(), 1, axis=1)
    e = rng.normal(scale=0.1, size=(20, 12))
    xt = x.copy()
    xt[:, 0:6] += e[:, 0:6]
    dq = np.roll(Rotation.from_rotvec(e[:, 6:9]).as_quat(), 1, axis=1)
    xt[:, 6:10] = quat.quat_mul(x[:, 6:10], dq)
    xt[:, 10:13] += e[:, 9:12]
    np.testing.assert_allclose(metrics.error_state(x, xt), e, atol=1e-12)


@pytest.mark.parametrize("dof, runs, low, high", [(12, 50, 10.68, 13.40), (12, 100, 11.06, 12.98), (6, 100, 5.34, 6.70)])
def test_val_chi2_band_matches_published_values(dof, runs, low, high):
    lo, hi = metrics.chi2_band(dof, runs)
    assert abs(lo - low) < 0.01 and abs(hi - high) < 0.01, (lo, hi)


def test_val_nees_of_consistent_samples_is_chi2():
    """relnav.nees (the Rust NEES the runs use) on estimates whose errors are drawn from
    N(0, P): against the dense formula e^T P^-1 e and the chi2(12) distribution."""
    rng = np.random.default_rng(7)
    a = rng.normal(size=(12, 12))
    p = 1e-4 * (a @ a.T + 12 * np.eye(12))  # attitude errors of a few degrees: exp() does not wrap
    e = rng.multivariate_normal(np.zeros(12), p, size=20000)
    x = np.zeros((20000, 13))
    x[:, 6:10] = np.roll(Rotation.random(20000, random_state=9).as_quat(), 1, axis=1)
    truth = x.copy()  # truth = estimate ⊞ e, with q_true = q_est ⊗ exp(dtheta)
    truth[:, 0:6] += e[:, 0:6]
    truth[:, 6:10] = quat.quat_mul(x[:, 6:10], quat.quat_from_rotvec(e[:, 6:9]))
    truth[:, 10:13] += e[:, 9:12]
    eps = relnav.nees(x, np.ascontiguousarray(np.broadcast_to(p, (20000, 12, 12))), truth)
    dense = np.einsum("ni,ni->n", e, np.linalg.solve(p, e.T).T)
    np.testing.assert_allclose(eps, dense, rtol=1e-8)
    # KS test against chi2(12): a wrong inverse would fail this decisively
    assert stats.kstest(eps, stats.chi2(12).cdf).pvalue > 1e-3
    assert abs(eps.mean() - 12) < 0.2


def test_val_paired_difference_matches_scipy_ttest():
    rng = np.random.default_rng(8)
    a = rng.normal(1.0, 0.3, size=40)
    b = a - 0.05 + rng.normal(0, 0.02, size=40)
    pd_ = metrics.paired_difference(a, b)
    ci = stats.ttest_rel(a, b).confidence_interval(0.95)
    assert abs(pd_.low - ci.low) < 1e-12 and abs(pd_.high - ci.high) < 1e-12
    assert bool(pd_.significant())
