"""The soak benchmark's load generator (``target/release/relnav-loadgen``) against the real
estimator through a real router on loopback, plain TCP and secure (mutual TLS on QUIC, the
router's ACL): every pose it sends must come back answered by both filters, nothing lost,
and its report must agree with the estimator's own final counters. The router is a Zenoh
session in router mode in this process; the estimator and the load generator are child
processes, stopped by pid whatever happens."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import numpy as np
import pytest

from relnav import bus, security
from bus_support import require_estimator, stop_process

LOADGEN = Path(__file__).resolve().parents[1] / "target" / "release" / "relnav-loadgen"


def require_loadgen() -> Path:
    if not LOADGEN.is_file():
        pytest.fail(f"{LOADGEN} is missing: `cargo build --release -p relnav-loadgen` builds it (scripts/setup.sh does)")
    return LOADGEN


def run_loadgen(args: list[str], tmp_path: Path, timeout_s: float = 60) -> tuple[subprocess.CompletedProcess[str], dict | None]:
    out = tmp_path / "loadgen.json"
    p = subprocess.Popen([str(require_loadgen()), *args, "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        so, se = p.communicate(timeout=timeout_s)
    finally:
        if p.poll() is None:
            stop_process(p)
    done = subprocess.CompletedProcess(p.args, p.returncode, so, se)
    return done, (json.loads(out.read_text()) if out.exists() else None)


def check_complete(res: dict, targets: int, poses_per_target: int, latency: np.ndarray) -> None:
    n = targets * poses_per_target
    assert res["poses"] == n and res["sent"] == n and res["skipped"] == 0, f"every due pose should go out: {res}"
    assert res["answered"] == n and res["answered_mekf"] == n and res["unanswered"] == 0, f"every pose should be answered by both filters: {res}"
    # The estimator's own final counters, through its end-of-run status.
    assert res["final_statuses"] == targets, f"every target should get its final status: {res}"
    assert (res["received"], res["lost"], res["missing"], res["rejected"]) == (n, 0, 0, 0), f"estimator counters: {res}"
    assert (res["duplicates"], res["unexpected"], res["put_errors"], res["filter_errors"]) == (0, 0, 0, 0), res
    assert res["estimator_outages"] == 0 and res["estimator_up_at_end"], res
    # The poses fit the filters' model (torque-free tumble, white noise of the stated
    # covariance): the UKF's normalised innovation squared averages its 6 degrees of
    # freedom. Over ~200 updates the mean has a standard deviation of about 0.25.
    assert 4.5 < res["ukf_mean_nis"] < 7.5, f"UKF mean NIS should be near 6, got {res['ukf_mean_nis']}"
    lat = res["latency_ms"]
    # No warm-up: every pose's latency is in the statistics and the file.
    assert lat["n"] == n and res["latency_all_ms"]["n"] == n and latency.size == n, f"one latency per pose: {lat['n']}, {latency.size} of {n}"
    assert 0 < lat["p50"] <= lat["p99"] <= lat["max"] < 5000, f"latencies should be ordered and positive: {lat}"
    # The JSON's percentiles are the exact ones of the latencies it wrote.
    assert abs(np.percentile(latency, 50) * 1e-3 - lat["p50"]) < 1e-3, (np.percentile(latency, 50), lat)


@pytest.mark.slow
def test_loadgen_plain_every_pose_answered(tmp_path):
    require_estimator()
    ep = bus.free_endpoint("tcp")
    with bus.Router([ep]), bus.EstimatorProcess(mode="client", connect=[ep], log_path=tmp_path / "estimator.log") as est:
        done, res = run_loadgen(["--connect", ep, "--targets", "2", "--rate-hz", "50", "--seconds", "2", "--name-prefix", "lg", "--warmup-s", "0",
                                 "--latency-out", str(tmp_path / "lat.f32")], tmp_path)
        assert done.returncode == 0 and res is not None, f"loadgen failed ({done.returncode}): {done.stderr[-2000:]}\n{est.log_text()[-2000:]}"
        assert est.alive(), est.log_text()[-2000:]
    check_complete(res, targets=2, poses_per_target=100, latency=np.fromfile(tmp_path / "lat.f32", dtype="<f4"))


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    return security.make_lab(tmp_path_factory.mktemp("lab"), identities=("camera", "estimator", "intruder"))


@pytest.mark.slow
def test_loadgen_secure_through_the_mtls_router(lab, tmp_path):
    """The camera's client config (mutual TLS on QUIC) through a router with the ACL: the
    load generator keeps to what the camera identity may do (put poses and control, read
    estimates, watch the estimator's liveliness), or nothing would come back."""
    require_estimator()
    ep = bus.free_endpoint(security.DEFAULT_TRANSPORT)
    router_cfg = security.write_config(tmp_path / "router.json5", security.router_config(lab, [ep]))
    est_cfg = security.write_config(tmp_path / "estimator.json5", security.client_config(lab, "estimator", [ep]))
    cam_cfg = security.write_config(tmp_path / "camera.json5", security.client_config(lab, "camera", [ep]))
    with bus.Router([ep], config_file=str(router_cfg)), bus.EstimatorProcess(
        mode="client", extra_args=["--zenoh-config", str(est_cfg)], log_path=tmp_path / "estimator.log"
    ) as est:
        done, res = run_loadgen(["--zenoh-config", str(cam_cfg), "--targets", "2", "--rate-hz", "50", "--seconds", "2", "--warmup-s", "0",
                                 "--latency-out", str(tmp_path / "lat.f32")], tmp_path)
        assert done.returncode == 0 and res is not None, f"loadgen failed ({done.returncode}): {done.stderr[-2000:]}\n{est.log_text()[-2000:]}"
        # A valid certificate with another identity sees no estimator (the ACL hides its
        # token): a one-line error and exit 1, within the setup timeout.
        bad_cfg = security.write_config(tmp_path / "intruder.json5", security.client_config(lab, "intruder", [ep]))
        (tmp_path / "intruder").mkdir()
        bad, bad_res = run_loadgen(["--zenoh-config", str(bad_cfg), "--targets", "1", "--seconds", "1", "--setup-timeout-s", "2"],
                                   tmp_path / "intruder", timeout_s=30)
        assert bad.returncode == 1 and bad_res is None, f"the intruder's loadgen should fail: {bad.returncode} {bad.stderr}"
        lines = bad.stderr.strip().splitlines()
        assert len(lines) == 1 and "no relnav estimator became ready" in lines[0], f"one clear line expected, got {bad.stderr!r}"
    check_complete(res, targets=2, poses_per_target=100, latency=np.fromfile(tmp_path / "lat.f32", dtype="<f4"))


def test_loadgen_bad_arguments_are_clap_errors(tmp_path):
    for args, what in ((["--targets", "0", "--connect", "tcp/127.0.0.1:1"], "--targets"),
                       (["--rate-hz", "0", "--connect", "tcp/127.0.0.1:1"], "--rate-hz"),
                       (["--targets", "1"], "--connect"),
                       (["--name-prefix", "bad/name", "--connect", "tcp/127.0.0.1:1"], "--name-prefix")):
        done, res = run_loadgen(args, tmp_path, timeout_s=10)
        assert done.returncode == 2 and res is None and what in done.stderr, f"{args}: exit {done.returncode}, stderr {done.stderr!r}"


def test_loadgen_without_a_router_fails_in_one_line(tmp_path):
    ep = bus.free_endpoint("tcp")  # nothing listens there
    done, res = run_loadgen(["--connect", ep, "--open-timeout-s", "0.5"], tmp_path, timeout_s=20)
    assert done.returncode == 1 and res is None, f"exit {done.returncode}: {done.stderr!r}"
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "cannot open the Zenoh session" in lines[0], f"one clear line expected, got {done.stderr!r}"


ATTACKER = LOADGEN.with_name("relnav-attacker")


@pytest.mark.slow
def test_attacker_beside_the_load_changes_nothing_but_its_own_counts(tmp_path):
    """The soak's hostile load (``relnav-attacker``) at 500 messages a second beside four
    legitimate targets: every legitimate pose is answered by both filters, nothing lost;
    the only trace in their counters is the attacker's wrong-run-id end-of-runs (refused,
    counted); the estimator survives every kind, including the 1 MB payloads."""
    require_estimator()
    if not ATTACKER.is_file():
        pytest.fail(f"{ATTACKER} is missing: `cargo build --release -p relnav-loadgen` builds it")
    ep = bus.free_endpoint("tcp")
    with bus.Router([ep]), bus.EstimatorProcess(mode="client", connect=[ep], log_path=tmp_path / "estimator.log") as est:
        attack_out = tmp_path / "attack.json"
        attacker = subprocess.Popen([str(ATTACKER), "--connect", ep, "--seconds", "4", "--rate-hz", "500", "--victim-prefix", "lg",
                                     "--victims", "4", "--out", str(attack_out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            done, res = run_loadgen(["--connect", ep, "--targets", "4", "--rate-hz", "50", "--seconds", "3", "--name-prefix", "lg",
                                     "--warmup-s", "0", "--latency-out", str(tmp_path / "lat.f32")], tmp_path)
            so, se = attacker.communicate(timeout=60)
        finally:
            if attacker.poll() is None:
                stop_process(attacker)
        assert attacker.returncode == 0, se[-2000:]
        assert done.returncode == 0 and res is not None, f"loadgen failed ({done.returncode}): {done.stderr[-2000:]}"
        assert est.alive(), est.log_text()[-2000:]
    attack = json.loads(attack_out.read_text())
    assert attack["messages"] > 1500 and attack["payloads_1mb"] >= 3 and attack["put_errors"] == 0, attack
    refused = res.pop("rejected")
    res["rejected"] = 0
    check_complete(res, targets=4, poses_per_target=150, latency=np.fromfile(tmp_path / "lat.f32", dtype="<f4"))
    # the legitimate runs overlapped most of the attack: the wrong-run-id end-of-runs aimed
    # at them while their runs were open are all they counted
    assert 0 < refused <= attack["wrong_run_shutdown"], (refused, attack)
