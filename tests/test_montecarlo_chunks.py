"""The campaign's fast path (relnav.montecarlo.run_trials on chunks of seeds, a chunk's
truths in one rollout): every trial file is bit for bit what the stages of a trial run
alone give, a chunk redone after a killed worker rewrites nothing, progress arrives per
trial from real Dask workers."""

from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav.montecarlo import (PROGRESS_TOPIC, chunk_seeds, run_campaign, run_on_cluster, run_trial, run_trials,
                               trial_arrays, trial_path, write_trial_file)
from relnav.runs import run_batch, run_once

SHORT = {"scenario.duration_s": 3.0, "statistics.from_s": 1.0}


def _files_equal(a: Path, b: Path) -> None:
    """Same arrays, names, order, dtypes and bytes (the zip headers' times aside)."""
    with np.load(a) as za, np.load(b) as zb:
        assert za.files == zb.files, f"{a.name}: {za.files} != {zb.files}"
        for k in za.files:
            x, y = za[k], zb[k]
            assert x.dtype == y.dtype and x.shape == y.shape, f"{a.name}: {k}"
            assert x.tobytes() == y.tobytes(), f"{a.name}: {k} differs"


def _reference(sc, seed: int, out: Path) -> Path:
    """The trial file from the unbatched stages (``run_once``: simulate_truth and
    simulate_measurements of this seed alone)."""
    path = trial_path(out, seed)
    write_trial_file(path, trial_arrays(sc, run_once(sc, seed=seed)))
    return path


def test_chunk_seeds_cover_every_seed_once_in_order():
    seeds = list(range(7, 67))
    for workers in (1, 2, 3, 8):
        chunks = chunk_seeds(seeds, workers)
        assert [s for c in chunks for s in c] == seeds
        sizes = [len(c) for c in chunks]
        assert min(sizes) >= 1 and max(sizes) - min(sizes) <= 1 and max(sizes) <= 16
        assert len(chunks) == min(60, max(4 * workers, 4))
    assert chunk_seeds([], 2) == []
    assert chunk_seeds([5], 2) == [[5]]
    assert max(len(c) for c in chunk_seeds(list(range(1000)), 1)) == 16


@pytest.mark.parametrize("config,overrides", [
    ("spin_x.toml", {}),
    ("white_noise.toml", {}),
    ("student_t.toml", {}),
    ("spin_x.toml", {"camera.flip_180_window_s": [1.0, 1.5]}),
    ("thruster_manoeuvre_dispersed.toml", {"scenario.duration_s": 10.0, "statistics.from_s": 5.0}),
])
def test_a_chunk_writes_what_each_trial_alone_writes(tmp_path: Path, config: str, overrides: dict):
    sc = relnav.load_scenario(f"configs/{config}", {**SHORT, **overrides})
    seeds = [3, 4, 11, 12, 13]
    chunked, single, ref = (tmp_path / n for n in ("chunked", "single", "ref"))
    for d in (chunked, single, ref):
        (d / "trials").mkdir(parents=True)
    done = run_trials(sc.raw, sc.source, seeds, str(chunked))
    assert [d["seed"] for d in done] == seeds and all(d["seconds"] > 0 for d in done)
    for s in seeds:
        run_trial(sc.raw, sc.source, s, str(single))
        _files_equal(trial_path(chunked, s), _reference(sc, s, ref))
        _files_equal(trial_path(single, s), trial_path(ref, s))


def test_batched_runs_equal_the_runs_alone():
    sc = relnav.load_scenario("configs/spin_x.toml", SHORT)
    seeds = [0, 1, 2]
    for res, s in zip(run_batch(sc, seeds), seeds):
        alone = run_once(sc, seed=s)
        assert res.seed == s
        assert res.truth.x.tobytes() == alone.truth.x.tobytes()
        assert res.meas.cov.tobytes() == alone.meas.cov.tobytes()
        for kind in alone.tracks:
            assert res.tracks[kind].states.tobytes() == alone.tracks[kind].states.tobytes()
            assert res.tracks[kind].covariances.tobytes() == alone.tracks[kind].covariances.tobytes()
        assert res.prop.tobytes() == alone.prop.tobytes()


def test_a_redone_chunk_runs_only_its_missing_trials(tmp_path: Path):
    """What Dask does after a worker was killed mid-chunk: the chunk runs again; the files
    its first run wrote (whole: written atomically) are kept, the rest are written."""
    sc = relnav.load_scenario("configs/spin_x.toml", SHORT)
    (tmp_path / "trials").mkdir()
    run_trials(sc.raw, sc.source, [20, 21], str(tmp_path))
    before = {s: trial_path(tmp_path, s).stat().st_mtime_ns for s in (20, 21)}
    done = run_trials(sc.raw, sc.source, [20, 21, 22, 23], str(tmp_path))
    assert [d["seed"] for d in done] == [22, 23]
    assert {s: trial_path(tmp_path, s).stat().st_mtime_ns for s in (20, 21)} == before
    ref = tmp_path / "ref"
    (ref / "trials").mkdir(parents=True)
    for s in (20, 21, 22, 23):
        _files_equal(trial_path(tmp_path, s), _reference(sc, s, ref))


@pytest.mark.slow
def test_chunks_on_real_workers_report_every_trial_and_survive_a_killed_worker(tmp_path: Path):
    """A local cluster of two worker processes: the trials' progress events arrive one per
    trial; a worker killed by pid mid-campaign loses only its chunk, which is redone, and
    every file equals the trial run alone."""
    from dask.distributed import Client, LocalCluster

    sc = relnav.load_scenario("configs/spin_x.toml", SHORT)
    out = tmp_path / "mc"
    (out / "trials").mkdir(parents=True)
    seeds = list(range(30))
    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                           scheduler_kwargs={"dashboard_address": ":0"}, silence_logs=50)
    try:
        with Client(cluster) as client:
            run_on_cluster(client, sc, out, seeds[:10])
            reported = [int(s) for _, msg in client.get_events(PROGRESS_TOPIC) for s in msg]
            assert sorted(reported) == seeds[:10], "every trial reported once"
            # kill one worker process by pid once the next part is under way
            pids = client.run(os.getpid)
            errors: list[BaseException] = []

            def go() -> None:
                try:
                    run_on_cluster(client, sc, out, seeds[10:])
                except BaseException as e:  # noqa: BLE001 - re-raised below
                    errors.append(e)

            t = threading.Thread(target=go)
            t.start()
            deadline = time.monotonic() + 60
            while len(list((out / "trials").glob("trial_*.npz"))) < 13:
                assert time.monotonic() < deadline and t.is_alive()
                time.sleep(0.01)
            victim = sorted(pids.values())[-1]
            os.kill(victim, signal.SIGKILL)
            killed_at = len(list((out / "trials").glob("trial_*.npz")))
            t.join(120)
            assert not t.is_alive() and not errors, errors
            assert killed_at < len(seeds), "the campaign ended before the kill: nothing was shown"
    finally:
        cluster.close()
    ref = tmp_path / "ref"
    (ref / "trials").mkdir(parents=True)
    assert sorted(p.name for p in (out / "trials").glob("trial_*.npz")) == [trial_path(out, s).name for s in seeds]
    # at most the temporary of the trial the killed worker was writing (cleaned by the next campaign)
    assert all(f".{victim}.tmp" in p.name for p in (out / "trials").glob(".*")), list((out / "trials").iterdir())
    for s in seeds:
        _files_equal(trial_path(out, s), _reference(sc, s, ref))


def test_run_campaign_uses_the_chunked_path_and_counts_its_trials(tmp_path: Path):
    sc = relnav.load_scenario("configs/white_noise.toml", SHORT)
    res = run_campaign(sc, tmp_path / "mc", 6, seed=40, workers=1, progress=False, figures=False)
    assert res.ran == 6 and res.reused == 0
    ref = tmp_path / "ref"
    (ref / "trials").mkdir(parents=True)
    for s in range(40, 46):
        _files_equal(trial_path(tmp_path / "mc", s), _reference(sc, s, ref))


def test_trial_rms_equals_metrics_rms_bit_for_bit():
    from relnav.metrics import rms
    from relnav.montecarlo import _rms_windows

    rng = np.random.default_rng(3)
    for nan_rows in (0, 1, 37):
        v = rng.standard_normal((2001, 13)) * 10.0 ** rng.uniform(-6, 1, 13)
        v[:nan_rows] = np.nan  # a filter that started late
        sel = np.arange(2001) >= 500
        steady, whole = _rms_windows(v, sel)
        assert steady.tobytes() == rms(v[sel], axis=0).tobytes()
        assert whole.tobytes() == rms(v, axis=0).tobytes()


def test_nees_and_sigma_on_the_kept_rows_equal_every_row_then_kept():
    """trial_arrays computes NEES and sigma only on the rows a trial file keeps; each row
    alone gives the same numbers as all rows computed and then every RECORD_EVERY-th kept,
    also for a filter that starts late (NaN rows first)."""
    from relnav.montecarlo import RECORD_EVERY

    sc = relnav.load_scenario("configs/spin_x.toml", {**SHORT, "filter.init": "measurement"})
    res = run_once(sc, seed=2)
    rec = slice(0, None, RECORD_EVERY)
    late = {**res.tracks}
    for kind, tr in late.items():
        states = tr.states.copy()
        states[:7] = np.nan  # as if the first image had been dropped
        late[kind] = type(tr)(tr.t_s, states, tr.covariances, tr.nis, tr.accepted, tr.updated, tr.reinit, tr.lost)
    for r in (res, type(res)(res.scenario, res.seed, res.truth, res.meas, res.meas_step, res.prop, late)):
        for kind, tr in r.tracks.items():
            assert r.nees(kind, rec).tobytes() == r.nees(kind)[rec].tobytes()
            assert np.isnan(r.nees(kind, rec)[0]) == bool(np.isnan(tr.states[0, 0]))
            got = trial_arrays(sc, r)[f"{kind}_sig12"]
            assert got.tobytes() == tr.sigma[rec].astype(np.float32).tobytes()
