"""regress_: the paper's scenario end to end against a committed golden file.

Any change in the truth, the camera or either filter's output changes these numbers; the
test then fails, so a functional change is never silent. After a deliberate change,
regenerate with ``RELNAV_UPDATE_GOLDEN=1 .venv/bin/python -m pytest tests/test_regress_golden.py``
and commit the new file with the change that explains it.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

import relnav
from relnav.metrics import STATE_NAMES
from relnav.runs import run_once

GOLDEN = Path(__file__).parent / "golden" / "spin_x_seed0.csv"
EVERY = 50  # keep every 50th truth step (0.5 s): 41 rows
#: the same code on the same kind of machine reproduces the numbers exactly; the tolerance
#: only absorbs the last bits of a different BLAS or compiler
RTOL, ATOL = 1e-9, 1e-12


def current() -> tuple[list[str], np.ndarray]:
    sc = relnav.load_scenario(Path(__file__).resolve().parents[1] / "configs" / "spin_x.toml")
    res = run_once(sc, seed=0)
    cols = ["t_s"] + [f"truth_{s}" for s in STATE_NAMES]
    data = [res.t_s, *res.truth.x.T]
    for k in ("mekf", "ukf"):
        cols += [f"{k}_{s}" for s in STATE_NAMES] + [f"{k}_sig_{i}" for i in range(12)] + [f"{k}_nis"]
        tr = res.tracks[k]
        data += [*tr.states.T, *tr.sigma.T, tr.nis]
    return cols, np.column_stack(data)[::EVERY]


def test_regress_spin_x_seed0_matches_golden():
    cols, now = current()
    if os.environ.get("RELNAV_UPDATE_GOLDEN") == "1":
        GOLDEN.parent.mkdir(exist_ok=True)
        with GOLDEN.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for row in now:
                w.writerow([repr(float(v)) for v in row])
    with GOLDEN.open() as f:
        rows = list(csv.reader(f))
    assert rows[0] == cols, "the golden file's columns differ: regenerate it deliberately"
    gold = np.array([[float(v) for v in r] for r in rows[1:]])
    assert gold.shape == now.shape, f"golden has shape {gold.shape}, now {now.shape}"
    both_nan = np.isnan(gold) & np.isnan(now)
    diff = np.where(both_nan, 0.0, np.abs(now - gold))
    bad = diff > ATOL + RTOL * np.abs(gold)
    if np.any(bad):
        i, j = np.argwhere(bad)[0]
        raise AssertionError(
            f"{int(bad.sum())} values differ from {GOLDEN.name}; first: {cols[j]} at t = {gold[i, 0]:.2f} s: "
            f"golden {gold[i, j]!r}, now {now[i, j]!r}. If the change is deliberate, regenerate (see module doc)."
        )
