"""The three runs that used to abort (issue 14), through the real CLI (``relnav run`` in a
subprocess): each exits 0, writes finite estimates wherever the filter has one, and
reports every re-initialisation consistently in run.parquet, summary.json and the console.

1. ``spin_x`` with the truth's drafts off: the filters' PSDs used to drop to zero with
   them (Q = 0: "P after update is not positive definite" at t = 11.46 s). Now the PSDs
   stay. With the camera's covariance floor even an explicit Q = 0 no longer fails, so a
   failure is forced (Q = 0 and R scaled by 1e-16: a filter told its measurements are
   exact) to check that the restarts are reported, and a milder one (R x 1e-12) to check
   that the windowed NIS test flags the divergence.
2. ``spin_x`` seed 14, PSDs kept: the range goes to 0 at t = 10 s, where the euler camera
   reported a roll variance ~1e-24; its covariance is floored now.
3. A 1 s burst of 180°-flipped attitudes with gating: the lock-out recovery inflated P by
   ~1e10 and the MEKF raised the same error.
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from relnav.runs import read_parquet

ROOT = Path(__file__).resolve().parents[1]


def relnav_run(out: Path, *args: str) -> subprocess.CompletedProcess[str]:
    cmd = [sys.executable, "-m", "relnav.cli", "run", "configs/spin_x.toml", "--out", str(out), "--no-figures", *args]
    return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)


def check_completed(p: subprocess.CompletedProcess[str], out: Path) -> dict[str, int]:
    """Exit 0, finite estimates except on lost rows and before the start, and the
    re-initialisations the same in the three outputs; returns them per filter."""
    assert p.returncode == 0, f"relnav run failed ({p.returncode}):\n{p.stderr[-2000:]}"
    cols = read_parquet(out / "run.parquet")
    summary = json.loads((out / "summary.json").read_text())
    counts = {}
    for kind in ("mekf", "ukf"):
        lost = cols[f"{kind}_lost"].astype(bool)
        reinit = cols[f"{kind}_reinit"].astype(bool)
        est = np.column_stack([cols[f"{kind}_{s}"] for s in ("rx", "ry", "rz", "vx", "qw", "wx")])
        first = int(np.flatnonzero(np.all(np.isfinite(est), axis=1))[0])
        have = ~lost
        have[:first] = False
        assert np.all(np.isfinite(est[have])), f"{kind}: non-finite estimates on rows that are not lost"
        assert np.all(np.isfinite(cols[f"{kind}_sig_rx"][have]))
        assert not np.any(lost[reinit]), f"{kind}: a restart row must hold an estimate"
        h = summary["filter_health"][kind]
        assert h["reinitialisations"] == int(reinit.sum())
        assert h["lost_steps"] == int(lost.sum())
        printed = re.search(rf"^{kind}: re-initialised (\d+) time", p.stdout, re.M)
        assert (int(printed.group(1)) if printed else 0) == h["reinitialisations"], p.stdout
        counts[kind] = h["reinitialisations"]
    return counts


@pytest.mark.slow
def test_drafts_off_completes_and_forced_zero_q_reinitialises(tmp_path: Path):
    p = relnav_run(tmp_path / "a", "--set", "disturbance.enabled=false")
    counts = check_completed(p, tmp_path / "a")
    assert counts == {"mekf": 0, "ukf": 0}, "with the PSDs kept the filters need no restart"
    q0 = ["--set", "disturbance.enabled=false", "--set", "filter.force_psd_n2_s=0", "--set", "filter.torque_psd_n2m2_s=0"]
    p = relnav_run(tmp_path / "b", *q0)
    assert check_completed(p, tmp_path / "b") == {"mekf": 0, "ukf": 0}, "Q = 0 alone no longer breaks the filters"
    # a forced failure: reported restarts instead of an abort
    p = relnav_run(tmp_path / "c", *q0, "--set", "filter.meas_cov_scale=1e-16")
    counts = check_completed(p, tmp_path / "c")
    assert counts["mekf"] >= 1 and counts["ukf"] >= 1, f"the forced failure should restart both filters: {counts}"
    # a milder one: no failure, but the windowed NIS test flags the divergence
    p = relnav_run(tmp_path / "d", *q0, "--set", "filter.meas_cov_scale=1e-12")
    check_completed(p, tmp_path / "d")
    s = json.loads((tmp_path / "d" / "summary.json").read_text())
    for kind in ("mekf", "ukf"):
        assert s["filter_health"][kind]["diverged"], f"{kind}: an over-confident filter must be flagged"
        assert re.search(rf"^{kind}: DIVERGENCE flagged", p.stdout, re.M), p.stdout
    cols = read_parquet(tmp_path / "d" / "run.parquet")
    assert cols["mekf_nis_alarm"].any()


@pytest.mark.slow
def test_seed_14_through_the_camera_completes(tmp_path: Path):
    p = relnav_run(tmp_path / "a", "--seed", "14")
    check_completed(p, tmp_path / "a")
    cols = read_parquet(tmp_path / "a" / "run.parquet")
    rng = np.sqrt(cols["truth_rx"] ** 2 + cols["truth_ry"] ** 2 + cols["truth_rz"] ** 2)
    assert rng.min() < 0.01, "the run must pass the target through the camera (the old failure)"
    assert np.all(np.isfinite(cols["mekf_nees"][cols["t_s"] > 1.0])), "both filters estimate throughout"


@pytest.mark.slow
def test_burst_of_flipped_attitudes_with_gating_completes(tmp_path: Path):
    p = relnav_run(tmp_path / "a", "--set", "filter.gate_probability=0.999", "--set", "camera.flip_180_window_s=[5.0, 6.0]")
    check_completed(p, tmp_path / "a")
    cols = read_parquet(tmp_path / "a" / "run.parquet")
    t = cols["t_s"]
    for kind in ("mekf", "ukf"):
        # the burst's images are refused by the gate at first, and the filter recovers after it
        acc = cols[f"{kind}_accepted"]
        burst = (t >= 5.0) & (t < 5.1) & np.isfinite(acc)
        assert np.all(acc[burst] == 0.0), f"{kind}: flipped attitudes must be rejected by the gate at first"
        err = np.abs(cols[f"{kind}_err_thx"]) + np.abs(cols[f"{kind}_err_thy"]) + np.abs(cols[f"{kind}_err_thz"])
        late = (t > 9.0) & np.isfinite(err)
        assert late.any() and np.median(err[late]) < 0.05, f"{kind}: attitude error {np.median(err[late]):.3g} rad after recovery"
