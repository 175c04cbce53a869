"""Secure mode with real processes on loopback: mutual TLS on every link and the router's
access-control list. The router is a Zenoh session in router mode (this process), the
estimator the real binary (a client with the ``estimator`` certificate), the simulator a
``Bus`` (a client with the ``camera`` certificate); strangers are probed from child
processes (so that no probe can hang the test: each is killed by pid after its timeout)."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav import _relnav as w
from relnav import bus, security
from bus_support import default_setup, require_estimator, white_pose_stream

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    return security.make_lab(tmp_path_factory.mktemp("lab"), identities=("camera", "estimator", "intruder", "monitor"))


@pytest.fixture(scope="module")
def other_lab(tmp_path_factory):
    """Another CA, with certificates carrying the very identities the policy trusts."""
    return security.make_lab(tmp_path_factory.mktemp("other"), identities=("camera", "estimator"))


def open_router(lab, tmp_path, transport: str):
    """A router on a free ``quic/`` or ``tls/`` loopback endpoint with mutual TLS and the ACL
    (plus a read-only ``monitor`` identity)."""
    ep = bus.free_endpoint(transport)
    acl = security.acl_policy(readers=["monitor"])
    cfg = security.write_config(tmp_path / "router.json5", security.router_config(lab, [ep], acl=acl))
    return bus.Router([ep], config_file=str(cfg)).open(), ep


@pytest.fixture
def router(lab, tmp_path):
    """The default secure transport (QUIC; see docs/security.md for why not TLS)."""
    r, ep = open_router(lab, tmp_path, security.DEFAULT_TRANSPORT)
    try:
        yield ep
    finally:
        r.close()


def _session(lab, identity, ep):
    import zenoh

    return zenoh.open(zenoh.Config.from_json5(json.dumps(security.client_config(lab, identity, [ep]))))


PROBE = r"""
import json, sys, time, zenoh
cfg = json.loads(sys.argv[1])
out = {"opened": False, "samples": 0, "error": ""}
try:
    s = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
except Exception as e:
    out["error"] = str(e)[:300]
else:
    out["opened"] = True
    got = []
    sub = s.declare_subscriber("relnav/*/estimate/**", lambda x: got.append(1))
    time.sleep(float(sys.argv[2]))
    out["samples"] = len(got)
    s.close()
print(json.dumps(out))
"""


def probe_all(configs: dict[str, dict], listen_s: float = 0.5, timeout_s: float = 30.0) -> dict[str, dict]:
    """Try to open a session with each config, each in its own child process (started
    together); what each saw. A child still running after ``timeout_s`` is killed by pid."""
    procs = {
        name: subprocess.Popen([sys.executable, "-c", PROBE, json.dumps(c), str(listen_s)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for name, c in configs.items()
    }
    out = {}
    deadline = time.monotonic() + timeout_s
    try:
        for name, p in procs.items():
            try:
                so, se = p.communicate(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.kill()
                so, se = p.communicate(timeout=10)
                out[name] = {"opened": None, "error": "probe timed out", "stderr": se[-500:]}
                continue
            assert p.returncode == 0, f"probe {name} crashed: {se[-2000:]}"
            out[name] = json.loads(so.strip().splitlines()[-1])
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait(10)
    return out


def test_lab_certificates_name_identities_and_chain_to_the_ca(lab, other_lab):
    from cryptography import x509

    ca = x509.load_pem_x509_certificate(lab.ca.read_bytes())
    other_ca = x509.load_pem_x509_certificate(other_lab.ca.read_bytes())
    for name, cred in lab.credentials.items():
        info = security.certificate_info(cred.certificate)
        assert info["common_name"] == name == cred.identity, f"{name}: the common name is the identity, got {info}"
        assert info["client_auth"], f"{name}: every process connects with mutual TLS, so needs clientAuth: {info}"
        assert info["server_auth"] == (name == "router"), f"{name}: only the router listens (serverAuth): {info}"
        cert = x509.load_pem_x509_certificate(cred.certificate.read_bytes())
        cert.verify_directly_issued_by(ca)  # raises if the signature or issuer is wrong
        with pytest.raises((ValueError, Exception)):
            cert.verify_directly_issued_by(other_ca)
        assert (cred.private_key.stat().st_mode & 0o777) == 0o600, f"{name}: private key readable by others"
    r = security.certificate_info(lab.credential("router").certificate)
    assert "127.0.0.1" in r["ips"], f"connecting by IP needs the IP in the router's SAN: {r}"
    with pytest.raises(ValueError, match="not an IP"):
        security.CertificateAuthority.create().issue("router", server=True, ips=["router.lab"])
    with pytest.raises(ValueError, match="tls/"):
        security.client_config(lab, "camera", ["tcp/127.0.0.1:7447"])


@pytest.mark.parametrize("transport", ["quic", "tls"])
def test_strangers_are_refused_at_the_handshake(lab, other_lab, tmp_path, transport):
    """Only a certificate from the lab's CA opens a session: another CA's certificate (even
    with a trusted identity) and no client certificate are refused, on QUIC and on TLS; so
    is plain TCP to the TLS port. The lab's own camera certificate getting in is the control."""
    r, ep = open_router(lab, tmp_path, transport)
    try:
        # The stranger trusts our CA (it could have copied ca.crt): only its own
        # certificate is wrong.
        other_ca_cert = security.client_config(other_lab, "camera", [ep])
        other_ca_cert["transport"]["link"]["tls"]["root_ca_certificate"] = str(lab.ca)
        probes = {
            "own_camera": security.client_config(lab, "camera", [ep]),
            "other_ca": other_ca_cert,
            "no_client_cert": security.client_config(lab, None, [ep]),
        }
        if transport == "tls":
            port = ep.rsplit(":", 1)[1]
            probes["plain_tcp"] = {"mode": "client", "connect": {"endpoints": [f"tcp/127.0.0.1:{port}"]}, "scouting": {"multicast": {"enabled": False}}}
        res = probe_all(probes)
    finally:
        r.close()
    assert res["own_camera"]["opened"] is True, f"control: the lab's certificate must get in: {res['own_camera']}"
    for name in set(probes) - {"own_camera"}:
        assert res[name]["opened"] is False, f"{name} should be refused, got {res[name]}"
        assert "Unable to connect" in res[name]["error"], f"{name}: refused at connection, got {res[name]}"


@pytest.mark.slow
def test_a_valid_certificate_with_the_wrong_identity_can_neither_inject_nor_read(lab, router, tmp_path):
    """The intruder holds a certificate from the lab's CA, but its identity is in no policy.
    Throughout a secure run it floods the target's pose and control keys (forged poses, a
    reconfiguration, an end-of-run that would stop the estimator), forges estimates towards
    the simulator, impersonates the estimator's liveliness token and subscribes to every
    key. The run is unchanged (bit for bit the in-process filters, every count exact) and the
    intruder receives nothing, while a ``monitor`` identity allowed to read does."""
    require_estimator()
    n = 300
    stream, _ = white_pose_stream(n, seed=21)
    setup = default_setup()
    ecfg = security.write_config(tmp_path / "estimator.json5", security.client_config(lab, "estimator", [router]))
    ccfg = security.write_config(tmp_path / "camera.json5", security.client_config(lab, "camera", [router]))

    # Two intruder sessions: one forges, the other listens (a session hears its own puts
    # locally, before any router: that would be no leak).
    intruder = _session(lab, "intruder", router)
    spy = _session(lab, "intruder", router)
    monitor = _session(lab, "monitor", router)
    stolen: list[str] = []
    subs = [spy.declare_subscriber(k, lambda s: stolen.append(str(s.key_expr)))
            for k in ("relnav/**", "relnav/*/estimate/**", "relnav/t0/estimate/ukf", "relnav/*/camera/pose", "relnav/*/control")]
    live_subs = [spy.liveliness().declare_subscriber("relnav/**", lambda s: stolen.append("liveliness " + str(s.key_expr)), history=True)]
    tokens = [intruder.liveliness().declare_token("relnav/estimator/impostor"), intruder.liveliness().declare_token("relnav/estimator/0/impostor")]
    read: list[str] = []
    msub = monitor.declare_subscriber("relnav/*/estimate/**", lambda s: read.append(str(s.key_expr)))

    forged_pose = [w.wire_encode_camera_pose("t0", k, float(stream.t_s[k]), stream.r_m[k] + 0.5, stream.q[k], stream.cov[k]) for k in range(n)]
    evil_setup = default_setup(mass_kg=1.0)
    forged_estimate = w.wire_encode_estimate("t0", "ukf", 5, float(stream.t_s[5]), np.r_[np.zeros(6), 1.0, np.zeros(6)], np.eye(12))
    stop = threading.Event()
    puts = [0]

    def flood() -> None:
        k = 0
        while not stop.is_set():
            intruder.put("relnav/t0/camera/pose", forged_pose[k % n])
            intruder.put("relnav/t0/control", evil_setup.encode("t0", 99 + k))
            intruder.put("relnav/t0/control", w.wire_encode_end_of_run("t0", 0, 0, True))
            intruder.put("relnav/t0/estimate/ukf", forged_estimate)
            intruder.put("relnav/t0/estimate/status", b"RN\x01\x05")
            puts[0] += 5
            k += 1
            time.sleep(0.002)

    flooder = threading.Thread(target=flood, daemon=True)
    try:
        with bus.EstimatorProcess(mode="client", extra_args=["--zenoh-config", str(ecfg)], log_path=tmp_path / "est.log") as est:
            with bus.Bus(mode="client", config_file=str(ccfg)) as b:
                b.wait_for_estimator(timeout_s=20)
                flooder.start()
                time.sleep(0.3)  # the flood is on before the run starts
                assert sorted(b.estimators()) == ["0"], f"the impostor's token must not reach the simulator: {b.estimators()}"
                run = b.run("t0", stream, setup, timeout_s=20)
                stop.set()
                flooder.join(10)
                time.sleep(0.3)  # anything in flight to the intruder would have arrived
            assert est.alive(), f"the forged end-of-run must not have stopped the estimator:\n{est.log_text()[-2000:]}"
            log = est.log_text()
    finally:
        stop.set()
        for t in tokens:
            t.undeclare()
        for s in subs + live_subs + [msub]:
            s.undeclare()
        intruder.close()
        spy.close()
        monitor.close()

    assert puts[0] > 500, f"the intruder did flood ({puts[0]} puts)"
    assert stolen == [], f"the intruder received {len(stolen)} samples, e.g. {stolen[:5]}"
    st = run.status
    assert (st["received"], st["rejected"], st["lost"], st["missing"]) == (n, 0, 0, 0), f"nothing injected reached the estimator: {st}"
    assert "rejected pose" not in log and "rejected control" not in log, "the estimator saw no forged payload at all"
    assert "stopping" not in log, "no forged end-of-run stopped it"
    for f in ("mekf", "ukf"):
        tr = run.tracks[f]
        ref = relnav.run_filter(
            f, stream.t_s, stream.r_m, stream.q, stream.cov, setup.mass_kg, setup.inertia_kg_m2,
            setup.force_psd_n2_s, setup.torque_psd_n2m2_s, setup.p0, x0=setup.x0, t0_s=setup.t0_s,
        )
        assert np.array_equal(tr.seq, np.arange(n)), f"{f}: exactly one estimate per pose (no forged estimate taken)"
        assert np.array_equal(tr.states.view(np.uint64), ref["states"].view(np.uint64)), f"{f}: the secure run differs from in-process"
    # Control: an identity the policy lets read does receive the estimates (and statuses).
    est_keys = [k for k in read if k.endswith(("/mekf", "/ukf"))]
    assert len(est_keys) == 2 * n, f"the monitor should read all {2 * n} estimates, got {len(est_keys)}"


@pytest.mark.slow
def test_relnav_run_bus_secure(lab, tmp_path):
    """`relnav run --bus --secure LAB`: a TLS router with the ACL and the estimator on
    loopback, the run through them, results as in-process."""
    require_estimator()
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "relnav.cli", "run", str(ROOT / "configs" / "spin_x.toml"), "--out", str(out),
         "--seed", "2", "--bus", "--secure", str(lab.directory), "--no-figures"],
        capture_output=True, text=True, timeout=300, env=dict(os.environ, PYTHONUNBUFFERED="1"),
    )
    assert p.returncode == 0, f"relnav run --bus --secure failed:\n{p.stdout[-2000:]}\n{p.stderr[-3000:]}"
    summary = json.loads((out / "summary.json").read_text())
    st = summary["bus_status"]
    assert st["received"] > 300 and (st["rejected"], st["lost"], st["missing"], st["unanswered"]) == (0, 0, 0, 0), st
    assert st["gaps"] == [], st


@pytest.mark.slow
def test_relnav_run_secure_with_a_missing_lab_is_a_one_line_error(tmp_path):
    out = tmp_path / "run"
    p = subprocess.run(
        [sys.executable, "-m", "relnav.cli", "run", str(ROOT / "configs" / "spin_x.toml"), "--out", str(out),
         "--bus", "--secure", str(tmp_path / "no-such-lab"), "--no-figures"],
        capture_output=True, text=True, timeout=120,
    )
    assert p.returncode == 2, f"exit {p.returncode}: {p.stderr[-2000:]}"
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "no ca.crt" in lines[0], p.stderr
    assert not (out / "run.parquet").exists(), "nothing written"


@pytest.fixture(scope="module")
def scoped_lab(tmp_path_factory):
    return security.make_lab(tmp_path_factory.mktemp("scoped"), identities=("camera-a", "camera-b", "estimator-a", "estimator-b"))


def _instances(session, estimator_id: str) -> list[str]:
    """The process tokens ``relnav/estimator/<id>/*`` a session sees now."""
    replies = session.liveliness().get(f"relnav/estimator/{estimator_id}/*", timeout=1.0)
    return sorted(str(r.ok.key_expr).rsplit("/", 1)[-1] for r in replies if r.ok is not None)


@pytest.mark.slow
def test_per_target_scopes_keep_every_camera_and_estimator_to_its_own_targets(scoped_lab, tmp_path):
    """Two scopes on one secure router: target ``ta`` owned by ``camera-a`` and served by
    ``estimator-a`` (estimator id ``lab-a``), ``tb`` by ``camera-b`` / ``estimator-b``
    (``lab-b``). Throughout ``ta``'s run, ``camera-b`` forges poses, a reconfiguration and an
    end of run with the shutdown flag on ``ta``'s keys (its estimator allows remote shutdown,
    so only the ACL stands between), and ``estimator-b`` subscribes to ``ta``'s poses,
    control and estimates and declares ``lab-a``'s liveliness tokens, the real process token
    included. Nothing of it arrives: ``ta``'s run is exact (bit for bit in-process), its
    estimator keeps running, ``estimator-b`` receives nothing, and when ``estimator-a``
    stops, ``camera-a`` sees its token go although the impostor still declares it. ``tb``
    runs normally for its own camera and estimator."""
    require_estimator()
    lab = scoped_lab
    n = 200
    stream, _ = white_pose_stream(n, seed=61)
    setup = default_setup()
    scopes = [
        security.Scope(targets=["ta"], camera=["camera-a"], estimator=["estimator-a"], estimator_ids=["lab-a"]),
        security.Scope(targets=["tb"], camera=["camera-b"], estimator=["estimator-b"], estimator_ids=["lab-b"]),
    ]
    ep = bus.free_endpoint(security.DEFAULT_TRANSPORT)
    rcfg = security.write_config(tmp_path / "router.json5", security.router_config(lab, [ep], scopes=scopes))
    cfg = {n_: security.write_config(tmp_path / f"{n_}.json5", security.client_config(lab, n_, [ep]))
           for n_ in ("camera-a", "camera-b", "estimator-a", "estimator-b")}
    router = bus.Router([ep], config_file=str(rcfg)).open()
    est_a = bus.EstimatorProcess(mode="client", estimator_id="lab-a", targets=["ta"], log_path=tmp_path / "est-a.log",
                                 extra_args=["--zenoh-config", str(cfg["estimator-a"]), "--allow-remote-shutdown"])
    est_b = bus.EstimatorProcess(mode="client", estimator_id="lab-b", targets=["tb"], log_path=tmp_path / "est-b.log",
                                 extra_args=["--zenoh-config", str(cfg["estimator-b"])])
    wrong_camera = _session(lab, "camera-b", ep)
    wrong_estimator = _session(lab, "estimator-b", ep)
    stolen: list[str] = []
    subs = [wrong_estimator.declare_subscriber(k, lambda s: stolen.append(str(s.key_expr)))
            for k in ("relnav/ta/camera/pose", "relnav/ta/control", "relnav/ta/estimate/**")]
    tokens = [wrong_estimator.liveliness().declare_token("relnav/estimator/lab-a"),
              wrong_estimator.liveliness().declare_token("relnav/estimator/lab-a/0123456789abcdef")]
    stop = threading.Event()
    puts = [0]
    forged = [w.wire_encode_camera_pose("ta", k, float(stream.t_s[k]), stream.r_m[k] + 0.5, stream.q[k], stream.cov[k]) for k in range(n)]

    def flood() -> None:
        k = 0
        while not stop.is_set():
            wrong_camera.put("relnav/ta/camera/pose", forged[k % n])
            wrong_camera.put("relnav/ta/control", default_setup(mass_kg=1.0).encode("ta", 900 + k))
            wrong_camera.put("relnav/ta/control", w.wire_encode_end_of_run("ta", 0, 0, True))
            puts[0] += 3
            k += 1
            time.sleep(0.002)

    flooder = threading.Thread(target=flood, daemon=True)
    try:
        est_a.start()
        est_b.start()
        with bus.Bus(mode="client", config_file=str(cfg["camera-a"])) as ba, bus.Bus(mode="client", config_file=str(cfg["camera-b"])) as bb:
            ba.wait_for_estimator(timeout_s=20, estimator_id="lab-a")
            bb.wait_for_estimator(timeout_s=20, estimator_id="lab-b")
            real = _instances(ba.session, "lab-a")
            assert len(real) == 1 and real[0] != "0123456789abcdef", f"camera-a sees the impostor's token: {real}"
            # the impostor copies the real process token too
            tokens.append(wrong_estimator.liveliness().declare_token(f"relnav/estimator/lab-a/{real[0]}"))
            flooder.start()
            time.sleep(0.3)
            run_a = ba.run("ta", stream, setup, timeout_s=20)
            stop.set()
            flooder.join(10)
            run_b = bb.run("tb", stream, setup, timeout_s=20)
            time.sleep(0.3)
            assert est_a.alive(), f"a forged shutdown reached estimator-a:\n{est_a.log_text()[-2000:]}"
            est_a.stop()
            deadline = time.monotonic() + 10
            while _instances(ba.session, "lab-a") and time.monotonic() < deadline:
                time.sleep(0.1)
            after = _instances(ba.session, "lab-a")
        log_a = est_a.log_text()
    finally:
        stop.set()
        for t in tokens:
            t.undeclare()
        for s in subs:
            s.undeclare()
        wrong_camera.close()
        wrong_estimator.close()
        est_a.stop()
        est_b.stop()
        router.close()

    assert puts[0] > 300, f"camera-b did flood ({puts[0]} puts)"
    assert stolen == [], f"estimator-b received {len(stolen)} samples of ta, e.g. {stolen[:5]}"
    assert after == [], f"estimator-a stopped, but camera-a still sees {after}: the impostor's token got through"
    st = run_a.status
    assert (st["received"], st["rejected"], st["lost"], st["missing"]) == (n, 0, 0, 0), f"nothing forged reached estimator-a: {st}"
    assert "rejected pose" not in log_a and "rejected control" not in log_a, "estimator-a saw no forged payload at all"
    assert re.search(r"estimator totals .*rejected=0 ", log_a), log_a[-1500:]
    ref = relnav.run_filter(
        "ukf", stream.t_s, stream.r_m, stream.q, stream.cov, setup.mass_kg, setup.inertia_kg_m2,
        setup.force_psd_n2_s, setup.torque_psd_n2m2_s, setup.p0, x0=setup.x0, t0_s=setup.t0_s,
    )
    assert np.array_equal(run_a.tracks["ukf"].states.view(np.uint64), ref["states"].view(np.uint64))
    assert (run_b.status["received"], run_b.status["lost"]) == (n, 0), "tb's owners are served"
    assert np.array_equal(run_b.tracks["ukf"].states.view(np.uint64), ref["states"].view(np.uint64))


def test_scopes_are_checked_and_the_lab_command_issues_their_identities(tmp_path):
    with pytest.raises(ValueError, match="non-empty"):
        security.Scope(targets=[])
    with pytest.raises(ValueError, match="plain name"):
        security.Scope(camera=["a/b"])
    with pytest.raises(ValueError, match="TARGETS:CAMERAS"):
        security.parse_scope("ta:camera-a")
    d = tmp_path / "lab"
    code = security.main(["lab", str(d), "--port", "7501", "--scope", "ta,tb:camera-a:estimator-a:lab-a", "--scope", "tc:camera-c:estimator-c"])
    assert code == 0
    lab = security.Lab.load(d)
    assert {"camera", "estimator", "camera-a", "estimator-a", "camera-c", "estimator-c"} <= set(lab.credentials)
    router = json.loads((d / "router.json5").read_text())
    assert router["listen"]["endpoints"] == [f"{security.DEFAULT_TRANSPORT}/127.0.0.1:7501"], "lab --port sets the endpoint"
    acl = router["access_control"]
    keys = {r["id"]: r["key_exprs"] for r in acl["rules"]}
    assert keys["s0_camera_puts_poses"] == ["relnav/ta/camera/pose", "relnav/ta/control", "relnav/tb/camera/pose", "relnav/tb/control"]
    assert keys["s0_estimator_declares_liveliness"] == ["relnav/estimator/lab-a", "relnav/estimator/lab-a/*"]
    assert keys["s1_estimator_declares_liveliness"] == ["relnav/estimator/*", "relnav/estimator/*/*"]
    assert (d / "camera-a.json5").is_file() and (d / "estimator-c.json5").is_file()
