"""Full-pipeline throughput: trials per second of a Monte Carlo campaign, 1 and 2 workers.

A trial is everything ``relnav montecarlo`` does per seed: MuJoCo truth, camera, MEKF and
UKF in-process, the native propagator, the statistics kept per trial, and its trial file.
Each round, for 1 and then 2 workers,
the local Dask cluster that ``relnav montecarlo --workers W`` starts is started (alone: the
other one is closed), warmed up (two trials per worker, not timed), and ``--trials`` trials are timed
from submission to the last file, run as the command runs them (``run_on_cluster``: chunks
of seeds, progress events); that is repeated ``--rounds`` times, so that machine noise hits
both worker counts alike. Reports the median trials/s per worker count and the 2-worker /
1-worker ratio. Cluster start-up is excluded (it is paid once per campaign, ~2-3 s).

The machine is shared: for each timed round the benchmark also reports the CPU that other
processes took (the machine's busy time in ``/proc/stat`` minus this process and its
children: the cluster) and the hypervisor's steal time, both in cores over the round; a
round with others and steal at ``QUIET_CORES`` (0.1) or more is a disturbed round, and the
median of the undisturbed rounds is reported beside that of all rounds.

In the same run, the per-trial compute floor: the MuJoCo rollout, the camera and both
filters (and the propagator) of a trial, each timed alone in this process (median over
``--floor-trials`` seeds); ``2 / floor`` is what 2 workers could reach with no glue at all
(no statistics, no trial file, no scheduling). ``--profile`` prints the top of a cProfile
of whole trials (where the rest goes).

    .venv/bin/python benchmarks/bench_pipeline.py [--config configs/spin_x.toml] [--trials 60] [--rounds 3]
        [--floor-trials 20] [--profile]
"""

from __future__ import annotations

import argparse
import contextlib
import os
import statistics
import tempfile
import time
from pathlib import Path

import psutil

import relnav
from relnav.montecarlo import _dask_client, machine_description, run_on_cluster, run_trial, tune_allocator


#: A timed round in which other processes and steal took less than this many cores counts
#: as undisturbed (the benchmark's own cluster is not counted).
QUIET_CORES = 0.1


def _machine_cpu_s() -> tuple[float, float]:
    """(busy, steal) CPU seconds of the whole machine since boot (``/proc/stat``)."""
    f = [int(v) for v in Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    tick = os.sysconf("SC_CLK_TCK")
    user, nice, system, _idle, _iowait, irq, softirq, steal = f[:8]
    return (user + nice + system + irq + softirq) / tick, steal / tick


def _own_cpu_s() -> float:
    """CPU seconds of this process and its living children (the local cluster)."""
    procs = [psutil.Process()]
    procs += procs[0].children(recursive=True)
    total = 0.0
    for p in procs:
        with contextlib.suppress(psutil.Error):
            t = p.cpu_times()
            total += t.user + t.system
    return total


class Meter:
    """The cores that other processes and the hypervisor's steal took during a ``with``
    block (``others``, ``steal``), and its wall time (``seconds``)."""

    def __enter__(self) -> "Meter":
        self._busy, self._steal = _machine_cpu_s()
        self._own = _own_cpu_s()
        self._t0 = time.perf_counter()
        return self

    def __exit__(self, *exc: object) -> None:
        self.seconds = time.perf_counter() - self._t0
        busy, steal = _machine_cpu_s()
        self.others = max(0.0, (busy - self._busy) - (_own_cpu_s() - self._own)) / self.seconds
        self.steal = (steal - self._steal) / self.seconds


def timed_round(client, scenario, out: str, seeds: list[int]) -> tuple[float, float, float]:
    """Trials/s of ``seeds`` run as ``relnav montecarlo`` runs them (``run_on_cluster``),
    and the cores that other processes and the hypervisor's steal took meanwhile."""
    with Meter() as m:
        run_on_cluster(client, scenario, Path(out), seeds)
    return len(seeds) / m.seconds, m.others, m.steal


def compute_floor(sc, seeds: list[int]) -> dict[str, float]:
    """Median seconds per trial of each compute stage, timed alone (module doc)."""
    from relnav.camera import simulate_measurements
    from relnav.runs import filter_inputs, image_steps, run_filters_inprocess, run_propagator, true_x0
    from relnav.truth import simulate_truth

    parts: dict[str, list[float]] = {"mujoco": [], "camera": [], "filters": [], "propagator": [], "trial": []}
    tune_allocator()  # the workers' allocator settings (run_trials)
    simulate_truth(sc, seeds[0])  # compile the model once, as a worker does
    for s in seeds:
        t0 = time.perf_counter()
        truth = simulate_truth(sc, s)
        t1 = time.perf_counter()
        meas = simulate_measurements(sc, truth, s)
        t2 = time.perf_counter()
        fi = filter_inputs(sc, truth, meas, image_steps(truth, meas))
        t3 = time.perf_counter()
        run_filters_inprocess(sc, fi, true_x0(sc, truth))
        t4 = time.perf_counter()
        run_propagator(sc, truth, fi)
        t5 = time.perf_counter()
        parts["mujoco"].append(t1 - t0)
        parts["camera"].append(t2 - t1)
        parts["filters"].append(t4 - t3)
        parts["propagator"].append(t5 - t4)
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "trials").mkdir()
        for s in seeds:
            t0 = time.perf_counter()
            run_trial(sc.raw, sc.source, s, tmp)
            parts["trial"].append(time.perf_counter() - t0)
    return {k: statistics.median(v) for k, v in parts.items()}


def profile_trials(sc, seeds: list[int], top: int = 25) -> None:
    import cProfile
    import pstats

    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "trials").mkdir()
        run_trial(sc.raw, sc.source, seeds[0], tmp)
        prof = cProfile.Profile()
        prof.enable()
        for s in seeds[1:]:
            run_trial(sc.raw, sc.source, s, tmp)
        prof.disable()
    pstats.Stats(prof).sort_stats("cumulative").print_stats(top)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="configs/spin_x.toml")
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--floor-trials", type=int, default=20)
    ap.add_argument("--profile", action="store_true")
    args = ap.parse_args()
    sc = relnav.load_scenario(args.config)
    with Meter() as floor_noise:
        floor = compute_floor(sc, list(range(50_000, 50_000 + args.floor_trials)))
    if args.profile:
        profile_trials(sc, list(range(60_000, 60_011)))
    rates: dict[int, list[float]] = {1: [], 2: []}
    noise: dict[int, list[tuple[float, float]]] = {1: [], 2: []}
    with tempfile.TemporaryDirectory() as tmp:
        (Path(tmp) / "trials").mkdir()
        seed = 10_000
        for _ in range(args.rounds):
            for w in (1, 2):
                # the local cluster relnav montecarlo starts, alone on the machine
                with _dask_client(None, w) as client:
                    timed_round(client, sc, tmp, list(range(seed, seed + 2 * w)))  # warm-up: imports, model compile
                    seed += 2 * w
                    rate, others, steal = timed_round(client, sc, tmp, list(range(seed, seed + args.trials)))
                    rates[w].append(rate)
                    noise[w].append((others, steal))
                    seed += args.trials
    print(f"machine: {machine_description()}")
    print(f"scenario: {sc.name} ({sc.timing.steps} steps, camera {sc.camera.model}), {args.trials} trials x {args.rounds} rounds")
    med = {w: statistics.median(r) for w, r in rates.items()}
    for w in (1, 2):
        print(f"  {w} worker(s): median {med[w]:.1f} trials/s  (rounds: {', '.join(f'{r:.1f}' for r in rates[w])}); "
              f"others / steal, cores: {', '.join(f'{o:.2f} / {st:.2f}' for o, st in noise[w])}")
    print(f"  2 workers / 1 worker: {med[2] / med[1]:.2f}x")
    for w in (1, 2):
        quiet = [r for r, (o, st) in zip(rates[w], noise[w]) if o + st < QUIET_CORES]
        print(f"  {w} worker(s), undisturbed rounds only (others + steal < {QUIET_CORES} cores): "
              + (f"median {statistics.median(quiet):.1f} trials/s over {len(quiet)} of {len(rates[w])}" if quiet else "none"))
    compute = floor["mujoco"] + floor["camera"] + floor["filters"]
    print("per-trial compute, each stage alone in one process (median over "
          f"{args.floor_trials} seeds): MuJoCo {1e3 * floor['mujoco']:.1f} ms, camera {1e3 * floor['camera']:.1f} ms, "
          f"filters {1e3 * floor['filters']:.1f} ms (propagator {1e3 * floor['propagator']:.1f} ms); "
          f"whole run_trial {1e3 * floor['trial']:.1f} ms; others / steal meanwhile {floor_noise.others:.2f} / "
          f"{floor_noise.steal:.2f} cores")
    print(f"  compute floor {1e3 * compute:.1f} ms/trial -> {2 / compute:.1f} trials/s on 2 workers; "
          f"measured {med[2]:.1f} trials/s = {100 * med[2] * compute / 2:.0f} % of the floor")
    print(f"  glue in run_trial (statistics, trial file, propagator): {1e3 * (floor['trial'] - compute):.1f} ms/trial")


if __name__ == "__main__":
    main()
