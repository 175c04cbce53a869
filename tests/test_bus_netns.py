"""Two hosts: the estimator and a router in one network namespace, the simulator in another,
joined only by a veth pair with link-local addresses. The test creates and removes the
namespaces itself; it skips (saying why) only where the machine forbids network namespaces."""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest

from relnav import bus
from bus_support import (
    bus_command, connected_bus, default_setup, require_estimator, running_estimator, start_router, stop_process, veth_namespaces,
    white_pose_stream,
)


@pytest.fixture
def two_hosts():
    """Namespaces A (169.254.N.1) and B (169.254.N.2) on a /30 veth link; removed afterwards."""
    with veth_namespaces("rnv") as hosts:
        yield hosts


@pytest.mark.slow
def test_estimator_and_simulator_on_two_hosts_through_a_router(two_hosts, tmp_path):
    require_estimator()
    n = 400
    stream, _ = white_pose_stream(n, seed=5)
    setup = default_setup()
    np.savez(tmp_path / "poses.npz", t_s=stream.t_s, r_m=stream.r_m, q=stream.q, cov=stream.cov)
    cfg = {
        "mass_kg": setup.mass_kg,
        "inertia_kg_m2": np.asarray(setup.inertia_kg_m2).tolist(),
        "force_psd_n2_s": setup.force_psd_n2_s,
        "torque_psd_n2m2_s": setup.torque_psd_n2m2_s,
        "x0": np.asarray(setup.x0).tolist(),
        "p0": np.asarray(setup.p0).tolist(),
    }
    (tmp_path / "setup.json").write_text(json.dumps(cfg))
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
                "replay", "--connect", router_ep, "--mode", "client", "--target", "far",
                "--poses", str(tmp_path / "poses.npz"), "--setup", str(tmp_path / "setup.json"),
                "--out", str(tmp_path / "far.npz"), "--timeout", "30", "--shutdown", netns=b,
            ),
            capture_output=True, text=True, timeout=120, env=env,
        )
        assert sim.returncode == 0, f"simulator side failed:\n{sim.stdout}\n{sim.stderr}\nestimator log:\n{est.log_text()[-3000:]}"
        assert est.wait(15) == 0, f"estimator did not stop cleanly:\n{est.log_text()[-3000:]}"
    finally:
        est.stop()
        stop_process(router)

    far = bus.load_run_file(tmp_path / "far.npz")
    st = far["status"]
    assert (st["received"], st["rejected"], st["lost"], st["missing"]) == (n, 0, 0, 0), f"status across hosts: {st}"
    assert "far" in est.log_text() and "mode=Client" in est.log_text()

    # The same poses through a loopback peer-to-peer bus give the same estimates, bit for bit.
    with running_estimator(tmp_path, "local") as (_, ep):
        with connected_bus(ep) as bl:
            local = bl.run("near", stream, setup)
    for f in ("mekf", "ukf"):
        assert np.array_equal(far[f"{f}_seq"], np.arange(n)), f"{f}: every pose answered once"
        assert np.array_equal(far[f"{f}_states"], local.tracks[f].states), f"{f}: states differ across hosts"
        assert np.array_equal(far[f"{f}_covariances"], local.tracks[f].covariances), f"{f}: covariances differ"
