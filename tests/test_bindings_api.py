"""The binding ergonomics of issue 16 on the real extension: one coercion rule for array
arguments (what ``numpy.asarray(a, dtype=float64)`` takes), sizes checked before
allocating (``MemoryError``/``ValueError``, never an abort), and docstrings and signatures
that ``help()`` can show (real defaults, no ``Ellipsis``)."""

from __future__ import annotations

import inspect
import subprocess
import sys

import numpy as np
import pytest

import relnav
from relnav import _relnav
from bus_support import SPHERES, X0_TUMBLE, white_pose_stream

J = np.asarray(SPHERES.inertia_kg_m2, dtype=float)
P0 = np.diag([1e-4] * 3 + [1e-3] * 3 + [1e-3] * 3 + [1e-4] * 3)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and np.array_equal(a.view(np.uint64), b.view(np.uint64))


def variants(a: np.ndarray):
    """The same numbers as a list, as float32-representable values in float32 (only where
    exact), non-contiguous, and Fortran-ordered."""
    yield "list", a.tolist()
    wide = np.zeros(a.shape[:-1] + (2 * a.shape[-1],)) if a.ndim else None
    if wide is not None:
        wide[..., ::2] = a
        yield "strided", wide[..., ::2]
    yield "fortran", np.asfortranarray(a)


def test_array_likes_give_the_same_bits_as_float64_arrays():
    stream, _ = white_pose_stream(40)
    args = dict(t_s=stream.t_s, r_m=stream.r_m, q=stream.q, R=stream.cov)
    ref = relnav.run_filter("ukf", args["t_s"], args["r_m"], args["q"], args["R"], SPHERES.mass_kg, J, 1e-8, 1e-10, P0)
    for name in args:
        for how, v in variants(np.asarray(args[name])):
            kw = dict(args, **{name: v})
            out = relnav.run_filter("ukf", kw["t_s"], kw["r_m"], kw["q"], kw["R"], SPHERES.mass_kg, J, 1e-8, 1e-10, P0)
            assert same_bits(out["states"], ref["states"]), f"{name} as {how}"
    # ints, nested lists and float32 where the values are exact in float32
    out = relnav.run_filter("ukf", stream.t_s, stream.r_m, stream.q, stream.cov, 5, np.diag([1, 2, 2]).tolist(),
                            [1e-8, 1e-8, 1e-8], np.eye(3, dtype=np.float32) * np.float32(0.5), P0.tolist())
    want = relnav.run_filter("ukf", stream.t_s, stream.r_m, stream.q, stream.cov, 5.0, np.diag([1.0, 2.0, 2.0]),
                             1e-8, np.eye(3) * 0.5, P0)
    assert same_bits(out["states"], want["states"])
    # a mask as a list of ints
    v = [1] * 40
    v[7] = 0
    m = relnav.run_filter("mekf", stream.t_s, stream.r_m, stream.q, stream.cov, 5.0, J, 1e-8, 1e-10, P0, valid=v)
    assert not m["updated"][7] and m["updated"][8]


def test_every_binding_takes_array_likes():
    x = relnav.propagate(X0_TUMBLE.tolist(), 0.01, 5, SPHERES.mass_kg, J.tolist())
    assert same_bits(x, relnav.propagate(X0_TUMBLE, 0.01, 5, SPHERES.mass_kg, J))
    f = relnav.Mekf(X0_TUMBLE.tolist(), P0.tolist(), SPHERES.mass_kg, J.tolist(), [1e-8] * 3, 1e-10)
    g = relnav.Mekf(X0_TUMBLE, P0, SPHERES.mass_kg, J, 1e-8, 1e-10)
    f.predict(0.01, force_body_n=[0, 0, 1])
    g.predict(0.01, force_body_n=np.array([0.0, 0.0, 1.0]))
    nis_a = f.update(x[1, 0:3].tolist(), x[1, 6:10].tolist(), (np.eye(6) * 1e-4).tolist())
    nis_b = g.update(x[1, 0:3], x[1, 6:10], np.eye(6) * 1e-4)
    assert nis_a == nis_b and same_bits(f.state, g.state)
    assert f.nees(x[1].tolist()) == g.nees(x[1])
    n = relnav.nees(f.state[None].tolist(), f.covariance[None].tolist(), x[1:2].tolist())
    assert n[0] == g.nees(x[1])
    s = relnav.init_from_measurement([1, 0, 0], [1, 0, 0, 0], [0, 0, 1])
    assert same_bits(s, relnav.init_from_measurement(np.array([1.0, 0, 0]), np.array([1.0, 0, 0, 0]), np.array([0, 0, 1.0])))
    u = relnav.interval_inputs([0, 1, 2, 3], [[1, 0, 0], [3, 0, 0], [5, 0, 0]], [1, 3], [True, True])
    want = relnav.interval_inputs(np.arange(4.0), np.array([[1.0, 0, 0], [3, 0, 0], [5, 0, 0]]), np.array([1.0, 3.0]),
                                  np.ones(2, dtype=bool))
    assert same_bits(u, want) and u[1, 0] == 4.0, "the mean over the interval (1, 3]"
    info = _relnav.pcrb_information(x.tolist(), 0.01, SPHERES.mass_kg, J, 1e-8, [1e-10] * 3, P0,
                                    np.tile(np.eye(6) * 1e-4, (6, 1, 1)).tolist(), [1] * 6)
    ref = _relnav.pcrb_information(x, 0.01, SPHERES.mass_kg, J, np.eye(3) * 1e-8, np.eye(3) * 1e-10, P0,
                                   np.tile(np.eye(6) * 1e-4, (6, 1, 1)), np.ones(6, dtype=bool))
    assert same_bits(info, ref), "pcrb_information takes PSDs as psd3 does and array-likes"
    b = _relnav.wire_encode_camera_pose("t0", 0, 0.0, [1, 0, 0], [1, 0, 0, 0], np.eye(6).tolist())
    assert b == _relnav.wire_encode_camera_pose("t0", 0, 0.0, np.array([1.0, 0, 0]), np.array([1.0, 0, 0, 0]), np.eye(6))


def test_shapes_and_types_are_clear_errors():
    with pytest.raises(ValueError, match=r"x0 must have shape \(13,\), got \(12,\)"):
        relnav.propagate(np.zeros(12), 0.01, 5, SPHERES.mass_kg, J)
    with pytest.raises(ValueError, match=r"inertia_kg_m2 must have shape \(3, 3\), got \(9,\)"):
        relnav.propagate(X0_TUMBLE, 0.01, 5, SPHERES.mass_kg, J.ravel())
    stream, _ = white_pose_stream(10)
    with pytest.raises(ValueError, match=r"r_m must have shape \(10, 3\), got \(10, 4\)"):
        relnav.run_filter("mekf", stream.t_s, stream.q, stream.q, stream.cov, 5.0, J, 1e-8, 1e-10, P0)
    with pytest.raises(ValueError, match=r"force_psd_n2_s must be a number, a \(3,\) or a \(3, 3\) array, got shape \(2,\)"):
        relnav.run_filter("mekf", stream.t_s, stream.r_m, stream.q, stream.cov, 5.0, J, [1.0, 2.0], 1e-10, P0)
    with pytest.raises(TypeError, match="x0"):
        relnav.propagate("not an array", 0.01, 5, SPHERES.mass_kg, J)


def test_sizes_are_checked_before_allocating_and_the_interpreter_survives():
    """``relnav.propagate(x0, 0.01, 10**12, 4.616, J)`` used to abort the interpreter (Rust
    allocation failure, rc 134); run in a child so that a regression cannot take pytest
    down with it."""
    code = (
        "import numpy as np, relnav\n"
        f"x0 = np.array({X0_TUMBLE.tolist()})\n"
        "J = np.diag([0.023, 0.024, 0.021])\n"
        "for steps, err in ((10**12, MemoryError), (2**63, ValueError)):\n"
        "    try:\n"
        "        relnav.propagate(x0, 0.01, steps, 4.616, J)\n"
        "    except err as e:\n"
        "        print(type(e).__name__, e)\n"
        "print(relnav.propagate(x0, 0.01, 3, 4.616, J).shape)\n"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert lines[0].startswith("MemoryError propagate's trajectory needs 208000.000 GB"), lines
    assert lines[1].startswith("ValueError") and "do not fit in memory" in lines[1], lines
    assert lines[2] == "(4, 13)", "and the interpreter goes on"


def public_callables():
    for name in _relnav.__all__:
        obj = getattr(_relnav, name)
        if isinstance(obj, type):
            yield name, obj
            for m, v in vars(obj).items():
                if not m.startswith("_"):
                    yield f"{name}.{m}", v
        elif callable(obj):
            yield name, obj


def test_every_binding_has_a_real_docstring_and_signature():
    seen = 0
    for name, obj in public_callables():
        doc = inspect.getdoc(obj) or ""
        assert len(doc) > 30, f"{name}: docstring {doc!r}"
        assert "see `_relnav.pyi`" not in doc, f"{name}: a docstring that points elsewhere"
        if isinstance(obj, property) or name.split(".")[-1] in ("state", "covariance", "time_s", "kind"):
            continue
        sig = inspect.signature(obj)
        for p in sig.parameters.values():
            assert p.default is not Ellipsis, f"{name}({p.name}=...): the default is not shown"
        seen += 1
    assert seen >= 20
    text = inspect.getdoc(relnav.run_filter)
    for word in ("Arguments", "Returns", "Raises", "reinit", "lost", "attitude_cov_frame", "(N, 13)", "(s)"):
        assert word in text, f"run_filter's docstring lacks {word!r}"
    assert "max_dt_s=0.01" in str(inspect.signature(relnav.run_filter))
    assert "max_dt_s=0.01" in str(inspect.signature(relnav.Mekf))
