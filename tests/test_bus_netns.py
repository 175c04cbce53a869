"""Two hosts: the estimator and a router in one network namespace, the simulator in another,
joined only by a veth pair with link-local addresses. The test creates and removes the
namespaces itself; it skips (saying why) only where the machine forbids network namespaces."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from relnav import bus
from bus_support import bus_command, require_estimator, running_estimator, start_router, stop_process, veth_namespaces
from test_faults import write_replay_inputs


@pytest.fixture
def two_hosts():
    """Namespaces A (169.254.N.1) and B (169.254.N.2) on a /30 veth link; removed afterwards."""
    with veth_namespaces("rnv") as hosts:
        yield hosts


@pytest.mark.slow
def test_estimator_and_simulator_on_two_hosts_through_a_router(two_hosts, tmp_path):
    require_estimator()
    n = 400
    poses, cfg = write_replay_inputs(tmp_path, n, seed=5)  # a replay log and a scenario
    router_ep = f"tcp/{two_hosts['addr_a']}:7447"
    a, b = two_hosts["a"], two_hosts["b"]

    env = dict(os.environ, PYTHONUNBUFFERED="1")
    # The estimator retries until the router listens; start the router first anyway, so
    # that a router that cannot start fails here with its log.
    router = start_router(router_ep, tmp_path / "router.log", netns=a)
    est = bus.EstimatorProcess(mode="client", connect=[router_ep], netns=a, log_path=tmp_path / "estimator.log",
                               extra_args=["--allow-remote-shutdown"])  # the replay's --shutdown stops it
    sim = None
    try:
        est.start()
        sim = subprocess.run(
            bus_command(
                "replay", str(poses), "--config", str(cfg), "--connect", router_ep, "--mode", "client", "--target", "far",
                "--out", str(tmp_path / "far"), "--no-figures", "--timeout", "30", "--shutdown", netns=b,
            ),
            capture_output=True, text=True, timeout=120, env=env,
        )
        assert sim.returncode == 0, f"simulator side failed:\n{sim.stdout}\n{sim.stderr}\nestimator log:\n{est.log_text()[-3000:]}"
        assert est.wait(15) == 0, f"estimator did not stop cleanly:\n{est.log_text()[-3000:]}"
    finally:
        est.stop()
        stop_process(router)

    far = bus.load_run_file(tmp_path / "far")
    st = far["status"]
    assert (st["received"], st["rejected"], st["lost"], st["missing"]) == (n, 0, 0, 0), f"status across hosts: {st}"
    assert "far" in est.log_text() and "mode=Client" in est.log_text()

    # The same log through a loopback peer-to-peer bus gives the same estimates, bit for bit.
    with running_estimator(tmp_path, "local") as (_, ep):
        near = subprocess.run(bus_command("replay", str(poses), "--config", str(cfg), "--connect", ep, "--mode", "peer",
                                          "--target", "near", "--out", str(tmp_path / "near"), "--no-figures"),
                              capture_output=True, text=True, timeout=120)
    assert near.returncode == 0, near.stderr
    local = bus.load_run_file(tmp_path / "near")
    for f in ("mekf", "ukf"):
        assert np.array_equal(far[f"{f}_seq"], np.arange(n)), f"{f}: every pose answered once"
        assert np.array_equal(far[f"{f}_states"], local[f"{f}_states"]), f"{f}: states differ across hosts"
        assert np.array_equal(far[f"{f}_covariances"], local[f"{f}_covariances"]), f"{f}: covariances differ"

    # ... and so does relnav replay in-process: run.parquet column by column.
    from relnav.replay import read_log
    from relnav.replay_run import replay
    from relnav.runs import read_parquet
    from relnav.scenario import load_scenario

    inproc = replay(load_scenario(cfg), read_log(poses))
    table = read_parquet(tmp_path / "far" / "run.parquet")
    assert list(table) == list(inproc)
    for col, v in inproc.items():
        assert np.array_equal(table[col], v, equal_nan=v.dtype.kind == "f"), f"run.parquet column {col} differs"
