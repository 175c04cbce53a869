"""The one log format both replay paths read (``docs/data-format.md``, "Replay logs").

A log is a CSV file (a header line, one row per image) or a Parquet file (one row per
image), with an optional JSON sidecar ``<log>.json`` beside it (for Parquet, the same JSON
may instead sit in the file's key-value metadata under ``relnav``) that names the frame of
the poses. Columns (any order; unknown ones are refused):

* time: ``t_s`` (s) or ``t_ns`` (integer ns, e.g. an epoch), strictly increasing;
* pose: ``rx ry rz`` (m) and ``qw qx qy qz`` (unit to 1e-3, renormalised) in the
  sidecar's ``pose_frame`` axes; all empty (or NaN) for a missed frame;
* optional ``eta2`` (px²); a covariance, either ``sigma_rx sigma_ry sigma_rz sigma_thx
  sigma_thy sigma_thz`` (1 σ; m, rad) or the 21 upper-triangle entries ``cov_ij``
  (``0 <= i <= j <= 5``, order ``rx ry rz thx thy thz``); body force and torque
  ``fx_body_n fy_body_n fz_body_n tx_body_nm ty_body_nm tz_body_nm`` held from the row's
  time to the next row's (spooled per row as the input over the interval ending there;
  after missed frames, the mean since the last pose), or thruster commands ``thruster_0 ...`` (open fractions, turned into
  body force and torque with the scenario's thruster geometry); truth ``truth_rx ...
  truth_wz`` (the 13 states, observer axes).

:func:`scan_log` reads the log in chunks (memory bounded by a chunk), refuses it as a
whole at the first problem (``line N`` of a CSV file or ``row N`` of a Parquet file, and
the column), and writes the checked rows, already turned into observer axes, to a spool
(:data:`SPOOL_COLUMNS` float64 a row) that the replay streams through the filters.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Callable, Iterator

import numpy as np

TIME = ("t_s", "t_ns")
POSE = ("rx", "ry", "rz", "qw", "qx", "qy", "qz")
SIGMA = ("sigma_rx", "sigma_ry", "sigma_rz", "sigma_thx", "sigma_thy", "sigma_thz")
#: the upper triangle of the 6 x 6 pose covariance, row by row
COV = tuple(f"cov_{i}{j}" for i in range(6) for j in range(i, 6))
INPUTS = ("fx_body_n", "fy_body_n", "fz_body_n", "tx_body_nm", "ty_body_nm", "tz_body_nm")
TRUTH = tuple(f"truth_{s}" for s in ("rx", "ry", "rz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"))
KNOWN = TIME + POSE + ("eta2",) + SIGMA + COV + INPUTS + TRUTH
#: thruster commands: ``thruster_<k>``, the open fraction in [0, 1] of thruster k (0-based,
#: the scenario's ``[thrusters]`` order), held to the next row
THRUSTER_PREFIX = "thruster_"


def thruster_index(name: str) -> int | None:
    """``k`` of a ``thruster_<k>`` column, else None."""
    tail = name[len(THRUSTER_PREFIX):] if name.startswith(THRUSTER_PREFIX) else ""
    return int(tail) if tail.isdigit() else None
#: Spool layout: t_s, r (3), q (4), eta2, the covariance's 21 upper-triangle entries
#: (observer position axes; attitude in body or observer axes, :attr:`LogInfo.attitude_cov_frame`),
#: force and torque over the interval ending at the row (6), truth (13); NaN where absent.
SPOOL_COLUMNS = 49
S_T, S_R, S_Q, S_ETA2, S_COV, S_U, S_TRUTH = 0, slice(1, 4), slice(4, 8), 8, slice(9, 30), slice(30, 36), slice(36, 49)
#: Rows parsed at a time.
CHUNK_LINES = 5_000
SIDECAR_KEYS = {"relnav_log", "pose_frame", "q_obs_from_cam", "r_obs_cam_m", "covariance_attitude_axes", "comment"}
_IU = np.triu_indices(6)


class LogError(ValueError):
    """A replay log is malformed; the message names the line (row) and column."""


@dataclass(frozen=True)
class Frame:
    """What the sidecar says about the poses' axes."""

    pose_frame: str = "observer"
    q_obs_from_cam: np.ndarray | None = None
    r_obs_cam_m: np.ndarray | None = None
    #: ``"body"``: the attitude block is about body axes (``q_true = q ⊗ exp(δθ)``);
    #: ``"pose"``: about the pose's axes (``q_true = exp(δθ) ⊗ q``)
    covariance_attitude_axes: str = "body"
    source: str = "default (no sidecar): observer axes"

    def rotation(self) -> np.ndarray:
        """``R_obs_from_pose`` (identity for observer-axes poses)."""
        if self.q_obs_from_cam is None:
            return np.eye(3)
        w, x, y, z = self.q_obs_from_cam
        return np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])


def cov_from_upper(upper: np.ndarray) -> np.ndarray:
    """(..., 21) upper-triangle entries (:data:`COV` order) as (..., 6, 6) symmetric matrices."""
    out = np.zeros(upper.shape[:-1] + (6, 6))
    out[..., _IU[0], _IU[1]] = upper
    out[..., _IU[1], _IU[0]] = upper
    return out


def parse_sidecar(doc: Any, where: str) -> Frame:
    """A sidecar's JSON object as a :class:`Frame`, refusing unknown keys and bad values."""
    if not isinstance(doc, dict):
        raise LogError(f"{where}: expected a JSON object")
    unknown = sorted(set(doc) - SIDECAR_KEYS)
    if unknown:
        raise LogError(f"{where}: unknown key(s) {', '.join(unknown)} (expected {', '.join(sorted(SIDECAR_KEYS))})")
    version = doc.get("relnav_log", 1)
    if version != 1:
        raise LogError(f"{where}: relnav_log = {version!r}: this relnav reads version 1")
    frame = doc.get("pose_frame", "observer")
    if frame not in ("observer", "camera"):
        raise LogError(f"{where}: pose_frame = {frame!r}: expected 'observer' or 'camera'")
    axes = doc.get("covariance_attitude_axes", "body")
    if axes not in ("body", "pose"):
        raise LogError(f"{where}: covariance_attitude_axes = {axes!r}: expected 'body' or 'pose'")
    q = r = None
    if frame == "camera":
        for key, n in (("q_obs_from_cam", 4), ("r_obs_cam_m", 3)):
            v = doc.get(key)
            ok = isinstance(v, list) and len(v) == n and all(isinstance(c, (int, float)) and math.isfinite(c) for c in v)
            if not ok:
                raise LogError(f"{where}: pose_frame = 'camera' needs {key} = [{n} numbers] (got {v!r})")
        q = np.asarray(doc["q_obs_from_cam"], dtype=float)
        if abs(np.linalg.norm(q) - 1.0) > 1e-6:
            raise LogError(f"{where}: q_obs_from_cam has norm {np.linalg.norm(q):.9g}, expected a unit quaternion [w, x, y, z]")
        r = np.asarray(doc["r_obs_cam_m"], dtype=float)
    else:
        extra = [k for k in ("q_obs_from_cam", "r_obs_cam_m") if k in doc]
        if extra:
            raise LogError(f"{where}: {', '.join(extra)} given but pose_frame is 'observer' (say pose_frame = 'camera')")
    return Frame(frame, q, r, axes, where)


def sidecar_path(p: Path) -> Path:
    """``flight.csv`` -> ``flight.json``."""
    return p.with_suffix(".json")


def _read_frame(p: Path, parquet_meta: bytes | None) -> Frame:
    side = sidecar_path(p)
    docs: list[tuple[Any, str]] = []
    if parquet_meta is not None:
        try:
            docs.append((json.loads(parquet_meta), f"{p}: Parquet metadata 'relnav'"))
        except (ValueError, UnicodeDecodeError) as e:
            raise LogError(f"{p}: Parquet metadata 'relnav' is not JSON ({e})") from None
    if side.is_file() and side != p:
        try:
            docs.append((json.loads(side.read_text(encoding="utf-8")), str(side)))
        except (ValueError, UnicodeDecodeError) as e:
            raise LogError(f"{side}: not a JSON sidecar ({e})") from None
    if not docs:
        return Frame()
    frames = [parse_sidecar(d, w) for d, w in docs]
    if len(frames) == 2 and docs[0][0] != docs[1][0]:
        raise LogError(f"{side}: differs from the Parquet metadata 'relnav' of {p}: keep one")
    return frames[0]


@dataclass(frozen=True)
class Layout:
    """Which optional column groups a log has (from its header)."""

    time: str
    has_eta2: bool
    cov: str | None  # "sigma" | "cov" | None
    has_inputs: bool
    has_truth: bool
    #: number of thruster_<k> command columns (0: none)
    thrusters: int = 0


def check_header(p: Path, header: list[str]) -> Layout:
    """The header's columns, refused with a reason when incomplete, unknown or repeated."""
    dup = sorted({c for c in header if header.count(c) > 1})
    if dup:
        raise LogError(f"{p}: column(s) {', '.join(dup)} appear more than once in the header")
    times = [c for c in TIME if c in header]
    missing = ([] if times else ["t_s (or t_ns)"]) + [c for c in POSE if c not in header]
    if missing:
        raise LogError(f"{p}: header lacks column(s) {', '.join(missing)} (got {', '.join(header)})")
    if len(times) != 1:
        raise LogError(f"{p}: header needs exactly one of t_s, t_ns (got both)")
    unknown = [c for c in header if c not in KNOWN and thruster_index(c) is None]
    if unknown:
        raise LogError(f"{p}: unknown column(s) {', '.join(unknown)} (docs/data-format.md lists the columns: "
                       f"t_s or t_ns, {' '.join(POSE)}, eta2, sigma_* or cov_ij, *_body_n/_nm, thruster_<k>, truth_*)")
    thr = sorted(k for k in (thruster_index(c) for c in header) if k is not None)
    if thr and thr != list(range(len(thr))):
        raise LogError(f"{p}: thruster columns {', '.join(f'thruster_{k}' for k in thr)}: expected thruster_0 .. "
                       f"thruster_{len(thr) - 1}, one per thruster")
    groups = {}
    for name, cols in (("sigma", SIGMA), ("cov", COV), ("inputs", INPUTS), ("truth", TRUTH)):
        have = [c for c in cols if c in header]
        if have and len(have) != len(cols):
            lack = [c for c in cols if c not in header]
            raise LogError(f"{p}: header has {', '.join(have[:3])}{'...' if len(have) > 3 else ''} but lacks "
                           f"{', '.join(lack)} (give all {len(cols)} or none)")
        groups[name] = bool(have)
    if groups["sigma"] and groups["cov"]:
        raise LogError(f"{p}: header has both sigma_* and cov_* columns: give one covariance")
    cov = "sigma" if groups["sigma"] else "cov" if groups["cov"] else None
    if thr and groups["inputs"]:
        raise LogError(f"{p}: header has both thruster_<k> and body force/torque columns: give one")
    return Layout(times[0], "eta2" in header, cov, groups["inputs"], groups["truth"], len(thr))


@dataclass(frozen=True)
class LogInfo:
    """What the scan of a log found (:func:`scan_log`); the rows themselves are in
    :attr:`spool` (float64, ``rows x SPOOL_COLUMNS``) when one was asked for."""

    path: Path
    layout: Layout
    frame: Frame
    rows: int
    valid: int
    #: row index of the first pose (the filters start there)
    first_valid: int
    t_first_s: float
    t_last_s: float
    #: the longest time between two rows, its line (row) and the time before it
    longest_gap_s: float
    longest_gap_line: int
    longest_gap_after_s: float
    #: the median time between rows of the first chunk (the log's usual rate)
    typical_interval_s: float
    spool: Path | None
    #: ``t_ns`` of the first row (the replay's ``t_s`` counts from it), else None
    t0_ns: int | None = None
    #: "line" (CSV) or "row" (Parquet): what :attr:`longest_gap_line` counts
    unit: str = "line"

    @property
    def has_eta2(self) -> bool:
        return self.layout.has_eta2

    @property
    def attitude_cov_frame(self) -> str:
        """``relnav.run_filter``'s ``attitude_cov_frame`` for the log's covariance columns."""
        return "observer" if self.frame.covariance_attitude_axes == "pose" else "body"

    def chunks(self, rows: int) -> Iterator[tuple[int, np.ndarray]]:
        """``(first row, block)`` of ``rows`` spooled rows at a time."""
        if self.spool is None:
            raise ValueError("this log was scanned without a spool")
        with self.spool.open("rb") as f:
            start = 0
            while start < self.rows:
                n = min(rows, self.rows - start)
                block = np.fromfile(f, dtype=np.float64, count=n * SPOOL_COLUMNS).reshape(n, SPOOL_COLUMNS)
                yield start, block
                start += n


Where = Callable[[int], str]


def _first(mask: np.ndarray) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


class _Scan:
    """The checks, within a chunk and across chunks (time order, counts, the longest gap)."""

    def __init__(self, p: Path, layout: Layout, frame: Frame, wrench: np.ndarray | None) -> None:
        self.p, self.layout, self.frame = p, layout, frame
        if layout.thrusters:
            if wrench is None:
                raise LogError(f"{p}: thruster_<k> columns need the thrusters' geometry (the scenario's [thrusters])")
            if wrench.shape != (6, layout.thrusters):
                raise LogError(f"{p}: {layout.thrusters} thruster_<k> columns but the scenario has {wrench.shape[1]} "
                               "thrusters ([thrusters])")
        self.wrench = wrench
        self.rot = frame.rotation()
        self.rows = self.valid = 0
        self.first_valid = -1
        self.t_first = self.t_prev = math.nan
        self.t0_ns: int | None = None
        self.ns_prev: int | None = None
        self.gap = (0.0, 0, 0.0)
        self.typical = math.nan
        self.u_prev = np.zeros(6)
        # _interval_means' carry: did the last row have a pose; the impulse since the last
        # row with one (N s, N m s) and that row's time (NaN before the first pose)
        self.prev_valid = False
        self.impulse = np.zeros(6)
        self.t_pose = math.nan

    def _fail(self, where: Where, i: int, column: str | None, what: str) -> LogError:
        col = f", column {column}" if column else ""
        return LogError(f"{self.p}: {where(i)}{col}: {what}")

    def _time(self, cols: dict[str, np.ndarray], where: Where, gap_no: Callable[[int], int]) -> np.ndarray:
        lay = self.layout
        if lay.time == "t_ns":
            ns = cols["t_ns"]
            if self.t0_ns is None:
                self.t0_ns = int(ns[0])
            prev_ns = np.concatenate([[ns[0] - 1 if self.ns_prev is None else self.ns_prev], ns[:-1]])
            bad = _first(ns <= prev_ns)
            if bad is not None:
                raise self._fail(where, bad, "t_ns", f"{int(ns[bad])} ns does not increase (previous {int(prev_ns[bad])} ns)")
            self.ns_prev = int(ns[-1])
            t = (ns - self.t0_ns).astype(np.float64) * 1e-9
        else:
            t = cols["t_s"]
            bad = _first(np.isnan(t))
            if bad is not None:
                raise self._fail(where, bad, "t_s", "a time is required on every row")
            prev = np.concatenate([[self.t_prev], t[:-1]])
            bad = _first(t - prev <= 0)
            if bad is not None:
                raise self._fail(where, bad, "t_s", f"{t[bad]:.9g} s does not increase (previous {prev[bad]:.9g} s)")
        prev = np.concatenate([[self.t_prev], t[:-1]])
        step = t - prev
        if self.rows == 0:
            self.t_first = float(t[0])
            if t.size > 1:
                self.typical = float(np.median(np.diff(t)))
        finite = np.isfinite(step)
        if np.any(finite):
            i = int(np.nanargmax(np.where(finite, step, -np.inf)))
            if step[i] > self.gap[0]:
                self.gap = (float(step[i]), gap_no(i), float(prev[i]))
        return t

    def _unit_quaternions(self, q: np.ndarray, rows: np.ndarray, where: Where, name: str) -> np.ndarray:
        norms = np.linalg.norm(q, axis=1)
        off = _first(rows & (np.abs(norms - 1.0) > 1e-3))
        if off is not None:
            raise self._fail(where, off, None, f"{name} quaternion norm {norms[off]:.6g} is not 1 (to 1e-3)")
        return q / np.where(rows, norms, 1.0)[:, None]

    def _covariance(self, cols: dict[str, np.ndarray], valid: np.ndarray, where: Where) -> np.ndarray:
        """(n, 21) upper triangles in observer position axes (NaN on missed frames)."""
        lay = self.layout
        names = SIGMA if lay.cov == "sigma" else COV
        raw = np.column_stack([cols[c] for c in names])
        bad = np.argwhere(valid[:, None] & np.isnan(raw))
        if bad.size:
            i, k = (int(v) for v in bad[0])
            raise self._fail(where, i, names[k], "a covariance is required on every row with a pose")
        if lay.cov == "sigma":
            neg = np.argwhere(valid[:, None] & (raw <= 0))
            if neg.size:
                i, k = (int(v) for v in neg[0])
                raise self._fail(where, i, names[k], f"{raw[i, k]:.6g} is not a positive standard deviation")
            c = np.zeros((len(raw), 6, 6))
            c[:, range(6), range(6)] = np.where(valid[:, None], raw, 1.0) ** 2
        else:
            c = cov_from_upper(np.where(valid[:, None], raw, np.eye(6)[_IU]))
        ok = _spd(c)
        bad_row = _first(valid & ~ok)
        if bad_row is not None:
            raise self._fail(where, bad_row, None, f"the covariance ({', '.join(names[:2])}, ...) is not positive definite")
        rot = self.rot
        if self.frame.pose_frame == "camera":
            t = np.zeros((6, 6))
            t[0:3, 0:3] = rot
            t[3:6, 3:6] = rot if self.frame.covariance_attitude_axes == "pose" else np.eye(3)
            c = t[None] @ c @ t.T[None]
        out = c[:, _IU[0], _IU[1]]
        out[~valid] = np.nan
        return out

    def _interval_means(self, t: np.ndarray, u_int: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Each row's input ``u_int`` (held over the interval ending at the row) replaced,
        on the rows after a missed frame, by the mean over the interval since the last row
        with a pose: a filter holds one input from one pose to the next (``run_filter``), so
        this keeps every pulse logged on the missed rows (the impulse, as ``relnav run``'s
        ``interval_inputs``). Rows right after a pose keep their input exactly. Carries
        across chunks."""
        out = u_int.copy()
        t_before = np.concatenate([[self.t_prev], t[:-1]])
        dt = t - t_before
        after_miss = np.concatenate([[not self.prev_valid], ~valid[:-1]])
        impulse, t_pose = self.impulse, self.t_pose  # over (t_pose, the row before]
        for k in np.flatnonzero(after_miss):
            if k > 0 and not after_miss[k - 1]:  # the stretch began at row k - 1, after a pose
                impulse, t_pose = u_int[k - 1] * dt[k - 1], t_before[k - 1]
            impulse = impulse + u_int[k] * dt[k]
            if math.isfinite(t_pose):
                out[k] = impulse / (t[k] - t_pose)
        n = len(t)
        if not after_miss[n - 1]:
            impulse, t_pose = u_int[n - 1] * dt[n - 1], t_before[n - 1]
        self.prev_valid = bool(valid[-1])
        self.impulse, self.t_pose = impulse, t_pose
        return out

    def _all_or_none(self, cols: dict[str, np.ndarray], names: tuple[str, ...], where: Where, what: str
                     ) -> tuple[np.ndarray, np.ndarray]:
        """The ``names`` columns and the rows where all are present; a row with some: refused."""
        x = np.column_stack([cols[c] for c in names])
        have = ~np.isnan(x)
        partial = _first(have.any(axis=1) & ~have.all(axis=1))
        if partial is not None:
            raise self._fail(where, partial, None, what)
        return x, have.all(axis=1)

    def chunk(self, cols: dict[str, np.ndarray], where: Where, gap_no: Callable[[int], int]) -> np.ndarray:
        """Check one parsed chunk (columns as float64 arrays, ``t_ns`` int64); return it in
        spool layout (:data:`SPOOL_COLUMNS`)."""
        from relnav.quat import quat_mul

        lay = self.layout
        t = self._time(cols, where, gap_no)
        n = len(t)
        pose, valid = self._all_or_none(cols, POSE, where, "some pose cells are empty (leave all of rx..qz empty for a "
                                        "missed frame)")
        q = self._unit_quaternions(pose[:, 3:7], valid, where, "the pose")
        r = pose[:, 0:3]
        if self.frame.pose_frame == "camera":
            assert self.frame.q_obs_from_cam is not None and self.frame.r_obs_cam_m is not None
            r = self.frame.r_obs_cam_m[None, :] + r @ self.rot.T
            q = quat_mul(np.broadcast_to(self.frame.q_obs_from_cam, q.shape), q)
        out = np.full((n, SPOOL_COLUMNS), np.nan)
        out[:, S_T] = t
        out[:, S_R] = np.where(valid[:, None], r, np.nan)
        out[:, S_Q] = np.where(valid[:, None], q, np.nan)
        if lay.has_eta2:
            eta2 = cols["eta2"]
            neg = _first(valid & (eta2 < 0))
            if neg is not None:
                raise self._fail(where, neg, "eta2", f"{eta2[neg]:.6g} is negative")
            out[:, S_ETA2] = eta2
        if lay.cov is not None:
            out[:, S_COV] = self._covariance(cols, valid, where)
        u = np.zeros((n, 6))
        if lay.thrusters:
            names = tuple(f"{THRUSTER_PREFIX}{k}" for k in range(lay.thrusters))
            duty = np.column_stack([cols[c] for c in names])
            bad = np.argwhere(~((duty >= 0) & (duty <= 1)))
            if bad.size:
                i, k = (int(v) for v in bad[0])
                raise self._fail(where, i, names[k], f"{duty[i, k]:.6g} is not an open fraction in [0, 1] (required on "
                                 "every row)")
            assert self.wrench is not None
            u = duty @ self.wrench.T  # body force (N) and torque (N m) of the open fractions
        if lay.has_inputs:
            u = np.column_stack([cols[c] for c in INPUTS])
            bad = np.argwhere(np.isnan(u))
            if bad.size:
                i, k = (int(v) for v in bad[0])
                raise self._fail(where, i, INPUTS[k], "a force and torque are required on every row (0 when coasting)")
        # the row's input is held until the next row: the filters take the input over the
        # interval ending at a row, i.e. the previous row's; across missed frames, the mean
        # over the interval since the last pose
        out[:, S_U] = self._interval_means(t, np.vstack([self.u_prev[None, :], u[:-1]]), valid)
        self.u_prev = u[-1].copy()
        if lay.has_truth:
            x, tv = self._all_or_none(cols, TRUTH, where, "some truth cells are empty (all 13 or none)")
            x[:, 6:10] = self._unit_quaternions(x[:, 6:10], tv, where, "the truth")
            out[:, S_TRUTH] = x
        if self.first_valid < 0 and np.any(valid):
            self.first_valid = self.rows + int(np.flatnonzero(valid)[0])
        self.rows += n
        self.valid += int(np.sum(valid))
        self.t_prev = float(t[-1])
        return out


def _spd(c: np.ndarray) -> np.ndarray:
    """Per matrix: symmetric positive definite (a Cholesky factor exists)."""
    try:
        np.linalg.cholesky(c)
        return np.ones(len(c), dtype=bool)
    except np.linalg.LinAlgError:
        pass
    ok = np.ones(len(c), dtype=bool)
    for i in range(len(c)):
        try:
            np.linalg.cholesky(c[i])
        except np.linalg.LinAlgError:
            ok[i] = False
    return ok


# ---------------------------------------------------------------------------------------
# CSV
# ---------------------------------------------------------------------------------------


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


def _parse_csv(rows: list[list[str]], lines: list[int], header: list[str], p: Path) -> dict[str, np.ndarray]:
    """The cells of ``rows`` as numbers, NaN where empty (``_cell``'s rules); ``t_ns`` as int64."""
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
    cols: dict[str, np.ndarray] = {h: data[:, k] for k, h in enumerate(header)}
    if "t_ns" in cols:
        k = header.index("t_ns")
        ns = np.empty(len(rows), dtype=np.int64)
        for i, row in enumerate(rows):
            try:
                ns[i] = int(row[k].strip())
            except ValueError:
                raise LogError(f"{p}: line {lines[i]}, column t_ns: {row[k].strip()!r} is not an integer "
                               "number of nanoseconds") from None
        cols["t_ns"] = ns
    return cols


def _scan_csv(p: Path, out: IO[bytes] | None, wrench: np.ndarray | None) -> tuple[_Scan, str]:
    try:
        f = p.open(encoding="utf-8", newline="")
    except OSError as e:
        raise LogError(f"{p}: cannot read: {e.strerror or e}") from None
    with f:
        it = _lines(f, p)
        first = next(it, None)
        if first is None:
            raise LogError(f"{p}: empty log (expected a header line {','.join(('t_s',) + POSE)}[,...])")
        header = [h.strip() for h in next(csv.reader([first[1]]))]
        scan = _Scan(p, check_header(p, header), _read_frame(p, None), wrench)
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
            cols = _parse_csv(list(csv.reader(texts)), lines, header, p)
            block = scan.chunk(cols, lambda i: f"line {lines[i]}", lambda i: lines[i])
            if out is not None:
                out.write(block.tobytes())
    return scan, "line"


# ---------------------------------------------------------------------------------------
# Parquet
# ---------------------------------------------------------------------------------------


def _scan_parquet(p: Path, out: IO[bytes] | None, wrench: np.ndarray | None) -> tuple[_Scan, str]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(p)
    except Exception as e:  # noqa: BLE001 - pyarrow raises many kinds for a damaged file
        raise LogError(f"{p}: cannot read as Parquet ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    schema = pf.schema_arrow
    header = list(schema.names)
    layout = check_header(p, header)
    for name in header:
        ty = schema.field(name).type
        if name == "t_ns":
            if not pa.types.is_integer(ty):
                raise LogError(f"{p}: column t_ns is {ty}, expected an integer type (ns)")
        elif not (pa.types.is_floating(ty) or pa.types.is_integer(ty)):
            raise LogError(f"{p}: column {name} is {ty}, expected numbers")
    meta = (schema.metadata or {}).get(b"relnav")
    scan = _Scan(p, layout, _read_frame(p, meta), wrench)
    start = 0
    try:
        batches = pf.iter_batches(batch_size=CHUNK_LINES)
        for batch in batches:
            n = batch.num_rows
            if n == 0:
                continue
            cols: dict[str, np.ndarray] = {}
            for name in header:
                arr = batch.column(name)
                if name == "t_ns":
                    if arr.null_count:
                        i = int(np.flatnonzero(np.asarray(arr.is_null()))[0])
                        raise LogError(f"{p}: row {start + i + 1}, column t_ns: a time is required on every row")
                    cols[name] = np.asarray(arr.to_numpy(zero_copy_only=False), dtype=np.int64)
                else:
                    v = np.asarray(arr.cast(pa.float64()).fill_null(math.nan).to_numpy(zero_copy_only=False), dtype=np.float64)
                    bad = _first(np.isinf(v))
                    if bad is not None:
                        raise LogError(f"{p}: row {start + bad + 1}, column {name}: {v[bad]} is not finite")
                    cols[name] = v
            s0 = start
            block = scan.chunk(cols, lambda i: f"row {s0 + i + 1}", lambda i: s0 + i + 1)
            if out is not None:
                out.write(block.tobytes())
            start += n
    except LogError:
        raise
    except Exception as e:  # noqa: BLE001
        raise LogError(f"{p}: cannot read as Parquet ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    return scan, "row"


def is_parquet(p: Path) -> bool:
    """By the file's magic bytes (``PAR1``), whatever its name."""
    try:
        with p.open("rb") as f:
            return f.read(4) == b"PAR1"
    except OSError:
        return False


def scan_log(path: str | Path, spool: Path | None = None, thruster_wrench: np.ndarray | None = None) -> LogInfo:
    """Read and check the whole log in chunks (module doc); with ``spool``, the checked rows
    are written there for the replay to read. ``thruster_wrench`` (6, n): the body force and
    torque of each thruster fully open (``ThrusterGeometry.wrench_matrix``), for logs with
    thruster commands. Refuses the old ``.npz`` pose files."""
    p = Path(path)
    if p.is_dir():
        raise LogError(f"{p}: is a directory, not a log file")
    if not p.exists():
        raise LogError(f"{p}: no such log file")
    try:
        with p.open("rb") as f:
            magic = f.read(4)
    except OSError as e:
        raise LogError(f"{p}: cannot read: {e.strerror or e}") from None
    if magic[:2] == b"PK":
        raise LogError(f"{p}: an .npz (zip) file: the old pose files of `python -m relnav.bus replay` are no longer "
                       "read; write the poses as a CSV or Parquet log (docs/data-format.md, 'Replay logs')")
    out = spool.open("wb") if spool is not None else None
    try:
        scan, unit = (_scan_parquet if magic == b"PAR1" else _scan_csv)(p, out, thruster_wrench)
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
    return LogInfo(p, scan.layout, scan.frame, scan.rows, scan.valid, scan.first_valid, scan.t_first, scan.t_prev,
                   gap, gap_line, gap_after, scan.typical, spool, scan.t0_ns, unit)
