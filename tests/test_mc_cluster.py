"""A campaign on a real Dask cluster: a `dask scheduler` and two `dask worker` processes on
two hosts (two network namespaces joined by a veth pair, link-local addresses only inside
them; loopback where the machine forbids namespaces), `relnav montecarlo --scheduler`, one
worker killed by pid mid-campaign. The results are identical to a local campaign with the
same seeds. Every process is stopped by this test, by pid, whatever happens."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from bus_support import stop_process, veth_namespaces

REPO = Path(__file__).resolve().parents[1]
DASK = str(Path(sys.executable).with_name("dask"))
TRIALS = 40
SET = ["--set", "scenario.duration_s=4.0", "--set", "statistics.from_s=2.0"]


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def _hosts() -> Iterator[dict[str, str | None]]:
    """Two hosts: namespaces (``a``, ``b``, their addresses) or, where the machine forbids
    namespaces, loopback for both (``a = b = None``)."""
    try:
        with veth_namespaces("rmc") as h:
            yield {"a": h["a"], "b": h["b"], "addr_a": h["addr_a"], "addr_b": h["addr_b"], "kind": "netns"}
            return
    except pytest.skip.Exception as e:  # no namespaces here: loopback, said in the test output
        print(f"two network namespaces unavailable ({e}); scheduler and workers on loopback")
    yield {"a": None, "b": None, "addr_a": "127.0.0.1", "addr_b": "127.0.0.1", "kind": "loopback"}


def _in(ns: str | None, cmd: list[str]) -> list[str]:
    return ["ip", "netns", "exec", ns, *cmd] if ns else cmd


def _start(cmd: list[str], log: Path) -> subprocess.Popen[bytes]:
    with open(log, "wb") as f:
        return subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, cwd=REPO,
                                env=dict(os.environ, PYTHONUNBUFFERED="1", DASK_DISTRIBUTED__WORKER__DAEMON="False"))


def _wait_for(log: Path, needle: bytes, p: subprocess.Popen[bytes], timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while needle not in log.read_bytes():
        if p.poll() is not None or time.monotonic() > deadline:
            raise AssertionError(f"{log.name}: no {needle!r} (exit {p.poll()}):\n{log.read_text()[-3000:]}")
        time.sleep(0.1)


def _trial_files(out: Path) -> list[Path]:
    return sorted((out / "trials").glob("trial_*.npz")) if (out / "trials").exists() else []


@pytest.mark.slow
def test_campaign_on_a_real_scheduler_survives_a_killed_worker(tmp_path: Path):
    procs: list[subprocess.Popen[bytes]] = []
    campaign = None
    with _hosts() as hosts:
        port = _free_port() if hosts["kind"] == "loopback" else 8786
        address = f"tcp://{hosts['addr_a']}:{port}"
        try:
            sched_log = tmp_path / "scheduler.log"
            sched = _start(_in(hosts["a"], [DASK, "scheduler", "--host", str(hosts["addr_a"]), "--port", str(port),
                                            "--no-dashboard", "--no-show"]), sched_log)
            procs.append(sched)
            _wait_for(sched_log, b"Scheduler at", sched)
            workers = []
            for name, ns, host in (("w1", hosts["a"], hosts["addr_a"]), ("w2", hosts["b"], hosts["addr_b"])):
                log = tmp_path / f"{name}.log"
                w = _start(_in(ns, [DASK, "worker", address, "--name", name, "--nthreads", "1", "--no-nanny",
                                    "--no-dashboard", "--host", str(host)]), log)
                procs.append(w)
                workers.append((w, log))
            for w, log in workers:
                _wait_for(log, b"Registered to", w)
            out = tmp_path / "far"
            cmd = [sys.executable, "-m", "relnav", "montecarlo", "configs/spin_x.toml", "--trials", str(TRIALS),
                   "--out", str(out), "--scheduler", address, "--quiet", *SET]
            with open(tmp_path / "campaign.log", "wb") as f:
                campaign = subprocess.Popen(_in(hosts["b"], cmd), stdout=f, stderr=subprocess.STDOUT, cwd=REPO)
            # kill worker 2 (the other host) by pid once the campaign is under way
            deadline = time.monotonic() + 120
            while len(_trial_files(out)) < 4:
                assert campaign.poll() is None, (tmp_path / "campaign.log").read_text()[-3000:]
                assert time.monotonic() < deadline, "the campaign did not start"
                time.sleep(0.02)
            victim = workers[1][0]
            os.kill(victim.pid, signal.SIGKILL)
            victim.wait(10)
            done_at_kill = len(_trial_files(out))
            assert done_at_kill < TRIALS, "the campaign ended before the kill: nothing was shown"
            rc = campaign.wait(300)
            text = (tmp_path / "campaign.log").read_text()
            assert rc == 0, text[-3000:]
            assert f"{TRIALS} trials run now (0 reused)" in text, text[-2000:]
            assert workers[0][0].poll() is None, "the surviving worker is still up"
            w2_log = workers[1][1].read_text()
            assert "Starting Worker" in w2_log and hosts["addr_b"] in w2_log, w2_log[-2000:]
        finally:
            if campaign is not None and campaign.poll() is None:
                stop_process(campaign)
            for p in reversed(procs):
                if p.poll() is None:
                    stop_process(p)
        for p in procs:
            assert p.poll() is not None

    # the same seeds on a local cluster: identical trial files and tables
    local = tmp_path / "local"
    p = subprocess.run([sys.executable, "-m", "relnav", "montecarlo", "configs/spin_x.toml", "--trials", str(TRIALS),
                        "--out", str(local), "--workers", "2", "--quiet", *SET], cwd=REPO, capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-3000:]
    far_files, local_files = _trial_files(out), _trial_files(local)
    assert [f.name for f in far_files] == [f.name for f in local_files] and len(far_files) == TRIALS
    for a, b in zip(far_files, local_files):
        with np.load(a) as za, np.load(b) as zb:
            assert za.files == zb.files
            for k in za.files:
                np.testing.assert_array_equal(za[k], zb[k], err_msg=f"{a.name}: {k}")
    sa = json.loads((out / "summary.json").read_text())
    sb = json.loads((local / "summary.json").read_text())
    assert sa["tables"] == sb["tables"]
    assert sa["campaign"]["workers"] == f"scheduler {address}"
