"""Faults with real processes on loopback: the estimator killed mid-run (restarted by the
simulator, or replaced by another process), the router restarted, the simulator killed.
Each run must finish, report its gap and count what was lost, with every wait bounded.
(A link cut between network namespaces is in test_faults_netns.py.)"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav import bus
from bus_support import default_setup, require_estimator, white_pose_stream

ROOT = Path(__file__).resolve().parents[1]


def in_process(kind: str, s: bus.PoseStream, st: bus.FilterSetup, *, first_measurement: bool = False, omega0=None) -> dict:
    args = dict(max_dt_s=st.max_substep_s)
    if first_measurement:
        args.update(omega0_b_rad_s=np.asarray(omega0, dtype=float))
    else:
        args.update(x0=st.x0, t0_s=st.t0_s)
    return relnav.run_filter(
        kind, s.t_s, s.r_m, s.q, s.cov, st.mass_kg, st.inertia_kg_m2, st.force_psd_n2_s, st.torque_psd_n2m2_s, st.p0, **args
    )


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.shape == b.shape and np.array_equal(np.ascontiguousarray(a).view(np.uint64), np.ascontiguousarray(b).view(np.uint64))


#: real processes killed and restarted mid-run, real-time pacing: 3-5 s each
pytestmark = pytest.mark.slow


def received_set(run: bus.BusRun, n: int) -> tuple[np.ndarray, int]:
    """The poses the estimator (one process, one run) processed: every answered pose, plus
    the poses whose answers were lost on the way back. Those show as jumps of the
    estimator's own ``received`` counter between consecutive answers; since a link is FIFO,
    they are the first unanswered poses after the last answer before the jump. Returns the
    indices and how many answers were lost."""
    tr = run.tracks["ukf"]
    got = list(tr.seq)
    out = set(got)
    lost_answers = 0
    for (a, ra), (b, rb) in zip(zip(tr.seq, tr.estimator_received), zip(tr.seq[1:], tr.estimator_received[1:])):
        m = int(rb - ra - 1)
        if m > 0:
            lost_answers += m
            out.update(range(a + 1, a + 1 + m))
            assert a + 1 + m <= b, f"estimator received {m} poses between answers {a} and {b}: more than were sent"
    return np.array(sorted(out)), lost_answers


@pytest.mark.parametrize("policy", ["restart", "wait"])
def test_estimator_killed_mid_run_is_replaced_and_the_run_reports_the_gap(tmp_path, policy):
    """SIGKILL the estimator 1 s into a real-time run (100 Hz). ``restart``: the simulator
    starts it again itself; ``wait``: another estimator process appears on its own. The new
    one is configured again, initialises from the next measurement, and the run finishes
    with the gap reported: poses before it as in-process, poses after it as an in-process
    filter started from the first pose after the gap, the ones in between counted."""
    require_estimator()
    n = 400
    stream, _ = white_pose_stream(n, seed=31)
    setup = default_setup()
    ep = bus.tcp_endpoint()
    est = bus.EstimatorProcess(listen=[ep], log_path=tmp_path / "est.log")
    spare = bus.EstimatorProcess(listen=[ep], log_path=tmp_path / "spare.log")
    timers: list[threading.Timer] = []

    def kill() -> None:
        os.kill(est.pid, signal.SIGKILL)
        if policy == "wait":  # a replacement comes up by itself half a second later
            t = threading.Timer(0.5, spare.start)
            timers.append(t)
            t.start()

    try:
        est.start()
        with bus.Bus(connect=[ep], on_estimator_loss=policy, restart=est.restart if policy == "restart" else None, recovery_timeout_s=20) as b:
            b.wait_for_estimator(timeout_s=20)
            t = threading.Timer(1.0, kill)
            timers.append(t)
            t.start()
            t0 = time.monotonic()
            run = b.run("t0", stream, setup, pace="realtime", timeout_s=15)
            took = time.monotonic() - t0
    finally:
        for t in timers:
            t.cancel()
        est.stop()
        spare.stop()

    assert (est.starts, spare.starts) == ((2, 0) if policy == "restart" else (1, 1)), "who served the second half"
    assert len(run.gaps) == 1, f"one outage, got {run.gaps}"
    gap = run.gaps[0]
    assert gap["kind"] == "estimator_replaced", gap
    a, r = gap["answered_up_to_at_loss"], gap["resumed_at_index"]
    assert 50 < a <= r < n, f"the kill lands a second into the run and the run goes on: {gap}"
    assert 0.1 < gap["duration_s"] < 15, gap
    ok = run.answered()
    assert ok[:a].all() and ok[r:].all(), "every pose before the loss and after the resume is answered"
    assert run.status["unanswered"] == int((~ok).sum()) == gap["unanswered"] == r - a, f"the gap's poses are counted: {run.status}"
    assert r - a > 10, f"a real-time camera does not wait: poses fell due during the outage ({r - a})"
    assert len(run.segments) == 2 and run.segments[1]["first_index"] == r and run.segments[1]["init"] == "first_measurement"
    first, second = run.segments[0]["status"], run.segments[1]["status"]
    assert first is None, "the killed estimator left no final status"
    assert (second["received"], second["rejected"], second["lost"], second["missing"]) == (n - r, 0, 0, 0), second
    assert took < 15, f"the run took {took:.1f} s"
    for f in ("mekf", "ukf"):
        tr = run.tracks[f]
        before, after = tr.seq < a, tr.seq >= r
        full = in_process(f, stream, setup)
        assert same_bits(tr.states[before], full["states"][:a]), f"{f}: estimates before the kill differ from in-process"
        rest = in_process(f, stream.slice(r), setup, first_measurement=True, omega0=run.segments[1]["omega0_b_rad_s"])
        assert same_bits(tr.states[after], rest["states"]), f"{f}: the new estimator differs from an in-process filter started at pose {r}"
        assert same_bits(tr.covariances[after], rest["covariances"])
        assert tr.initialised[after][0] and not tr.initialised[after][1:].any(), f"{f}: re-initialised from pose {r} only"
    om = np.asarray(run.segments[1]["omega0_b_rad_s"])
    mekf = run.tracks["mekf"]  # its own rows (a kill between one pose's MEKF and UKF answers leaves one more MEKF row)
    assert np.allclose(om, mekf.states[mekf.seq < r][-1, 10:13]), "the rate prior: the newest MEKF estimate before the resume"


def test_router_restart_mid_run_resumes_and_counts_what_was_lost(tmp_path):
    """The router (every link goes through it) stops 1 s into a real-time run and comes back
    a second later on the same endpoint. Estimator and simulator reconnect by themselves;
    the estimator keeps its run (no re-initialisation) and counts the poses it never got as
    a sequence gap; the simulator counts the poses without an answer. The two accounts
    agree, and the estimates equal an in-process filter fed the poses the estimator got."""
    require_estimator()
    n = 400
    stream, _ = white_pose_stream(n, seed=32)
    setup = default_setup()
    ep = bus.tcp_endpoint()
    router = bus.Router([ep])
    timers: list[threading.Timer] = []

    def restart_router() -> None:
        router.close()
        time.sleep(1.0)
        router.open()

    try:
        router.open()
        with bus.EstimatorProcess(mode="client", connect=[ep], log_path=tmp_path / "est.log") as est:
            with bus.Bus(mode="client", connect=[ep], on_estimator_loss="wait", recovery_timeout_s=20) as b:
                b.wait_for_estimator(timeout_s=20)
                t = threading.Timer(1.0, restart_router)
                timers.append(t)
                t.start()
                run = b.run("t0", stream, setup, pace="realtime", timeout_s=15)
            assert est.alive(), "the estimator rides out the router restart"
            log = est.log_text()
    finally:
        for t in timers:
            t.cancel()
            t.join(10)
        router.close()

    assert log.count(" ready ") == 1, "the same estimator process throughout"
    assert len(run.gaps) >= 1 and all(g["kind"] == "estimator_back" for g in run.gaps), run.gaps
    assert len(run.segments) == 1, "the same run goes on"
    st = run.status
    got, answers_lost = received_set(run, n)
    assert st["lost"] > 20, f"a second without a router loses poses, and they are counted: {st}"
    # The estimator's account: every pose it did not get is a sequence gap (those never
    # sent while the router was away, and those sent into the dying link).
    assert st["lost"] == st["skipped"] + st["missing"], f"lost = skipped + missing: {st}"
    assert st["received"] == len(got), f"the estimator received {st['received']}, the answers show {len(got)}"
    # The simulator's account: no answer for those, nor for the poses whose answers died.
    assert st["unanswered"] == st["lost"] + answers_lost, f"unanswered = lost + answers lost ({answers_lost}): {st}"
    assert run.answered()[run.gaps[-1]["resumed_at_index"] :].all(), "every pose after the last gap is answered"
    for f in ("mekf", "ukf"):
        tr = run.tracks[f]
        assert not tr.initialised.any(), f"{f}: no re-initialisation after a router restart"
        sub = bus.PoseStream(stream.t_s[got], stream.r_m[got], stream.q[got], stream.cov[got])
        ref = in_process(f, sub, setup)
        answered_rows = np.isin(got, tr.seq)
        assert same_bits(tr.states, ref["states"][answered_rows]), f"{f}: estimates differ from in-process on the poses received"


REPLAY_SETUP = {
    "force_psd_n2_s": 1e-8,
    "torque_psd_n2m2_s": 1e-10,
}


def write_replay_inputs(tmp_path: Path, n: int, seed: int) -> tuple[Path, Path]:
    """The poses of :func:`white_pose_stream` as a replay log (``docs/data-format.md``:
    observer axes, σ columns, every float exact) and the filter settings as a scenario
    TOML, for ``python -m relnav.bus replay LOG --config TOML``. Returns both paths."""
    import logsim_support as ls

    stream, _ = white_pose_stream(n, seed=seed)
    setup = default_setup()
    sig = np.sqrt(np.diagonal(stream.cov, axis1=1, axis2=2))
    cols = ls.pose_columns(stream.t_s, stream.r_m, stream.q)
    cols |= {f"sigma_{c}": sig[:, i] for i, c in enumerate(("rx", "ry", "rz", "thx", "thy", "thz"))}
    log = ls.write_log(tmp_path / "poses.csv", cols)
    cfg = tmp_path / "setup.toml"
    psd = {k: [v] * 3 for k, v in REPLAY_SETUP.items()}
    cfg.write_text(f"[body]\nmass_kg = {setup.mass_kg}\ninertia_kg_m2 = {np.asarray(setup.inertia_kg_m2).tolist()}\n"
                   f"[filter]\nforce_psd_n2_s = {psd['force_psd_n2_s']}\ntorque_psd_n2m2_s = {psd['torque_psd_n2m2_s']}\n")
    return log, cfg


def wait_for_log(est: bus.EstimatorProcess, text: str, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while text not in est.log_text():
        assert est.alive(), f"estimator exited:\n{est.log_text()[-2000:]}"
        assert time.monotonic() < deadline, f"{text!r} not in the estimator's log within {timeout_s} s:\n{est.log_text()[-2000:]}"
        time.sleep(0.05)


def test_simulator_killed_the_estimator_keeps_running_and_the_target_times_out(tmp_path):
    """The simulator (a separate process replaying poses in real time) is SIGKILLed mid-run.
    The estimator stays up; after its configured silence (--state-timeout-s 1.5) it closes
    the target's run, publishes the final status and forgets the target, which frees its
    slot (--max-targets 1) for the next simulator's target."""
    require_estimator()
    n = 1000  # 10 s in real time: killed long before the end
    poses, cfg = write_replay_inputs(tmp_path, n, seed=33)
    ep = bus.tcp_endpoint()
    est = bus.EstimatorProcess(listen=[ep], log_path=tmp_path / "est.log", extra_args=["--state-timeout-s", "1.5", "--max-targets", "1"])
    sim = None
    statuses: list[dict] = []
    try:
        est.start()
        with bus.Bus(connect=[ep]) as monitor:
            monitor.wait_for_estimator(timeout_s=20)
            from relnav import _relnav as w

            sub = monitor.session.declare_subscriber("relnav/doomed/estimate/status", lambda s: statuses.append(w.wire_decode(s.payload.to_bytes())))
            sim = subprocess.Popen(
                [sys.executable, "-m", "relnav.bus", "replay", str(poses), "--config", str(cfg), "--connect", ep,
                 "--mode", "peer", "--target", "doomed", "--out", str(tmp_path / "x"), "--no-figures", "--pace", "realtime", "--timeout", "20"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            )
            wait_for_log(est, "configured target=doomed", 30)
            time.sleep(1.0)  # about 100 poses in
            os.kill(sim.pid, signal.SIGKILL)
            sim.wait(10)
            t_kill = time.monotonic()
            deadline = t_kill + 10
            while not any(s["phase"] == "finished" for s in statuses):
                assert time.monotonic() < deadline, f"no final status after the silence: {statuses}"
                time.sleep(0.05)
            silent_for = time.monotonic() - t_kill
            assert est.alive(), "the estimator keeps running without its simulator"
            # The slot is free again: a new target runs on the same estimator.
            stream, _ = white_pose_stream(50, seed=34)
            run = monitor.run("next", stream, default_setup(), timeout_s=10)
            sub.undeclare()
        assert est.alive()
    finally:
        if sim is not None and sim.poll() is None:
            sim.kill()
            sim.wait(10)
        est.stop()
    fin = [s for s in statuses if s["phase"] == "finished"][0]
    assert 50 < fin["received"] < n, f"the final status counts what arrived before the simulator died: {fin}"
    assert 1.4 < silent_for < 5.0, f"closed {silent_for:.2f} s after the last pose, the timeout is 1.5 s"
    assert run.status["received"] == 50 and run.status["missing"] == 0, run.status
    log = est.log_text()
    assert "longer than the state timeout: run closed" in log, log[-2000:]
    assert "expired_targets=1" in log, "the forgotten target is counted"
    assert not (tmp_path / "x").exists(), "a killed replay leaves no output directory (only its staging, cleaned by the next)"
