"""Error metrics and filter-consistency statistics.

Conventions (``docs/conventions.md``): states are ``[r, v, q(w,x,y,z), omega]`` (13), errors
are ``[dr, dv, dtheta, domega]`` (12) with ``q_true = q_est ⊗ exp(dtheta)``.

Statistics used, each with its reference distribution:

* **NEES** ``ε = e^T P^-1 e`` of a consistent filter is χ²(n), n = 12. Averaged over N
  independent runs, ``N · mean(ε) ~ χ²(N n)``; the two-sided 95 % band of the average is
  ``[χ²_{0.025}(N n) / N, χ²_{0.975}(N n) / N]``.
* **NIS** ``ν^T S^-1 ν`` is χ²(m), m = 6 for a position + attitude measurement; its average
  over N runs has the same kind of band with ``N m`` degrees of freedom.
* **Paired difference** of per-trial RMS errors (MEKF − UKF) on the same truth and
  measurements: mean ± t_{0.975}(N−1) · sd / √N.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
from scipy import stats

from relnav.quat import align_sign, quat_conj, quat_mul, rotvec_from_quat

STATE_NAMES = ("rx", "ry", "rz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz")
ERROR_NAMES = ("rx", "ry", "rz", "vx", "vy", "vz", "thx", "thy", "thz", "wx", "wy", "wz")


def error_state(x_est: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    """12-element errors ``x_true ⊟ x_est`` of (..., 13) arrays: dtheta with q_true = q_est ⊗ exp(dtheta)."""
    e = np.empty(x_est.shape[:-1] + (12,))
    e[..., 0:6] = x_true[..., 0:6] - x_est[..., 0:6]
    e[..., 6:9] = rotvec_from_quat(quat_mul(quat_conj(x_est[..., 6:10]), x_true[..., 6:10]))
    e[..., 9:12] = x_true[..., 10:13] - x_est[..., 10:13]
    return e


def state_difference(x_est: np.ndarray, x_true: np.ndarray) -> np.ndarray:
    """13-element differences ``x_est - x_true`` with the quaternion sign aligned to truth
    (the paper's per-state errors, fig. 15: states 1..13)."""
    d = x_est - x_true
    d[..., 6:10] = align_sign(x_est[..., 6:10], x_true[..., 6:10]) - x_true[..., 6:10]
    return d


def chi2_band(dof: int, runs: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the N-run average of a χ²(dof) statistic."""
    a = (1.0 - confidence) / 2.0
    return (
        float(stats.chi2.ppf(a, dof * runs) / runs),
        float(stats.chi2.ppf(1.0 - a, dof * runs) / runs),
    )


def rms(values: np.ndarray, axis: int | tuple[int, ...]) -> np.ndarray:
    """Root mean square over ``axis``, ignoring NaN."""
    return np.sqrt(np.nanmean(np.square(values), axis=axis))


@dataclass(frozen=True)
class PairedDifference:
    """Mean of ``a - b`` over paired trials with a t confidence interval."""

    mean: np.ndarray
    low: np.ndarray
    high: np.ndarray
    n: int

    def significant(self) -> np.ndarray:
        """Where the interval excludes zero."""
        return (self.low > 0) | (self.high < 0)


def paired_difference(a: np.ndarray, b: np.ndarray, confidence: float = 0.95) -> PairedDifference:
    """Paired comparison of per-trial values ``a`` and ``b`` of shape (trials, ...)."""
    d = np.asarray(a, float) - np.asarray(b, float)
    n = d.shape[0]
    mean = d.mean(axis=0)
    half = stats.t.ppf(0.5 + confidence / 2.0, n - 1) * d.std(axis=0, ddof=1) / np.sqrt(n)
    return PairedDifference(mean, mean - half, mean + half, n)


def mean_confidence(values: np.ndarray, confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over axis 0 and its t confidence interval."""
    v = np.asarray(values, float)
    n = v.shape[0]
    m = v.mean(axis=0)
    half = stats.t.ppf(0.5 + confidence / 2.0, n - 1) * v.std(axis=0, ddof=1) / np.sqrt(n)
    return m, m - half, m + half


# ---------------------------------------------------------------------------------------
# Windowed NIS test: divergence
# ---------------------------------------------------------------------------------------

#: The windowed NIS test (``docs/filters.md``, "Divergence"): window length, the false-alarm
#: probability of one window, the least updates a window needs, and how long the alarm must
#: last to call it a divergence (longer than a 1 s burst of outliers).
NIS_WINDOW_S = 1.0
NIS_WINDOW_ALPHA = 1e-6
NIS_WINDOW_MIN_UPDATES = 10
NIS_DIVERGENCE_S = 2.0


@functools.lru_cache(maxsize=4096)  # two scipy ppf calls: half a trial's time when recomputed per run
def median_nis_limit(m: int, dof: int = 6, alpha: float = NIS_WINDOW_ALPHA) -> float:
    """Upper limit of the median of ``m`` independent χ²(dof) values: exceeded with
    probability ``alpha`` by a consistent filter. The median is the order statistic
    ``k = ceil(m / 2)``, whose law is exact: ``P(X_(k) <= x) = I_{F(x)}(k, m - k + 1)``."""
    k = (m + 1) // 2
    return float(stats.chi2.ppf(stats.beta.ppf(1.0 - alpha, k, m - k + 1), dof))


def _window_median_alarm(x: np.ndarray, lo: np.ndarray, dof: int, alpha: float, min_updates: int) -> np.ndarray:
    """For each ``j``: the ``ceil(m / 2)``-th smallest of ``x[lo[j] : j + 1]`` (``m`` values)
    above :func:`median_nis_limit` ``(m)``, for ``m >= min_updates``. Vectorised: the windows
    as rows padded with +inf, sorted, in chunks of at most ~1e6 numbers (bounded memory).

    Only the candidate windows are sorted: that order statistic can exceed a limit only if
    at least ``m - ceil(m / 2) + 1`` of the window's values do, so a window with fewer
    values above the smallest limit of all windows (counted with a cumulative sum) cannot
    alarm. A consistent filter has almost none; each candidate's median is the same number
    as it would be in a sort of all windows."""
    n = x.size
    alarm = np.zeros(n, bool)
    if n == 0:
        return alarm
    m_all = np.arange(n) + 1 - lo
    ok = m_all >= min_updates
    if not np.any(ok):
        return alarm
    # one limit per window size (a few distinct sizes), gathered back per window
    sizes, where = np.unique(m_all, return_inverse=True)
    limits = np.array([median_nis_limit(int(v), dof, alpha) if v >= min_updates else np.inf for v in sizes])[where]
    above = np.r_[0, np.cumsum(x > np.min(limits[ok]))]
    cand = np.flatnonzero(ok & (above[np.arange(1, n + 1)] - above[lo] >= m_all - (m_all + 1) // 2 + 1))
    if cand.size == 0:
        return alarm
    width = int(m_all.max())
    # row j of the view: x[j - width + 1 .. j]; the part before lo[j] is masked to +inf
    view = np.lib.stride_tricks.sliding_window_view(np.r_[np.full(width - 1, np.inf), x], width)
    chunk = max(1, 1_000_000 // width)
    offsets = np.arange(width)
    for start in range(0, cand.size, chunk):
        r = cand[start:start + chunk]
        m = m_all[r]
        rows = np.where(offsets[None, :] < (width - m)[:, None], np.inf, view[r])
        rows.sort(axis=1)
        median = rows[np.arange(m.size), (m + 1) // 2 - 1]  # the +inf pads sort last
        alarm[r] = median > limits[r]
    return alarm


@dataclass(frozen=True)
class NisWindowTest:
    """The windowed NIS test of one filter's run."""

    #: (N,) bool: the median NIS over the window ending at this update is above its limit
    alarm: np.ndarray
    #: ``(t_start, t_end)`` of each alarm lasting at least ``NIS_DIVERGENCE_S``
    divergences: list[tuple[float, float]]
    #: total time (s) covered by alarms
    alarm_s: float

    @property
    def diverged(self) -> bool:
        return bool(self.divergences)


def nis_window_test(t_s: np.ndarray, nis: np.ndarray, dof: int = 6, *, window_s: float = NIS_WINDOW_S,
                    alpha: float = NIS_WINDOW_ALPHA, min_updates: int = NIS_WINDOW_MIN_UPDATES,
                    divergence_s: float = NIS_DIVERGENCE_S) -> NisWindowTest:
    """Sliding-window test of the NIS (rows without an update have NIS NaN).

    At every update, the window is the updates in ``(t - window_s, t]``; with at least
    ``min_updates`` of them, the alarm is raised when their median is above
    :func:`median_nis_limit`. The median, not the mean, so that Type I outliers (5 % of the
    images at 5x the variance) or gated outliers do not raise it, while a filter whose
    covariance no longer describes its errors does. An alarm lasting ``divergence_s`` or
    longer (first to last alarmed update) is a divergence."""
    t = np.asarray(t_s, float)
    x = np.asarray(nis, float)
    have = np.isfinite(x) & np.isfinite(t)
    idx = np.flatnonzero(have)
    tu, xu = t[idx], x[idx]
    lo = np.searchsorted(tu, tu - window_s, side="right")
    alarm_u = _window_median_alarm(xu, lo, dof, alpha, min_updates)
    alarm = np.zeros(t.shape, bool)
    alarm[idx] = alarm_u
    spans: list[tuple[float, float]] = []
    total = 0.0
    # each run of consecutive alarmed updates, first to last (in order: the same sum)
    edges = np.diff(np.r_[0, alarm_u.astype(np.int8), 0])
    for j, e in zip(np.flatnonzero(edges == 1).tolist(), (np.flatnonzero(edges == -1) - 1).tolist()):
        t0, t1 = float(tu[j]), float(tu[e])
        total += t1 - t0
        if t1 - t0 >= divergence_s:
            spans.append((t0, t1))
    return NisWindowTest(alarm, spans, total)
