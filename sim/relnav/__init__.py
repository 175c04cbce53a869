"""relnav: relative navigation testbed for a tumbling spacecraft.

MuJoCo provides the truth, a camera model turns it into pose measurements, and the Rust
filters (MEKF, USQUE-UKF and the robust Student-t MEKF in ``relnav-core``) estimate the target's state, either
in-process through these bindings or in the Zenoh estimator process.

State layout everywhere: ``x = [r(3), v(3), q(4: w, x, y, z), omega(3)]``, see
``docs/conventions.md``.
"""

import importlib
from typing import TYPE_CHECKING, Any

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
from relnav.scenario import ConfigError, load_scenario

if TYPE_CHECKING:
    from relnav.camera import Measurements, simulate_measurements
    from relnav.dataset import open_campaign
    from relnav.truth import TruthRun, simulate_truth, simulate_truth_batch

#: Names imported on first use: the camera (OpenCV) and truth (MuJoCo) modules take ~40 MB
#: that a replay or report, which never uses them, should not pay for.
_LAZY = {
    "Measurements": "relnav.camera",
    "simulate_measurements": "relnav.camera",
    "TruthRun": "relnav.truth",
    "simulate_truth": "relnav.truth",
    "simulate_truth_batch": "relnav.truth",
    "open_campaign": "relnav.dataset",
}


def __getattr__(name: str) -> Any:
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'relnav' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value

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
    "open_campaign",
]
