"""The robust MEKF's mixture noise model on the bus (issue 19, wire v4): a ``robust``
scenario run through the real estimator with ``rmekf_noise = "mixture"`` equals the
in-process run bit for bit, and a configure with a bad mixture setting (each field in
turn) is refused with its reason while the estimator goes on serving the other targets."""

from __future__ import annotations

import struct
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import relnav
from relnav import _relnav as w
from relnav import bus
from bus_support import connected_bus, default_setup, running_estimator, white_pose_stream
from relnav.track import CORE_FIELDS
from test_bus_hostile import RawTarget, pose

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
CONFIGURE_OFF = {name: off for name, off, _ in w.wire_field_offsets("configure")}
MIXTURE = {"filter.kinds": '["mekf", "ukf", "rmekf"]', "filter.rmekf_noise": '"mixture"',
           "filter.rmekf_outlier_rate": "0.15", "filter.rmekf_outlier_factor": "25.0", "scenario.duration_s": "8.0"}


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    if a.dtype == float:
        return bool(np.array_equal(np.ascontiguousarray(a).view(np.uint64), np.ascontiguousarray(b).view(np.uint64)))
    return bool(np.array_equal(a, b))


def test_val_robust_scenario_with_the_mixture_rmekf_over_the_bus_equals_in_process(tmp_path):
    """``relnav.runs.run_once`` of ``robust.toml`` with the mixture matched to its Type I
    errors (rate 0.15, factor 25, no gate for the robust MEKF's own sake: the scenario's
    gate stays on for all three): every row of every filter's track (states, covariances,
    NIS, gating) and the NEES equal the in-process run bit for bit; the model reached the
    estimator (a Student-t run gives other numbers)."""
    from relnav.runs import run_once

    sc = relnav.load_scenario(CONFIGS / "robust.toml", overrides=MIXTURE)
    assert sc.filter.rmekf_noise == "mixture"
    local = run_once(sc, seed=4)
    with bus.estimator_bus(log_path=tmp_path / "estimator.log") as b:
        remote = run_once(sc, seed=4, bus=b)
        student = run_once(relnav.load_scenario(CONFIGS / "robust.toml", overrides={**MIXTURE, "filter.rmekf_noise": '"student_t"'}),
                           seed=4, bus=b)
    st = remote.bus_status
    n_meas = int(np.count_nonzero(remote.meas.valid))
    assert (st["received"], st["rejected"], st["lost"], st["missing"], st["filter_errors"]) == (n_meas, 0, 0, 0, 0), st
    for kind in sc.filter.kinds:
        a, r = local.tracks[kind], remote.tracks[kind]
        for name in CORE_FIELDS:
            assert same_bits(r[name], a[name]), f"{kind}: {name} differs between the bus and in-process"
        np.testing.assert_array_equal(remote.nees(kind), local.nees(kind))
    rm = remote.tracks["rmekf"]
    assert np.isfinite(rm.nis).sum() > n_meas // 2, "the robust MEKF made updates"
    assert not np.array_equal(student.tracks["rmekf"].states, rm.states, equal_nan=True), "the mixture setting travelled"
    for kind in ("mekf", "ukf"):  # the noise model is the robust MEKF's alone
        assert same_bits(student.tracks[kind].states, remote.tracks[kind].states), kind


class Raw3(RawTarget):
    """:class:`RawTarget` with the robust MEKF's estimates too."""

    def __init__(self, b: bus.Bus, target: str) -> None:
        super().__init__(b, target)
        with self.cond:
            self.estimates["rmekf"] = []


def patched(payload: bytes, field: str, fmt: str, value: Any) -> bytes:
    off = CONFIGURE_OFF[field]
    n = struct.calcsize(fmt)
    return payload[:off] + struct.pack(fmt, value) + payload[off + n :]


# (field, struct format, bad value, the refusal's reason)
HOSTILE = [
    ("rmekf_outlier_rate", "<d", float("nan"), "non_finite"),
    ("rmekf_outlier_rate", "<d", -0.1, "out_of_range_or_enum"),
    ("rmekf_outlier_rate", "<d", 1.0, "out_of_range_or_enum"),
    ("rmekf_outlier_rate", "<d", float("inf"), "non_finite"),
    ("rmekf_outlier_factor", "<d", 1.0, "out_of_range_or_enum"),
    ("rmekf_outlier_factor", "<d", 0.5, "out_of_range_or_enum"),
    ("rmekf_outlier_factor", "<d", -25.0, "out_of_range_or_enum"),
    ("rmekf_outlier_factor", "<d", float("nan"), "non_finite"),
    ("rmekf_noise", "<B", 2, "out_of_range_or_enum"),
    ("rmekf_noise", "<B", 255, "out_of_range_or_enum"),
]


def test_a_hostile_mixture_configure_is_refused_with_its_reason_and_the_others_are_served(tmp_path):
    """Target ``good`` runs the mixture robust MEKF; target ``evil`` (another session) sends
    configures each with one bad mixture field, both for a new target id (no slot taken) and
    over its own run in progress (left alone). Each is answered ``config_refused`` with the
    reason docs/wire.md gives; ``good``'s estimates equal a run with no hostile traffic,
    and ``evil``'s run goes on."""
    stream, _ = white_pose_stream(120, seed=7)
    setup = default_setup(filters=("mekf", "ukf", "rmekf"), rmekf_noise="mixture", rmekf_outlier_rate=0.1,
                          rmekf_outlier_factor=16.0)
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b, connected_bus(ep) as b2:
            alone = b.run("ref", stream, setup)
            good, evil, fresh = Raw3(b, "good"), Raw3(b2, "evil"), Raw3(b2, "fresh")
            good.configure(setup, run_id=1)
            evil.configure(setup, run_id=2)
            base = setup.encode("evil", 3)
            base_fresh = setup.encode("fresh", 3)
            for k in range(len(stream)):
                good.pose(pose("good", k, stream.t_s[k], stream, k))
                evil.pose(pose("evil", k, stream.t_s[k], stream, k))
                if k % 10 == 5 and k // 10 < len(HOSTILE):
                    field, fmt, value, reason = HOSTILE[k // 10]
                    run_id = 100 + k
                    evil.control(patched(patched(base, "run_id", "<Q", run_id), field, fmt, value))
                    fresh.control(patched(patched(base_fresh, "run_id", "<Q", run_id), field, fmt, value))
                    for t in (evil, fresh):
                        s = t.status(run_id, ("config_refused", "configured"), 5)
                        assert s is not None, f"{t.target}: {field} = {value!r} got no answer"
                        assert (s["phase"], s["reason"]) == ("config_refused", reason), f"{t.target}: {field} = {value!r}: {s}"
            n = len(stream)
            assert good.wait(lambda: good.answered(range(n)), 20), "good: not every pose answered"
            assert evil.wait(lambda: evil.answered(range(n)), 20), "evil's own run stopped after its refused configures"
            assert est.alive()
            for f in ("mekf", "ukf", "rmekf"):
                es = sorted(good.estimates[f], key=lambda e: e["seq"])
                assert [e["seq"] for e in es] == list(range(n))
                ref = alone.tracks[f]
                assert same_bits(np.array([e["state"] for e in es]), ref.states), f"{f}: the hostile traffic changed good's estimates"
                ev = sorted(evil.estimates[f], key=lambda e: e["seq"])
                assert same_bits(np.array([e["state"] for e in ev]), ref.states), f"{f}: evil's run was disturbed"
            evil.control(w.wire_encode_end_of_run("evil", 2, n, False))
            fin = evil.status(2, ("finished",), 5)
            assert fin is not None and fin["received"] == n
            bad = {r: sum(1 for h in HOSTILE if h[3] == r) for r in ("non_finite", "out_of_range_or_enum")}
            assert fin["rejected_by_reason"] == bad, fin
            # the fresh id never earned a slot: a pose for it is not served
            fresh.pose(pose("fresh", 0, stream.t_s[0], stream, 0))
            assert fresh.wait(lambda: fresh.estimates["mekf"], 1.0) is None
            for t in (good, evil, fresh):
                t.close()
    log = est.log_text()
    assert "rmekf_outlier_rate" in log and "rmekf_outlier_factor" in log and "rmekf_noise" in log, "the log names the field"


@pytest.mark.parametrize("kw, words", [
    (dict(rmekf_noise="gauss"), "rmekf_noise"),
    (dict(rmekf_outlier_rate=1.0), "rmekf_outlier_rate"),
    (dict(rmekf_outlier_rate=float("nan")), "rmekf_outlier_rate"),
    (dict(rmekf_outlier_factor=1.0), "rmekf_outlier_factor"),
])
def test_filter_setup_refuses_a_bad_mixture_setting_where_it_is_made(kw, words):
    with pytest.raises(ValueError, match=words):
        default_setup(**kw).encode("t0", 1)


def test_the_mixture_settings_round_trip_through_the_one_decoder():
    c = w.wire_decode(default_setup(rmekf_noise="mixture", rmekf_outlier_rate=0.15, rmekf_outlier_factor=25.0).encode("t0", 9))
    assert (c["rmekf_noise"], c["rmekf_outlier_rate"], c["rmekf_outlier_factor"]) == ("mixture", 0.15, 25.0)
    d = w.wire_decode(default_setup().encode("t0", 9))
    assert (d["rmekf_noise"], d["rmekf_outlier_rate"], d["rmekf_outlier_factor"]) == ("student_t", 0.05, 5.0)
    assert len(default_setup().encode("t0", 9)) == w.wire_message_len("configure") == 1592
