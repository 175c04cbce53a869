"""A client written from docs/wire.md alone drives the real estimator.

No ``relnav`` import here: the layouts (offsets, lengths, types), the reason codes and the
keys are read from the document's own tables, the messages are packed with ``struct``, the
bus is the ``zenoh`` package with the settings the document prescribes (blocking congestion
control, explicit endpoints, scouting off), and the run follows its "A run, in order". If
the document and the estimator disagree on any of it, this fails.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import struct
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

ROOT = Path(__file__).resolve().parents[1]
DOC = (ROOT / "docs" / "wire.md").read_text()
BLOCK = zenoh.CongestionControl.BLOCK


# --- the document's tables --------------------------------------------------------------


def section(title: str) -> str:
    return DOC.split(f"\n## {title}", 1)[1].split("\n## ", 1)[0]


def layout(title: str) -> tuple[int, int, dict[str, tuple[int, int, str]]]:
    """(kind code, message length, {field: (offset, length, type)}) of a message section."""
    head = re.search(rf"\n## {re.escape(title)} \(kind (\d+), (\d+) bytes\)", DOC)
    assert head, f"docs/wire.md: no heading for {title}"
    fields = {}
    for off, n, name, typ in re.findall(r"^\| (\d+) \| (\d+) \| `(\w+)` \| `?([\w\[\]]+)`? \|", section(title), re.M):
        fields[name] = (int(off), int(n), typ)
    return int(head.group(1)), int(head.group(2)), fields


POSE = layout("Camera pose")
ESTIMATE = layout("Estimate")
CONFIGURE = layout("Configure")
END = layout("End of run")
STATUS = layout("Status")
REASONS = {name: int(code) for code, name in re.findall(r"^\| (\d+) \| `(\w+)` \|", section("Refusals"), re.M)}
VERSION = int(re.search(r"\| 2 \| 1 \| version \| `u8` \| `(\d+)` \|", DOC).group(1))
FMT = {"u8": "B", "u16": "H", "u32": "I", "u64": "Q", "f64": "d"}


def pack(spec, values: dict) -> bytes:
    """A message: the header, then every documented field at its offset (zeros elsewhere)."""
    kind, total, fields = spec
    b = bytearray(total)
    struct.pack_into("<2sBBI", b, 0, b"RN", VERSION, kind, total - 8)
    for name, v in values.items():
        off, n, typ = fields[name]
        if typ == "id":
            raw = v.encode()
            b[off : off + n] = bytes([len(raw)]) + raw + bytes(n - 1 - len(raw))
        elif typ.startswith("f64["):
            arr = np.asarray(v, dtype="<f8").ravel()
            assert arr.size * 8 == n, f"{name}: {arr.size} values for {n} bytes"
            b[off : off + n] = arr.tobytes()
        else:
            struct.pack_into("<" + FMT[typ], b, off, v)
    return bytes(b)


def unpack(spec, data: bytes) -> dict:
    kind, total, fields = spec
    magic, version, k, body = struct.unpack_from("<2sBBI", data, 0)
    assert (magic, version, k, body, len(data)) == (b"RN", VERSION, kind, total - 8, total), "header or length off the document"
    out = {}
    for name, (off, n, typ) in fields.items():
        if typ == "id":
            out[name] = data[off + 1 : off + 1 + data[off]].decode()
        elif typ.startswith("f64["):
            out[name] = np.frombuffer(data[off : off + n], dtype="<f8").copy()
        elif typ.startswith("u64["):
            out[name] = np.frombuffer(data[off : off + n], dtype="<u8").copy()
        elif typ in FMT:
            out[name] = struct.unpack_from("<" + FMT[typ], data, off)[0]
    return out


# --- a tumbling target, measured ----------------------------------------------------------

MASS_KG = 4.16
INERTIA = np.diag([0.02, 0.025, 0.023])
OMEGA_Z = 0.3  # rad/s about the body z axis, a principal axis: q(t) is exact


def truth(t: float) -> tuple[np.ndarray, np.ndarray]:
    half = 0.5 * OMEGA_Z * t
    return np.array([1.0, -0.2, 0.5]), np.array([math.cos(half), 0.0, 0.0, math.sin(half)])


def poses(target: str, n: int, dt: float = 0.02, seq0: int = 0) -> list[bytes]:
    rng = np.random.default_rng(7)
    cov = np.diag([1e-6] * 3 + [1e-4] * 3)
    out = []
    for k in range(n):
        t = dt * (k + 1)
        r, q = truth(t)
        r = r + 1e-3 * rng.standard_normal(3)
        dth = 1e-2 * rng.standard_normal(3)
        a = np.linalg.norm(dth)
        dq = np.r_[math.cos(a / 2), math.sin(a / 2) * dth / a]
        w1, v1 = q[0], q[1:]
        w2, v2 = dq[0], dq[1:]
        qm = np.r_[w1 * w2 - v1 @ v2, w1 * v2 + w2 * v1 + np.cross(v1, v2)]  # q ⊗ dq (body-frame error)
        out.append(pack(POSE, {"target": target, "seq": seq0 + k, "t_s": t, "r_m": r, "q_obs_from_body": qm, "cov_6x6": cov}))
    return out


def configure(target: str, run_id: int, init: int) -> bytes:
    x0 = np.zeros(13)
    x0[0:3], x0[6:10] = truth(0.0)
    x0[12] = OMEGA_Z
    p0 = np.diag([1e-4] * 3 + [1e-4] * 3 + [1e-3] * 3 + [1e-4] * 3)
    return pack(CONFIGURE, {
        "target": target, "run_id": run_id, "filters": 0b111, "init": init, "mean_propagation": 0, "mass_kg": MASS_KG,
        "inertia_kg_m2": INERTIA, "force_psd_n2_s": np.eye(3) * 1e-8, "torque_psd_n2m2_s": np.eye(3) * 1e-10,
        "gate_probability": 0.0, "max_substep_s": 0.01, "t0_s": 0.0, "x0": x0, "p0_12x12": p0,
        # the robust MEKF's Student-t: nu = 20, its scale R, at most 10 iterations, tolerance 1e-3;
        # the mixture's numbers are checked even when the model is the Student-t
        "rmekf_max_iterations": 10, "rmekf_r_is_covariance": 0, "rmekf_dof": 20.0, "rmekf_tolerance": 1e-3,
        "rmekf_noise": 0, "rmekf_outlier_rate": 0.05, "rmekf_outlier_factor": 5.0,
    })


# --- the bus --------------------------------------------------------------------------------


def estimator_binary() -> Path:
    p = Path(os.environ.get("RELNAV_ESTIMATOR") or ROOT / "target" / "release" / "relnav-estimator")
    if not p.is_file():
        pytest.fail(f"{p} missing: build it with `cargo build --release -p relnav-estimator` (scripts/setup.sh does)")
    return p


@pytest.fixture
def estimator(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ep = f"tcp/127.0.0.1:{port}"
    log = open(tmp_path / "estimator.log", "wb")
    proc = subprocess.Popen([str(estimator_binary()), "--listen", ep, "--id", "conf"], stdout=log, stderr=subprocess.STDOUT)
    try:
        yield ep, proc, tmp_path / "estimator.log"
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)
        log.close()


class Client:
    """The document's "A run, in order", steps 1-3, for one target."""

    def __init__(self, ep: str, target: str) -> None:
        c = zenoh.Config()
        c.insert_json5("mode", json.dumps("peer"))
        c.insert_json5("connect/endpoints", json.dumps([ep]))
        c.insert_json5("listen/endpoints", json.dumps([]))
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5("scouting/gossip/enabled", "false")
        self.s = zenoh.open(c)
        self.target = target
        self.cond = threading.Condition()
        self.got: list[tuple[str, bytes]] = []
        # 1. the token
        deadline = time.monotonic() + 20
        while not [r for r in self.s.liveliness().get("relnav/estimator/*", timeout=1.0) if r.ok is not None]:
            assert time.monotonic() < deadline, "no liveliness token relnav/estimator/*"
            time.sleep(0.05)
        # 2. subscribe before configuring
        self.sub = self.s.declare_subscriber(f"relnav/{target}/estimate/*", self._on)
        # 3. publishers, matched
        self.pose_pub = self.s.declare_publisher(f"relnav/{target}/camera/pose", congestion_control=BLOCK)
        self.control_pub = self.s.declare_publisher(f"relnav/{target}/control", congestion_control=BLOCK, express=True)
        while not (self.pose_pub.matching_status.matching and self.control_pub.matching_status.matching):
            assert time.monotonic() < deadline, "the estimator's subscribers never matched"
            time.sleep(0.01)

    def _on(self, sample) -> None:
        with self.cond:
            self.got.append((str(sample.key_expr).rsplit("/", 1)[-1], sample.payload.to_bytes()))
            self.cond.notify_all()

    def statuses(self) -> list[dict]:
        with self.cond:
            return [unpack(STATUS, b) for leaf, b in self.got if leaf == "status"]

    def estimates(self, leaf: str) -> list[dict]:
        with self.cond:
            return [unpack(ESTIMATE, b) for lf, b in self.got if lf == leaf]

    def wait(self, pred, timeout_s: float = 10.0):
        deadline = time.monotonic() + timeout_s
        while True:
            v = pred()
            if v:
                return v
            assert time.monotonic() < deadline, f"timed out; got {[(lf, len(b)) for lf, b in self.got][-10:]}"
            with self.cond:
                self.cond.wait(0.05)

    def status(self, run_id: int, phase: int, timeout_s: float = 10.0) -> dict:
        return self.wait(lambda: next((s for s in reversed(self.statuses()) if s["run_id"] == run_id and s["phase"] == phase), None), timeout_s)

    def configure(self, payload: bytes, run_id: int) -> dict:
        # 4. repeated until its status arrives
        for _ in range(40):
            self.control_pub.put(payload)
            try:
                return self.wait(lambda: next((s for s in self.statuses() if s["run_id"] == run_id and s["phase"] in (1, 3)), None), 0.5)
            except AssertionError:
                continue
        raise AssertionError(f"run {run_id} never answered")

    def close(self) -> None:
        self.s.close()


def test_a_client_from_the_document_alone_runs_refuses_and_reads_the_estimator(estimator):
    ep, proc, log = estimator
    cl = Client(ep, "cf")
    n = 150
    good = poses("cf", n)
    s = cl.configure(configure("cf", 11, init=0), 11)
    assert s["phase"] == 1 and s["reason"] == 0 and s["received"] == 0
    # a window of poses in flight, and bad payloads between them, each with the reason the
    # document gives for it
    bad = {
        20: good[20][:100],  # truncated
        40: good[40][:2] + bytes([VERSION - 1]) + good[40][3:],  # unsupported_version
        60: pack(POSE, {**unpack(POSE, good[60]), "seq": 61, "t_s": 1e4}),  # gap_too_long
        80: pack(POSE, {**unpack(POSE, good[80]), "seq": 2**64 - 1, "t_s": 1.63}),  # sequence_jump
        100: pack(POSE, {**unpack(POSE, good[100]), "seq": 101, "t_s": 2.021, "torque_body_nm": [0, 0, 1e6]}),  # input_out_of_range
    }
    sent = 0
    for k, p in enumerate(good):
        cl.wait(lambda: len(cl.estimates("rmekf")) >= k - 16, 20)  # at most 16 poses in flight
        cl.pose_pub.put(p)
        sent += 1
        if k in bad:
            cl.pose_pub.put(bad[k])
            sent += 1
    cl.wait(lambda: all(len(cl.estimates(leaf)) == n for leaf in ("mekf", "ukf", "rmekf")), 20)
    # control refusals are answered with their reason
    cl.control_pub.put(pack(END, {"target": "cf", "run_id": 12, "sent": 0, "flags": 1}))
    r = cl.status(12, 4)
    assert r["reason"] == REASONS["wrong_run_id"]
    assert proc.poll() is None, "an end of run for another run stopped the estimator"
    # 6. the end of run, the final status
    cl.control_pub.put(pack(END, {"target": "cf", "run_id": 11, "sent": sent, "flags": 0}))
    fin = cl.status(11, 2)
    assert (fin["received"], fin["rejected"], fin["lost"], fin["missing"]) == (n + len(bad), len(bad) + 1, 0, 0), fin
    by = fin["rejected_by_reason"]
    assert len(by) == 32 and by.sum() == fin["rejected"], "the per-reason counters add up to rejected"
    for reason in ("truncated", "unsupported_version", "gap_too_long", "sequence_jump", "input_out_of_range", "wrong_run_id"):
        assert by[REASONS[reason]] == 1, f"{reason} (code {REASONS[reason]}) counted {by[REASONS[reason]]}"
    # the estimates: one per filter per pose, in order, MEKF first; a converged tumble
    for leaf, code in (("mekf", 1), ("ukf", 2), ("rmekf", 4)):
        es = cl.estimates(leaf)
        assert [e["seq"] for e in es] == list(range(n)) and all(e["filter"] == code for e in es)
        assert all(e["flags"] & 0b1_0111 == 0b1 for e in es), f"{leaf}: every row an accepted update, none failed"
        assert all(e["t_s"] == unpack(POSE, p)["t_s"] for e, p in zip(es, good))
        last = es[-1]
        r_true, q_true = truth(last["t_s"])
        assert np.linalg.norm(last["state"][0:3] - r_true) < 2e-3, f"{leaf}: position {last['state'][0:3]}"
        assert abs(abs(last["state"][6:10] @ q_true) - 1) < 1e-3, f"{leaf}: attitude off"
        assert abs(last["state"][12] - OMEGA_Z) < 0.05, f"{leaf}: rate {last['state'][10:13]}"
        cov = last["cov_12x12"].reshape(12, 12)
        assert np.array_equal(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0)
        nis = np.array([e["nis"] for e in es[10:]])
        assert 2 < nis.mean() < 12, f"{leaf}: mean NIS {nis.mean():.2f} (6 dof)"
    cl.close()


def test_the_first_estimate_of_a_measurement_start_and_a_malformed_configuration(estimator):
    ep, proc, log = estimator
    cl = Client(ep, "cf2")
    s = cl.configure(configure("cf2", 21, init=1), 21)
    assert s["phase"] == 1
    ps = poses("cf2", 5)
    for p in ps:
        cl.pose_pub.put(p)
    cl.wait(lambda: len(cl.estimates("rmekf")) == 5)
    for leaf in ("mekf", "ukf", "rmekf"):
        first = cl.estimates(leaf)[0]
        pose0 = unpack(POSE, ps[0])
        # initialised, not accepted, NIS 0; position and attitude from the pose, v = 0, ω = x0's
        assert first["flags"] == 0b10 and first["nis"] == 0.0, first["flags"]
        assert first["t_s"] == pose0["t_s"] and np.array_equal(first["state"][0:3], pose0["r_m"])
        assert np.array_equal(first["state"][3:6], np.zeros(3)) and first["state"][12] == OMEGA_Z
        assert np.allclose(first["state"][6:10], pose0["q_obs_from_body"], atol=1e-12)
        assert all(e["flags"] & 1 for e in cl.estimates(leaf)[1:]), "the poses after it are updates"
    # x0 is validated whole even with init = 1: a zero quaternion in x0 is refused, answered
    bad_x0 = unpack(CONFIGURE, configure("cf2", 22, init=1))
    bad_x0["x0"] = np.r_[bad_x0["x0"][:6], np.zeros(4), bad_x0["x0"][10:]]
    cl.control_pub.put(pack(CONFIGURE, bad_x0))
    r = cl.status(22, 3)
    assert r["reason"] == REASONS["zero_quaternion"]
    # the robust MEKF's settings are checked whichever filters run: a tolerance of 1.5
    bad_tol = unpack(CONFIGURE, configure("cf2", 24, init=1))
    bad_tol.update(filters=0b11, rmekf_tolerance=1.5)
    cl.control_pub.put(pack(CONFIGURE, bad_tol))
    assert cl.status(24, 3)["reason"] == REASONS["out_of_range_or_enum"]
    # and the mixture's: an unknown noise model code, a rate of 1, a factor of 1 (docs/wire.md)
    for run_id, change, reason in [(25, {"rmekf_noise": 2}, "out_of_range_or_enum"),
                                   (26, {"rmekf_outlier_rate": 1.0}, "out_of_range_or_enum"),
                                   (27, {"rmekf_noise": 1, "rmekf_outlier_factor": 1.0}, "out_of_range_or_enum"),
                                   (28, {"rmekf_outlier_rate": float("nan")}, "non_finite")]:
        bad = unpack(CONFIGURE, configure("cf2", run_id, init=1))
        bad.update(change)
        cl.control_pub.put(pack(CONFIGURE, bad))
        assert cl.status(run_id, 3)["reason"] == REASONS[reason], change
    # a configuration cut short: answered too, with the run id its bytes 40..48 name
    cl.control_pub.put(configure("cf2", 23, init=1)[:60])
    assert cl.status(23, 3)["reason"] == REASONS["truncated"]
    # the run in progress was left alone by both
    cl.pose_pub.put(poses("cf2", 6)[5])
    cl.wait(lambda: len(cl.estimates("rmekf")) == 6)
    cl.close()
    assert proc.poll() is None


def test_this_client_uses_no_relnav_code():
    """The point of the file: nothing of the relnav package (the document is the contract)."""
    src = Path(__file__).read_text()
    assert not re.search(r"^\s*(from|import)\s+relnav\b", src, re.M)
    assert "bus_support" not in src.replace('"bus_support"', "")


def test_late_poses_from_the_document_alone(estimator):
    """docs/wire.md "Late poses": a run with ``history_len`` 8 takes a pose sent after a later
    one; its answer has flag bit 6 and the newest image time, each filter's revisions follow
    it (bit 5: the late image and the one after it, their own ``seq`` and ``t_s``), and every
    image time's last word equals a run of the same poses in image order without a history;
    a pose older than the history is refused with ``older_than_history``."""
    ep, proc, log = estimator
    inorder, late = Client(ep, "io"), Client(ep, "lt")
    n = 12
    base = unpack(CONFIGURE, configure("io", 31, init=0))
    inorder.configure(pack(CONFIGURE, {**base, "history_len": 0}), 31)  # no history: in order only
    late.configure(pack(CONFIGURE, {**base, "target": "lt", "run_id": 32, "history_len": 8}), 32)
    order = [0, 1, 2, 3, 5, 4, 6, 7, 8, 9, 10, 11]  # image 4 overtaken by image 5
    ref, sent = poses("io", n), poses("lt", n)
    for p in ref:
        inorder.pose_pub.put(p)
    for seq, k in enumerate(order):
        late.pose_pub.put(pack(POSE, {**unpack(POSE, sent[k]), "seq": seq}))
    late.pose_pub.put(pack(POSE, {**unpack(POSE, sent[0]), "seq": n}))  # older than the history
    for cl in (inorder, late):
        cl.wait(lambda: all(sum(1 for e in cl.estimates(f) if not e["flags"] & 0b10_0000) == n for f in ("mekf", "ukf", "rmekf")), 20)
    for leaf in ("mekf", "ukf", "rmekf"):
        want = {e["t_s"]: e for e in inorder.estimates(leaf)}
        got = late.estimates(leaf)
        answer = next(e for e in got if e["seq"] == 5)  # image 4, sent sixth
        assert answer["flags"] & 0b100_0000 and answer["t_s"] == unpack(POSE, sent[5])["t_s"], answer["flags"]
        revisions = [e for e in got if e["flags"] & 0b10_0000]
        assert [(e["seq"], e["t_s"]) for e in revisions] == [(5, unpack(POSE, sent[4])["t_s"]), (4, unpack(POSE, sent[5])["t_s"])]
        last = {}
        for e in got:
            last[e["t_s"]] = e
        assert sorted(last) == sorted(want)
        for t, e in last.items():
            assert np.array_equal(e["state"], want[t]["state"]) and np.array_equal(e["cov_12x12"], want[t]["cov_12x12"]), (leaf, t)
            assert e["nis"] == want[t]["nis"]
    late.control_pub.put(pack(END, {"target": "lt", "run_id": 32, "sent": n + 1, "flags": 0}))
    fin = late.status(32, 2)
    assert fin["rejected"] == 1 and fin["rejected_by_reason"][REASONS["older_than_history"]] == 1, fin
    for cl in (inorder, late):
        cl.close()
