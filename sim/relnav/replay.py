"""``relnav replay LOG``: recorded camera poses through both filters (the paper's section 9).

The log is a CSV file with a header line and one row per image:

| column | unit | required |
| --- | --- | --- |
| ``t_s`` | s, strictly increasing | yes |
| ``rx, ry, rz`` | m, observer axes | yes |
| ``qw, qx, qy, qz`` | ``q_obs_from_body``, unit (to 1e-3; renormalised) | yes |
| ``eta2`` | px², mean squared reprojection error | no |

Empty cells or the words ``nan`` mark a missed frame (all pose cells of the row empty).
The measurement covariance is ``diag(σ_r², σ_θ²)`` from the scenario's
``camera.white_sigma_position_m`` and ``camera.white_sigma_attitude_rad``, scaled per row
by ``max(1, eta2 / pixel_sigma_px²)`` where ``eta2`` is given (the paper: "R is a function
of η²"). Mass properties, noise intensities, P0 and gating come from the scenario
(``--config``, or the built-in defaults).

A malformed log is refused as a whole, with the line number and column that are wrong;
nothing is written.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from relnav.scenario import Scenario

REQUIRED = ("t_s", "rx", "ry", "rz", "qw", "qx", "qy", "qz")
OPTIONAL = ("eta2",)


class LogError(ValueError):
    """A replay log is malformed; the message names the line and column."""


@dataclass(frozen=True)
class PoseLog:
    t_s: np.ndarray
    r_m: np.ndarray
    q: np.ndarray
    valid: np.ndarray
    eta2: np.ndarray | None


def read_log(path: str | Path) -> PoseLog:
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise LogError(f"{p}: no such log file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise LogError(f"{p}: cannot read: {e}") from None
    rows = list(csv.reader(line for line in text.splitlines() if line.strip() and not line.lstrip().startswith("#")))
    if not rows:
        raise LogError(f"{p}: empty log (expected a header line {','.join(REQUIRED)}[,eta2])")
    header = [h.strip() for h in rows[0]]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise LogError(f"{p}: header lacks column(s) {', '.join(missing)} (got {', '.join(header)})")
    unknown = [c for c in header if c not in REQUIRED + OPTIONAL]
    if unknown:
        raise LogError(f"{p}: unknown column(s) {', '.join(unknown)} (expected {', '.join(REQUIRED + OPTIONAL)})")
    col = {c: i for i, c in enumerate(header)}
    n = len(rows) - 1
    if n == 0:
        raise LogError(f"{p}: no data rows after the header")
    data = np.full((n, len(header)), np.nan)
    for i, row in enumerate(rows[1:]):
        line = i + 2
        if len(row) != len(header):
            raise LogError(f"{p}: line {line}: {len(row)} fields, expected {len(header)}")
        for c, cell in enumerate(row):
            cell = cell.strip()
            if cell == "" or cell.lower() == "nan":
                continue
            try:
                v = float(cell)
            except ValueError:
                raise LogError(f"{p}: line {line}, column {header[c]}: {cell!r} is not a number") from None
            if not math.isfinite(v):
                raise LogError(f"{p}: line {line}, column {header[c]}: {cell!r} is not finite")
            data[i, c] = v
    t = data[:, col["t_s"]]
    if np.any(np.isnan(t)):
        line = int(np.flatnonzero(np.isnan(t))[0]) + 2
        raise LogError(f"{p}: line {line}, column t_s: a time is required on every row")
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        line = int(bad[0]) + 3
        raise LogError(f"{p}: line {line}, column t_s: {t[bad[0] + 1]!r} s does not increase (previous {t[bad[0]]!r} s)")
    pose = data[:, [col[c] for c in REQUIRED[1:]]]
    present = ~np.isnan(pose)
    partial = np.flatnonzero(present.any(axis=1) & ~present.all(axis=1))
    if partial.size:
        line = int(partial[0]) + 2
        raise LogError(f"{p}: line {line}: some pose cells are empty (leave all of rx..qz empty for a missed frame)")
    valid = present.all(axis=1)
    if not np.any(valid):
        raise LogError(f"{p}: no row has a pose: nothing to filter")
    r = pose[:, 0:3]
    q = pose[:, 3:7]
    norms = np.linalg.norm(q, axis=1)
    off = np.flatnonzero(valid & (np.abs(norms - 1.0) > 1e-3))
    if off.size:
        line = int(off[0]) + 2
        raise LogError(f"{p}: line {line}: quaternion norm {norms[off[0]]:.6g} is not 1 (to 1e-3)")
    q = np.where(valid[:, None], q / np.where(valid, norms, 1.0)[:, None], np.nan)
    eta2 = None
    if "eta2" in col:
        eta2 = data[:, col["eta2"]]
        neg = np.flatnonzero(valid & (eta2 < 0))
        if neg.size:
            line = int(neg[0]) + 2
            raise LogError(f"{p}: line {line}, column eta2: {eta2[neg[0]]!r} is negative")
    return PoseLog(t, r, q, valid, eta2)


def log_covariances(log: PoseLog, sigma_r_m: float, sigma_theta_rad: float, pixel_sigma_px: float) -> np.ndarray:
    """(M, 6, 6) measurement covariances (module doc)."""
    base = np.diag([sigma_r_m**2] * 3 + [sigma_theta_rad**2] * 3)
    scale = np.ones(len(log.t_s))
    if log.eta2 is not None and pixel_sigma_px > 0:
        e = np.where(np.isnan(log.eta2), 0.0, log.eta2)
        scale = np.maximum(1.0, e / pixel_sigma_px**2)
    return base[None, :, :] * scale[:, None, None]


def replay(scenario: "Scenario", log: PoseLog) -> dict[str, np.ndarray]:
    """Both filters over the log (no truth): the run-table columns that exist without truth."""
    from relnav.metrics import ERROR_NAMES, STATE_NAMES
    from relnav.runs import FilterInputs, run_filters_inprocess

    if scenario.filter.init == "truth":
        raise LogError("replay has no truth to start from: use filter.init = 'measurement'")
    cam = scenario.camera
    cov = log_covariances(log, cam.white_sigma_position_m, cam.white_sigma_attitude_rad, cam.pixel_sigma_px)
    cov = cov * scenario.filter.meas_cov_scale
    n = len(log.t_s)
    r = np.where(log.valid[:, None], log.r_m, 0.0)
    q = np.where(log.valid[:, None], log.q, np.array([1.0, 0.0, 0.0, 0.0]))
    fi = FilterInputs(log.t_s, r, q, cov, log.valid, np.zeros((n, 3)), np.zeros((n, 3)))
    tracks = run_filters_inprocess(scenario, fi)
    cols: dict[str, np.ndarray] = {"t_s": log.t_s}
    meas = np.full((n, 13), np.nan)
    meas[:, 0:3] = np.where(log.valid[:, None], log.r_m, np.nan)
    meas[:, 6:10] = np.where(log.valid[:, None], log.q, np.nan)
    for i, s in enumerate(STATE_NAMES):
        cols[f"meas_{s}"] = meas[:, i]
    cols["meas_valid"] = log.valid
    cols["meas_eta2"] = log.eta2 if log.eta2 is not None else np.full(n, np.nan)
    for kind, tr in tracks.items():
        for i, s in enumerate(STATE_NAMES):
            cols[f"{kind}_{s}"] = tr.states[:, i]
        for i, e in enumerate(ERROR_NAMES):
            cols[f"{kind}_sig_{e}"] = tr.sigma[:, i]
        cols[f"{kind}_nis"] = tr.nis
        cols[f"{kind}_accepted"] = tr.acceptance
    return cols
