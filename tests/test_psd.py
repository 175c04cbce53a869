"""One rule for process-noise intensities (relnav.psd): a number, a (3,) diagonal or a (3, 3)
matrix. The Python helper (used by the bus's FilterSetup and the scenario's [filter]) and the
Rust bindings' ``psd3`` (relnav.Mekf/Ukf, relnav.run_filter) get the same inputs here and
must accept and refuse the same ones, and read an accepted one as the same matrix."""

from __future__ import annotations

import numpy as np
import pytest

import relnav
from relnav import bus, psd
from relnav import _relnav as wire

X0 = np.array([1.0, 0.0, 0.0, -0.1, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.1, -0.02, -0.0001])
P0 = np.diag([1e-4] * 3 + [1e-3] * 3 + [1e-3] * 3 + [1e-4] * 3)
FULL = np.array([[3e-8, 1e-8, 0.0], [1e-8, 2e-8, 0.5e-8], [0.0, 0.5e-8, 1e-8]])

ACCEPTED = {
    "python float": 2e-8,
    "python int": 1,
    "numpy float64 scalar": np.float64(2e-8),
    "numpy float32 scalar": np.float32(2e-8),
    "0-d array": np.array(2e-8),
    "(3,) diagonal": np.array([1e-8, 2e-8, 3e-8]),
    "(3, 3) matrix": FULL,
}
REFUSED = {
    "(1,)": np.array([2e-8]),
    "(1, 1)": np.array([[2e-8]]),
    "(0,)": np.zeros(0),
    "(2,)": np.full(2, 1e-8),
    "(4,)": np.full(4, 1e-8),
    "(9,) flattened": FULL.ravel(),
    "(3, 1)": np.full((3, 1), 1e-8),
    "(1, 3)": np.full((1, 3), 1e-8),
    "(2, 2)": np.eye(2) * 1e-8,
    "(3, 3, 1)": FULL[:, :, None],
    "(3, 3, 3)": np.broadcast_to(FULL, (3, 3, 3)).copy(),
    "a string": "1e-8",
    "None": None,
    "complex": 1e-8 + 1e-9j,
}


def rust_filter(force_psd, spheres) -> relnav.Ukf:
    return relnav.Ukf(X0, P0, spheres.mass_kg, spheres.inertia_kg_m2, force_psd, 1e-10)


@pytest.mark.parametrize("value", ACCEPTED.values(), ids=ACCEPTED.keys())
def test_both_sides_accept_and_read_it_as_the_same_matrix(value, spheres):
    m = psd.psd3("force_psd_n2_s", value)
    assert m.shape == (3, 3) and m.dtype == np.float64
    # Rust reads the raw value; a filter given the Python helper's matrix predicts the same
    # covariance, bit for bit (the force noise enters the velocity block of Qd).
    a, b = rust_filter(value, spheres), rust_filter(m, spheres)
    a.predict(1.0)
    b.predict(1.0)
    assert np.array_equal(a.covariance.view(np.uint64), b.covariance.view(np.uint64))
    # and over the bus: the Configure carries exactly that matrix
    setup = bus.FilterSetup(spheres.mass_kg, spheres.inertia_kg_m2, value, value, X0, P0)
    msg = wire.wire_decode(setup.encode("t", 1))
    assert np.array_equal(msg["force_psd_n2_s"], m) and np.array_equal(msg["torque_psd_n2m2_s"], m)


def test_a_different_matrix_gives_a_different_prediction(spheres):
    """The bit-for-bit check above can fail: the PSD does reach the prediction."""
    a, b = rust_filter(FULL, spheres), rust_filter(2 * FULL, spheres)
    a.predict(1.0)
    b.predict(1.0)
    assert not np.array_equal(a.covariance, b.covariance)


@pytest.mark.parametrize("value", REFUSED.values(), ids=REFUSED.keys())
def test_both_sides_refuse_it_naming_the_argument(value, spheres):
    with pytest.raises(ValueError, match="force_psd_n2_s must be a number, a \\(3,\\) or a \\(3, 3\\) array"):
        psd.psd3("force_psd_n2_s", value)
    with pytest.raises(ValueError, match="force_psd_n2_s must be a number, a \\(3,\\) or a \\(3, 3\\)"):
        rust_filter(value, spheres)
    with pytest.raises(ValueError, match="torque_psd_n2m2_s must be"):
        bus.FilterSetup(spheres.mass_kg, spheres.inertia_kg_m2, 1e-8, value, X0, P0)


def test_a_scenario_diagonal_goes_through_the_same_helper():
    sc = relnav.scenario.scenario_from_dict({"filter": {"force_psd_n2_s": [1e-8, 2e-8, 3e-8], "torque_psd_n2m2_s": 4e-10}})
    f, tau = sc.filter.psds(sc.disturbance)
    assert np.array_equal(f, np.diag([1e-8, 2e-8, 3e-8])) and np.array_equal(tau, 4e-10 * np.eye(3))
