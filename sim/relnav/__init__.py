"""relnav: relative navigation testbed for a tumbling spacecraft.

MuJoCo provides the truth, a camera model turns it into pose measurements, and the Rust
filters (MEKF, USQUE-UKF and the robust Student-t MEKF in ``relnav-core``) estimate the target's state, either
in-process through these bindings or in the Zenoh estimator process.

State layout everywhere: ``x = [r(3), v(3), q(4: w, x, y, z), omega(3)]``, see
``docs/conventions.md``.
"""

from relnav._relnav import (
    Mekf,
    Rmekf,
    Ukf,
    __version__,
    chi2_quantile,
    init_from_measurement,
    interval_inputs,
    nees,
    propagate,
    run_filter,
)
from relnav.camera import Measurements, simulate_measurements
from relnav.scenario import ConfigError, load_scenario
from relnav.truth import TruthRun, simulate_truth, simulate_truth_batch

__all__ = [
    "__version__",
    "propagate",
    "Mekf",
    "Ukf",
    "Rmekf",
    "run_filter",
    "nees",
    "chi2_quantile",
    "init_from_measurement",
    "interval_inputs",
    "Measurements",
    "simulate_measurements",
    "ConfigError",
    "load_scenario",
    "TruthRun",
    "simulate_truth",
    "simulate_truth_batch",
]
