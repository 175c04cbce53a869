"""Issue 15: the estimator under hostile and faulty input, one test (or a few) per hole:

1. one target's far-future pose must not stall another target, nor lock itself out;
2. an end-of-run with a wrong run id (and the shutdown flag) must not stop the estimator;
3. numbers out of their physical bounds (a sequence number of 2**64 - 1, a torque of
   1e6 N m) must not lock a target out, and a sequence gap is counted once;
4. junk for 1 100 new target ids must not take the slot a legitimate target needs, and a
   50 MB payload must not stay in memory;
5. every refusal is answered (a malformed configuration, a refused one sent to a running
   target, whose run goes on and ends with its final status), and a dropped link is logged;
6. the run table of ``relnav run --bus`` equals the in-process one on every row.

Each runs the real estimator binary on loopback with real Zenoh sessions.
"""

from __future__ import annotations

import os
import re
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import zenoh

import relnav
from relnav import _relnav as w
from relnav import bus
from bus_support import connected_bus, default_setup, running_estimator, white_pose_stream

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
BLOCK = zenoh.CongestionControl.BLOCK
CONFIGURE_OFF = {name: off for name, off, _ in w.wire_field_offsets("configure")}


class RawTarget:
    """One target driven by hand on a bus session: raw puts (blocking congestion control)
    on its pose and control keys, every estimate and status that comes back decoded."""

    def __init__(self, b: bus.Bus, target: str) -> None:
        self.b = b
        self.target = target
        self.cond = threading.Condition()
        self.statuses: list[dict[str, Any]] = []
        self.estimates: dict[str, list[dict[str, Any]]] = {"mekf": [], "ukf": []}
        self.arrival: dict[tuple[str, int], float] = {}
        self.sub = b.session.declare_subscriber(f"{b.prefix}/{target}/estimate/*", self._on)
        self.pose_pub = b.session.declare_publisher(f"{b.prefix}/{target}/camera/pose", congestion_control=BLOCK)
        self.control_pub = b.session.declare_publisher(f"{b.prefix}/{target}/control", congestion_control=BLOCK)
        deadline = time.monotonic() + 10
        while not (self.pose_pub.matching_status.matching and self.control_pub.matching_status.matching):
            assert time.monotonic() < deadline, "the estimator's subscribers never matched"
            time.sleep(0.01)

    def _on(self, sample: Any) -> None:
        m = w.wire_decode(sample.payload.to_bytes())
        with self.cond:
            if m["kind"] == "status":
                self.statuses.append(m)
            else:
                self.estimates[m["filter"]].append(m)
                self.arrival[(m["filter"], int(m["seq"]))] = time.perf_counter()
            self.cond.notify_all()

    def pose(self, payload: bytes) -> None:
        self.pose_pub.put(payload)

    def control(self, payload: bytes) -> None:
        self.control_pub.put(payload)

    def wait(self, pred, timeout_s: float = 10.0) -> Any:
        deadline = time.monotonic() + timeout_s
        with self.cond:
            while True:
                v = pred()
                if v:
                    return v
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self.cond.wait(min(left, 0.1))

    def status(self, run_id: int, phases: tuple[str, ...], timeout_s: float = 10.0) -> dict[str, Any] | None:
        def find():
            for s in reversed(self.statuses):
                if s["run_id"] == run_id and s["phase"] in phases:
                    return s
            return None

        return self.wait(find, timeout_s)

    def configure(self, setup: bus.FilterSetup, run_id: int) -> dict[str, Any]:
        for _ in range(20):
            self.control(setup.encode(self.target, run_id))
            s = self.status(run_id, ("configured", "config_refused"), 0.5)
            if s is not None:
                assert s["phase"] == "configured", s
                return s
        raise AssertionError(f"{self.target}: run {run_id} never configured")

    def answered(self, seqs) -> bool:
        with self.cond:
            have = {f: {int(e["seq"]) for e in es} for f, es in self.estimates.items()}
        return all(set(seqs) <= have[f] for f in have)

    def close(self) -> None:
        for ent in (self.sub, self.pose_pub, self.control_pub):
            ent.undeclare()


def pose(target: str, seq: int, t_s: float, stream: bus.PoseStream, k: int, **kw: Any) -> bytes:
    return w.wire_encode_camera_pose(target, seq, t_s, stream.r_m[k], stream.q[k], stream.cov[k], **kw)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    if a.dtype == np.float64:
        return np.array_equal(a.view(np.uint64), b.view(np.uint64))
    return np.array_equal(a, b)


def reason_index(name: str) -> int:
    return list(w.WIRE_REASONS).index(name)


# --- 1. isolation -------------------------------------------------------------------------


@pytest.mark.slow
def test_hole1_far_future_pose_of_one_target_neither_stalls_another_nor_locks_itself_out(tmp_path):
    """Target A runs at 100 Hz in real time while target B (another session, as another
    camera would be) sends poses 2 000 s and 1e4 s in the future: A's poses are all
    answered within 1 s, and B's good poses after the far ones are processed normally."""
    stream_a, _ = white_pose_stream(300, seed=21)  # 3 s at 100 Hz
    stream_b, _ = white_pose_stream(40, seed=22)
    setup = default_setup()
    with running_estimator(tmp_path) as (est, ep), connected_bus(ep) as b, connected_bus(ep) as other:
        tb = RawTarget(other, "B")
        tb.configure(setup, run_id=77)
        for k in range(10):
            tb.pose(pose("B", k, stream_b.t_s[k], stream_b, k))
        assert tb.wait(lambda: tb.answered(range(10))), "B's first poses unanswered"
        errors: list[BaseException] = []

        def attack() -> None:
            try:
                time.sleep(0.5)  # A is running by now
                tb.pose(pose("B", 10, stream_b.t_s[9] + 2000.0, stream_b, 10))
                tb.pose(pose("B", 11, stream_b.t_s[9] + 1e4, stream_b, 11))
                for k in range(12, 40):
                    tb.pose(pose("B", k, stream_b.t_s[k], stream_b, k))
            except BaseException as e:  # noqa: BLE001 - reported below
                errors.append(e)

        attacker = threading.Thread(target=attack)
        attacker.start()
        try:
            run = b.run("A", stream_a, setup, pace="realtime", timeout_s=60)
        finally:
            attacker.join(60)
        assert not errors, errors
        lat = run.latency_s("ukf")
        assert est.alive()
        assert lat.size == 300 and lat.max() < 1.0, f"A's max latency {lat.max():.3f} s while B sent far-future poses"
        st = run.status
        assert (st["received"], st["lost"], st["missing"], st["filter_errors"]) == (300, 0, 0, 0), st
        # B is not locked out: its good poses after the far ones are answered, not refused
        assert tb.wait(lambda: tb.answered(range(12, 40)), 20), "B's poses after the far-future ones were not answered"
        with tb.cond:
            after = [e for e in tb.estimates["ukf"] if e["seq"] >= 12]
        assert all(not e["failed"] for e in after), "a good pose after the far-future ones failed"
        tb.control(w.wire_encode_end_of_run("B", 77, 40, False))
        fin = tb.status(77, ("finished",))
        assert fin is not None, "B's run has no final status"
        assert fin["rejected"] == 2 and fin["lost"] == 0 and fin["filter_errors"] == 0, fin
        assert fin["rejected_by_reason"].get("gap_too_long") == 2, fin["rejected_by_reason"]
        tb.close()


# --- 2. control messages checked ----------------------------------------------------------


def test_hole2_a_wrong_run_id_end_of_run_with_shutdown_does_not_stop_the_estimator(tmp_path):
    stream, _ = white_pose_stream(30, seed=23)
    setup = default_setup()
    with running_estimator(tmp_path) as (est, ep), connected_bus(ep) as b:
        t = RawTarget(b, "t0")
        t.configure(setup, run_id=5)
        t.control(w.wire_encode_end_of_run("t0", 6, 0, True))  # not the run in progress
        t.control(w.wire_encode_end_of_run("idle", 1, 0, True))  # a target with no run at all
        time.sleep(1.5)
        assert est.alive(), f"a wrong-run-id end-of-run stopped the estimator:\n{est.log_text()[-1500:]}"
        # the refusal is answered, and the run in progress goes on
        s = t.status(6, ("refused",), 5)
        assert s is not None and s["reason"] == "wrong_run_id", t.statuses
        for k in range(10):
            t.pose(pose("t0", k, stream.t_s[k], stream, k))
        assert t.wait(lambda: t.answered(range(10)))
        t.control(w.wire_encode_end_of_run("t0", 5, 10, True))  # the right run, but shutdown is not allowed
        fin = t.status(5, ("finished",))
        assert fin is not None and fin["received"] == 10, t.statuses
        time.sleep(1.0)
        assert est.alive(), "remote shutdown without --allow-remote-shutdown stopped the estimator"
        assert t.status(5, ("refused",), 5)["reason"] == "shutdown_not_allowed"
        t.close()
        run = b.run("t0", stream, setup)
        assert run.status["received"] == 30 and est.alive()


def test_hole2_remote_shutdown_only_when_allowed_and_for_the_run_in_progress(tmp_path):
    stream, _ = white_pose_stream(20, seed=24)
    with running_estimator(tmp_path, extra_args=["--allow-remote-shutdown"]) as (est, ep), connected_bus(ep) as b:
        t = RawTarget(b, "t0")
        t.configure(default_setup(), run_id=8)
        t.control(w.wire_encode_end_of_run("t0", 9, 0, True))  # wrong run id: refused even so
        t.control(w.wire_encode_end_of_run("idle", 9, 0, True))  # no run in progress: refused
        time.sleep(1.0)
        assert est.alive()
        for k in range(5):
            t.pose(pose("t0", k, stream.t_s[k], stream, k))
        t.control(w.wire_encode_end_of_run("t0", 8, 5, True))
        assert t.status(8, ("finished",)) is not None
        assert est.wait(10) == 0
        assert "reason=EndOfRun" in est.log_text()


# --- 3. numbers bounded -------------------------------------------------------------------


def test_hole3_a_huge_sequence_number_and_a_huge_torque_do_not_lock_the_target_out(tmp_path):
    """A pose with ``seq = 2**64 - 1`` and one with a torque of 1e6 N m, each slipped in with
    the next sequence number of the stream: both refused with their own reason, the run goes
    on unchanged (bit for bit the clean run), nothing counted lost."""
    n = 40
    stream, _ = white_pose_stream(n, seed=25)
    setup = default_setup()
    huge_seq = pose("t0", 2**64 - 1, stream.t_s[9] + 1e-3, stream, 9)
    torque = pose("t0", 20, stream.t_s[19] + 1e-3, stream, 19, torque_body_nm=np.array([0.0, 0.0, 1e6]))
    with running_estimator(tmp_path) as (est, ep), connected_bus(ep) as b:
        clean = b.run("t0", stream, setup)
        dirty = b.run("t0", stream, setup, extra={"t0": {9: [huge_seq], 19: [torque]}}, timeout_s=10)
    st = dirty.status
    assert (st["received"], st["rejected"], st["lost"], st["filter_errors"]) == (n + 2, 2, 0, 0), st
    assert st["rejected_by_reason"].get("sequence_jump") == 1, st["rejected_by_reason"]
    assert st["rejected_by_reason"].get("input_out_of_range") == 1, st["rejected_by_reason"]
    for f in ("mekf", "ukf"):
        assert same_bits(dirty.tracks[f].states, clean.tracks[f].states), f"{f}: the refused poses changed the estimates"


def test_hole3_a_sequence_gap_is_counted_once_even_if_the_next_pose_fails(tmp_path):
    """Poses 0..9, seq 10 never sent, seq 11 with an image time no filter can reach, then
    12..19: one pose is lost (seq 10), not three (10 counted again at 12, and 11)."""
    stream, _ = white_pose_stream(20, seed=26)
    with running_estimator(tmp_path) as (est, ep), connected_bus(ep) as b:
        t = RawTarget(b, "t0")
        t.configure(default_setup(), run_id=3)
        for k in range(10):
            t.pose(pose("t0", k, stream.t_s[k], stream, k))
        t.pose(pose("t0", 11, 1e12, stream, 11))
        for k in range(12, 20):
            t.pose(pose("t0", k, stream.t_s[k], stream, k))
        assert t.wait(lambda: t.answered(list(range(10)) + list(range(12, 20))))
        t.control(w.wire_encode_end_of_run("t0", 3, 19, False))
        fin = t.status(3, ("finished",))
        t.close()
    assert fin is not None
    assert (fin["received"], fin["lost"], fin["missing"]) == (19, 1, 0), fin


# --- 4. slots, memory, payload size -------------------------------------------------------


@pytest.mark.slow
def test_hole4_junk_for_1100_new_target_ids_takes_no_slot(tmp_path):
    stream, _ = white_pose_stream(50, seed=27)
    rng = np.random.default_rng(4)
    with running_estimator(tmp_path) as (est, ep), connected_bus(ep) as b:
        before = memory_kib(est.pid)["VmRSS"]
        for i in range(1100):
            name = f"junk{i}"
            # random bytes on both keys, and a well-formed pose nobody configured
            b.session.put(f"relnav/{name}/camera/pose", bytes(rng.integers(0, 256, 64, dtype=np.uint8)), congestion_control=BLOCK)
            b.session.put(f"relnav/{name}/control", bytes(rng.integers(0, 256, 100, dtype=np.uint8)), congestion_control=BLOCK)
            b.session.put(f"relnav/{name}/camera/pose", pose(name, 0, 0.01, stream, 0), congestion_control=BLOCK)
        run = b.run("legit", stream, default_setup(), timeout_s=10)
        assert est.alive()
        grown_mb = (memory_kib(est.pid)["VmRSS"] - before) / 1024
    assert run.status["received"] == 50 and run.status["lost"] == 0
    assert grown_mb < 8, f"the junk flood left {grown_mb:.1f} MB more resident memory"


def memory_kib(pid: int) -> dict[str, int]:
    """The process's resident memory now (``VmRSS``) and at its peak (``VmHWM``), KiB."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(("VmRSS:", "VmHWM:")):
            out[line.split(":")[0]] = int(line.split()[1])
    return out


@pytest.mark.slow
def test_hole4_a_50_mb_payload_is_dropped_before_it_is_buffered_and_memory_returns(tmp_path):
    """Two 50 MB payloads (a pose key and a control key): the estimator's peak memory never
    holds one of them, and 5 s later it is back at its baseline (main: peak +100 MB, +49 MB
    kept)."""
    stream, _ = white_pose_stream(30, seed=28)
    with running_estimator(tmp_path) as (est, ep), connected_bus(ep) as b:
        before = memory_kib(est.pid)
        b.session.put("relnav/t0/camera/pose", bytes(50 * 1024 * 1024), congestion_control=BLOCK)
        b.session.put("relnav/t1/control", bytes(50 * 1024 * 1024), congestion_control=BLOCK)
        time.sleep(5.0)
        after = memory_kib(est.pid)
        assert est.alive()
        peak_mb = (after["VmHWM"] - before["VmRSS"]) / 1024
        kept_mb = (after["VmRSS"] - before["VmRSS"]) / 1024
        assert after["VmRSS"] < 100 * 1024, f"RSS {after['VmRSS'] / 1024:.0f} MB 5 s after the payloads"
        assert peak_mb < 20, f"peak memory {peak_mb:.0f} MB above the baseline: a 50 MB payload was buffered"
        assert kept_mb < 8, f"{kept_mb:.0f} MB more resident 5 s after the payloads than before"
        run = b.run("t0", stream, default_setup(), timeout_s=10)
    assert run.status["received"] == 30


# --- 5. every refusal answered ------------------------------------------------------------


def test_hole5_a_malformed_configuration_is_answered(tmp_path):
    setup = default_setup()
    good = setup.encode("t0", 41)
    off = CONFIGURE_OFF["mass_kg"]
    bad = good[:off] + struct.pack("<d", -1.0) + good[off + 8 :]
    with running_estimator(tmp_path) as (est, ep), connected_bus(ep) as b:
        t = RawTarget(b, "t0")
        t.control(bad)
        s = t.status(41, ("config_refused",), 3)
        assert s is not None, "a malformed configuration got no answer"
        assert s["reason"] == "out_of_range_or_enum", s
        t.control(good[:100])  # cut short: answered too (run id readable at bytes 40..48)
        assert t.status(41, ("config_refused",), 3) is not None
        t.close()


def test_hole5_a_refused_configuration_leaves_a_running_run_alone_and_every_run_ends_with_a_status(tmp_path):
    stream, _ = white_pose_stream(20, seed=29)
    setup = default_setup()
    no_body = default_setup(inertia_kg_m2=np.diag([0.01, 0.01, 0.03]))  # I1 + I2 < I3
    with running_estimator(tmp_path) as (est, ep), connected_bus(ep) as b:
        t = RawTarget(b, "t0")
        t.configure(setup, run_id=50)
        for k in range(10):
            t.pose(pose("t0", k, stream.t_s[k], stream, k))
        t.control(no_body.encode("t0", 51))
        assert t.status(51, ("config_refused",), 3) is not None, "the refused configuration was not answered"
        for k in range(10, 20):
            t.pose(pose("t0", k, stream.t_s[k], stream, k))
        assert t.wait(lambda: t.answered(range(20))), "the running run stopped after a refused configuration"
        # a new configuration (another run id) ends the run in progress: its final status first
        t.configure(setup, run_id=52)
        fin = t.status(50, ("finished",), 3)
        assert fin is not None and fin["received"] == 20, t.statuses
        # the refused configuration is counted in the run it left alone
        assert fin["rejected"] == 1 and fin["rejected_by_reason"] == {"config_refused": 1}, fin
        t.close()


def test_hole5_a_dropped_link_is_logged(tmp_path):
    with running_estimator(tmp_path) as (est, ep):
        b = bus.Bus(connect=[ep]).open()
        b.wait_for_estimator()
        zid = str(b.session.info.zid())
        b.close()
        # the zid is in the log from the link's opening on: wait for the closing line itself
        closed = rf"(link|transport|session).*closed.*{zid}|{zid}.*closed"
        deadline = time.monotonic() + 10
        while not re.search(closed, est.log_text()) and time.monotonic() < deadline:
            time.sleep(0.1)
        log = est.log_text()
    assert re.search(closed, log), log[-2000:]


# --- 6. the run table -------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("config, seed", [("spin_x.toml", 1), ("thruster_manoeuvre.toml", 2), ("student_t.toml", 3)])
def test_hole6_bus_run_table_equals_in_process_on_every_row(tmp_path, config, seed):
    from relnav.runs import run_once, run_table, summary

    sc = relnav.load_scenario(CONFIGS / config)
    local = run_once(sc, seed=seed)
    with bus.estimator_bus(log_path=tmp_path / "estimator.log") as b:
        remote = run_once(sc, seed=seed, bus=b)
    assert (~np.asarray(local.meas.valid)).any(), "the scenario must miss frames for this test to mean anything"
    for kind in sc.filter.kinds:
        a, r = local.tracks[kind], remote.tracks[kind]
        for name in ("t_s", "states", "covariances", "nis", "accepted", "updated", "reinit", "lost"):
            assert same_bits(r[name], a[name]), f"{kind}: {name} differs between the bus and in-process"
    ta, tr = run_table(local), run_table(remote)
    assert ta.keys() == tr.keys()
    for col in ta:
        assert same_bits(np.asarray(tr[col]), np.asarray(ta[col])), f"run table column {col} differs"
    import json

    sa, sr = summary(local), summary(remote)
    assert json.dumps(sa["tables"]) == json.dumps(sr["tables"]), "the summary tables differ"
