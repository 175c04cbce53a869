"""A link cut for 2 s between two network namespaces (the test makes and removes them):
router and estimator in A, the simulator in B, joined by one veth pair. During a real-time
run the B end of the link goes down for 2 s; with a 1 s lease the sessions notice, close,
and reconnect by themselves when the link is back; the run resumes and finishes, and the
poses lost in the gap are counted on both sides (the estimator's sequence gaps, the
simulator's unanswered poses)."""

from __future__ import annotations

import os
import subprocess
import time

import numpy as np
import pytest

from relnav import bus, security
from bus_support import bus_command, ip, require_estimator, start_router, stop_process, veth_namespaces
from test_faults import wait_for_log, write_replay_inputs


@pytest.fixture
def linked_namespaces():
    """Namespaces A and B on a /30 veth link (link-local addresses); removed afterwards,
    whatever happened. Skips only where the machine forbids network namespaces."""
    with veth_namespaces("rnf") as hosts:
        yield hosts


#: Short leases so that a 2 s cut ends the sessions (with Zenoh's default 10 s lease TCP
#: would simply retransmit after the cut and nothing would reconnect), quick retries.
FAST = {
    "transport": {"link": {"tx": {"lease": 1000, "keep_alive": 4}}},
    "connect": {"retry": bus.RECONNECT},
}


def config(mode: str, *, listen=(), connect=()) -> dict:
    c = {
        "mode": mode,
        "listen": {"endpoints": list(listen)},
        "connect": {"endpoints": list(connect)},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
    }
    return security._merge(c, FAST)


@pytest.mark.slow
def test_link_cut_for_2s_sessions_reconnect_the_run_resumes_and_losses_are_counted(linked_namespaces, tmp_path):
    require_estimator()
    ns = linked_namespaces
    n = 800  # 8 s in real time
    poses, cfg = write_replay_inputs(tmp_path, n, seed=35)
    ep = f"tcp/{ns['addr_a']}:7447"
    files = {}
    for name, c in {
        "router": config("router", listen=[ep]),
        "estimator": config("client", connect=[ep]),
        "simulator": config("client", connect=[ep]),
    }.items():
        files[name] = security.write_config(tmp_path / f"{name}.json5", c)
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    router = start_router(ep, tmp_path / "router.log", zenoh_config=files["router"], netns=ns["a"])
    est = bus.EstimatorProcess(mode="client", netns=ns["a"], log_path=tmp_path / "estimator.log", extra_args=["--zenoh-config", str(files["estimator"])])
    sim = None
    cut = {}
    try:
        est.start()
        sim_log = open(tmp_path / "sim.log", "wb")
        sim = subprocess.Popen(
            bus_command("replay", str(poses), "--config", str(cfg), "--connect", ep, "--mode", "client",
               "--zenoh-config", str(files["simulator"]), "--target", "far", "--out", str(tmp_path / "far"), "--no-figures",
               "--pace", "realtime", "--timeout", "20", "--on-estimator-loss", "wait", "--recovery-timeout", "30", netns=ns["b"]),
            stdout=sim_log, stderr=subprocess.STDOUT, env=env,
        )
        wait_for_log(est, "configured target=far", 60)
        time.sleep(1.5)
        cut["down"] = time.monotonic()
        ip("-n", ns["b"], "link", "set", "dev", ns["dev_b"], "down")
        time.sleep(2.0)
        ip("-n", ns["b"], "link", "set", "dev", ns["dev_b"], "up")
        cut["up"] = time.monotonic()
        code = sim.wait(60)
        sim_log.close()
        assert code == 0, f"the simulator did not finish:\n{(tmp_path / 'sim.log').read_text()[-3000:]}\nestimator:\n{est.log_text()[-3000:]}"
        assert est.alive(), "the estimator rides out the cut"
        log = est.log_text()
    finally:
        if sim is not None and sim.poll() is None:
            sim.kill()
            sim.wait(10)
        est.stop()
        stop_process(router)

    far = bus.load_run_file(tmp_path / "far")
    st = far["status"]
    gaps = st["gaps"]
    assert len(gaps) >= 1 and all(g["kind"] == "estimator_back" for g in gaps), f"the same estimator came back: {gaps}"
    assert log.count(" ready ") == 1 and len(st["segments"]) == 1, "one estimator process, one run, throughout"
    seq = far["ukf_seq"]
    recv = far["ukf_estimator_received"]
    answered = np.zeros(n, dtype=bool)
    answered[np.intersect1d(far["mekf_seq"], seq)] = True
    answers_lost = int(np.sum(np.maximum(np.diff(recv) - 1, 0)))
    assert st["lost"] > 50, f"2 s without a link at 100 Hz loses poses, and they are counted: {st}"
    assert st["lost"] == st["skipped"] + st["missing"], f"lost = skipped + missing: {st}"
    assert st["unanswered"] == int((~answered).sum()) == st["lost"] + answers_lost, f"unanswered = lost + answers lost ({answers_lost}): {st}"
    assert answered[gaps[-1]["resumed_at_index"]:].all(), "every pose after the link came back is answered"
    outage = sum(g["duration_s"] for g in gaps)
    assert 1.0 < outage < 10.0, f"the simulator saw the estimator gone for {outage:.2f} s (cut 2 s, lease 1 s)"
    # the replay starts the filters from the first pose (a log has no truth to start from):
    # that pose is the one initialisation; none after the cut
    init = far["ukf_initialised"]
    assert far["ukf_seq"][0] == 0 and init[0] and not init[1:].any(), "no re-initialisation: the estimator kept its run"
