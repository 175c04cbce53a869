"""Thousands of malformed payloads interleaved with a good run: the estimator stays up,
refuses and counts each one (per reason), and its estimates of the good run are unchanged."""

from __future__ import annotations

import struct

import numpy as np

import relnav
from relnav import _relnav as w
from bus_support import connected_bus, default_setup, running_estimator, white_pose_stream

OFF = {name: off for name, off, _ in w.wire_field_offsets("camera_pose")}


def put_f64(b: bytes, off: int, v: float) -> bytes:
    return b[:off] + struct.pack("<d", v) + b[off + 8 :]


def make_bad(good: list[bytes], stream, rng: np.random.Generator, k: int) -> tuple[str, bytes]:
    """One malformed payload to send right after good pose ``k``, and the reason the
    estimator must give for it."""
    g = good[k]
    kind = rng.integers(0, 12)
    if kind == 0:
        return "truncated", g[: rng.integers(0, len(g))]
    if kind == 1:
        return "wrong_length", g + bytes(rng.integers(1, 64))
    if kind == 2:
        others = [v for v in range(256) if v != w.WIRE_VERSION]
        return "unsupported_version", g[:2] + bytes([others[rng.integers(0, len(others))]]) + g[3:]
    if kind == 3:
        return "bad_magic", bytes([g[0] ^ 0xFF]) + g[1:]
    if kind == 4:  # NaN or inf into a random float of the body
        off = OFF["t_s"] + 8 * rng.integers(0, (OFF["flags"] - OFF["t_s"]) // 8)
        return "non_finite", put_f64(g, int(off), [np.nan, np.inf, -np.inf][rng.integers(0, 3)])
    if kind == 5:
        z = g
        for i in range(4):
            z = put_f64(z, OFF["q_obs_from_body"] + 8 * i, 0.0)
        return "zero_quaternion", z
    if kind == 6:
        q = stream.q[k] * (1.0 + rng.uniform(1e-4, 1.0))
        return "quaternion_not_unit", w.wire_encode_camera_pose("t0", k + 1, stream.t_s[k] + 1e-4, stream.r_m[k], q, stream.cov[k], validate=False)
    if kind == 7:
        cov = stream.cov[k].copy()
        cov[2, 2] = -cov[2, 2]
        return "not_positive_definite", w.wire_encode_camera_pose("t0", k + 1, stream.t_s[k] + 1e-4, stream.r_m[k], stream.q[k], cov, validate=False)
    if kind == 8:  # the next sequence number, but an image time from the past
        t_past = stream.t_s[k] - rng.uniform(0.0, 1.0)
        return "time_or_sequence_backwards", w.wire_encode_camera_pose("t0", k + 1, t_past, stream.r_m[k], stream.q[k], stream.cov[k])
    if kind == 9:  # a replay of the pose just sent
        return "time_or_sequence_backwards", g
    if kind == 10:  # a well-formed pose of another target on this target's key
        return "bad_target", w.wire_encode_camera_pose("intruder", k + 1, stream.t_s[k] + 1e-4, stream.r_m[k], stream.q[k], stream.cov[k])
    return "unknown_kind", g[:3] + bytes([rng.integers(6, 256)]) + g[4:]


def test_thousands_of_bad_payloads_change_nothing(tmp_path):
    n = 2000  # the paper's 20 s at 100 Hz
    stream, _ = white_pose_stream(n, seed=11)
    setup = default_setup()
    good = stream.encode("t0")
    rng = np.random.default_rng(2024)
    extra: dict[int, list] = {}
    expected: dict[str, int] = {}
    n_bad_pose = 0
    for k in rng.choice(n, size=1500, replace=True):
        k = int(k)
        for _ in range(2):
            reason, payload = make_bad(good, stream, rng, k)
            extra.setdefault(k, []).append(payload)
            expected[reason] = expected.get(reason, 0) + 1
            n_bad_pose += 1
    # Garbage on the control key too.
    n_bad_control = 0
    for k in rng.choice(n, size=200, replace=False):
        extra.setdefault(int(k), []).append(("control", bytes(rng.integers(0, 256, size=int(rng.integers(0, 200)), dtype=np.uint8))))
        n_bad_control += 1
    assert n_bad_pose + n_bad_control >= 3000

    # Every refusal logged: the log budget (--log-warnings-per-s, 50 by default) is lifted
    # here; tests/test_faults_resources.py checks the budget itself.
    with running_estimator(tmp_path, extra_args=["--log-warnings-per-s", "0"]) as (est, ep):
        with connected_bus(ep) as b:
            clean = b.run("t0", stream, setup)
            dirty = b.run("t0", stream, setup, extra={"t0": extra})
            again = b.run("t0", stream, setup)
            assert est.alive(), "the estimator died on bad input"
        log = est.log_text()

    st = dirty.status
    assert st["received"] == n + n_bad_pose, f"received {st['received']}, sent {n + n_bad_pose} on the pose key"
    assert st["rejected"] == n_bad_pose + n_bad_control, f"rejected {st['rejected']} of {n_bad_pose + n_bad_control} bad payloads"
    assert (st["lost"], st["missing"], st["filter_errors"]) == (0, 0, 0), st
    by = st["rejected_by_reason"]
    # Each pose payload was made to fail one way; the random control payloads fail some way.
    for reason, count in expected.items():
        assert by.get(reason, 0) >= count, f"{reason}: counted {by.get(reason, 0)}, sent {count} (plus control garbage): {by}"
    assert sum(by.values()) == n_bad_pose + n_bad_control, f"per-reason counts {by} do not add up"
    surplus = sum(by.values()) - sum(expected.values())
    assert surplus == n_bad_control, f"{surplus} refusals beyond the pose payloads' reasons, expected the {n_bad_control} control ones"
    assert log.count("rejected pose") == n_bad_pose, "every refused pose is logged"
    assert log.count("rejected control message") == n_bad_control, "every refused control message is logged"
    for f in ("mekf", "ukf"):
        a, d, c = clean.tracks[f], dirty.tracks[f], again.tracks[f]
        assert np.array_equal(d.seq, np.arange(n)), f"{f}: one estimate per good pose"
        assert np.array_equal(a.states, d.states) and np.array_equal(a.covariances, d.covariances), f"{f}: bad input changed an estimate"
        assert np.array_equal(a.nis, d.nis) and np.array_equal(a.accepted, d.accepted)
        assert np.array_equal(a.states, c.states), f"{f}: the run after the bad one differs"
        ref = relnav.run_filter(
            f, stream.t_s, stream.r_m, stream.q, stream.cov, setup.mass_kg, setup.inertia_kg_m2,
            setup.force_psd_n2_s, setup.torque_psd_n2m2_s, setup.p0, x0=setup.x0, t0_s=setup.t0_s,
        )
        assert np.array_equal(d.states, ref["states"]) and np.array_equal(d.covariances, ref["covariances"]), (
            f"{f}: the run with bad input differs from the in-process filter"
        )
