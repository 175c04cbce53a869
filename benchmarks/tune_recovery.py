"""``relnav tune`` on simulated logs: recovery of known intensities over 20 seeds and the
runtime on a 30 s, 100 Hz log (the table in docs/filters.md, "Tuning from a log").

    .venv/bin/python benchmarks/tune_recovery.py [--seeds 20]

The logs: tests/logsim_support.py's numpy RK4 rigid body driven by white force (PSD 5e-3
N^2 s) and torque (1.5e-5 N^2 m^2 s), poses with 2 mm / 20 mrad white noise, 3 % wild
poses; the scenario starts the search from PSDs off by 5x and sigmas off by 2x and 1.5x.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import logsim_support as ls  # noqa: E402
from test_tune import QF, QT, SR, ST, _scenario  # noqa: E402

from relnav.replay import PoseLog  # noqa: E402
from relnav.tune import tune  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=20)
    a = ap.parse_args()
    rng = np.random.default_rng(2026)
    t, xs = ls.random_walks(a.seeds, 30.0, 0.01, QF, QT, rng)
    sc = _scenario()
    print("| seed | q_f / true | q_tau / true | sigma_r / true | sigma_theta / true | q_f 95 % CI / true | trimmed (wild) | evaluations | runtime s |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    times, ratios = [], []
    for seed, x in enumerate(xs):
        r, q = ls.noisy_poses(x, SR, ST, rng)
        bad = ls.with_outliers(r, q, 0.03, rng)
        res = tune(sc, PoseLog(t, r, q, np.ones(len(t), bool), None))
        s_r, s_t = res.sigma()  # type: ignore[misc]
        rr = (res.estimate[0] / QF, res.estimate[1] / QT, s_r / SR, s_t / ST)
        ratios.append(rr)
        times.append(res.runtime_s)
        print(f"| {seed} | {rr[0]:.3f} | {rr[1]:.3f} | {rr[2]:.4f} | {rr[3]:.4f} | {res.ci_low[0] / QF:.2f} .. "
              f"{res.ci_high[0] / QF:.2f} | {res.trimmed} ({int(bad.sum())}) | {res.evaluations} | {res.runtime_s:.2f} |")
    arr = np.array(ratios)
    print(f"\nworst: q_f x{max(arr[:, 0].max(), 1 / arr[:, 0].min()):.3f}, q_tau x{max(arr[:, 1].max(), 1 / arr[:, 1].min()):.3f}, "
          f"sigma_r {np.abs(arr[:, 2] - 1).max() * 100:.2f} %, sigma_theta {np.abs(arr[:, 3] - 1).max() * 100:.2f} %")
    print(f"geometric mean: q_f {np.exp(np.mean(np.log(arr[:, 0]))):.3f}, q_tau {np.exp(np.mean(np.log(arr[:, 1]))):.3f}")
    print(f"runtime per 30 s, 100 Hz log (3001 rows): median {statistics.median(times):.2f} s, "
          f"min {min(times):.2f} s, max {max(times):.2f} s")


if __name__ == "__main__":
    main()
