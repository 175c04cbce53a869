"""Full-pipeline throughput: trials per second of a Monte Carlo campaign, 1 and 2 workers.

A trial is everything ``relnav montecarlo`` does per seed: MuJoCo truth, camera, MEKF and
UKF in-process, the native propagator, the statistics kept per trial, and its trial file.
For each worker count a local Dask cluster (``threads_per_worker=1``, processes) is started
and warmed up (one trial per worker, not timed), then ``--trials`` trials are timed from
submission to the last result; that is repeated ``--rounds`` times, alternating the worker
counts so that machine noise hits both alike. Reports the median trials/s per worker count
and the 2-worker / 1-worker ratio. Cluster start-up is excluded (it is paid once per
campaign, ~2-3 s).

    .venv/bin/python benchmarks/bench_pipeline.py [--config configs/spin_x.toml] [--trials 60] [--rounds 3]
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import relnav
from relnav.montecarlo import machine_description, run_trial


def timed_round(client, scenario, out: str, seeds: list[int]) -> float:
    from dask.distributed import wait

    t0 = time.perf_counter()
    futs = [client.submit(run_trial, scenario.raw, scenario.source, s, out, pure=False) for s in seeds]
    wait(futs)
    for f in futs:
        f.result()
    return len(seeds) / (time.perf_counter() - t0)


def main() -> None:
    from dask.distributed import Client, LocalCluster

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/spin_x.toml")
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=3)
    args = ap.parse_args()
    sc = relnav.load_scenario(args.config)
    clusters = {}
    try:
        for w in (1, 2):
            c = LocalCluster(n_workers=w, threads_per_worker=1, processes=True, dashboard_address=None, silence_logs=40)
            clusters[w] = (c, Client(c))
        rates: dict[int, list[float]] = {1: [], 2: []}
        with tempfile.TemporaryDirectory() as tmp:
            (Path(tmp) / "trials").mkdir()
            seed = 10_000
            for w, (_, client) in clusters.items():  # warm-up: imports, model compile caches
                timed_round(client, sc, tmp, list(range(seed, seed + w)))
                seed += w
            for _ in range(args.rounds):
                for w, (_, client) in clusters.items():
                    rates[w].append(timed_round(client, sc, tmp, list(range(seed, seed + args.trials))))
                    seed += args.trials
    finally:
        for c, client in clusters.values():
            client.close()
            c.close()
    print(f"machine: {machine_description()}")
    print(f"scenario: {sc.name} ({sc.timing.steps} steps, camera {sc.camera.model}), {args.trials} trials x {args.rounds} rounds")
    med = {w: statistics.median(r) for w, r in rates.items()}
    for w in (1, 2):
        print(f"  {w} worker(s): median {med[w]:.1f} trials/s  (rounds: {', '.join(f'{r:.1f}' for r in rates[w])})")
    print(f"  2 workers / 1 worker: {med[2] / med[1]:.2f}x")


if __name__ == "__main__":
    main()
