"""Ctrl-C, SIGTERM and damaged trial files on the real CLI: one line, the right status, no
traceback from the command or its Dask workers, nothing of the interrupted command left
half-written, every process of it gone; a campaign resumed over a truncated or garbage
trial file says so in one line and runs that trial again."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from cli_support import SHORT, group_gone, kill_group, relnav, siblings, snapshot, start


def _wait_for(pred, timeout_s: float = 90.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(0.1)
    return False


def _interrupt(p, sig: int = signal.SIGINT) -> tuple[str, str]:
    """Send ``sig`` to the command's whole process group, as a terminal's Ctrl-C does."""
    os.killpg(p.pid, sig)
    return p.communicate(timeout=120)


@pytest.mark.slow
@pytest.mark.parametrize("sig, status, word", [(signal.SIGINT, 130, "interrupted"), (signal.SIGTERM, 143, "terminated")])
def test_run_interrupted_leaves_the_previous_results(tmp_path: Path, sig: int, status: int, word: str):
    out = tmp_path / "run"
    assert relnav("run", "configs/spin_x.toml", "--out", str(out), "--no-figures", *SHORT).returncode == 0
    before = snapshot(out)
    p = start("run", "configs/spin_x.toml", "--out", str(out), "--force", "--set", "scenario.duration_s=600")
    try:
        # into the work: the lock beside the output is taken after start-up and the
        # preflight (code without the lock: 8 s, start-up is over by then)
        _wait_for(lambda: (out.parent / f".{out.name}.relnav-lock").exists(), timeout_s=8.0)
        time.sleep(1.0)
        o, e = _interrupt(p, sig)
        assert p.returncode == status, e
        assert e.strip() == f"relnav: {word}", e
        assert group_gone(p.pid)
    finally:
        kill_group(p)
    assert snapshot(out) == before, "the previous results are untouched"
    assert siblings(out) == [], "no staging directory or lock is left"


@pytest.mark.slow
def test_montecarlo_interrupted_one_line_no_worker_tracebacks(tmp_path: Path):
    out = tmp_path / "mc"
    p = start("montecarlo", "configs/white_noise.toml", "--out", str(out), "--trials", "60", "--workers", "2",
              "--set", "scenario.duration_s=20")
    try:
        assert _wait_for(lambda: len(list((out / "trials").glob("trial_*.npz"))) >= 2), "trials are being written"
        time.sleep(0.5)
        o, e = _interrupt(p)
        assert p.returncode == 130, e
        lines = [ln for ln in e.strip().splitlines() if ln.strip()]
        # the progress bar (stderr) may have drawn lines before; the interruption is one line, last
        assert lines[-1] == "relnav: interrupted" and "Traceback" not in e and "KeyboardInterrupt" not in e, e
        assert group_gone(p.pid), "the Dask workers are gone too"
    finally:
        kill_group(p)
    done = sorted((out / "trials").glob("trial_*.npz"))
    assert 2 <= len(done) < 60
    assert not list(out.rglob("*.tmp*")), "no temporary trial file is left"
    assert siblings(out) == []
    # and it resumes from there
    p2 = relnav("montecarlo", "configs/white_noise.toml", "--out", str(out), "--trials", "60", "--quiet", "--no-figures",
                "--set", "scenario.duration_s=20")
    assert p2.returncode == 0, p2.stderr
    assert f"({len(done)} reused)" in p2.stdout


@pytest.mark.slow
def test_a_damaged_trial_file_is_reported_and_run_again(tmp_path: Path):
    out = tmp_path / "mc"
    args = ["montecarlo", "configs/white_noise.toml", "--out", str(out), "--quiet", "--no-figures", "--trials", "4", *SHORT]
    p = relnav(*args)
    assert p.returncode == 0, p.stderr
    first = json.loads((out / "summary.json").read_text())
    trials = sorted((out / "trials").glob("trial_*.npz"))
    good = {t.name: t.read_bytes() for t in trials}
    trials[1].write_bytes(good[trials[1].name][: len(good[trials[1].name]) // 3])  # truncated
    trials[2].write_bytes(b"\x00garbage" * 50)  # garbage
    p = relnav(*args)
    assert p.returncode == 0, p.stderr
    warn = p.stderr.strip().splitlines()
    assert len(warn) == 1 and warn[0].startswith("relnav: warning:") and "unreadable trial file" in warn[0], p.stderr
    assert trials[1].name in warn[0] and "and 1 more" in warn[0] and "run again" in warn[0]
    assert "2 trials run now (2 reused)" in p.stdout
    for t in trials:  # deterministic trials: recomputed bit for bit
        with np.load(t) as z, np.load(_from_bytes(tmp_path, good[t.name])) as ref:
            for k in ref.files:
                np.testing.assert_array_equal(z[k], ref[k], err_msg=f"{t.name}:{k}")
    again = json.loads((out / "summary.json").read_text())
    assert again["tables"] == first["tables"]


def _from_bytes(tmp_path: Path, data: bytes) -> Path:
    p = tmp_path / f"ref_{len(list(tmp_path.glob('ref_*')))}.npz"
    p.write_bytes(data)
    return p


def test_a_trial_file_of_another_layout_is_not_kept(tmp_path: Path):
    from relnav.montecarlo import _trial_problem, _trials_to_run, trial_path
    from relnav.scenario import scenario_from_dict

    sc = scenario_from_dict({"scenario": {"duration_s": 2.0}}, source="<test>")
    (tmp_path / "trials").mkdir()
    n = sc.timing.steps // 5 + 1
    from relnav.dataset import dispersion_variable
    from relnav.dispersion import zero_draws

    ok = {"t_s": np.zeros(n), "valid_images": np.array(1), "outliers": np.array(0), "firing": np.zeros(n, np.int8)}
    ok |= {dispersion_variable(k): v for k, v in zero_draws(12).items()}
    for k in ("mekf", "ukf"):
        ok |= {f"{k}_rms13": np.zeros(13), f"{k}_rms12": np.zeros(12), f"{k}_err12": np.zeros((n, 12), np.float32),
               f"{k}_sig12": np.zeros((n, 12), np.float32), f"{k}_gated": np.zeros(n, np.int8),
               f"{k}_nees": np.zeros(n, np.float32), f"{k}_nis": np.zeros(n, np.float32)}
    np.savez(trial_path(tmp_path, 0), **ok)
    np.savez(trial_path(tmp_path, 1), **{**ok, "ukf_err12": np.zeros((n - 1, 12))})
    np.savez(trial_path(tmp_path, 2), **{k: v for k, v in ok.items() if k != "mekf_nis"})
    assert _trial_problem(trial_path(tmp_path, 0), sc) is None
    assert "ukf_err12 has shape" in str(_trial_problem(trial_path(tmp_path, 1), sc))
    assert "lacks mekf_nis" in str(_trial_problem(trial_path(tmp_path, 2), sc))
    assert _trials_to_run(tmp_path, sc, [0, 1, 2, 3]) == [1, 2, 3]
    assert trial_path(tmp_path, 0).exists() and not trial_path(tmp_path, 1).exists()


def test_run_campaign_refuses_bad_workers_and_seeds(tmp_path: Path):
    from relnav.montecarlo import run_campaign
    from relnav.scenario import scenario_from_dict

    sc = scenario_from_dict({"scenario": {"duration_s": 2.0}}, source="<test>")
    for kw in ({"workers": 0}, {"workers": -1}, {"workers": True}, {"seed": -1}):
        with pytest.raises(ValueError, match="workers|seed"):
            run_campaign(sc, tmp_path / "mc", 3, progress=False, **kw)
    assert not (tmp_path / "mc").exists()


def test_a_campaign_is_quiet_when_the_dask_dashboard_port_is_taken(tmp_path: Path):
    """Another cluster on the machine holds 8787 (Dask's default HTTP port): the local
    cluster takes a free port without printing distributed's 'Port 8787 is already in use'."""
    import socket

    holder = socket.socket()
    holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        try:
            holder.bind(("0.0.0.0", 8787))
            holder.listen()
        except OSError:
            pass  # someone else holds it already: the same situation
        out = tmp_path / "mc"
        p = relnav("montecarlo", "configs/white_noise.toml", "--out", str(out), "--quiet", "--no-figures",
                   "--trials", "2", *SHORT)
        assert p.returncode == 0, p.stderr
        assert p.stderr.strip() == "", p.stderr
    finally:
        holder.close()
