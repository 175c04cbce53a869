"""Type stubs of the native module ``relnav._relnav`` (checked by tests/test_stubs.py)."""

import numpy as np
import numpy.typing as npt

__version__: str

def propagate(
    x0: npt.NDArray[np.float64],
    dt_s: float,
    steps: int,
    mass_kg: float,
    inertia_kg_m2: npt.NDArray[np.float64],
    force_body_n: npt.NDArray[np.float64] | None = None,
    torque_body_nm: npt.NDArray[np.float64] | None = None,
    force_obs_n: npt.NDArray[np.float64] | None = None,
    torque_obs_nm: npt.NDArray[np.float64] | None = None,
) -> npt.NDArray[np.float64]:
    """RK4-propagate ``x0`` over ``steps`` steps; returns a ``(steps + 1, 13)`` array."""
