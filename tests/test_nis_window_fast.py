"""The windowed NIS test's vectorised median (relnav.metrics) against the plain loop it
replaced: one window at a time, numpy's partition for the median, on random runs with
gaps, outliers and divergent stretches."""

from __future__ import annotations

import numpy as np

from relnav import metrics as M


def _loop_alarm(t: np.ndarray, x: np.ndarray, window_s: float = 1.0, min_updates: int = 10) -> np.ndarray:
    have = np.isfinite(x)
    idx = np.flatnonzero(have)
    tu, xu = t[idx], x[idx]
    lo = np.searchsorted(tu, tu - window_s, side="right")
    a = np.zeros(idx.size, bool)
    for j in range(idx.size):
        m = j + 1 - int(lo[j])
        if m < min_updates:
            continue
        k = (m + 1) // 2
        a[j] = float(np.partition(xu[lo[j]: j + 1], k - 1)[k - 1]) > M.median_nis_limit(m)
    out = np.zeros(t.shape, bool)
    out[idx] = a
    return out


def test_vectorised_window_median_equals_the_loop():
    rng = np.random.default_rng(17)
    alarms = 0
    for trial in range(40):
        n = int(rng.integers(1, 3000))
        t = np.cumsum(rng.uniform(0.001, 0.03, n))
        x = rng.chisquare(6, n) * np.where(rng.uniform(size=n) < 0.3, rng.uniform(1, 4), 1)
        x[rng.uniform(size=n) < 0.1] = np.nan
        if trial % 3 == 0:
            x[n // 3: 2 * n // 3] *= 5
        got = M.nis_window_test(t, x).alarm
        np.testing.assert_array_equal(got, _loop_alarm(t, x), err_msg=f"trial {trial}")
        alarms += int(got.sum())
    assert alarms > 1000, "the divergent stretches raise alarms: the comparison is not vacuous"
    assert not M.nis_window_test(np.zeros(0), np.zeros(0)).alarm.size


def _loop_spans(t: np.ndarray, alarm: np.ndarray, divergence_s: float = M.NIS_DIVERGENCE_S):
    """The alarm runs, update by update (the loop the vectorised run finding replaced)."""
    idx = np.flatnonzero(alarm)
    spans, total, j = [], 0.0, 0
    while j < idx.size:
        e = j
        while e + 1 < idx.size and idx[e + 1] == idx[e] + 1:
            e += 1
        t0, t1 = float(t[idx[j]]), float(t[idx[e]])
        total += t1 - t0
        if t1 - t0 >= divergence_s:
            spans.append((t0, t1))
        j = e + 1
    return spans, total


def test_alarm_runs_and_divergences_equal_the_loop():
    rng = np.random.default_rng(23)
    diverged = 0
    for trial in range(30):
        n = int(rng.integers(200, 4000))
        t = np.arange(n) * 0.01
        x = rng.chisquare(6, n)
        for _ in range(int(rng.integers(0, 4))):  # divergent stretches of 0.5 to 4 s
            a = int(rng.integers(0, n))
            x[a: a + int(rng.integers(50, 400))] *= 8
        res = M.nis_window_test(t, x)  # every row an update: an alarm run is consecutive rows
        spans, total = _loop_spans(t, res.alarm)
        assert res.divergences == spans and res.alarm_s == total, f"trial {trial}"
        diverged += len(spans)
    assert diverged > 5, "divergences were found: the comparison is not vacuous"
