"""Monte Carlo consistency of both filters: 100 seeded runs of the paper's scenario (truth
from relnav.propagate with white force and torque noise of the PSDs the filters assume,
Gaussian white pose measurements), each filter through relnav.run_filter.

For a consistent filter the NEES averaged over N runs, times N, is chi-square with N n
degrees of freedom (n = 12): with N = 100 the 95 % band of the average is
[chi2(0.025, 1200), chi2(0.975, 1200)] / 100 = [11.06, 12.98]. At least 90 % of the steps
after convergence must fall inside (about 95 % would for a perfectly consistent filter;
the steps are correlated in time, so the fraction itself fluctuates).
"""

from __future__ import annotations

import numpy as np
import pytest

import relnav
from test_filters import make_run, run

RUNS = 100
STEPS = 2000
CONVERGED = 300  # 3 s: the initial transient from v = 0, omega = 0 and P0 is over


@pytest.fixture(scope="module")
def runs():
    return [make_run(seed, steps=STEPS) for seed in range(RUNS)]


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["mekf", "ukf"])
def test_monte_carlo_nees_inside_95_percent_band(kind: str, runs) -> None:
    nees = np.empty((RUNS, STEPS + 1))
    for i, (t, truth, r, q) in enumerate(runs):
        out = run(kind, t, r, q)
        nees[i] = relnav.nees(out["states"], out["covariances"], truth)
    avg = nees.mean(axis=0)[CONVERGED:]
    n = RUNS * 12
    lo, hi = relnav.chi2_quantile(0.025, n) / RUNS, relnav.chi2_quantile(0.975, n) / RUNS
    assert abs(lo - 11.06) < 0.01 and abs(hi - 12.98) < 0.01, (lo, hi)
    inside = float(np.mean((avg > lo) & (avg < hi)))
    assert inside >= 0.90, (
        f"{kind}: average NEES inside [{lo:.2f}, {hi:.2f}] at {inside:.3f} of the steps after 3 s "
        f"(mean {avg.mean():.2f}, range [{avg.min():.2f}, {avg.max():.2f}])"
    )
    # and not trivially: an overconfident or a conservative filter leaves the band
    for scale, name in ((0.5, "overconfident"), (2.0, "conservative")):
        frac = float(np.mean((avg / scale > lo) & (avg / scale < hi)))
        assert frac < 0.1, f"{kind}: a {name} filter (P x {scale}) would still pass ({frac:.2f})"
