"""The streamed replay: a scanned log (:func:`relnav.replay.scan_log`) through the filters
chunk by chunk, written as it goes, so that memory does not grow with the log.

Each chunk of :data:`CHUNK_ROWS` rows goes through ``relnav.run_filter`` once per filter,
continuing from where the previous chunk left the filter: its state, covariance and time
at the last row with a pose (the filter's own state; rows after it are predictions made on
a copy, as in one call over the whole log). In ``tests/test_cli_replay.py`` (chunks of 37
rows, missed frames across chunk boundaries) the result equals one call over the whole log
bit for bit, both filters; a filter built from a state renormalises its quaternion
(relnav-core's ``RigidState::validated``), which could move a last bit at a chunk start.
The chunk's columns are written as one row group of
``run.parquet`` (the columns of :func:`relnav.replay.replay`) and then dropped; what
survives a chunk is per-filter counts (:mod:`relnav.health`), sums for the MEKF − UKF RMS,
and the rows the figures need.

Figures (``relnav.plots.tracking``, ``filter_difference``, ``nis_single``: what
``run_figures`` draws without truth): a log of at most :data:`FIGURE_ALL_ROWS` rows is
drawn whole. A longer one is drawn from its envelope, per figure: the time axis is cut into
equal row buckets and, in each, the rows where any series of that figure (measurement, both
filters' states; their difference; NIS) has its minimum or maximum are kept, so every
spike and the range of every curve survive at the figure's resolution. matplotlib needs
hundreds of bytes a plotted point, so the bucket counts, not the log, bound the figures'
memory. The summary says which was done.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable

import numpy as np

from relnav.health import FilterHealth
from relnav.metrics import STATE_NAMES
from relnav.filter_settings import filter_kwargs
from relnav.replay import LogError, LogInfo, PoseLog, filter_columns, measurement_columns, measurement_covariances

if TYPE_CHECKING:
    from relnav.scenario import Scenario

#: Rows per chunk: a chunk's covariances are CHUNK_ROWS x 1152 bytes per filter.
CHUNK_ROWS = 10_000
#: Logs up to this many rows are drawn whole; longer ones from their envelope, in this many
#: time buckets per figure (matplotlib needs ~400 bytes a plotted point: the tracking
#: figures' 12 series share their rows, so they get the fewest buckets).
FIGURE_ALL_ROWS = 5_000
TRACKING_BUCKETS = 250
DIFFERENCE_BUCKETS = 250
NIS_BUCKETS = 1_000
#: The filters plotted (relnav.plots draws both; a missing one is drawn as NaN).
FIGURE_FILTERS = ("mekf", "ukf")
_POSE_STATES = ("rx", "ry", "rz", "qw", "qx", "qy", "qz")


def _segment_extremes(values: np.ndarray, seg_start: np.ndarray) -> np.ndarray:
    """Row indices of the minimum and maximum of each segment (NaN ignored)."""
    out = []
    n = len(values)
    seg_id = np.repeat(np.arange(len(seg_start)), np.diff(np.append(seg_start, n)))
    for fill, reduce in ((np.inf, np.minimum), (-np.inf, np.maximum)):
        v = np.where(np.isnan(values), fill, values)
        ext = reduce.reduceat(v, seg_start)
        hit = np.flatnonzero((v == ext[seg_id]) & np.isfinite(v))
        if hit.size:
            _, first = np.unique(seg_id[hit], return_index=True)
            out.append(hit[first])
    return np.concatenate(out) if out else np.zeros(0, dtype=np.int64)


def _tracking_series(cols: dict[str, np.ndarray]) -> list[np.ndarray]:
    names = [f"meas_{s}" for s in _POSE_STATES] + [f"{f}_{s}" for f in FIGURE_FILTERS for s in STATE_NAMES]
    return [cols[c] for c in names if c in cols]


def _difference_series(cols: dict[str, np.ndarray]) -> list[np.ndarray]:
    if all(f"{f}_rx" in cols for f in FIGURE_FILTERS):
        return [cols[f"mekf_{s}"] - cols[f"ukf_{s}"] for s in STATE_NAMES]
    return [cols[f"{f}_{s}"] for f in FIGURE_FILTERS for s in STATE_NAMES if f"{f}_{s}" in cols]


def _nis_series(cols: dict[str, np.ndarray]) -> list[np.ndarray]:
    return [cols[f"{f}_nis"] for f in FIGURE_FILTERS if f"{f}_nis" in cols]


@dataclass
class _Envelope:
    """The rows one figure function is drawn from (module doc)."""

    name: str
    rows: int
    buckets: int
    columns: tuple[str, ...]
    series: Callable[[dict[str, np.ndarray]], list[np.ndarray]]
    kept: dict[str, list[np.ndarray]] = field(default_factory=dict)
    count: int = 0

    @property
    def bucket(self) -> int:
        return 1 if self.rows <= FIGURE_ALL_ROWS else math.ceil(self.rows / self.buckets)

    def add(self, start: int, cols: dict[str, np.ndarray]) -> None:
        n = len(cols["t_s"])
        if self.bucket == 1:
            sel = np.arange(n)
        else:
            b = (start + np.arange(n)) // self.bucket
            seg_start = np.flatnonzero(np.diff(b, prepend=-1))
            picks = [_segment_extremes(v, seg_start) for v in self.series(cols)] + [seg_start]
            sel = np.unique(np.concatenate(picks))
        for c in self.columns:
            v = cols.get(c)
            self.kept.setdefault(c, []).append(np.full(len(sel), np.nan) if v is None else v[sel])
        self.count += len(sel)

    def table(self) -> dict[str, np.ndarray]:
        return {c: np.concatenate(v) for c, v in self.kept.items()}

    def description(self) -> str:
        if self.bucket == 1:
            return f"{self.name}: all {self.rows} rows"
        return (f"{self.name}: the minimum and maximum of each series in {math.ceil(self.rows / self.bucket)} time "
                f"buckets of {self.bucket} rows ({self.count} of {self.rows} rows)")


def _envelopes(rows: int) -> list[_Envelope]:
    states = tuple(f"{f}_{s}" for f in FIGURE_FILTERS for s in STATE_NAMES)
    meas = tuple(f"meas_{s}" for s in STATE_NAMES)
    nis = tuple(f"{f}_nis" for f in FIGURE_FILTERS)
    return [
        _Envelope("tracking", rows, TRACKING_BUCKETS, ("t_s",) + meas + states, _tracking_series),
        _Envelope("mekf_minus_ukf", rows, DIFFERENCE_BUCKETS, ("t_s",) + states, _difference_series),
        _Envelope("nis", rows, NIS_BUCKETS, ("t_s",) + nis, _nis_series),
    ]


def _draw(envelopes: list[_Envelope], out_dir: Path) -> None:
    """``relnav.plots.run_figures(..., has_truth=False)``, each figure from its own rows."""
    from relnav import plots

    tracking, difference, nis = (e.table() for e in envelopes)
    plots.tracking(tracking, out_dir, has_truth=False)
    _release_memory()
    plots.filter_difference(difference, out_dir)
    _release_memory()
    plots.nis_single(nis, out_dir)


@dataclass
class _Carry:
    """Where a filter stands between chunks: the state at its last pose."""

    x: np.ndarray | None = None
    p: np.ndarray | None = None
    t_s: float = math.nan


def _filter_chunk(scenario: "Scenario", kind: str, log: PoseLog, cov: np.ndarray, carry: _Carry) -> dict[str, np.ndarray] | None:
    """``relnav.run_filter`` over one chunk, continuing ``carry``; None before the first pose."""
    from relnav import _relnav

    n = len(log.t_s)
    kw = filter_kwargs(scenario)
    start = 0
    extra: dict[str, Any]
    if carry.x is None:
        idx = np.flatnonzero(log.valid)
        if idx.size == 0:
            return None
        start = int(idx[0])
        extra = dict(omega0_b_rad_s=scenario.filter.init_omega_b_rad_s)
    else:
        kw["P0"] = carry.p
        extra = dict(x0=carry.x, t0_s=carry.t_s)
    sl = slice(start, None)
    r = np.where(log.valid[:, None], log.r_m, 0.0)[sl]
    q = np.where(log.valid[:, None], log.q, np.array([1.0, 0.0, 0.0, 0.0]))[sl]
    zeros = np.zeros((n - start, 3))
    try:
        out = _relnav.run_filter(kind, np.ascontiguousarray(log.t_s[sl]), np.ascontiguousarray(r), np.ascontiguousarray(q),
                                 np.ascontiguousarray(cov[sl]), force_body_n=zeros, torque_body_nm=zeros,
                                 valid=np.ascontiguousarray(log.valid[sl]), **kw, **extra)
    except ValueError as e:
        raise LogError(f"{kind.upper()} failed on the log: {e}") from None
    last = int(np.flatnonzero(log.valid[sl])[-1]) if np.any(log.valid[sl]) else -1
    if last >= 0:
        carry.x = out["states"][last].copy()
        carry.p = out["covariances"][last].copy()
        carry.t_s = float(log.t_s[sl][last])
    res = {
        "states": np.full((n, 13), np.nan),
        "sigma": np.full((n, 12), np.nan),
        "nis": np.full(n, np.nan),
        "accepted": np.zeros(n, dtype=bool),
        "updated": np.zeros(n, dtype=bool),
    }
    res["states"][sl] = out["states"]
    res["sigma"][sl] = np.sqrt(np.diagonal(out["covariances"], axis1=1, axis2=2))
    res["nis"][sl] = out["nis"]
    updated = np.asarray(out["updated"], dtype=bool)
    res["updated"][sl] = updated
    res["accepted"][sl] = np.asarray(out["accepted"], dtype=bool) & updated
    return res


def _chunk_columns(scenario: "Scenario", log: PoseLog, carry: dict[str, _Carry],
                   health: dict[str, FilterHealth]) -> dict[str, np.ndarray]:
    """The ``run.parquet`` columns of one chunk (those of :func:`relnav.replay.replay`)."""
    n = len(log.t_s)
    cov = measurement_covariances(scenario, log)
    cols = measurement_columns(log)
    for kind in scenario.filter.kinds:
        res = _filter_chunk(scenario, kind, log, cov, carry[kind])
        if res is None:
            res = {"states": np.full((n, 13), np.nan), "sigma": np.full((n, 12), np.nan), "nis": np.full(n, np.nan),
                   "accepted": np.zeros(n, dtype=bool), "updated": np.zeros(n, dtype=bool)}
        acceptance = np.where(res["updated"], res["accepted"].astype(float), np.nan)
        cols |= filter_columns(kind, res["states"], res["sigma"], res["nis"], acceptance)
        health[kind].add(log.t_s, res["nis"], res["accepted"], res["updated"])
    return cols


def _prefer_mmap() -> None:
    """Serve every allocation above 256 kB by mmap (glibc ``mallopt(M_MMAP_THRESHOLD)``), so a
    chunk's buffers go back to the system when freed instead of staying in the heap (glibc
    raises the threshold after each large free otherwise, and the heap then grows)."""
    import ctypes

    try:
        ctypes.CDLL(None).mallopt(-3, 256 * 1024)  # M_MMAP_THRESHOLD
    except (OSError, AttributeError):
        pass


def _release_memory() -> None:
    """Give the chunks' freed memory back to the system before the figures (glibc keeps
    freed heap memory otherwise, and the figures come on top of it)."""
    import ctypes
    import gc

    import pyarrow as pa

    gc.collect()  # a closed matplotlib figure is a reference cycle
    pa.default_memory_pool().release_unused()
    try:
        ctypes.CDLL(None).malloc_trim(0)
    except (OSError, AttributeError):
        pass


@dataclass
class ReplayResult:
    """What a streamed replay wrote and found."""

    summary: dict[str, Any]
    health: list[FilterHealth]
    rms_diff: dict[str, float]


def replay_to(scenario: "Scenario", info: LogInfo, out_dir: Path, *, figures: bool = True,
              command: str = "") -> ReplayResult:
    """Replay the scanned log into ``out_dir`` (``run.parquet``, ``summary.json``, figures)."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from relnav.results import json_default

    if scenario.filter.init == "truth":
        raise LogError("replay has no truth to start from: use filter.init = 'measurement'")
    _prefer_mmap()
    kinds = scenario.filter.kinds
    carry = {k: _Carry() for k in kinds}
    health = {k: FilterHealth(k, scenario.filter.gate_probability) for k in kinds}
    sq = np.zeros(13)
    cnt = np.zeros(13)
    envelopes = _envelopes(info.rows) if figures else []
    writer = None
    try:
        for start, log in info.chunks(CHUNK_ROWS):
            cols = _chunk_columns(scenario, log, carry, health)
            if len(kinds) == 2:
                for i, s in enumerate(STATE_NAMES):
                    d = cols[f"mekf_{s}"] - cols[f"ukf_{s}"]
                    ok = np.isfinite(d)
                    sq[i] += float(np.sum(d[ok] ** 2))
                    cnt[i] += int(np.sum(ok))
            table = pa.table({k: np.asarray(v) for k, v in cols.items()})
            if writer is None:
                writer = pq.ParquetWriter(out_dir / "run.parquet", table.schema)
            writer.write_table(table)
            for e in envelopes:
                e.add(start, cols)
            del cols, table
    finally:
        if writer is not None:
            writer.close()
    diff = {s: (math.sqrt(sq[i] / cnt[i]) if cnt[i] else math.nan) for i, s in enumerate(STATE_NAMES)} if len(kinds) == 2 else {}
    warnings = [w for h in health.values() for w in h.warnings()]
    summary: dict[str, Any] = {
        "title": f"replay of {info.path.name}",
        "command": command,
        "tables": {
            "what the filters did": [h.row() for h in health.values()],
        },
        "frames": info.rows,
        "valid": info.valid,
        "log_span_s": info.t_last_s - info.t_first_s,
        "longest_gap_s": info.longest_gap_s,
    }
    if diff:
        summary["tables"]["RMS of MEKF - UKF per state"] = [{"state": k, "rms_mekf_minus_ukf": v} for k, v in diff.items()]
    if warnings:
        summary["warnings"] = warnings
    if envelopes:
        summary["figures"] = "; ".join(e.description() for e in envelopes)
        _release_memory()
        _draw(envelopes, out_dir)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1, default=json_default), encoding="utf-8")
    return ReplayResult(summary, list(health.values()), diff)
