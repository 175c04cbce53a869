"""The Python bindings of relnav-wire: one encoder/decoder for both sides of the bus."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from relnav import _relnav as w


def pose_bytes(**kw) -> bytes:
    args = dict(
        target="t0",
        seq=3,
        t_s=0.03,
        r_m=np.array([1.0, -0.5, 0.25]),
        q_obs_from_body=np.array([0.5, 0.5, -0.5, 0.5]),
        cov_6x6=np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4]),
        force_body_n=np.array([0.112, 0.0, 0.0]),
        torque_body_nm=np.array([0.0, 0.0, 0.0108]),
    )
    args.update(kw)
    return w.wire_encode_camera_pose(**args)


def test_pose_round_trip_and_layout():
    b = pose_bytes()
    assert len(b) == w.wire_message_len("camera_pose") == 456
    assert b[:4] == b"RN" + bytes([w.WIRE_VERSION, 1]), f"header {b[:4]!r}"
    m = w.wire_decode(b)
    assert m["kind"] == "camera_pose" and m["target"] == "t0" and m["seq"] == 3
    np.testing.assert_array_equal(m["q_obs_from_body"], [0.5, 0.5, -0.5, 0.5])
    np.testing.assert_array_equal(m["cov_6x6"], np.diag([1e-6, 2e-6, 3e-6, 1e-4, 2e-4, 3e-4]))
    # The documented offsets point at the fields (little-endian f64).
    off = {name: (o, n) for name, o, n in w.wire_field_offsets("camera_pose")}
    assert struct.unpack_from("<d", b, off["t_s"][0])[0] == 0.03
    assert struct.unpack_from("<4d", b, off["q_obs_from_body"][0]) == (0.5, 0.5, -0.5, 0.5)
    assert struct.unpack_from("<Q", b, off["seq"][0])[0] == 3
    assert struct.unpack_from("<3d", b, off["torque_body_nm"][0]) == (0.0, 0.0, 0.0108)


def test_batch_encoder_equals_single_encoder():
    n = 5
    rng = np.random.default_rng(0)
    t = 0.01 * np.arange(n)
    r = rng.standard_normal((n, 3))
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    cov = np.tile(np.eye(6) * 1e-4, (n, 1, 1))
    f = rng.standard_normal((n, 3))
    batch = w.wire_encode_camera_poses("tgt", t, r, q, cov, f, None, seq0=10)
    for k, b in enumerate(batch):
        one = w.wire_encode_camera_pose("tgt", 10 + k, t[k], r[k], q[k], cov[k], f[k], None)
        assert b == one, f"pose {k}: batch and single encodings differ"


@pytest.mark.parametrize(
    "change, reason",
    [
        (dict(t_s=float("nan")), "non_finite"),
        (dict(r_m=np.array([0.0, np.inf, 0.0])), "non_finite"),
        (dict(q_obs_from_body=np.zeros(4)), "zero_quaternion"),
        (dict(q_obs_from_body=np.array([1.0, 0.1, 0.0, 0.0])), "quaternion_not_unit"),
        (dict(cov_6x6=-np.eye(6)), "not_positive_definite"),
        (dict(cov_6x6=np.eye(6) + np.triu(np.full((6, 6), 0.1), 1)), "not_symmetric"),
        (dict(target="a/b"), "bad_target"),
    ],
)
def test_validating_encoder_and_decoder_name_the_problem(change, reason):
    with pytest.raises(ValueError, match=rf"\[{reason}\]"):
        pose_bytes(**change)
    if "target" not in change:  # a bad target cannot even be encoded
        bad = pose_bytes(validate=False, **change)
        with pytest.raises(ValueError, match=rf"\[{reason}\]"):
            w.wire_decode(bad)


def test_decoder_refuses_damaged_headers():
    b = pose_bytes()
    cases = {
        "truncated": b[:455],
        "wrong_length": b + b"\0",
        "unsupported_version": b[:2] + bytes([w.WIRE_VERSION + 1]) + b[3:],
        "bad_magic": b"XN" + b[2:],
        "unknown_kind": b[:3] + b"\x09" + b[4:],
    }
    for reason, data in cases.items():
        with pytest.raises(ValueError, match=rf"\[{reason}\]"):
            w.wire_decode(data)
    assert w.WIRE_REASONS[0] == "unused" and "time_or_sequence_backwards" in w.WIRE_REASONS


def test_configure_end_of_run_estimate_round_trip(spheres):
    J = spheres.inertia_kg_m2
    x0 = np.array([1, 0, 0, -0.1, 0, 0, 0, 0, 0, 1, 0.1, 0, 0], dtype=float)
    c = w.wire_encode_configure("t0", 9, spheres.mass_kg, J, np.eye(3) * 1e-8, np.eye(3) * 1e-10, x0, np.eye(12) * 1e-3, t0_s=0.5, gate_probability=0.999, filters=["ukf"])
    m = w.wire_decode(c)
    assert (m["kind"], m["run_id"], m["filters"], m["gate_probability"], m["t0_s"]) == ("configure", 9, ["ukf"], 0.999, 0.5)
    np.testing.assert_array_equal(m["inertia_kg_m2"], J)
    with pytest.raises(ValueError, match="mass_kg"):
        w.wire_encode_configure("t0", 9, -1.0, J, np.eye(3), np.eye(3), x0, np.eye(12))
    with pytest.raises(ValueError, match="gate_probability"):
        w.wire_encode_configure("t0", 9, 1.0, J, np.eye(3), np.eye(3), x0, np.eye(12), gate_probability=1.5)
    with pytest.raises(ValueError, match="init"):
        w.wire_encode_configure("t0", 9, 1.0, J, np.eye(3), np.eye(3), x0, np.eye(12), init="sometimes")
    e = w.wire_decode(w.wire_encode_end_of_run("t0", 9, 2001, True))
    assert (e["kind"], e["sent"], e["shutdown"]) == ("end_of_run", 2001, True)
    est = w.wire_decode(w.wire_encode_estimate("t0", "mekf", 4, 0.04, x0, np.eye(12), nis=3.5))
    assert (est["kind"], est["filter"], est["seq"], est["nis"], est["accepted"]) == ("estimate", "mekf", 4, 3.5, True)
    assert len(w.wire_encode_estimate("t0", "ukf", 0, 0.0, x0, np.eye(12))) == w.wire_message_len("estimate") == 1368


def test_docs_wire_md_tables_match_the_layout():
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "wire.md").read_text()
    sections = {
        "camera_pose": "## Camera pose",
        "estimate": "## Estimate",
        "configure": "## Configure",
        "end_of_run": "## End of run",
        "status": "## Status",
    }
    for kind, title in sections.items():
        assert f"{title} (kind " in doc and f"{w.wire_message_len(kind)} bytes)" in doc, f"{kind}: heading with length"
        body = doc.split(title, 1)[1].split("\n## ", 1)[0]
        for name, off, n in w.wire_field_offsets(kind):
            cell = f"`{name}`" if name != "reserved" else "`reserved`"
            assert f"| {off} | {n} | {cell} |" in body, f"docs/wire.md {kind}: row '| {off} | {n} | {cell} |' missing"
    for code, reason in enumerate(w.WIRE_REASONS[1:], start=1):
        if reason != "unused":
            assert f"| {code} | `{reason}` |" in doc, f"reason {code} {reason} not documented"
    assert len(w.WIRE_REASONS) == 32 and w.WIRE_REASONS.count("unused") == 5
    # the body lengths, not only the totals
    kinds = {"camera_pose": "1 camera pose", "estimate": "2 estimate", "configure": "3 configure", "end_of_run": "4 end of run", "status": "5 status"}
    for kind, label in kinds.items():
        total = w.wire_message_len(kind)
        assert f"| {label} | {total - 8} | {total} |" in doc, f"{kind}: body length row missing"


def test_wire_stubs_match_the_module():
    """The `.pyi` entries for the wire bindings name the same functions and parameters as
    the built module (mypy.stubtest does this for everything once it is installed)."""
    import ast
    import inspect
    from pathlib import Path

    import relnav

    stub = ast.parse((Path(relnav.__file__).parent / "_relnav.pyi").read_text())
    stubbed = {
        f.name: [a.arg for a in f.args.args + f.args.kwonlyargs]
        for f in stub.body
        if isinstance(f, ast.FunctionDef) and f.name.startswith("wire_")
    }
    built = {n for n in dir(w) if n.startswith("wire_")}
    assert set(stubbed) == built, f"stub-only {set(stubbed) - built}, module-only {built - set(stubbed)}"
    for name, params in stubbed.items():
        got = list(inspect.signature(getattr(w, name)).parameters)
        assert got == params, f"{name}: module parameters {got}, stub {params}"


def test_one_zenoh_version_on_both_sides():
    """The Rust crate and the Python package are pinned to the same Zenoh release, and the
    installed Python package and the locked crate are that release."""
    import re
    import tomllib
    from importlib.metadata import version
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    cargo = tomllib.loads((root / "Cargo.toml").read_text())["workspace"]["dependencies"]["zenoh"]["version"]
    py = [d for d in tomllib.loads((root / "pyproject.toml").read_text())["project"]["dependencies"] if d.startswith("eclipse-zenoh")]
    assert cargo.startswith("="), f"the zenoh crate must be pinned exactly, got {cargo!r}"
    pinned = cargo.lstrip("=")
    assert py == [f"eclipse-zenoh=={pinned}"], f"pyproject pins {py}, Cargo.toml {cargo}"
    assert version("eclipse-zenoh") == pinned, f"installed eclipse-zenoh {version('eclipse-zenoh')}, pinned {pinned}"
    lock = (root / "Cargo.lock").read_text()
    locked = re.findall(r'name = "zenoh"\nversion = "([^"]+)"', lock)
    assert locked == [pinned], f"Cargo.lock has zenoh {locked}, pinned {pinned}"
