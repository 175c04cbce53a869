"""Monte Carlo campaigns: many seeded runs of one scenario, in parallel, resumable.

``relnav montecarlo CONFIG --trials N --out DIR`` runs trials with seeds ``seed .. seed+N-1``
on a Dask ``distributed`` cluster: a local one with ``--workers W`` processes by default,
or an existing one with ``--scheduler ADDRESS`` (``dask scheduler`` / ``dask worker`` on
other hosts; see ``docs/distributed.md``). Each trial writes ``DIR/trials/trial_<seed>.npz``
atomically; a trial whose file exists is not run again, so an interrupted campaign resumes
where it stopped and ``--trials`` can be raised later. The aggregate (``summary.json``,
``campaign.npz`` and the figures) is recomputed from the trial files.

What a trial keeps, per filter ``f`` (and ``prop``, the bare propagator, for the RMS):

* ``f_rms13`` (13,): RMS over ``t >= [statistics] from_s`` of each state difference
  (quaternion sign aligned to truth), the paper's "state number 1–13" of fig. 15;
  ``f_rms13_all``: the same over the whole run (where the filters have an estimate);
* ``f_rms12``, ``f_rms12_all`` (12,): the same for the error state;
* ``f_sq12`` (T, 12): squared error-state errors on the recorded grid (every
  ``RECORD_EVERY``-th truth step), for RMS against time and the bounds;
* ``f_nees``, ``f_nis`` (T,): NEES and NIS on that grid;
* ``f_reinit`` (count), ``f_diverged`` (the windowed NIS test, ``relnav.metrics``).

Every table is given twice: for ``t >= from_s`` and for the whole run. The bounds
(:mod:`relnav.bounds`) are computed at aggregation from ``PCRB_TRIALS`` of the trials'
truth trajectories and camera covariances, regenerated from their seeds.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import sys
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Sequence

import numpy as np

from relnav.metrics import (ERROR_NAMES, STATE_NAMES, chi2_band, error_state, mean_confidence, nis_window_test,
                            paired_difference, state_difference)
from relnav.dataset import ERROR_UNITS, campaign_dataset, dispersion_variable, write_campaign
from relnav.dispersion import describe, zero_draws
from relnav.results import json_default, machine_description
from relnav.scenario import Scenario, scenario_from_dict

_log = logging.getLogger(__name__)

#: Keep every n-th truth step in the per-step arrays.
RECORD_EVERY = 5
#: Trials whose truth goes into the PCRB expectation.
PCRB_TRIALS = 50


def convergence_time_s(scenario: Scenario) -> float:
    """The steady-state tables start at ``[statistics] from_s`` (default 5 s, or half a
    shorter run); every table is also given for the whole run."""
    return scenario.statistics.from_s


def trial_path(out_dir: Path, seed: int) -> Path:
    return Path(out_dir) / "trials" / f"trial_{seed:08d}.npz"


_scenario_cache: dict[str, Scenario] = {}


def _scenario_cached(raw: dict[str, Any], source: str) -> Scenario:
    """A worker validates a campaign's scenario once (and so compiles its model once)."""
    key = source + "\0" + json.dumps(raw, sort_keys=True, default=json_default)
    sc = _scenario_cache.get(key)
    if sc is None:
        _scenario_cache.clear()
        sc = _scenario_cache[key] = scenario_from_dict(raw, source=source)
    return sc


def run_trial(raw: dict[str, Any], source: str, seed: int, out_dir: str) -> dict[str, Any]:
    """Run one trial and write its file (arguments are plain data): :func:`run_trials` of
    one seed."""
    return run_trials(raw, source, [seed], out_dir, skip_existing=False)[0]


def run_trials(raw: dict[str, Any], source: str, seeds: Sequence[int], out_dir: str, *,
               skip_existing: bool = True) -> list[dict[str, Any]]:
    """The Dask task: run the trials of ``seeds`` (a chunk, :func:`chunk_seeds`) and write
    one trial file each, as it is done; returns ``{"seed", "seconds"}`` per trial run (the
    arrays stay in the files). The chunk's truths come from one ``mujoco.rollout`` call
    (:func:`relnav.runs.run_batch`); every file is bit for bit what a trial run alone
    writes. ``skip_existing``: a seed whose file exists is not run again
    (a chunk redone after its worker was killed: the files it wrote are whole, written
    atomically). Each finished trial is reported to the client (:data:`PROGRESS_TOPIC`)."""
    from relnav.runs import run_batch

    tune_allocator()
    t0 = time.perf_counter()
    scenario = _scenario_cached(raw, source)
    out = Path(out_dir)
    todo = [s for s in seeds if not (skip_existing and trial_path(out, s).exists())]
    done: list[dict[str, Any]] = []
    unreported: list[int] = []
    reported_at = t0
    for res in run_batch(scenario, todo):
        write_trial_file(trial_path(out, res.seed), trial_arrays(scenario, res))
        t1 = time.perf_counter()
        done.append({"seed": res.seed, "seconds": t1 - t0})  # the first also carries the chunk's batched stages
        t0 = t1
        unreported.append(res.seed)
        if t1 - reported_at >= PROGRESS_INTERVAL_S or len(done) == len(todo):
            _report_trials(unreported)
            unreported, reported_at = [], t1
    return done


def trial_arrays(scenario: Scenario, res: Any) -> dict[str, np.ndarray]:
    """The arrays of a trial file (the module doc) from a run's :class:`relnav.runs.RunResult`."""
    t_conv = convergence_time_s(scenario)
    sel = res.t_s >= t_conv
    rec = slice(0, None, RECORD_EVERY)
    n = len(res.t_s)
    windows = np.arange(0, n, RECORD_EVERY)  # recorded row j stands for steps [j R, (j + 1) R)
    arrays: dict[str, np.ndarray] = {"t_s": res.t_s[rec]}
    for kind, tr in res.tracks.items():
        e12 = res.errors(kind)
        d13 = state_difference(tr.states, res.truth.x)
        steady13, all13 = _rms_windows(d13, sel)
        steady12, all12 = _rms_windows(e12, sel)
        arrays[f"{kind}_rms13"] = steady13  # in the files' order of keys
        arrays[f"{kind}_rms12"] = steady12
        arrays[f"{kind}_rms13_all"] = all13
        arrays[f"{kind}_rms12_all"] = all12
        arrays[f"{kind}_err12"] = e12[rec].astype(np.float32)
        # sigma and NEES only where they are kept (each row is computed alone: the same numbers)
        arrays[f"{kind}_sig12"] = np.sqrt(np.diagonal(tr.covariances[rec], axis1=1, axis2=2)).astype(np.float32)
        arrays[f"{kind}_nees"] = res.nees(kind, rec).astype(np.float32)
        arrays[f"{kind}_nis"] = tr.nis[rec].astype(np.float32)
        refused = (np.asarray(tr.updated, bool) & ~np.asarray(tr.accepted, bool)).astype(np.int16)
        arrays[f"{kind}_gated"] = np.add.reduceat(refused, windows).astype(np.int8)
        arrays[f"{kind}_reinit"] = np.array(tr.reinit_count)
        arrays[f"{kind}_diverged"] = np.array(nis_window_test(res.t_s, tr.nis).diverged)
    e_prop = error_state(res.prop, res.truth.x)
    arrays["prop_rms12"], arrays["prop_rms12_all"] = _rms_windows(e_prop, sel)
    arrays["valid_images"] = np.array(int(np.sum(res.meas.valid)))
    arrays["outliers"] = np.array(int(np.sum(res.meas.outlier)))
    open_rows = np.r_[np.any(res.truth.thruster_on > 0, axis=1), False].astype(np.int16)
    arrays["firing"] = (np.add.reduceat(open_rows, windows) > 0).astype(np.int8)
    draws = zero_draws(scenario.thrusters.geometry.count) | res.truth.dispersion
    for key, value in draws.items():
        arrays[dispersion_variable(key)] = np.asarray(value, dtype=float)
    return arrays


def _rms_windows(values: np.ndarray, sel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`relnav.metrics.rms` over axis 0 of the rows ``sel`` and of all rows, the
    squares taken once (elementwise: the same numbers)."""
    sq = np.square(values)
    return _nanmean0(sq[sel]), _nanmean0(sq)


def _nanmean0(sq: np.ndarray) -> np.ndarray:
    """``sqrt(np.nanmean(sq, axis=0))``; without a NaN, ``np.nanmean``'s own sum and count
    (its zero-filled copy holds the same numbers: the same result) without the copy."""
    if np.isnan(sq).any():
        return np.sqrt(np.nanmean(sq, axis=0))
    return np.sqrt(np.sum(sq, axis=0) / np.full(sq.shape[1:], sq.shape[0], dtype=np.intp))


def write_trial_file(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write a trial file once, atomically (a temporary renamed into place)."""
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.npz")
    np.savez(tmp, allow_pickle=False, **arrays)
    os.replace(tmp, path)


#: The Dask event topic on which a worker reports the seeds of its finished trials, so that
#: the campaign's progress bar counts trials, not chunks; at most one event per
#: ``PROGRESS_INTERVAL_S`` and one at the end of a chunk (an event per trial costs the
#: client's process CPU the workers need: ``docs/montecarlo.md``, "Pipeline throughput").
PROGRESS_TOPIC = "relnav-montecarlo-trials"
PROGRESS_INTERVAL_S = 0.5


def _report_trials(seeds: Sequence[int]) -> None:
    """Tell the client that the trials of ``seeds`` are written (nothing outside a Dask
    worker)."""
    try:
        from distributed import get_worker

        worker = get_worker()
    except (ImportError, ValueError):
        return
    worker.log_event(PROGRESS_TOPIC, [int(s) for s in seeds])


#: Chunks per worker thread (:func:`chunk_seeds`): several, so that the last chunks spread
#: over the workers and a killed worker loses little; and at most this many trials a chunk.
CHUNKS_PER_WORKER = 4
CHUNK_MAX_TRIALS = 16


def chunk_seeds(seeds: Sequence[int], workers: int) -> list[list[int]]:
    """``seeds`` cut into consecutive chunks of nearly equal size (sizes differ by at most
    one): ``CHUNKS_PER_WORKER`` per worker thread, more if a chunk would hold more than
    ``CHUNK_MAX_TRIALS`` trials, never an empty one."""
    n = len(seeds)
    if n == 0:
        return []
    k = min(n, max(CHUNKS_PER_WORKER * max(workers, 1), -(-n // CHUNK_MAX_TRIALS)))
    size, extra = divmod(n, k)
    chunks, at = [], 0
    for i in range(k):
        width = size + (1 if i < extra else 0)
        chunks.append([int(s) for s in seeds[at:at + width]])
        at += width
    return chunks


#: glibc's mallopt parameters (malloc.h): M_TRIM_THRESHOLD and M_MMAP_THRESHOLD.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_allocator_tuned = False


def tune_allocator() -> None:
    """Once per process, on glibc: serve allocations up to 32 MiB from the heap and keep up
    to 128 MiB of freed memory. Dask's nanny starts its workers with
    ``MALLOC_TRIM_THRESHOLD_=65536``, which also pins glibc's mmap threshold at 128 KiB:
    every array of a trial above that (the covariances, the rollout's states, the camera's
    rows) is then mapped afresh and page-faulted in (``docs/montecarlo.md``, "Pipeline
    throughput"). Memory stays bounded (one chunk's arrays)."""
    global _allocator_tuned
    if _allocator_tuned:
        return
    _allocator_tuned = True
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(_M_MMAP_THRESHOLD, 32 << 20)
        libc.mallopt(_M_TRIM_THRESHOLD, 128 << 20)
    except (OSError, AttributeError):  # not glibc: its defaults stay
        pass


@dataclass(frozen=True)
class CampaignResult:
    seeds: list[int]
    ran: int
    reused: int
    seconds: float
    summary: dict[str, Any]


def run_campaign(
    scenario: Scenario,
    out_dir: Path,
    trials: int,
    *,
    seed: int = 0,
    workers: int = 2,
    scheduler: str | None = None,
    progress: bool = True,
    figures: bool = True,
    command: str = "",
) -> CampaignResult:
    """Run the missing trials on Dask, then aggregate all ``trials`` of them.

    Nothing is created in ``out_dir`` until the cluster is up (a scheduler that cannot be
    reached within :data:`SCHEDULER_TIMEOUT_S` is a :class:`CampaignError`). A trial file
    that cannot be read back whole (truncated, garbage, another layout) is reported in one
    log line, deleted and run again."""
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers = {workers!r}: expected an integer >= 1")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ValueError(f"seed = {seed!r}: expected a non-negative integer")
    out = Path(out_dir)
    _check_same_scenario(out, scenario, write=False)
    seeds = [seed + i for i in range(trials)]
    todo = _trials_to_run(out, scenario, seeds)
    t0 = time.perf_counter()
    if todo:
        _stage(progress, f"connecting to the scheduler {scheduler}" if scheduler
               else f"starting a local cluster of {workers} worker process(es)")
        with _dask_client(scheduler, workers) as client:
            _stage(progress, f"cluster up ({len(client.scheduler_info().get('workers', {}))} worker(s)); "
                   f"{len(todo)} trial(s) to run, {trials - len(todo)} reused")
            (out / "trials").mkdir(parents=True, exist_ok=True)
            _check_same_scenario(out, scenario, write=True)
            run_on_cluster(client, scenario, out, todo, progress=progress, workers=workers)
    seconds = time.perf_counter() - t0
    summary = aggregate(scenario, out, seeds, figures=figures, command=command, progress=progress)
    summary["campaign"] = {
        "trials": trials,
        "ran_now": len(todo),
        "reused": trials - len(todo),
        "seconds_now": seconds,
        "trials_per_second_now": (len(todo) / seconds) if todo and seconds > 0 else None,
        "workers": "scheduler " + scheduler if scheduler else workers,
        "machine": machine_description(),
    }
    _write_json(out / "summary.json", summary)
    return CampaignResult(seeds, len(todo), trials - len(todo), seconds, summary)


def run_on_cluster(client: Any, scenario: Scenario, out: Path, seeds: Sequence[int], *, progress: bool = False,
                   workers: int = 1) -> None:
    """Run the trials of ``seeds`` on ``client``'s cluster, writing their files into
    ``out/trials``: :func:`run_trials` tasks of :func:`chunk_seeds` chunks, the progress bar
    advanced by trials (the seeds of the workers' :data:`PROGRESS_TOPIC` events; a finished
    chunk counts all its trials, whatever events are still on the way). A trial's error is raised here.
    ``workers``: the chunk size's guess of the task threads when the cluster cannot tell.
    What ``relnav montecarlo`` runs, and what ``benchmarks/bench_pipeline.py`` times."""
    from dask.distributed import as_completed

    bar = _progress(len(seeds), progress, "trials")
    counted: set[int] = set()
    lock = threading.Lock()

    def count(seeds_done: Sequence[int]) -> None:
        with lock:  # the event handler runs on the client's thread, the loop below on this one
            new = set(seeds_done) - counted
            counted.update(new)
        bar(len(new))

    client.subscribe_topic(PROGRESS_TOPIC, lambda event: count([int(v) for v in event[1]]))
    chunks = chunk_seeds(seeds, _worker_threads(client, workers))
    futures = [client.submit(run_trials, scenario.raw, scenario.source, c, str(Path(out).resolve()), pure=False,
                             key=f"trials-{c[0]}-{c[-1]}") for c in chunks]
    chunk_of = dict(zip(futures, chunks))
    try:
        for fut in as_completed(futures):
            fut.result()  # re-raises a trial's error here, with its traceback in the worker log
            count(chunk_of[fut])
    finally:
        with contextlib.suppress(Exception):
            client.unsubscribe_topic(PROGRESS_TOPIC)
        bar(0, close=True)


#: How long to try to reach ``--scheduler`` before giving up, s.
SCHEDULER_TIMEOUT_S = 5.0


class CampaignError(RuntimeError):
    """A campaign cannot run (its cluster cannot be reached or started); one line."""


#: Dask settings of the local cluster that ``--workers`` starts (its scheduler, nannies and
#: workers read them when they start): the event-loop tick, the system and memory monitors
#: at 1-2 s instead of 20 ms, 500 ms and 100 ms, and no statistical profiler of the tasks.
#: They feed the dashboard, which this cluster does not have, and at Dask's defaults take
#: CPU from the workers' two cores (``docs/montecarlo.md``, "Pipeline throughput"). A
#: worker's memory limit is still checked every second.
LOCAL_CLUSTER_CONFIG = {
    "distributed.admin.tick.interval": "1s",
    "distributed.admin.system-monitor.interval": "2s",
    "distributed.worker.memory.monitor-interval": "1s",
    "distributed.worker.profile.enabled": False,
}


@contextlib.contextmanager
def _dask_client(scheduler: str | None, workers: int) -> Iterator[Any]:
    """A client of ``scheduler``, or of a local cluster of ``workers`` processes that
    ignore SIGINT (Ctrl-C reaches the whole process group; only this process handles it,
    and it stops the workers, so none prints a traceback)."""
    import dask
    from dask.distributed import Client, LocalCluster

    cluster = None
    if scheduler:
        try:
            client = Client(scheduler, timeout=f"{SCHEDULER_TIMEOUT_S}s")
        except (OSError, TimeoutError, ValueError) as e:
            reason = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise CampaignError(f"--scheduler {scheduler}: cannot connect within {SCHEDULER_TIMEOUT_S:g} s ({reason})") from None
    else:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if _main_thread() else None
        try:
            # workers log only CRITICAL: a trial's error reaches this process through its
            # future (one line for a user's error), and the heartbeat errors of a cluster
            # shutting down (Ctrl-C) are no one's to act on
            # no dashboard; the scheduler's HTTP endpoint (health, metrics) on a free port,
            # not its default 8787, which another cluster on the machine may hold (a warning)
            with dask.config.set(LOCAL_CLUSTER_CONFIG):
                cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                       dashboard_address=None, scheduler_kwargs={"dashboard_address": ":0"},
                                       silence_logs=logging.CRITICAL)
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
        client = Client(cluster)
    try:
        yield client
    finally:
        with contextlib.suppress(Exception):
            client.close()
        if cluster is not None:
            with contextlib.suppress(Exception):
                cluster.close()


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


def _worker_threads(client: Any, local_workers: int) -> int:
    """Task threads of the cluster (the local cluster's ``workers`` if it cannot tell)."""
    try:
        return max(1, sum(int(n) for n in client.nthreads().values()))
    except Exception:  # noqa: BLE001 - a hint for the chunk size only
        return local_workers


def _trial_problem(path: Path, scenario: Scenario) -> str | None:
    """Why the trial file ``path`` cannot be used (None: it can): every array is read back
    whole (the zip CRCs are checked) and has the layout :func:`run_trial` writes."""
    n_rec = scenario.timing.steps // RECORD_EVERY + 1
    want: dict[str, tuple[int, ...]] = {"t_s": (n_rec,), "valid_images": (), "outliers": (), "firing": (n_rec,)}
    for k in scenario.filter.kinds:
        want |= {f"{k}_rms13": (13,), f"{k}_rms12": (12,), f"{k}_err12": (n_rec, 12), f"{k}_sig12": (n_rec, 12),
                 f"{k}_nees": (n_rec,), f"{k}_nis": (n_rec,), f"{k}_gated": (n_rec,)}
    for key, value in zero_draws(scenario.thrusters.geometry.count).items():
        want[dispersion_variable(key)] = value.shape
    try:
        with np.load(path, allow_pickle=False) as z:
            missing = sorted(set(want) - set(z.files))
            if missing:
                return f"lacks {', '.join(missing)}"
            for k, shape in want.items():
                a = z[k]
                if a.shape != shape:
                    return f"{k} has shape {a.shape}, expected {shape}"
    except Exception as e:  # noqa: BLE001 - whatever the damage, the file is not usable
        return str(e).splitlines()[0] if str(e) else type(e).__name__
    return None


def _trials_to_run(out: Path, scenario: Scenario, seeds: Sequence[int]) -> list[int]:
    """Seeds without a usable trial file; unusable files are deleted (one log line)."""
    todo, bad = [], []
    for s in seeds:
        p = trial_path(out, s)
        if not p.exists():
            todo.append(s)
            continue
        problem = _trial_problem(p, scenario)
        if problem is not None:
            bad.append((p, problem))
            p.unlink(missing_ok=True)
            todo.append(s)
    if bad:
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        _log.warning(f"{bad[0][0]}{more}: unreadable trial file ({bad[0][1]}); deleted, the trial is run again")
    return todo


def _check_same_scenario(out: Path, scenario: Scenario, *, write: bool = True) -> None:
    """A campaign directory belongs to one scenario: resuming with another is an error."""
    marker = out / "scenario.json"
    text = json.dumps(scenario.raw, sort_keys=True, default=json_default)
    if marker.exists():
        try:
            same = json.loads(marker.read_text(encoding="utf-8")) == json.loads(text)
        except (OSError, ValueError):
            raise FileExistsError(f"{marker}: unreadable; it says which scenario the campaign in {out} belongs to") from None
        if not same:
            raise FileExistsError(
                f"{out}: holds a campaign of a different scenario (see {marker}); use another --out"
            )
    elif write:
        tmp = marker.with_name(f".{marker.name}.tmp")
        tmp.write_text(text, encoding="utf-8")
        os.replace(tmp, marker)


def _stage(enabled: bool, message: str) -> None:
    """One progress line for a long step: on stderr (beside the trials' bar) when
    ``enabled``, and always in the log (``-v``)."""
    _log.info(message)
    if enabled:
        from tqdm import tqdm

        tqdm.write(f"montecarlo: {message}", file=sys.stderr)


def _progress(total: int, enabled: bool, unit: str) -> Callable[..., None]:
    if not enabled:
        return lambda n, close=False: None
    from tqdm import tqdm

    bar = tqdm(total=total, unit=unit, mininterval=1.0, dynamic_ncols=True)

    def step(n: int, close: bool = False) -> None:
        if n:
            bar.update(n)
        if close:
            bar.close()

    return step


def load_trials(out: Path, seeds: Sequence[int]) -> dict[str, np.ndarray]:
    """Stack the trial files of ``seeds`` (each key gains a leading trial axis)."""
    stacks: dict[str, list[np.ndarray]] = {}
    for s in seeds:
        p = trial_path(out, s)
        try:
            with np.load(p) as z:
                for k in z.files:
                    stacks.setdefault(k, []).append(z[k])
        except (OSError, ValueError) as e:
            raise ValueError(f"{p}: unreadable trial file ({e}); delete it to rerun that trial") from None
    return {k: np.stack(v) for k, v in stacks.items()}


#: A paired difference smaller than this fraction of the RMS is called "the same" even when
#: its interval excludes zero: identical arithmetic up to rounding gives intervals of
#: width 1e-19 that exclude zero and mean nothing for navigation.
PRACTICAL_FRACTION = 1e-3


def verdict(low: float, high: float, mean: float, scale: float) -> str:
    """MEKF − UKF paired difference → words (``PRACTICAL_FRACTION`` explains "the same")."""
    if abs(mean) < PRACTICAL_FRACTION * abs(scale) and max(abs(low), abs(high)) < 2 * PRACTICAL_FRACTION * abs(scale):
        return "same (< 0.1 %)"
    if low > 0:
        return "UKF better"
    if high < 0:
        return "MEKF better"
    return "no significant difference"


def _rms_rows(z: dict[str, np.ndarray], kinds: list[str], suffix: str) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The per-state RMS table (mean over trials) with the paired MEKF − UKF difference."""
    rows = []
    mean13, low13, high13 = {}, {}, {}
    for k in kinds:
        mean13[k], low13[k], high13[k] = mean_confidence(z[f"{k}_rms13{suffix}"])
    both = "mekf" in kinds and "ukf" in kinds
    diff = paired_difference(z[f"mekf_rms13{suffix}"], z[f"ukf_rms13{suffix}"]) if both else None
    for i, s in enumerate(STATE_NAMES):
        row: dict[str, Any] = {"state_number": i + 1, "state": s}
        for k in kinds:
            row[f"{k}_rms"] = float(mean13[k][i])
        if diff is not None:
            row["mekf_minus_ukf"] = float(diff.mean[i])
            row["ci95_low"] = float(diff.low[i])
            row["ci95_high"] = float(diff.high[i])
            row["relative_pct"] = float(100 * diff.mean[i] / mean13["ukf"][i])
            row["verdict"] = verdict(diff.low[i], diff.high[i], diff.mean[i], mean13["ukf"][i])
        rows.append(row)
    return rows, {"mean": mean13, "low": low13, "high": high13}


def _error_state_rows(z: dict[str, np.ndarray], kinds: list[str], suffix: str, prop_label: str) -> list[dict[str, Any]]:
    """Error-state RMS of the filters and the bare propagator (``prop_label``: ``prop``, or
    ``prop_oracle`` from the true x0), mean over trials."""
    rows = []
    for i, e in enumerate(ERROR_NAMES):
        row: dict[str, Any] = {"state": e, "unit": ERROR_UNITS[i]}
        for k in kinds + ["prop"]:
            key = f"{k}_rms12{suffix}"
            if key in z:
                row[f"{prop_label if k == 'prop' else k}_rms"] = float(np.nanmean(z[key][:, i]))
        rows.append(row)
    return rows


def aggregate(scenario: Scenario, out: Path, seeds: Sequence[int], *, figures: bool = True, command: str = "",
              progress: bool = False) -> dict[str, Any]:
    """Campaign statistics from the trial files; writes ``campaign.npz``, ``campaign.nc``
    and figures (``progress``: a line on stderr for each stage)."""
    from relnav import plots
    from relnav.bounds import bound_names, pcrb_sigma

    _stage(progress, f"aggregating: reading {len(seeds)} trial files")
    z = load_trials(out, seeds)
    n = len(seeds)
    kinds = [k for k in ("mekf", "ukf", "rmekf") if f"{k}_rms13" in z]
    t = z["t_s"][0]
    t_conv = convergence_time_s(scenario)
    windows = [(f"t >= {t_conv:g} s", "", t >= t_conv), ("whole run", "_all", np.ones(t.shape, bool))]
    wkey = {"": "steady", "_all": "whole"}
    headings: dict[str, str] = {}

    def put(key: str, heading: str, rows: Any) -> None:
        tables[key] = rows
        headings[key] = heading

    prop = ("propagator from the TRUE x0: an oracle" if scenario.statistics.propagator_start == "truth"
            else "propagator from the filters' initial estimate")
    tables: dict[str, Any] = {}
    mean13 = low13 = high13 = None
    for label, suffix, _ in windows:
        if f"{kinds[0]}_rms13{suffix}" not in z:
            continue  # trial files of an older version: steady state only
        rows13, ci = _rms_rows(z, kinds, suffix)
        if suffix == "":
            mean13, low13, high13 = ci["mean"], ci["low"], ci["high"]
        put(f"rms_per_state_{wkey[suffix]}",
            f"RMS error per state, {label}, mean over trials, and the paired MEKF - UKF difference", rows13)
        prop_label = "prop_oracle" if scenario.statistics.propagator_start == "truth" else "prop"
        put(f"error_state_rms_{wkey[suffix]}", f"error-state RMS, {label} ({prop})",
            _error_state_rows(z, kinds, suffix, prop_label))
    # consistency: average NEES / NIS over trials at each recorded step
    nees_band = chi2_band(12, n)
    nis_band = chi2_band(6, n)
    avg_nees, avg_nis = {}, {}
    for k in kinds:
        with np.errstate(all="ignore"), warnings.catch_warnings():
            # steps where no trial had an update (the start) average to NaN, by design
            warnings.simplefilter("ignore", category=RuntimeWarning)
            avg_nees[k] = np.nanmean(z[f"{k}_nees"].astype(float), axis=0)
            avg_nis[k] = np.nanmean(z[f"{k}_nis"].astype(float), axis=0)
    for label, suffix, sel in windows:
        cons = []
        for k in kinds:
            a = avg_nees[k][sel]
            b = avg_nis[k][sel]
            fa, fb = np.isfinite(a), np.isfinite(b)
            cons.append({
                "filter": k,
                "mean_nees": float(np.nanmean(a)),
                "nees_in_band_pct": float(100 * np.mean(((a >= nees_band[0]) & (a <= nees_band[1]))[fa])),
                "mean_nis": float(np.nanmean(b)),
                "nis_in_band_pct": float(100 * np.mean(((b >= nis_band[0]) & (b <= nis_band[1]))[fb])),
            })
        put(f"consistency_{wkey[suffix]}", f"consistency, {label} (NEES band {nees_band[0]:.2f}..{nees_band[1]:.2f}, "
            f"NIS band {nis_band[0]:.2f}..{nis_band[1]:.2f})", cons)
    health = []
    for k in kinds:
        r = z.get(f"{k}_reinit")
        d = z.get(f"{k}_diverged")
        health.append({
            "filter": k,
            "trials_reinitialised": int(np.sum(r > 0)) if r is not None else 0,
            "reinitialisations": int(np.sum(r)) if r is not None else 0,
            "trials_diverged": int(np.sum(d)) if d is not None else 0,
        })
    put("filter_health", "filter health (re-initialisations after a failed covariance check; trials flagged diverged "
        "by the windowed NIS test)", health)
    # RMS against time and the bounds
    rms_t = {k: np.sqrt(np.nanmean(np.square(z[f"{k}_err12"].astype(float)), axis=0)) for k in kinds}
    n_bound = min(PCRB_TRIALS, n)
    _stage(progress, f"aggregating: the bounds from {n_bound} truth trajectories")
    sigs: dict[str, np.ndarray] = {}
    for bkind, bname in bound_names(scenario).items():
        _, sig_full = pcrb_sigma(scenario, list(seeds[:n_bound]), bkind)
        _, sig_traj = pcrb_sigma(scenario, list(seeds[:n_bound]), bkind, average="trajectory")
        sigs[bkind] = sig_full[::RECORD_EVERY]
        sigs[f"{bkind}_trajectory"] = sig_traj[::RECORD_EVERY]
        for label, suffix, sel in windows:
            rows = []
            for i, e in enumerate(ERROR_NAMES):
                row: dict[str, Any] = {"state": e, "unit": ERROR_UNITS[i]}
                for avg, name in (("", "information_avg"), ("_trajectory", "trajectory_avg")):
                    sig = sigs[bkind + avg]
                    ok = sel & np.isfinite(sig[:, i])
                    # medians over the window: the first rows hold the diffuse prior's bound
                    row[f"sqrt_bound_{name}"] = float(np.median(sig[ok, i]))
                    for k in kinds:
                        row[f"{k}_rms_over_bound_{name}"] = float(np.nanmedian(rms_t[k][ok, i] / sig[ok, i]))
                rows.append(row)
            put(f"bound_{bkind}_{wkey[suffix]}", f"RMS error against the {bname}, {label} ({n_bound} truth trajectories; "
                "information_avg: inv(mean J), trajectory_avg: mean(inv J); medians over the window)", rows)
    if "simulated" not in sigs:
        headings["bound_simulated_note"] = "PCRB of the simulated noise"
        tables["bound_simulated_note"] = [{"note": f"not finite for camera.model = {scenario.camera.model!r}: the "
                                                  "pixel law's tilt density |t| exp(-d^2 t^4 / 8 s^2) has unbounded Fisher "
                                                  "information (docs/camera.md); only the nominal bound is given"}]
    summary = {
        "title": f"Monte Carlo campaign of {scenario.name}: {n} trials",
        "description": scenario.description,
        "command": command,
        "scenario": scenario.name,
        "trials": n,
        "seeds": [int(seeds[0]), int(seeds[-1])],
        "statistics_from_s": t_conv,
        "propagator_start": scenario.statistics.propagator_start,
        "camera_model": scenario.camera.model,
        "camera_covariance_frame": scenario.camera.covariance_frame,
        "mekf_mean_propagation": scenario.filter.mekf_mean_propagation,
        "actuator_knowledge": scenario.filter.actuator_knowledge,
        "dispersion": describe(scenario.dispersion),
        "tables": tables,
        "headings": headings,
    }
    tmp = out / ".campaign.tmp.npz"
    np.savez(tmp, allow_pickle=False, t_s=t, pcrb_sigma=sigs["nominal"], nees_band=np.array(nees_band),
             nis_band=np.array(nis_band), **{f"pcrb_sigma_{b}": v for b, v in sigs.items()},
             **{f"{k}_rms_t": rms_t[k] for k in kinds}, **{f"{k}_avg_nees": avg_nees[k] for k in kinds},
             **{f"{k}_avg_nis": avg_nis[k] for k in kinds}, **{f"{k}_rms13": z[f"{k}_rms13"] for k in kinds},
             **{f"{k}_rms13_all": z[f"{k}_rms13_all"] for k in kinds if f"{k}_rms13_all" in z})
    os.replace(tmp, out / "campaign.npz")
    _stage(progress, "aggregating: writing campaign.nc")
    ds = campaign_dataset(scenario, z, seeds, RECORD_EVERY)
    write_campaign(ds, out)
    if figures and mean13 is not None and low13 is not None and high13 is not None:
        _stage(progress, "aggregating: figures")
        plots.mc_rms_per_state(mean13, low13, high13, out)
        plots.mc_consistency(t, avg_nees, nees_band, out, name="NEES", dof=12)
        plots.mc_consistency(t, avg_nis, nis_band, out, name="NIS", dof=6)
        plots.mc_pcrb(t, rms_t, sigs["nominal"], out)
        from relnav.campaign_plots import campaign_figures

        campaign_figures(ds, out)
    _write_json(out / "summary.json", summary)
    return summary


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1, default=json_default), encoding="utf-8")
    os.replace(tmp, path)
