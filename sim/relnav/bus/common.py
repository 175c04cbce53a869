"""What every part of the bus shares: its error, the default key prefix, the filter names."""

from __future__ import annotations

#: Default key prefix.
PREFIX = "relnav"
#: The filters an estimator runs for a target unless told otherwise.
FILTERS = ("mekf", "ukf")


class BusError(RuntimeError):
    """The bus run could not be completed (estimator absent, gone, refused the run, timed out)."""
