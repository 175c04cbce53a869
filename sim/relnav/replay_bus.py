"""A replay log through the estimator process on the bus (``python -m relnav.bus replay``).

The second replay path: the same reader (:func:`relnav.replay.scan_log`), the same filter
inputs (:meth:`relnav.replay.PoseLog.filter_arrays`, :func:`relnav.replay.measurement_covariances`)
and the same scenario settings (:func:`relnav.runs.run_filters_bus`, which takes them from
:func:`relnav.filter_settings.filter_kwargs`) as ``relnav replay``; the estimates come back
over Zenoh from ``relnav-estimator`` instead of ``relnav.run_filter`` in-process, and go
through the same writer (:func:`relnav.replay_run.replay_to` with the estimator's
estimates as its :data:`~relnav.replay_run.ChunkFilter`), so ``run.parquet``,
``summary.json`` and the figures are those of ``relnav replay``, bit for bit on the same
log (``tests/test_replay_bus.py``). ``bus.npz`` is added: the estimator's own answers.

Unlike ``relnav replay`` this holds the whole log and every estimate in memory (a bus run
collects its estimates as they arrive; ``docs/data-format.md``).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from relnav.logformat import LogInfo
from relnav.replay import PoseLog, measurement_covariances, spooled_log
from relnav.replay_run import ReplayResult, replay_to, track_rows

if TYPE_CHECKING:
    from relnav.bus import Bus, BusRun
    from relnav.scenario import Scenario


class _Recording:
    """``bus`` with :meth:`relnav.bus.Bus.run`'s options fixed (pace, window, timeouts, ...)
    and the :class:`~relnav.bus.BusRun` kept, for :func:`relnav.runs.run_filters_bus` (which
    calls ``bus.run(target, stream, setup)`` and returns only the tracks on the log's rows)."""

    def __init__(self, bus: "Bus", options: dict[str, Any]):
        self.bus, self.options = bus, options
        self.run_: "BusRun | None" = None

    def run(self, target: str, stream: Any, setup: Any, **kw: Any) -> "BusRun":
        self.run_ = self.bus.run(target, stream, setup, **(self.options | kw))
        return self.run_


def log_scenario(scenario: "Scenario", log: PoseLog) -> "Scenario":
    """``scenario`` with the axes of the log's own covariances (when it has them), as
    :func:`relnav.replay_run.log_filter_kwargs` gives them in-process."""
    if log.cov is None:
        return scenario
    frame = "observer" if log.attitude_cov_frame == "observer" else "measured_body"
    return dataclasses.replace(scenario, camera=dataclasses.replace(scenario.camera, covariance_frame=frame))


def replay_over_bus(scenario: "Scenario", info: LogInfo, out_dir: Path, bus: "Bus", target: str, *,
                    figures: bool = True, command: str = "", run_options: dict[str, Any] | None = None
                    ) -> tuple[ReplayResult, "BusRun"]:
    """The scanned log (``info``, with its spool) through the estimator on ``bus`` (ready)
    as ``target``; writes ``run.parquet``, ``summary.json``, the figures and ``bus.npz``
    into ``out_dir``. ``run_options``: :meth:`relnav.bus.Bus.run`'s keywords."""
    from relnav.bus.runfile import BUS_FILE, save_bus_run
    from relnav.runs import FilterInputs, run_filters_bus

    log = spooled_log(info)
    r, q, force, torque = log.filter_arrays()
    fi = FilterInputs(log.t_s, r, q, measurement_covariances(scenario, log), log.valid, force, torque)
    rec = _Recording(bus, dict(run_options or {}))
    tracks, status = run_filters_bus(log_scenario(scenario, log), fi, rec, target)
    assert rec.run_ is not None
    pose_row = np.flatnonzero(log.valid)
    del fi, log

    def from_estimator(sc: "Scenario", kind: str, first_row: int, chunk: PoseLog, cov: np.ndarray,
                       carry: Any) -> dict[str, np.ndarray]:
        return track_rows(tracks[kind], slice(first_row, first_row + len(chunk.t_s)), chunk.truth)

    on_bus = {"estimator": f"relnav-estimator on the bus, target {target}", "status": status}
    res = replay_to(scenario, info, out_dir, figures=figures, command=command, filters=from_estimator,
                    extra_summary={"bus": on_bus})
    save_bus_run(out_dir / BUS_FILE, rec.run_, pose_row)
    return res, rec.run_
