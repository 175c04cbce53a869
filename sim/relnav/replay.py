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
import os
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, Iterator

import numpy as np

if TYPE_CHECKING:
    from relnav.scenario import Scenario

REQUIRED = ("t_s", "rx", "ry", "rz", "qw", "qx", "qy", "qz")
OPTIONAL = ("eta2",)
#: Columns of a spooled (parsed and checked) log: t_s, r (3), q (4, unit; NaN on a missed
#: frame), eta2 (NaN where absent).
SPOOL_COLUMNS = 9
#: Physical lines parsed at a time.
CHUNK_LINES = 5_000


class LogError(ValueError):
    """A replay log is malformed; the message names the line and column."""


@dataclass(frozen=True)
class PoseLog:
    t_s: np.ndarray
    r_m: np.ndarray
    q: np.ndarray
    valid: np.ndarray
    eta2: np.ndarray | None

    @staticmethod
    def from_spool(block: np.ndarray, has_eta2: bool) -> "PoseLog":
        """Rows of a spooled log (:data:`SPOOL_COLUMNS`) as a :class:`PoseLog`."""
        valid = np.isfinite(block[:, 4])
        return PoseLog(block[:, 0], block[:, 1:4], block[:, 4:8], valid, block[:, 8] if has_eta2 else None)


@dataclass(frozen=True)
class LogInfo:
    """What the scan of a log found (:func:`scan_log`); the rows themselves are in
    :attr:`spool` (float64, ``rows x SPOOL_COLUMNS``) when one was asked for."""

    path: Path
    has_eta2: bool
    rows: int
    valid: int
    #: row index of the first pose (the filters start there)
    first_valid: int
    t_first_s: float
    t_last_s: float
    #: the longest time between two rows, its line and the time before it
    longest_gap_s: float
    longest_gap_line: int
    longest_gap_after_s: float
    #: the median time between rows of the first chunk (the log's usual rate)
    typical_interval_s: float
    spool: Path | None

    def chunks(self, rows: int) -> Iterator[tuple[int, PoseLog]]:
        """``(first row, PoseLog)`` of ``rows`` spooled rows at a time."""
        if self.spool is None:
            raise ValueError("this log was scanned without a spool")
        with self.spool.open("rb") as f:
            start = 0
            while start < self.rows:
                n = min(rows, self.rows - start)
                block = np.fromfile(f, dtype=np.float64, count=n * SPOOL_COLUMNS).reshape(n, SPOOL_COLUMNS)
                yield start, PoseLog.from_spool(block, self.has_eta2)
                start += n


def _lines(f: IO[str], p: Path) -> Iterator[tuple[int, str]]:
    """Non-blank, non-comment lines with their line numbers."""
    try:
        for no, line in enumerate(f, start=1):
            s = line.strip()
            if s and not s.startswith("#"):
                yield no, line
    except UnicodeDecodeError:
        raise LogError(f"{p}: cannot read: not UTF-8 text") from None
    except OSError as e:
        raise LogError(f"{p}: cannot read: {e.strerror or e}") from None


def _cell(text: str, p: Path, line: int, column: str) -> float:
    c = text.strip()
    if c == "" or c.lower() == "nan":
        return math.nan
    try:
        v = float(c)
    except ValueError:
        raise LogError(f"{p}: line {line}, column {column}: {c!r} is not a number") from None
    if not math.isfinite(v):
        raise LogError(f"{p}: line {line}, column {column}: {c!r} is not finite")
    return v


def _parse(rows: list[list[str]], lines: list[int], header: list[str], p: Path) -> np.ndarray:
    """The cells of ``rows`` as numbers, NaN where empty (``_cell``'s rules)."""
    width = len(header)
    data = np.empty((len(rows), width))
    for i, row in enumerate(rows):
        if len(row) != width:
            raise LogError(f"{p}: line {lines[i]}: {len(row)} fields, expected {width}")
        try:
            data[i] = [float(c) for c in row]  # the common case; NaN spellings give NaN
        except ValueError:
            data[i] = [_cell(c, p, lines[i], header[k]) for k, c in enumerate(row)]
    bad = np.argwhere(np.isinf(data))
    if bad.size:
        i, k = (int(v) for v in bad[0])
        raise LogError(f"{p}: line {lines[i]}, column {header[k]}: {rows[i][k].strip()!r} is not finite")
    return data


class _Scan:
    """The checks that span chunks (time order, counts, the longest gap)."""

    def __init__(self, p: Path, header: list[str]) -> None:
        self.p = p
        self.col = {c: i for i, c in enumerate(header)}
        self.order = [self.col[c] for c in REQUIRED] + ([self.col["eta2"]] if "eta2" in self.col else [])
        self.rows = self.valid = 0
        self.first_valid = -1
        self.t_first = self.t_prev = math.nan
        self.gap = (0.0, 0, 0.0)
        self.typical = math.nan

    def chunk(self, data: np.ndarray, lines: list[int]) -> np.ndarray:
        """Check one parsed chunk; return it in spool layout (:data:`SPOOL_COLUMNS`)."""
        p = self.p
        t = data[:, self.col["t_s"]]
        nan_t = np.flatnonzero(np.isnan(t))
        if nan_t.size:
            raise LogError(f"{p}: line {lines[int(nan_t[0])]}, column t_s: a time is required on every row")
        prev = np.concatenate([[self.t_prev], t[:-1]])
        step = t - prev
        bad = np.flatnonzero(step <= 0)
        if bad.size:
            i = int(bad[0])
            raise LogError(f"{p}: line {lines[i]}, column t_s: {t[i]:.9g} s does not increase "
                           f"(previous {prev[i]:.9g} s)")
        if self.rows == 0:
            self.t_first = float(t[0])
            if t.size > 1:
                self.typical = float(np.median(np.diff(t)))
        finite = np.isfinite(step)
        if np.any(finite):
            i = int(np.nanargmax(np.where(finite, step, -np.inf)))
            if step[i] > self.gap[0]:
                self.gap = (float(step[i]), lines[i], float(prev[i]))
        pose = data[:, [self.col[c] for c in REQUIRED[1:]]]
        present = ~np.isnan(pose)
        partial = np.flatnonzero(present.any(axis=1) & ~present.all(axis=1))
        if partial.size:
            raise LogError(f"{p}: line {lines[int(partial[0])]}: some pose cells are empty "
                           "(leave all of rx..qz empty for a missed frame)")
        valid = present.all(axis=1)
        q = pose[:, 3:7]
        norms = np.linalg.norm(q, axis=1)
        off = np.flatnonzero(valid & (np.abs(norms - 1.0) > 1e-3))
        if off.size:
            i = int(off[0])
            raise LogError(f"{p}: line {lines[i]}: quaternion norm {norms[i]:.6g} is not 1 (to 1e-3)")
        out = np.full((len(t), SPOOL_COLUMNS), np.nan)
        out[:, 0] = t
        out[:, 1:4] = np.where(valid[:, None], pose[:, 0:3], np.nan)
        out[:, 4:8] = np.where(valid[:, None], q / np.where(valid, norms, 1.0)[:, None], np.nan)
        if "eta2" in self.col:
            eta2 = data[:, self.col["eta2"]]
            neg = np.flatnonzero(valid & (eta2 < 0))
            if neg.size:
                i = int(neg[0])
                raise LogError(f"{p}: line {lines[i]}, column eta2: {eta2[i]:.6g} is negative")
            out[:, 8] = eta2
        if self.first_valid < 0 and np.any(valid):
            self.first_valid = self.rows + int(np.flatnonzero(valid)[0])
        self.rows += len(t)
        self.valid += int(np.sum(valid))
        self.t_prev = float(t[-1])
        return out


def _header(p: Path, no_line: tuple[int, str] | None) -> list[str]:
    if no_line is None:
        raise LogError(f"{p}: empty log (expected a header line {','.join(REQUIRED)}[,eta2])")
    header = [h.strip() for h in next(csv.reader([no_line[1]]))]
    missing = [c for c in REQUIRED if c not in header]
    if missing:
        raise LogError(f"{p}: header lacks column(s) {', '.join(missing)} (got {', '.join(header)})")
    unknown = [c for c in header if c not in REQUIRED + OPTIONAL]
    if unknown:
        raise LogError(f"{p}: unknown column(s) {', '.join(unknown)} (expected {', '.join(REQUIRED + OPTIONAL)})")
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise LogError(f"{p}: column(s) {', '.join(dup)} appear more than once in the header")
    return header


def scan_log(path: str | Path, spool: Path | None = None) -> LogInfo:
    """Read and check the whole log in chunks (memory bounded by a chunk), refusing it as a
    whole with the line and column of the first problem; with ``spool``, the checked rows
    are written there (binary float64, :data:`SPOOL_COLUMNS` a row) for the replay to read."""
    p = Path(path)
    if p.is_dir():
        raise LogError(f"{p}: is a directory, not a log file")
    try:
        f = p.open(encoding="utf-8", newline="")
    except FileNotFoundError:
        raise LogError(f"{p}: no such log file") from None
    except OSError as e:
        raise LogError(f"{p}: cannot read: {e.strerror or e}") from None
    out = spool.open("wb") if spool is not None else None
    try:
        with f:
            it = _lines(f, p)
            header = _header(p, next(it, None))
            scan = _Scan(p, header)
            done = False
            while not done:
                lines, texts = [], []
                for no, text in it:
                    lines.append(no)
                    texts.append(text)
                    if len(texts) >= CHUNK_LINES:
                        break
                else:
                    done = True
                if not texts:
                    break
                block = scan.chunk(_parse(list(csv.reader(texts)), lines, header, p), lines)
                if out is not None:
                    out.write(block.tobytes())
    except BaseException:
        if out is not None and spool is not None:
            out.close()
            spool.unlink(missing_ok=True)
        raise
    if out is not None:
        out.close()
    if scan.rows == 0:
        raise LogError(f"{p}: no data rows after the header")
    if scan.first_valid < 0:
        raise LogError(f"{p}: no row has a pose: nothing to filter")
    gap, gap_line, gap_after = scan.gap
    return LogInfo(p, "eta2" in header, scan.rows, scan.valid, scan.first_valid, scan.t_first, scan.t_prev,
                   gap, gap_line, gap_after, scan.typical, spool)


def read_log(path: str | Path) -> PoseLog:
    """The whole log in memory (for small logs and the API; ``relnav replay`` streams it)."""
    import tempfile

    fd, name = tempfile.mkstemp(prefix=".relnav-log.", suffix=".f64")
    os.close(fd)
    spool = Path(name)
    try:
        info = scan_log(path, spool)
        block = np.fromfile(spool, dtype=np.float64).reshape(info.rows, SPOOL_COLUMNS)
    finally:
        spool.unlink(missing_ok=True)
    return PoseLog.from_spool(block, info.has_eta2)


def log_covariances(log: PoseLog, sigma_r_m: float, sigma_theta_rad: float, pixel_sigma_px: float) -> np.ndarray:
    """(M, 6, 6) measurement covariances (module doc)."""
    base = np.diag([sigma_r_m**2] * 3 + [sigma_theta_rad**2] * 3)
    scale = np.ones(len(log.t_s))
    if log.eta2 is not None and pixel_sigma_px > 0:
        e = np.where(np.isnan(log.eta2), 0.0, log.eta2)
        scale = np.maximum(1.0, e / pixel_sigma_px**2)
    return base[None, :, :] * scale[:, None, None]


def measurement_covariances(scenario: "Scenario", log: PoseLog) -> np.ndarray:
    """(M, 6, 6) covariances the filters are given: :func:`log_covariances` with the
    scenario's camera noise, times ``filter.meas_cov_scale``."""
    cam = scenario.camera
    cov = log_covariances(log, cam.white_sigma_position_m, cam.white_sigma_attitude_rad, cam.pixel_sigma_px)
    return cov * scenario.filter.meas_cov_scale


def measurement_columns(log: PoseLog) -> dict[str, np.ndarray]:
    """The ``run.parquet`` columns of the log itself: ``t_s``, ``meas_<s>``, ``meas_valid``, ``meas_eta2``."""
    from relnav.metrics import STATE_NAMES

    n = len(log.t_s)
    cols: dict[str, np.ndarray] = {"t_s": log.t_s}
    meas = np.full((n, 13), np.nan)
    meas[:, 0:3] = np.where(log.valid[:, None], log.r_m, np.nan)
    meas[:, 6:10] = np.where(log.valid[:, None], log.q, np.nan)
    for i, s in enumerate(STATE_NAMES):
        cols[f"meas_{s}"] = meas[:, i]
    cols["meas_valid"] = log.valid
    cols["meas_eta2"] = log.eta2 if log.eta2 is not None else np.full(n, np.nan)
    return cols


def filter_columns(kind: str, states: np.ndarray, sigma: np.ndarray, nis: np.ndarray,
                   acceptance: np.ndarray) -> dict[str, np.ndarray]:
    """The ``run.parquet`` columns of one filter without truth."""
    from relnav.metrics import ERROR_NAMES, STATE_NAMES

    cols = {f"{kind}_{s}": states[:, i] for i, s in enumerate(STATE_NAMES)}
    cols |= {f"{kind}_sig_{e}": sigma[:, i] for i, e in enumerate(ERROR_NAMES)}
    cols[f"{kind}_nis"] = nis
    cols[f"{kind}_accepted"] = acceptance
    return cols


def replay(scenario: "Scenario", log: PoseLog) -> dict[str, np.ndarray]:
    """Both filters over the log (no truth) in one call each: the run-table columns that
    exist without truth (the in-memory reference of ``relnav replay``'s streamed run)."""
    from relnav.runs import FilterInputs, run_filters_inprocess

    if scenario.filter.init == "truth":
        raise LogError("replay has no truth to start from: use filter.init = 'measurement'")
    n = len(log.t_s)
    r = np.where(log.valid[:, None], log.r_m, 0.0)
    q = np.where(log.valid[:, None], log.q, np.array([1.0, 0.0, 0.0, 0.0]))
    fi = FilterInputs(log.t_s, r, q, measurement_covariances(scenario, log), log.valid, np.zeros((n, 3)), np.zeros((n, 3)))
    tracks = run_filters_inprocess(scenario, fi)
    cols = measurement_columns(log)
    for kind, tr in tracks.items():
        cols |= filter_columns(kind, tr.states, tr.sigma, tr.nis, tr.acceptance)
    return cols
