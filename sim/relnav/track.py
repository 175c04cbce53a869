"""One filter's estimates over a run: the one type the in-process runs and the bus return.

A row is one time: a truth step (``relnav.runs``), a pose of a bus run's stream
(``BusRun.as_run_filter``) or an estimate the estimator sent back (``BusRun.tracks``). The
meaning of a row is the same everywhere, that of ``relnav.run_filter``:

* ``states``/``covariances`` hold NaN where the filter had no estimate yet (before its
  initialisation, a pose no estimate came back for);
* ``updated`` says a measurement update was made at that row (applied or refused by the
  gate); the initialising row, a restart and a row where the filter failed have none;
* ``nis`` is NaN without an update, ``accepted`` is False without one;
* ``reinit`` says the filter was restarted from that row's measurement (with P0, after a
  step that failed its health check); ``lost`` says the filter had no valid estimate at
  that row (the failed step and the rows after it until the restart; NaN estimates).

A bus track also carries what the estimator said about each answer (``seq``,
``initialised``, ``failed``, ``compute_ns``, ``received_ns``, ``estimator_received``);
those are ``None`` in-process and after :meth:`FilterTrack.placed`.
"""

from __future__ import annotations

import dataclasses
from typing import Mapping

import numpy as np

#: The fields every track has (the keys of ``relnav.run_filter``'s result, plus ``t_s``).
CORE_FIELDS = ("t_s", "states", "covariances", "nis", "accepted", "updated", "reinit", "lost")


@dataclasses.dataclass(frozen=True)
class FilterTrack:
    """One filter's estimates, one row per time (module doc)."""

    t_s: np.ndarray  #: (n,) time of each row (s); NaN for a pose with no estimate
    states: np.ndarray  #: (n, 13)
    covariances: np.ndarray  #: (n, 12, 12) on ``[dr, dv, dtheta, domega]``
    nis: np.ndarray  #: (n,) NIS of the update, NaN without one
    accepted: np.ndarray  #: (n,) bool: the update was applied (not refused by the gate)
    updated: np.ndarray  #: (n,) bool: an update was made (applied or refused)
    reinit: np.ndarray  #: (n,) bool: the filter was restarted from this row's measurement
    lost: np.ndarray  #: (n,) bool: no valid estimate at this row (the filter was lost)
    # -- bus runs only ------------------------------------------------------------------
    #: (n,) int, the pose's index in the stream
    seq: np.ndarray | None = None
    #: (n,) bool, the filter was initialised from this pose
    initialised: np.ndarray | None = None
    #: (n,) bool, the filter failed on this pose (its estimate unchanged)
    failed: np.ndarray | None = None
    #: (n,) int, the estimator's time in predict + update
    compute_ns: np.ndarray | None = None
    #: (n,) int, ``time.perf_counter_ns()`` when the estimate arrived here
    received_ns: np.ndarray | None = None
    #: (n,) int, pose-key payloads the estimator had received in its run when it answered
    #: (a jump by more than one between answered poses: it received poses whose answers
    #: were lost on the way back)
    estimator_received: np.ndarray | None = None

    @classmethod
    def from_run_filter(cls, t_s: np.ndarray, out: Mapping[str, np.ndarray]) -> "FilterTrack":
        """The result of ``relnav.run_filter`` over the rows with times ``t_s``."""
        updated = np.asarray(out["updated"], dtype=bool)
        return cls(
            t_s=np.asarray(t_s, dtype=float),
            states=out["states"],
            covariances=out["covariances"],
            nis=out["nis"],
            accepted=np.asarray(out["accepted"], dtype=bool) & updated,
            updated=updated,
            reinit=np.asarray(out["reinit"], dtype=bool),
            lost=np.asarray(out["lost"], dtype=bool),
        )

    def __len__(self) -> int:
        return int(self.states.shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        """A core field by name, so that a track reads like ``relnav.run_filter``'s dict
        (``track["states"]``) and code comparing the two needs no special case."""
        if name not in CORE_FIELDS:
            raise KeyError(f"{name!r} is not one of {CORE_FIELDS}")
        value: np.ndarray = getattr(self, name)
        return value

    def bus_field(self, name: str) -> np.ndarray:
        """A bus-only field (``"seq"``, ``"received_ns"``, ...), with a clear error for a
        track that has none (in-process, or :meth:`placed`)."""
        value: np.ndarray | None = getattr(self, name)
        if name in CORE_FIELDS or value is None:
            raise ValueError(f"this track has no bus field {name!r} (only a bus run's own tracks do)")
        return value

    @property
    def reinit_count(self) -> int:
        """Restarts after a failed step."""
        return int(np.count_nonzero(self.reinit))

    @property
    def sigma(self) -> np.ndarray:
        """(n, 12) 1-σ per error state."""
        return np.sqrt(np.diagonal(self.covariances, axis1=1, axis2=2))

    @property
    def acceptance(self) -> np.ndarray:
        """(n,) float: 1 the update was applied, 0 the gate refused it, NaN without an
        update (the ``<f>_accepted`` column of ``run.parquet``)."""
        return np.where(self.updated, self.accepted.astype(float), np.nan)

    def placed(self, rows: np.ndarray, n: int, t_s: np.ndarray | None = None) -> "FilterTrack":
        """This track's rows put at ``rows`` of an ``n``-row grid (times ``t_s``, or this
        track's own times at ``rows`` and NaN elsewhere); the other rows hold no estimate.
        The bus-only fields are left out (they describe the estimator's answers)."""
        rows = np.asarray(rows, dtype=np.int64)
        if rows.shape != (len(self),):
            raise ValueError(f"rows must have one index per row of the track ({len(self)}), got shape {rows.shape}")
        if t_s is not None and np.shape(t_s) != (n,):
            raise ValueError(f"t_s must have shape ({n},), got {np.shape(t_s)}")
        if len(self) == n and np.array_equal(rows, np.arange(n)):  # nothing moves: no copies
            return FilterTrack(self.t_s if t_s is None else t_s, self.states, self.covariances, self.nis,
                               self.accepted, self.updated, self.reinit, self.lost)
        cols: dict[str, np.ndarray] = {}
        for name in CORE_FIELDS:
            v: np.ndarray = getattr(self, name)
            if name == "t_s" and t_s is not None:
                cols[name] = t_s
                continue
            a = np.full((n,) + v.shape[1:], False if v.dtype == bool else np.nan, dtype=v.dtype)
            a[rows] = v
            cols[name] = a
        return FilterTrack(**cols)
