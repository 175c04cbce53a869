"""Peak memory of ``relnav run`` against truth steps and of ``relnav replay`` against log rows.

Each point is one fresh ``python -m relnav ...`` subprocess; its peak resident set size is the
child's own ``ru_maxrss`` from ``os.wait4`` (what ``/usr/bin/time -v`` prints as "Maximum
resident set size"), so imports and everything the command allocates are included and
nothing of this script is. For each command the table gives the peak, the peak above the
smallest point, and the slope between consecutive points (bytes per step or per row), plus
the wall time.

* ``run``: ``configs/spin_x.toml`` (euler camera at 100 Hz, both filters) for
  ``--steps`` truth steps (default 1e3, 1e4, 1e5), with and without figures;
* ``replay``: a synthetic pose log of ``--rows`` rows (default 1e4, 1e5, 1e6) at 100 Hz,
  written like the logs in the issue (~77 bytes a row: 2-decimal times, 5-6 significant
  digits, ``eta2``), through both filters with figures; the CSV size and the ratio
  peak / CSV size are shown (target: at most 3x at 1e6 rows).

``--constants`` also times the pieces the preflight's time estimate is made of
(``relnav.preflight``: truth per step, camera per image and model, filter per substep and
per update) and prints them beside the constants the preflight uses.

    .venv/bin/python benchmarks/bench_memory.py [--steps 1000 10000 100000] [--rows 10000 100000 1000000] [--constants]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def peak_rss(args: list[str]) -> tuple[int, float]:
    """(peak RSS in bytes, wall seconds) of ``python -m relnav ARGS`` in a fresh process."""
    t0 = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-m", "relnav", *args], cwd=ROOT, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    try:
        _, status, usage = os.wait4(p.pid, 0)
    except BaseException:
        p.kill()
        p.wait()
        raise
    p.returncode = os.waitstatus_to_exitcode(status)
    err = p.stderr.read().decode() if p.stderr else ""
    if p.returncode != 0:
        raise SystemExit(f"relnav {' '.join(args)} failed ({p.returncode}): {err}")
    return usage.ru_maxrss * 1024, time.perf_counter() - t0


def write_log(path: Path, rows: int, seed: int = 0) -> None:
    """A pose log at 100 Hz: a target 1 m away tumbling slowly, 2 mm / 0.02 rad noise."""
    rng = np.random.default_rng(seed)
    with path.open("w", encoding="utf-8") as f:
        f.write("t_s,rx,ry,rz,qw,qx,qy,qz,eta2\n")
        for a in range(0, rows, 100_000):
            k = np.arange(a, min(rows, a + 100_000))
            t = k * 0.01
            ang = 0.05 * t
            q = np.column_stack([np.cos(ang / 2), np.sin(ang / 2), np.zeros_like(t), np.zeros_like(t)])
            q += 0.01 * rng.standard_normal(q.shape)
            q /= np.linalg.norm(q, axis=1, keepdims=True)
            r = np.array([1.0, 0.0, 0.0]) + 0.002 * rng.standard_normal((len(k), 3))
            f.writelines(f"{ti:.2f},{ri[0]:.5f},{ri[1]:.5f},{ri[2]:.5f},{qi[0]:.6f},{qi[1]:.6f},{qi[2]:.6f},{qi[3]:.6f},0.005\n"
                         for ti, ri, qi in zip(t, r, q))


def table(title: str, unit: str, rows: list[tuple[int, int, float, str]]) -> None:
    print(f"\n{title}")
    print(f"| {unit} | peak RSS (MB) | above smallest (MB) | slope (bytes per {unit}) | wall (s) | note |")
    print("| ---: | ---: | ---: | ---: | ---: | --- |")
    base = rows[0][1]
    prev: tuple[int, int] | None = None
    for n, rss, wall, note in rows:
        slope = "" if prev is None else f"{(rss - prev[1]) / (n - prev[0]):.0f}"
        print(f"| {n:.0e} | {rss / 1e6:.0f} | {(rss - base) / 1e6:.0f} | {slope} | {wall:.1f} | {note} |")
        prev = (n, rss)


def bench_run(steps: list[int], tmp: Path) -> None:
    for figures in (True, False):
        rows = []
        for n in steps:
            out = tmp / f"run_{n}_{figures}"
            args = ["run", "configs/spin_x.toml", "--out", str(out), "--set", f"scenario.duration_s={n * 0.01:g}"]
            rss, wall = peak_rss(args + ([] if figures else ["--no-figures"]))
            rows.append((n, rss, wall, ""))
        table(f"relnav run configs/spin_x.toml ({'with' if figures else 'without'} figures)", "step", rows)


def bench_replay(n_rows: list[int], tmp: Path) -> None:
    rows = []
    for n in n_rows:
        log = tmp / f"log_{n}.csv"
        write_log(log, n)
        size = log.stat().st_size
        rss, wall = peak_rss(["replay", str(log), "--out", str(tmp / f"replay_{n}")])
        rows.append((n, rss, wall, f"CSV {size / 1e6:.1f} MB, peak / CSV = {rss / size:.2f}"))
        log.unlink()
    table("relnav replay (both filters, figures)", "row", rows)


def bench_constants() -> None:
    """Time the pieces of the preflight's estimate (relnav.preflight) on this machine."""
    import relnav
    from relnav import _relnav, preflight
    from relnav.camera import simulate_measurements
    from relnav.filter_settings import filter_kwargs
    from relnav.scenario import scenario_from_dict

    def best(fn, repeat: int = 3) -> float:
        out = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            out.append(time.perf_counter() - t0)
        return min(out)

    sc = scenario_from_dict({"scenario": {"duration_s": 20.0}}, source="<bench>")
    n = sc.timing.steps
    truth = relnav.simulate_truth(sc, 0)
    print("\npreflight constants (measured here | used by relnav.preflight)")
    print(f"  truth per step: {best(lambda: relnav.simulate_truth(sc, 1)) / n * 1e6:.2f} us | "
          f"{preflight.TRUTH_S_PER_STEP * 1e6:.2f} us")
    for model in ("fiducial", "euler", "white", "student_t"):
        scm = scenario_from_dict({"scenario": {"duration_s": 20.0}, "camera": {"model": model}}, source="<bench>")
        s = best(lambda: simulate_measurements(scm, truth, 1)) / (n + 1)
        print(f"  camera {model} per image: {s * 1e6:.1f} us | {preflight.CAMERA_S_PER_IMAGE[model] * 1e6:.1f} us")
    kw = filter_kwargs(sc)
    m = 20_000
    t = np.arange(m) * 0.01
    r = np.tile([1.0, 0.0, 0.0], (m, 1))
    q = np.tile([1.0, 0.0, 0.0, 0.0], (m, 1))
    cov = np.diag([0.002**2] * 3 + [0.02**2] * 3)
    for kind in ("mekf", "ukf", "rmekf"):
        one = best(lambda: _relnav.run_filter(kind, t, r, q, cov, **kw)) / m
        ten = best(lambda: _relnav.run_filter(kind, t, r, q, cov, **{**kw, "max_dt_s": 0.001})) / m
        sub = (ten - one) / 9
        print(f"  {kind} per substep: {sub * 1e6:.2f} us | {preflight.FILTER_S_PER_SUBSTEP[kind] * 1e6:.2f} us;"
              f" per update: {(one - sub) * 1e6:.2f} us | {preflight.FILTER_S_PER_UPDATE[kind] * 1e6:.2f} us")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, nargs="*", default=[1_000, 10_000, 100_000])
    ap.add_argument("--rows", type=int, nargs="*", default=[10_000, 100_000, 1_000_000])
    ap.add_argument("--constants", action="store_true", help="also time the preflight's constants")
    args = ap.parse_args()
    from relnav.results import machine_description

    print(f"machine: {machine_description()}")
    with tempfile.TemporaryDirectory(prefix="bench_memory.") as d:
        if args.steps:
            bench_run(args.steps, Path(d))
        if args.rows:
            bench_replay(args.rows, Path(d))
    if args.constants:
        bench_constants()


if __name__ == "__main__":
    main()
