"""Shared helpers of the bus tests: a real estimator process on loopback, a connected bus,
a small synthetic pose stream, and two network namespaces joined by a veth pair. Every
process started here is stopped by pid; every namespace made here is removed."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Iterator

import numpy as np
import pytest

from conftest import SPHERES
from relnav import bus


def require_estimator() -> Path:
    """The built estimator binary, or a test failure that says how to build it (never a skip:
    scripts/setup.sh builds it, so its absence is a real problem)."""
    try:
        return bus.find_estimator()
    except bus.BusError as e:
        pytest.fail(str(e))


@contextlib.contextmanager
def running_estimator(log_dir: Path, name: str = "estimator", **kw) -> Iterator[tuple[bus.EstimatorProcess, str]]:
    """An estimator listening on a free loopback port; yields (process, endpoint). The
    process is stopped (SIGTERM, then SIGKILL) on the way out, whatever happened."""
    require_estimator()
    ep = bus.tcp_endpoint("127.0.0.1")
    est = bus.EstimatorProcess(listen=[ep], log_path=log_dir / f"{name}.log", **kw)
    est.start()
    try:
        yield est, ep
    finally:
        est.stop()


@contextlib.contextmanager
def connected_bus(ep: str, timeout_s: float = 20.0) -> Iterator[bus.Bus]:
    b = bus.Bus(connect=[ep]).open()
    try:
        b.wait_for_estimator(timeout_s=timeout_s)
        yield b
    finally:
        b.close()


def white_pose_stream(n: int, dt_s: float = 0.01, seed: int = 1) -> tuple[bus.PoseStream, np.ndarray]:
    """Poses of a torque-free tumble (relnav.propagate truth) with white position and
    attitude noise; returns the stream and the truth rows at the image times."""
    import relnav
    from relnav import quat

    x0 = np.array([1.0, 0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.1, -0.02, -0.0001])
    truth = relnav.propagate(x0, dt_s, n, SPHERES.mass_kg, SPHERES.inertia_kg_m2)[1:]
    rng = np.random.default_rng(seed)
    sig_r, sig_th = 1e-3, 1e-2
    r = truth[:, 0:3] + sig_r * rng.standard_normal((n, 3))
    dq = quat.quat_from_rotvec(sig_th * rng.standard_normal((n, 3)))
    q = quat.quat_mul(truth[:, 6:10], dq)
    cov = np.tile(np.diag([sig_r**2] * 3 + [sig_th**2] * 3), (n, 1, 1))
    t = dt_s * np.arange(1, n + 1)
    return bus.PoseStream(t_s=t, r_m=r, q=q, cov=cov), truth


#: The tumble of :func:`white_pose_stream` and :func:`observer_stream`.
X0_TUMBLE = np.array([1.0, 0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.1, -0.02, -0.0001])
#: 1-σ of the observer-frame camera of :func:`observer_stream`: position (m), roll about the
#: line of sight (observer x), two tilts (rad)
SD_OBS = np.array([1e-4, 1e-4, 1e-4, 4e-5, 1e-3, 1e-3])


def observer_stream(n: int = 400, seed: int = 3, degenerate: range = range(0)):
    """A torque-free tumble measured with noise drawn in observer axes
    (``q_true = exp(dθ_o) ⊗ q_meas``, ``r_true = r_meas + e_r``), the covariance handed out in
    those axes; rows in ``degenerate`` report a roll variance of 1e-24 (the range going to
    ~0, which breaks the filters' update). Returns ``t, r, q, cov, truth``."""
    import relnav
    from relnav import quat

    truth = relnav.propagate(X0_TUMBLE, 0.01, n, SPHERES.mass_kg, SPHERES.inertia_kg_m2)[1:]
    rng = np.random.default_rng(seed)
    e = SD_OBS * rng.standard_normal((n, 6))
    r = truth[:, 0:3] - e[:, 0:3]
    q = quat.quat_mul(quat.quat_from_rotvec(-e[:, 3:6]), truth[:, 6:10])
    cov = np.tile(np.diag(SD_OBS**2), (n, 1, 1))
    for k in degenerate:
        cov[k, 3, 3] = 1e-24
    return 0.01 * np.arange(1, n + 1), r, q, cov, truth


def default_setup(**kw) -> bus.FilterSetup:
    x0 = np.array([1.0, 0.0, 0.0, -0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.1, -0.02, -0.0001])
    p0 = np.diag([1e-4] * 3 + [1e-3] * 3 + [1e-3] * 3 + [1e-4] * 3)
    args = dict(mass_kg=SPHERES.mass_kg, inertia_kg_m2=SPHERES.inertia_kg_m2, force_psd_n2_s=1e-8, torque_psd_n2m2_s=1e-10, x0=x0, p0=p0)
    args.update(kw)
    return bus.FilterSetup(**args)


def ip(*args: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=30, check=check)


@contextlib.contextmanager
def veth_namespaces(prefix: str) -> Iterator[dict[str, str]]:
    """Namespaces A and B joined by a veth pair on a /30 of link-local addresses
    (169.254.N.1 in A, .2 in B), removed afterwards whatever happened. Skips only where the
    machine forbids network namespaces."""
    tag = uuid.uuid4().hex[:6]
    a, b = f"{prefix}-a-{tag}", f"{prefix}-b-{tag}"
    va, vb = f"{prefix}a{tag}", f"{prefix}b{tag}"
    subnet = 1 + int(tag, 16) % 250
    addr_a, addr_b = f"169.254.{subnet}.1", f"169.254.{subnet}.2"
    try:
        made = ip("netns", "add", a, check=False)
    except FileNotFoundError:
        pytest.skip("the `ip` command (iproute2) is not installed")
    if made.returncode != 0:
        pytest.skip(f"this machine does not allow network namespaces (`ip netns add` failed: {made.stderr.strip()})")
    try:
        ip("netns", "add", b)
        ip("link", "add", va, "type", "veth", "peer", "name", vb)
        ip("link", "set", va, "netns", a)
        ip("link", "set", vb, "netns", b)
        for ns, dev, addr in ((a, va, addr_a), (b, vb, addr_b)):
            ip("-n", ns, "addr", "add", f"{addr}/30", "dev", dev)
            ip("-n", ns, "link", "set", dev, "up")
            ip("-n", ns, "link", "set", "lo", "up")
        yield {"a": a, "b": b, "dev_a": va, "dev_b": vb, "addr_a": addr_a, "addr_b": addr_b}
    finally:
        for ns in (a, b):
            ip("netns", "del", ns, check=False)
        left = ip("netns", "list", check=False).stdout
        assert a not in left and b not in left, f"namespaces not removed: {left}"


def stop_process(p: subprocess.Popen) -> None:
    """Stop a process this test started, by pid: SIGTERM, then SIGKILL after 10 s."""
    p.terminate()
    try:
        p.wait(10)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(10)


def bus_command(*args: str, netns: str | None = None) -> list[str]:
    """``python -m relnav.bus ARGS`` with this interpreter, inside ``netns`` if given."""
    cmd = [sys.executable, "-m", "relnav.bus", *args]
    return ["ip", "netns", "exec", netns, *cmd] if netns else cmd


def start_router(listen: str, log_path: Path, *, zenoh_config: Path | None = None, netns: str | None = None,
                 timeout_s: float = 30.0) -> subprocess.Popen:
    """A router process (``python -m relnav.bus router``) listening on ``listen``, its output
    in ``log_path``; returns once it logs that it listens. If it exits or does not listen
    within ``timeout_s``, it is stopped and a RuntimeError carries its log."""
    args = ["router", "--listen", listen] + (["--zenoh-config", str(zenoh_config)] if zenoh_config else [])
    with open(log_path, "wb") as log:  # the child keeps its own descriptor
        p = subprocess.Popen(bus_command(*args, netns=netns), stdout=log, stderr=subprocess.STDOUT,
                             env=dict(os.environ, PYTHONUNBUFFERED="1"))
    deadline = time.monotonic() + timeout_s
    while b"listening" not in log_path.read_bytes():
        if p.poll() is not None or time.monotonic() > deadline:
            stop_process(p)
            raise RuntimeError(f"router on {listen} did not start listening: {log_path.read_text(errors='replace')}")
        time.sleep(0.05)
    return p
