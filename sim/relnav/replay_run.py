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


@dataclass
class _Sums:
    """Sums for an RMS or a mean over the chunks."""

    sq: np.ndarray
    count: np.ndarray

    @staticmethod
    def of(n: int) -> "_Sums":
        return _Sums(np.zeros(n), np.zeros(n))

    def add(self, values: np.ndarray) -> None:
        ok = np.isfinite(values)
        self.sq += np.sum(np.where(ok, values, 0.0) ** 2, axis=0)
        self.count += np.sum(ok, axis=0)

    def rms(self) -> np.ndarray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(self.count > 0, np.sqrt(self.sq / np.maximum(self.count, 1)), np.nan)


@dataclass
class _NisWindow:
    """:func:`relnav.metrics.nis_window_test` streamed: each chunk's updates are tested with
    the last window of the previous chunk in front (so every window is whole), and alarm
    runs are joined across chunks."""

    tail_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    tail_x: np.ndarray = field(default_factory=lambda: np.zeros(0))
    #: the open run of alarmed updates: (first, last) time, or None
    run: tuple[float, float] | None = None
    divergences: list[tuple[float, float]] = field(default_factory=list)
    alarm_s: float = 0.0

    def add(self, t_s: np.ndarray, nis: np.ndarray) -> None:
        from relnav.metrics import NIS_DIVERGENCE_S, NIS_WINDOW_S, nis_window_test

        ok = np.isfinite(nis)
        t, x = t_s[ok], nis[ok]
        if t.size == 0:
            return
        tt, xx = np.concatenate([self.tail_t, t]), np.concatenate([self.tail_x, x])
        alarm = nis_window_test(tt, xx).alarm[len(self.tail_t):]
        for ti, a in zip(t, alarm):
            if a:
                self.run = (self.run[0], float(ti)) if self.run else (float(ti), float(ti))
            elif self.run:
                self._close(NIS_DIVERGENCE_S)
        keep = tt > tt[-1] - NIS_WINDOW_S
        self.tail_t, self.tail_x = tt[keep], xx[keep]

    def _close(self, divergence_s: float) -> None:
        assert self.run is not None
        t0, t1 = self.run
        self.alarm_s += t1 - t0
        if t1 - t0 >= divergence_s:
            self.divergences.append((t0, t1))
        self.run = None

    def finish(self) -> None:
        from relnav.metrics import NIS_DIVERGENCE_S

        if self.run:
            self._close(NIS_DIVERGENCE_S)


@dataclass
class ReplayState:
    """What survives a chunk (module doc)."""

    carry: dict[str, _Carry]
    health: dict[str, FilterHealth]
    diff: _Sums
    #: with truth: per filter, the errors' sums (12) and the NEES' (sum, count)
    err: dict[str, _Sums]
    nees: dict[str, list[float]]
    reinit: dict[str, int]
    lost: dict[str, int]
    nis_window: dict[str, _NisWindow] = field(default_factory=dict)


def new_state(scenario: "Scenario") -> ReplayState:
    kinds = scenario.filter.kinds
    return ReplayState({k: _Carry() for k in kinds}, {k: FilterHealth(k, scenario.filter.gate_probability) for k in kinds},
                       _Sums.of(13), {k: _Sums.of(12) for k in kinds}, {k: [0.0, 0.0] for k in kinds},
                       {k: 0 for k in kinds}, {k: 0 for k in kinds}, {k: _NisWindow() for k in kinds})


def log_filter_kwargs(scenario: "Scenario", log: PoseLog) -> dict[str, Any]:
    """:func:`filter_kwargs` with the frame of the log's own covariances (when it has them)."""
    kw = filter_kwargs(scenario)
    if log.cov is not None:
        kw["attitude_cov_frame"] = log.attitude_cov_frame
    return kw


#: Where a chunk's filter results come from: ``(scenario, kind, first row, chunk, R, carry)``
#: -> the :func:`_empty` fields for the chunk's rows, or None before the filter's first pose.
#: In-process: :func:`_filter_chunk`; the bus replay (:mod:`relnav.replay_bus`) hands in
#: the estimator's estimates instead, so both paths write the same files the same way.
ChunkFilter = Callable[["Scenario", str, int, PoseLog, np.ndarray, _Carry], "dict[str, np.ndarray] | None"]


def _nees_rows(states: np.ndarray, covs: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """NEES per row against ``truth`` (NaN where the estimate or the truth is missing)."""
    from relnav import _relnav

    c = np.ascontiguousarray
    ok = np.all(np.isfinite(states), axis=1) & np.all(np.isfinite(truth), axis=1)
    nees = np.full(len(states), np.nan)
    if np.any(ok):
        nees[ok] = _relnav.nees(c(states[ok]), c(covs[ok]), c(truth[ok]))
    return nees


def track_rows(track: Any, rows: slice, truth: np.ndarray | None) -> dict[str, np.ndarray]:
    """Rows ``rows`` of a :class:`relnav.track.FilterTrack` (one row per log row) as the
    fields :func:`_filter_chunk` gives."""
    states, covs = track.states[rows], track.covariances[rows]
    updated = np.asarray(track.updated[rows], dtype=bool)
    res = {"states": states, "sigma": np.sqrt(np.diagonal(covs, axis1=1, axis2=2)), "nis": track.nis[rows],
           "updated": updated, "accepted": np.asarray(track.accepted[rows], dtype=bool) & updated,
           "reinit": np.asarray(track.reinit[rows], dtype=bool), "lost": np.asarray(track.lost[rows], dtype=bool),
           "nees": np.full(len(states), np.nan)}
    if truth is not None:
        res["nees"] = _nees_rows(states, covs, truth)
    return res


def _filter_chunk(scenario: "Scenario", kind: str, first_row: int, log: PoseLog, cov: np.ndarray,
                  carry: _Carry) -> dict[str, np.ndarray] | None:
    """``relnav.run_filter`` over one chunk, continuing ``carry``; None before the first pose."""
    from relnav import _relnav
    from relnav.track import FilterTrack

    n = len(log.t_s)
    kw = log_filter_kwargs(scenario, log)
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
    r, q, force, torque = (a[sl] for a in log.filter_arrays())
    c = np.ascontiguousarray
    try:
        out = _relnav.run_filter(kind, c(log.t_s[sl]), c(r), c(q), c(cov[sl]), force_body_n=c(force),
                                 torque_body_nm=c(torque), valid=c(log.valid[sl]), **kw, **extra)
    except ValueError as e:
        raise LogError(f"{kind.upper()} failed on the log: {e}") from None
    last = int(np.flatnonzero(log.valid[sl])[-1]) if np.any(log.valid[sl]) else -1
    if last >= 0:
        carry.x = out["states"][last].copy()
        carry.p = out["covariances"][last].copy()
        carry.t_s = float(log.t_s[sl][last])
    got = track_rows(FilterTrack.from_run_filter(log.t_s[sl], out), slice(None),
                     None if log.truth is None else log.truth[sl])
    res = _empty(n)
    for name, v in got.items():
        res[name][sl] = v
    return res


def _empty(n: int) -> dict[str, np.ndarray]:
    return {"states": np.full((n, 13), np.nan), "sigma": np.full((n, 12), np.nan), "nis": np.full(n, np.nan),
            "accepted": np.zeros(n, dtype=bool), "updated": np.zeros(n, dtype=bool), "reinit": np.zeros(n, dtype=bool),
            "lost": np.zeros(n, dtype=bool), "nees": np.full(n, np.nan)}


def chunk_columns(scenario: "Scenario", log: PoseLog, state: ReplayState, first_row: int = 0,
                  filters: ChunkFilter = _filter_chunk) -> dict[str, np.ndarray]:
    """The ``run.parquet`` columns of one chunk (log rows ``first_row`` on), its filter
    results from ``filters``; the sums and counts go into ``state``."""
    from relnav.metrics import error_state

    n = len(log.t_s)
    cov = measurement_covariances(scenario, log)
    cols = measurement_columns(log)
    for kind in scenario.filter.kinds:
        res = filters(scenario, kind, first_row, log, cov, state.carry[kind])
        if res is None:
            res = _empty(n)
        acceptance = np.where(res["updated"], res["accepted"].astype(float), np.nan)
        err = nees = None
        if log.truth is not None:
            err = error_state(res["states"], log.truth)
            nees = res["nees"]
            state.err[kind].add(err)
            ok = np.isfinite(nees)
            state.nees[kind][0] += float(np.sum(nees[ok]))
            state.nees[kind][1] += int(np.sum(ok))
        cols |= filter_columns(kind, res["states"], res["sigma"], res["nis"], acceptance, err, nees)
        state.health[kind].add(log.t_s, res["nis"], res["accepted"], res["updated"])
        state.nis_window[kind].add(log.t_s, res["nis"])
        state.reinit[kind] += int(np.sum(res["reinit"]))
        state.lost[kind] += int(np.sum(res["lost"]))
    if all(f"{f}_rx" in cols for f in ("mekf", "ukf")):
        state.diff.add(np.column_stack([cols[f"mekf_{s}"] - cols[f"ukf_{s}"] for s in STATE_NAMES]))
    return cols


def replay(scenario: "Scenario", log: PoseLog) -> dict[str, np.ndarray]:
    """The filters over the whole log in one call each: the run-table columns (the
    in-memory reference of :func:`replay_to`'s streamed run)."""
    if scenario.filter.init == "truth":
        raise LogError("replay has no truth to start from: use filter.init = 'measurement'")
    return chunk_columns(scenario, log, new_state(scenario))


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
    truth_tables: dict[str, list[dict[str, Any]]] = field(default_factory=dict)


def replay_to(scenario: "Scenario", info: LogInfo, out_dir: Path, *, figures: bool = True,
              command: str = "", filters: ChunkFilter = _filter_chunk,
              extra_summary: dict[str, Any] | None = None) -> ReplayResult:
    """Replay the scanned log into ``out_dir`` (``run.parquet``, ``summary.json``, figures);
    ``filters``: where the estimates come from (:data:`ChunkFilter`, in-process by default),
    ``extra_summary``: keys added to ``summary.json``."""
    import json

    import pyarrow as pa
    import pyarrow.parquet as pq

    from relnav.results import json_default

    if scenario.filter.init == "truth":
        raise LogError("replay has no truth to start from: use filter.init = 'measurement'")
    _prefer_mmap()
    kinds = scenario.filter.kinds
    state = new_state(scenario)
    envelopes = _envelopes(info.rows) if figures else []
    writer = None
    try:
        for start, block in info.chunks(CHUNK_ROWS):
            log = PoseLog.from_spool(block, info)
            cols = chunk_columns(scenario, log, state, start, filters)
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
    health = state.health
    for w in state.nis_window.values():
        w.finish()
    diff = {s: float(v) for s, v in zip(STATE_NAMES, state.diff.rms())} if len(kinds) == 2 else {}
    warnings = [w for h in health.values() for w in h.warnings()]
    for k, w in state.nis_window.items():
        if w.divergences:
            warnings.append(f"{k.upper()}: the windowed NIS test saw {len(w.divergences)} divergence(s) (median NIS "
                            f"over 1 s above its limit for 2 s or more), first at t = {w.divergences[0][0]:.6g} s")
    summary: dict[str, Any] = {
        "title": f"replay of {info.path.name}",
        "command": command,
        "tables": {
            "what the filters did": [h.row() | {"reinitialisations": state.reinit[k], "lost_steps": state.lost[k],
                                                 "nis_alarm_s": state.nis_window[k].alarm_s,
                                                 "divergences": len(state.nis_window[k].divergences)}
                                     for k, h in health.items()],
        },
        "frames": info.rows,
        "valid": info.valid,
        "log_span_s": info.t_last_s - info.t_first_s,
        "longest_gap_s": info.longest_gap_s,
        "divergences_s": {k: [list(d) for d in w.divergences] for k, w in state.nis_window.items()},
        "log": {"pose_frame": info.frame.pose_frame, "frame_from": info.frame.source,
                "covariance": info.layout.cov or "scenario white noise",
                "inputs": "thruster commands" if info.layout.thrusters else info.layout.has_inputs,
                "truth": info.layout.has_truth, "t0_ns": info.t0_ns},
    }
    truth_tables = _truth_tables(state) if info.layout.has_truth else {}
    summary["tables"] |= truth_tables
    if diff:
        summary["tables"]["RMS of MEKF - UKF per state"] = [{"state": k, "rms_mekf_minus_ukf": v} for k, v in diff.items()]
    if warnings:
        summary["warnings"] = warnings
    summary |= extra_summary or {}
    if envelopes:
        summary["figures"] = "; ".join(e.description() for e in envelopes)
        _release_memory()
        _draw(envelopes, out_dir)
    (out_dir / "summary.json").write_text(json.dumps(summary, indent=1, default=json_default), encoding="utf-8")
    return ReplayResult(summary, list(health.values()), diff, truth_tables)


def _truth_tables(state: ReplayState) -> dict[str, list[dict[str, Any]]]:
    """RMS errors and consistency against the log's truth columns (as ``relnav run``'s)."""
    from relnav.metrics import ERROR_NAMES

    rms_rows = []
    for i, e in enumerate(ERROR_NAMES):
        rms_rows.append({"state": e} | {k: float(v.rms()[i]) for k, v in state.err.items()})
    cons = []
    for k, h in state.health.items():
        s, n = state.nees[k]
        cons.append({"filter": k, "mean_nees": s / n if n else math.nan, "nees_rows": int(n), "mean_nis": h.mean_nis,
                     "updates": h.updates, "rejected_by_gate": h.gated})
    return {"RMS error against the log's truth": rms_rows,
            "consistency against the log's truth (NEES: 12 dof, NIS: 6 dof when consistent)": cons}
