"""``relnav replay LOG``: recorded poses through the filters (the paper's section 9).

The log format (CSV or Parquet, an optional JSON sidecar naming the frame) is
:mod:`relnav.logformat`'s, documented in ``docs/data-format.md`` ("Replay logs"); this
module turns a scanned log into what the filters take and what ``run.parquet`` holds
(:mod:`relnav.replay_run` runs the filters over it).

The measurement covariance is the log's own where it has covariance columns (``sigma_*``
or ``cov_ij``), times ``filter.meas_cov_scale`` (and the per-block
``meas_cov_scale_position``, ``meas_cov_scale_attitude``); otherwise ``diag(σ_r², σ_θ²)`` from the
scenario's ``camera.white_sigma_position_m`` and ``camera.white_sigma_attitude_rad``,
scaled per row by ``max(1, eta2 / pixel_sigma_px²)`` where ``eta2`` is given (the paper:
"R is a function of η²"), times ``filter.meas_cov_scale``. Mass properties, noise
intensities, P0 and gating come from the scenario (``--config``, or the built-in defaults).
Body force and torque columns are the filters' known inputs (zero without them); truth
columns give errors and NEES.

A malformed log is refused as a whole, with the line (row) and column that are wrong;
nothing is written.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from relnav.logformat import (S_COV, S_ETA2, S_Q, S_R, S_T, S_TRUTH, S_U, SPOOL_COLUMNS, LogError, LogInfo,
                              cov_from_upper, scan_log)

if TYPE_CHECKING:
    from relnav.scenario import Scenario

__all__ = ["LogError", "LogInfo", "PoseLog", "scan_log", "read_log", "spooled_log", "measurement_covariances"]


@dataclass(frozen=True)
class PoseLog:
    """Rows of a scanned log, in observer axes (:mod:`relnav.logformat`)."""

    t_s: np.ndarray
    r_m: np.ndarray
    q: np.ndarray
    valid: np.ndarray
    eta2: np.ndarray | None
    #: (M, 6, 6) the log's measurement covariances (attitude block in
    #: ``attitude_cov_frame`` axes), or None: the scenario's white noise
    cov: np.ndarray | None = None
    #: (M, 3) body force and torque over the interval ending at each row
    force_body_n: np.ndarray | None = None
    torque_body_nm: np.ndarray | None = None
    #: (M, 13) truth (NaN rows where the log has none), or None
    truth: np.ndarray | None = None
    attitude_cov_frame: str = "body"

    @staticmethod
    def from_spool(block: np.ndarray, info: LogInfo) -> "PoseLog":
        """Rows of a spooled log (:data:`relnav.logformat.SPOOL_COLUMNS`) as a :class:`PoseLog`."""
        lay = info.layout
        valid = np.isfinite(block[:, S_Q.start])
        cov = None
        if lay.cov is not None:
            upper = np.where(valid[:, None], block[:, S_COV], np.eye(6)[np.triu_indices(6)])
            cov = cov_from_upper(upper)
        u = block[:, S_U]
        return PoseLog(block[:, S_T], block[:, S_R], block[:, S_Q], valid, block[:, S_ETA2] if lay.has_eta2 else None,
                       cov, u[:, 0:3], u[:, 3:6], block[:, S_TRUTH] if lay.has_truth else None, info.attitude_cov_frame)


    def filter_arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(r_m, q, force_body_n, torque_body_nm)`` as ``relnav.run_filter`` takes them: a
        missed frame's pose as finite placeholders (the filter does not see it), zero
        inputs for a log without input columns. Both replay paths send these."""
        r = np.where(self.valid[:, None], self.r_m, 0.0)
        q = np.where(self.valid[:, None], self.q, np.array([1.0, 0.0, 0.0, 0.0]))
        zeros = np.zeros((len(self.t_s), 3))
        force = self.force_body_n if self.force_body_n is not None else zeros
        torque = self.torque_body_nm if self.torque_body_nm is not None else zeros
        return r, q, force, torque


def read_log(path: str | Path, thruster_wrench: np.ndarray | None = None) -> PoseLog:
    """The whole log in memory (for small logs and the API; ``relnav replay`` streams it);
    ``thruster_wrench`` as :func:`relnav.logformat.scan_log`'s."""
    import tempfile

    fd, name = tempfile.mkstemp(prefix=".relnav-log.", suffix=".f64")
    os.close(fd)
    spool = Path(name)
    try:
        return spooled_log(scan_log(path, spool, thruster_wrench))
    finally:
        spool.unlink(missing_ok=True)


def spooled_log(info: LogInfo) -> PoseLog:
    """The whole of a log scanned with a spool, in memory."""
    if info.spool is None:
        raise ValueError("this log was scanned without a spool")
    block = np.fromfile(info.spool, dtype=np.float64).reshape(info.rows, SPOOL_COLUMNS)
    return PoseLog.from_spool(block, info)


def log_covariances(log: PoseLog, sigma_r_m: float, sigma_theta_rad: float, pixel_sigma_px: float) -> np.ndarray:
    """(M, 6, 6) covariances of a log without covariance columns (module doc)."""
    base = np.diag([sigma_r_m**2] * 3 + [sigma_theta_rad**2] * 3)
    scale = np.ones(len(log.t_s))
    if log.eta2 is not None and pixel_sigma_px > 0:
        e = np.where(np.isnan(log.eta2), 0.0, log.eta2)
        scale = np.maximum(1.0, e / pixel_sigma_px**2)
    return base[None, :, :] * scale[:, None, None]


def measurement_covariances(scenario: "Scenario", log: PoseLog) -> np.ndarray:
    """(M, 6, 6) covariances the filters are given (module doc)."""
    factors = scenario.filter.meas_cov_factors()[None]
    if log.cov is not None:
        return log.cov * factors
    cam = scenario.camera
    cov = log_covariances(log, cam.white_sigma_position_m, cam.white_sigma_attitude_rad, cam.pixel_sigma_px)
    return cov * factors


def measurement_columns(log: PoseLog) -> dict[str, np.ndarray]:
    """The ``run.parquet`` columns of the log itself: ``t_s``, ``truth_<s>`` (with truth
    columns), ``meas_<s>``, ``meas_valid``, ``meas_eta2``."""
    from relnav.metrics import STATE_NAMES

    n = len(log.t_s)
    cols: dict[str, np.ndarray] = {"t_s": log.t_s}
    if log.truth is not None:
        for i, s in enumerate(STATE_NAMES):
            cols[f"truth_{s}"] = log.truth[:, i]
    meas = np.full((n, 13), np.nan)
    meas[:, 0:3] = np.where(log.valid[:, None], log.r_m, np.nan)
    meas[:, 6:10] = np.where(log.valid[:, None], log.q, np.nan)
    for i, s in enumerate(STATE_NAMES):
        cols[f"meas_{s}"] = meas[:, i]
    cols["meas_valid"] = log.valid
    cols["meas_eta2"] = log.eta2 if log.eta2 is not None else np.full(n, np.nan)
    return cols


def filter_columns(kind: str, states: np.ndarray, sigma: np.ndarray, nis: np.ndarray, acceptance: np.ndarray,
                   err: np.ndarray | None = None, nees: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The ``run.parquet`` columns of one filter (with truth: ``<f>_err_<e>``, ``<f>_nees``)."""
    from relnav.metrics import ERROR_NAMES, STATE_NAMES

    cols = {f"{kind}_{s}": states[:, i] for i, s in enumerate(STATE_NAMES)}
    cols |= {f"{kind}_sig_{e}": sigma[:, i] for i, e in enumerate(ERROR_NAMES)}
    if err is not None and nees is not None:
        cols |= {f"{kind}_err_{e}": err[:, i] for i, e in enumerate(ERROR_NAMES)}
        cols[f"{kind}_nees"] = nees
    cols[f"{kind}_nis"] = nis
    cols[f"{kind}_accepted"] = acceptance
    return cols
