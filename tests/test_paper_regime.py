"""configs/paper_regime.toml lands the filters' errors in the paper's ranges
(docs/paper-regime.md): RMS after the first second within a factor of about 2 of the
paper's spans read as 3σ (position ±0.03 m, velocity ±0.05 m/s, quaternion components
±0.03–0.1, rates ±0.5 rad/s). spin_x's errors are 100–1000x smaller and fail every bound."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav.metrics import STATE_NAMES, state_difference
from relnav.runs import run_once

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: (low, high) RMS per state group: span / 3 = sigma, allowed from sigma / 2 to 2 sigma
RANGES = {"r": (0.005, 0.02), "v": (0.008, 0.035), "q": (0.005, 0.04), "w": (0.05, 0.35)}


@pytest.mark.parametrize("propagation", ["rk4", "first_order"])
def test_paper_regime_errors_have_the_papers_magnitude(propagation):
    sc = relnav.load_scenario(CONFIGS / "paper_regime.toml", {"filter.mekf_mean_propagation": propagation})
    res = run_once(sc, seed=0)
    late = res.t_s > 1.0
    for kind in ("mekf", "ukf"):
        tr = res.tracks[kind]
        assert not tr.reinit.any(), f"{kind} restarted in the paper regime"
        d = state_difference(tr.states[late], res.truth.x[late])
        rms = np.sqrt(np.mean(d**2, axis=0))
        for i, name in enumerate(STATE_NAMES):
            lo, hi = RANGES[name[0]]
            assert lo < rms[i] < hi, f"{kind} ({propagation}) {name}: RMS {rms[i]:.4g} outside the paper's range [{lo}, {hi}]"
