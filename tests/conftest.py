"""Shared fixtures of the test suite.

``spheres``: the target body the tests fly, the MIT SPHERES satellite (mass 4.616 kg, ISS
unit at half fuel; inertia about diag(0.0230, 0.0242, 0.0214) kg m² with small products,
not confirmed by a source: ``/work/shared/design-brief.md``). This is the one place in
``tests/`` its numbers are written out; ``configs/*.toml`` carry the same numbers for runs.
A test function takes the fixture; module-level helpers and tables that run before any
fixture exists (``bus_support``, parametrize lists) import :data:`SPHERES` from here.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest


@dataclass(frozen=True)
class RigidBody:
    """Mass properties about the centre of mass, body axes (``[body]`` of a scenario)."""

    mass_kg: float
    #: the inertia matrix (off-diagonals are minus the products of inertia); read-only
    inertia_kg_m2: np.ndarray


def _read_only(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


SPHERES = RigidBody(
    mass_kg=4.616,
    inertia_kg_m2=_read_only(np.array([[0.0230, -0.0003, 0.0002], [-0.0003, 0.0242, -0.0001], [0.0002, -0.0001, 0.0214]])),
)


@pytest.fixture
def spheres() -> RigidBody:
    """The SPHERES body (module doc)."""
    return SPHERES
