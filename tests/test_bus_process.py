"""The estimator process on loopback: readiness, clean exits, bad arguments, refused
configurations, several targets at once, and an estimator that dies mid-run."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time

import numpy as np
import pytest

from relnav import bus
from bus_support import connected_bus, default_setup, require_estimator, running_estimator, white_pose_stream


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_ready_then_clean_exit_on_signal(tmp_path, sig):
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b:
            assert b.estimators() == ["0"], "the liveliness token names the estimator"
        os.kill(est.pid, sig)
        code = est.wait(10)
        assert code == 0, f"exit code {code} after {sig.name}; log:\n{est.log_text()[-2000:]}"
        log = est.log_text()
        assert "stopped cleanly" in log and "reason=Signal" in log, log[-2000:]


def test_end_of_run_can_stop_the_estimator_when_allowed(tmp_path):
    stream, _ = white_pose_stream(30)
    with running_estimator(tmp_path, extra_args=["--allow-remote-shutdown"]) as (est, ep):
        with connected_bus(ep) as b:
            run = b.run("t0", stream, default_setup(), shutdown=True)
        assert run.status["phase"] == "finished" and run.status["received"] == 30
        assert "shutdown_refused" not in run.status
        assert est.wait(10) == 0
        assert "reason=EndOfRun" in est.log_text()


def test_without_allow_remote_shutdown_the_end_of_run_is_answered_and_the_estimator_stays(tmp_path):
    stream, _ = white_pose_stream(30)
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b:
            run = b.run("t0", stream, default_setup(), shutdown=True)
            assert run.status["phase"] == "finished" and run.status["received"] == 30
            assert run.status["shutdown_refused"] is True
            assert run.status["rejected_by_reason"] == {"shutdown_not_allowed": 1}
            time.sleep(0.5)
            assert est.alive()
            again = b.run("t0", stream, default_setup())  # still serving
        assert again.status["received"] == 30


@pytest.mark.parametrize(
    "args, message",
    [
        (["--prefix", "relnav/*"], "--prefix"),
        (["--target", "a/b"], "--target"),
        (["--end-of-run-wait-s=-1"], "--end-of-run-wait-s"),
        (["--mode", "satellite"], "invalid value"),
    ],
)
def test_bad_arguments_exit_2_with_a_message(args, message):
    exe = require_estimator()
    p = subprocess.run([str(exe), *args], capture_output=True, text=True, timeout=30)
    assert p.returncode == 2, f"exit {p.returncode}: {p.stderr}"
    assert message in p.stderr, p.stderr


def test_missing_binary_is_a_clear_error(monkeypatch, tmp_path):
    monkeypatch.setenv(bus.ESTIMATOR_ENV, str(tmp_path / "nope"))
    with pytest.raises(bus.BusError, match="RELNAV_ESTIMATOR"):
        bus.find_estimator()


def test_no_estimator_is_a_timeout_not_a_hang():
    with bus.Bus(connect=[bus.tcp_endpoint()]) as b:
        t0 = time.monotonic()
        with pytest.raises(bus.BusError, match="no relnav estimator"):
            b.wait_for_estimator(timeout_s=1.0)
        assert time.monotonic() - t0 < 5.0


def test_refused_configuration_then_a_good_run(tmp_path):
    stream, _ = white_pose_stream(20)
    # Positive definite, so it passes the wire, but no body has I1 + I2 < I3.
    bad = default_setup(inertia_kg_m2=np.diag([0.01, 0.01, 0.03]))
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b:
            with pytest.raises(bus.BusError, match="refused the configuration"):
                b.run("t0", stream, bad, timeout_s=5.0)
            run = b.run("t0", stream, default_setup())
        assert run.status["received"] == 20 and len(run.tracks["ukf"].seq) == 20
        assert est.alive()
        assert "configuration refused" in est.log_text()


def test_several_targets_at_once_equal_their_single_runs(tmp_path):
    streams = {f"t{i}": white_pose_stream(60, seed=i)[0] for i in range(3)}
    setup = default_setup()
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b:
            together = b.run_many({t: (s, setup) for t, s in streams.items()}, window=8)
            alone = {t: b.run(t, s, setup) for t, s in streams.items()}
    for t in streams:
        for f in ("mekf", "ukf"):
            a, c = together[t].tracks[f], alone[t].tracks[f]
            assert np.array_equal(a.seq, np.arange(60)), f"{t}/{f}: every pose answered once"
            assert np.array_equal(a.states, c.states) and np.array_equal(a.covariances, c.covariances), (
                f"{t}/{f}: interleaving targets changed an estimate"
            )
        assert together[t].status["lost"] == 0 and together[t].status["missing"] == 0


def test_estimator_killed_mid_run_fails_fast(tmp_path):
    stream, _ = white_pose_stream(10000, dt_s=0.001)  # 10 s in real time
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b:
            killer = threading.Timer(1.0, lambda: os.kill(est.pid, signal.SIGKILL))
            killer.start()
            t0 = time.monotonic()
            try:
                with pytest.raises(bus.BusError, match="disappeared|timed out"):
                    b.run("t0", stream, default_setup(), pace="realtime", timeout_s=10.0)
            finally:
                killer.cancel()
            assert time.monotonic() - t0 < 15.0, "the run noticed the dead estimator"


def test_realtime_pacing_follows_simulated_time(tmp_path):
    # 200 poses 10 ms apart published at 4x real time: about 0.5 s of wall clock.
    stream, _ = white_pose_stream(200)
    with bus.estimator_bus(log_path=tmp_path / "est.log") as b:
        run = b.run("paced", stream, default_setup(), pace="realtime", speed=4.0)
    sent = (run.sent_ns - run.sent_ns[0]) * 1e-9
    want = (stream.t_s - stream.t_s[0]) / 4.0
    lag = sent - want
    assert lag.min() >= -1e-4, f"a pose went out {-lag.min() * 1e3:.2f} ms early"
    assert np.median(lag) < 2e-3, f"poses left {np.median(lag) * 1e3:.2f} ms late (median)"
    assert run.status["received"] == 200 and run.status["lost"] == 0 and run.status["missing"] == 0
    ref = run.as_run_filter("ukf")
    assert ref["states"].shape == (200, 13) and ref["updated"].all()


def test_through_a_python_router_on_loopback(tmp_path):
    """Estimator and simulator both clients of a router (a session in router mode)."""
    require_estimator()
    ep = bus.tcp_endpoint()
    stream, _ = white_pose_stream(100)
    with bus.Router([ep]):
        with bus.EstimatorProcess(mode="client", connect=[ep], log_path=tmp_path / "est.log") as est:
            with bus.Bus(mode="client", connect=[ep]) as b:
                b.wait_for_estimator()
                run = b.run("routed", stream, default_setup())
        assert "mode=Client" in est.log_text()
    assert run.status["received"] == 100 and run.status["missing"] == 0
    assert np.array_equal(run.tracks["mekf"].seq, np.arange(100))


def test_estimator_as_router_and_from_a_config_file(tmp_path):
    """`--mode router` makes the estimator the hub itself; `--zenoh-config` sets its endpoints."""
    ep = bus.tcp_endpoint()
    cfg = tmp_path / "zenoh.json5"
    cfg.write_text('{ listen: { endpoints: ["%s"] }, scouting: { multicast: { enabled: false } } }' % ep)
    stream, _ = white_pose_stream(50)
    with bus.EstimatorProcess(mode="router", extra_args=["--zenoh-config", str(cfg)], log_path=tmp_path / "est.log") as est:
        with bus.Bus(mode="client", connect=[ep]) as b:
            b.wait_for_estimator()
            run = b.run("hub", stream, default_setup())
        assert "mode=Router" in est.log_text()
    assert run.status["received"] == 50
