"""Two hosts: the estimator and a router in one network namespace, the simulator in another,
joined only by a veth pair with link-local addresses. The test creates and removes the
namespaces itself; it skips (saying why) only where the machine forbids network namespaces."""

from __future__ import annotations

import os
import subprocess

import numpy as np
import pytest

from relnav import bus
from bus_support import bus_command, require_estimator, start_router, stop_process, veth_namespaces, white_pose_stream
from conftest import SPHERES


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
    # the poses as a replay log (docs/data-format.md) and the filter settings as a scenario
    sig = np.sqrt(np.diagonal(stream.cov, axis1=1, axis2=2))
    cols = {"t_s": stream.t_s} | {c: stream.r_m[:, i] for i, c in enumerate(("rx", "ry", "rz"))}
    cols |= {c: stream.q[:, i] for i, c in enumerate(("qw", "qx", "qy", "qz"))}
    cols |= {f"sigma_{c}": sig[:, i] for i, c in enumerate(("rx", "ry", "rz", "thx", "thy", "thz"))}
    lines = [",".join(cols)] + [",".join(repr(float(v[k])) for v in cols.values()) for k in range(n)]
    (tmp_path / "poses.csv").write_text("\n".join(lines) + "\n")
    (tmp_path / "setup.toml").write_text(
        f"[body]\nmass_kg = {SPHERES.mass_kg}\ninertia_kg_m2 = {np.asarray(SPHERES.inertia_kg_m2).tolist()}\n"
        "[filter]\nforce_psd_n2_s = [1e-8, 1e-8, 1e-8]\ntorque_psd_n2m2_s = [1e-10, 1e-10, 1e-10]\n")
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
                "replay", str(tmp_path / "poses.csv"), "--config", str(tmp_path / "setup.toml"),
                "--connect", router_ep, "--mode", "client", "--target", "far",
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

    # The same log replayed in-process (relnav replay's filters) gives the same estimates, bit for bit.
    from relnav.replay import read_log
    from relnav.replay_run import replay
    from relnav.scenario import load_scenario

    local = replay(load_scenario(tmp_path / "setup.toml"), read_log(tmp_path / "poses.csv"))
    for f in ("mekf", "ukf"):
        assert np.all(np.isfinite(far[f"{f}_states"])), f"{f}: every pose answered"
        states = np.column_stack([local[f"{f}_{s}"] for s in ("rx", "ry", "rz", "vx", "vy", "vz", "qw", "qx", "qy", "qz",
                                                              "wx", "wy", "wz")])
        assert np.array_equal(far[f"{f}_states"], states), f"{f}: states differ across hosts"
