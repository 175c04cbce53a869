"""The type stub of the native module (``sim/relnav/_relnav.pyi``) against the built module:
mypy's stubtest compares every name, parameter, default, positional-only marker and class
of the stub with what ``relnav._relnav`` exposes at run time."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_stub_matches_the_built_module():
    done = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "relnav._relnav"],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 0, f"stubtest found differences:\n{done.stdout}\n{done.stderr}"
    assert "Success" in done.stdout, done.stdout


def test_the_stub_only_filter_base_names_only_real_methods():
    """``Mekf``, ``Ukf`` and ``Rmekf`` take their methods from the stub-only base ``_Filter``.
    stubtest checks every run-time method against the base, but not that each method the
    base names exists on every class that inherits it: that is checked here."""
    import ast

    from relnav import _relnav

    stub = ast.parse((ROOT / "sim" / "relnav" / "_relnav.pyi").read_text(encoding="utf-8"))
    classes = {c.name: c for c in stub.body if isinstance(c, ast.ClassDef)}
    base = [f.name for f in classes["_Filter"].body if isinstance(f, ast.FunctionDef)]
    assert {"__new__", "predict", "process", "state", "kind"} <= set(base), base
    heirs = [n for n, c in classes.items() if any(isinstance(b, ast.Name) and b.id == "_Filter" for b in c.bases)]
    assert sorted(heirs) == ["Mekf", "Rmekf", "Ukf"], heirs
    assert not hasattr(_relnav, "_Filter"), "the base is stub-only (@type_check_only)"
    for name in heirs:
        missing = [m for m in base if m not in vars(getattr(_relnav, name))]
        assert not missing, f"{name} lacks {missing}, which the stub's _Filter gives it"
