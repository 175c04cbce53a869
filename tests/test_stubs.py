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
