"""Output directories that cannot lose data (relnav.results): the real CLI refuses a
directory relnav did not write, replaces a previous run whole on --force (no stale
figures), lets only one writer at a time at a directory, and leaves no temporaries; the
library functions underneath, in-process."""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
import pytest

from cli_support import SHORT, assert_one_line_error, kill_group, relnav, siblings, snapshot, start

LOG = "t_s,rx,ry,rz,qw,qx,qy,qz\n" + "".join(f"{k * 0.01:.2f},1,0,0,1,0,0,0\n" for k in range(300))


def test_a_directory_relnav_did_not_write_is_refused(tmp_path: Path):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "summary.json").write_text('{"my": "own notes"}')
    before = snapshot(out)
    for force in ([], ["--force"]):
        p = relnav("run", "configs/spin_x.toml", "--out", str(out), *force, *SHORT, timeout=120)
        assert_one_line_error(p, str(out), "was not written by relnav", ".relnav-output")
    assert snapshot(out) == before
    assert siblings(out) == []


@pytest.mark.slow
def test_force_does_not_delete_files_someone_else_put_there(tmp_path: Path):
    out = tmp_path / "run"
    assert relnav("run", "configs/spin_x.toml", "--out", str(out), "--no-figures", *SHORT).returncode == 0
    (out / "notes.txt").write_text("mine")
    before = snapshot(out)
    p = relnav("run", "configs/spin_x.toml", "--out", str(out), "--force", *SHORT)
    assert_one_line_error(p, "--force would delete 1 file(s) relnav did not write", "notes.txt")
    assert snapshot(out) == before


@pytest.mark.slow
def test_run_force_replaces_every_file_of_the_previous_run(tmp_path: Path):
    out = tmp_path / "run"
    assert relnav("run", "configs/spin_x.toml", "--out", str(out), *SHORT).returncode == 0
    assert (out / "tracking_position.png").exists()
    assert relnav("report", str(out)).returncode == 0
    p = relnav("run", "configs/spin_x.toml", "--out", str(out), "--force", "--no-figures", "--seed", "5", *SHORT)
    assert p.returncode == 0, p.stderr
    names = sorted(x.name for x in out.iterdir())
    assert names == [".relnav-output", "fiducials_body_m.csv", "run.parquet", "scenario.json", "summary.json"], \
        "no figure or report of the previous run may survive"
    assert json.loads((out / "summary.json").read_text())["seed"] == 5
    marker = json.loads((out / ".relnav-output").read_text())
    assert marker["kind"] == "run" and "--seed 5" in marker["command"] and "run.parquet" in marker["files"]
    assert siblings(out) == []


@pytest.mark.slow
def test_replay_force_replaces_every_file_of_the_previous_replay(tmp_path: Path):
    log = tmp_path / "poses.csv"
    log.write_text(LOG)
    out = tmp_path / "replay"
    assert relnav("replay", str(log), "--out", str(out)).returncode == 0
    assert (out / "nis.png").exists()
    p = relnav("replay", str(log), "--out", str(out), "--force", "--no-figures")
    assert p.returncode == 0, p.stderr
    assert sorted(x.name for x in out.iterdir()) == [".relnav-output", "run.parquet", "summary.json"]
    assert siblings(out) == []


@pytest.mark.slow
def test_a_second_writer_of_the_same_out_fails_at_once(tmp_path: Path):
    out = tmp_path / "run"
    first = start("run", "configs/spin_x.toml", "--out", str(out), "--set", "scenario.duration_s=300")
    try:
        lock = out.parent / f".{out.name}.relnav-lock"
        deadline = time.monotonic() + 60
        while not lock.exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert lock.exists(), "the first writer holds a lock beside its output"
        t0 = time.monotonic()
        second = relnav("run", "configs/spin_x.toml", "--out", str(out), "--force", *SHORT, timeout=60)
        assert_one_line_error(second, str(out), "another relnav is writing it", f"pid {first.pid}")
        assert time.monotonic() - t0 < 15
        o, e = first.communicate(timeout=300)
        assert first.returncode == 0, e
    finally:
        kill_group(first)
    assert json.loads((out / "summary.json").read_text())["seed"] == 0
    assert "duration_s=300" in json.loads((out / ".relnav-output").read_text())["command"], "the first one's results"
    assert siblings(out) == [], "the lock goes with its holder"


@pytest.mark.slow
def test_two_campaigns_on_one_directory(tmp_path: Path):
    out = tmp_path / "mc"
    args = ["montecarlo", "configs/white_noise.toml", "--out", str(out), "--quiet", "--set", "scenario.duration_s=20"]
    first = start(*args, "--trials", "12")
    try:
        deadline = time.monotonic() + 60
        while not (out.parent / ".mc.relnav-lock").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        second = relnav(*args, "--trials", "12", timeout=60)
        assert_one_line_error(second, "another relnav is writing it")
        o, e = first.communicate(timeout=300)
        assert first.returncode == 0, e
    finally:
        kill_group(first)


@pytest.mark.slow
def test_stale_temporaries_are_removed_on_start(tmp_path: Path):
    out = tmp_path / "run"
    stale = [tmp_path / ".run.relnav-tmp-abc12345", tmp_path / ".run.k3j4h5g6", tmp_path / "..run.relnav-tmp-x.relnav-tmp-y"]
    for d in stale:
        d.mkdir()
        (d / "run.parquet").write_bytes(b"half")
    keep = tmp_path / ".run.notes"  # not a directory relnav makes: left alone
    keep.write_text("mine")
    p = relnav("run", "configs/spin_x.toml", "--out", str(out), "--no-figures", *SHORT)
    assert p.returncode == 0, p.stderr
    assert sorted(x.name for x in tmp_path.iterdir()) == [".run.notes", "run"]

    mc = tmp_path / "mc"
    args = ["montecarlo", "configs/white_noise.toml", "--out", str(mc), "--quiet", "--trials", "2", "--no-figures", *SHORT]
    assert relnav(*args).returncode == 0
    junk = [mc / "trials" / ".trial_00000005.4242.tmp.npz", mc / ".campaign.tmp.npz", mc / ".summary.json.tmp"]
    for j in junk:
        j.write_bytes(b"half")
    assert relnav(*args).returncode == 0
    assert not any(j.exists() for j in junk)


# ---------------------------------------------------------------------------------------
# relnav.results in-process
# ---------------------------------------------------------------------------------------


def test_output_dir_swaps_whole_directories(tmp_path: Path):
    from relnav.results import MARKER, OutputError, output_dir

    out = tmp_path / "a" / "b" / "out"
    with output_dir(out, "run", command="first") as st:
        assert st.path.parent == out.parent and not out.exists()
        (st.path / "one.txt").write_text("1")
        (st.path / "old.png").write_text("png")
    assert sorted(x.name for x in out.iterdir()) == [MARKER, "old.png", "one.txt"]
    assert oct(out.stat().st_mode & 0o777) == oct(0o777 & ~_umask()), "the usual permissions, not mkdtemp's 0700"
    with pytest.raises(OutputError, match="already holds results"):
        with output_dir(out, "run"):
            pass
    with output_dir(out, "run", force=True, command="second") as st:
        (st.path / "two.txt").write_text("2")
    assert sorted(x.name for x in out.iterdir()) == [MARKER, "two.txt"]
    assert json.loads((out / MARKER).read_text())["files"] == ["two.txt"]
    assert sorted(x.name for x in out.parent.iterdir()) == ["out"]


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


def test_a_failure_leaves_the_previous_results_and_no_trace(tmp_path: Path):
    from relnav.results import output_dir

    out = tmp_path / "out"
    with output_dir(out, "run") as st:
        (st.path / "run.parquet").write_text("v1")
    before = snapshot(out)
    for exc in (RuntimeError("boom"), KeyboardInterrupt()):
        with pytest.raises(type(exc)):
            with output_dir(out, "run", force=True) as st:
                (st.path / "run.parquet").write_text("v2")
                raise exc
        assert snapshot(out) == before
        assert sorted(x.name for x in tmp_path.iterdir()) == ["out"]
    # a failure in a new location removes the parents it made
    new = tmp_path / "x" / "y" / "out"
    with pytest.raises(RuntimeError):
        with output_dir(new, "run"):
            raise RuntimeError
    assert not (tmp_path / "x").exists()


def test_a_swap_interrupted_between_renames_is_undone(tmp_path: Path):
    from relnav.results import TMP_INFIX, output_dir

    out = tmp_path / "out"
    aside = tmp_path / f".out{TMP_INFIX}old-abcd1234"  # what _commit's fallback leaves if killed mid-way
    aside.mkdir()
    (aside / "run.parquet").write_text("previous")
    (aside / ".relnav-output").write_text(json.dumps({"kind": "run", "files": ["run.parquet"]}))
    with pytest.raises(Exception, match="already holds results"):
        with output_dir(out, "run"):
            pass
    assert (out / "run.parquet").read_text() == "previous", "put back before anything else"


def test_the_lock_refuses_a_second_holder_in_process(tmp_path: Path):
    from relnav.results import OutputError, campaign_dir, lock_path, output_dir

    out = tmp_path / "out"
    with output_dir(out, "run", command="holder"):
        assert lock_path(out).exists()
        with pytest.raises(OutputError, match=r"another relnav is writing it \(pid \d+: holder\)"):
            with output_dir(out, "run", force=True):
                pass
    assert not lock_path(out).exists()
    with campaign_dir(tmp_path / "mc", command="c"):
        with pytest.raises(OutputError, match="another relnav"):
            with campaign_dir(tmp_path / "mc"):
                pass


def test_directory_kinds_do_not_mix(tmp_path: Path):
    from relnav.results import OutputError, campaign_dir, output_dir

    run, mc = tmp_path / "run", tmp_path / "mc"
    with output_dir(run, "run") as st:
        (st.path / "run.parquet").write_text("x")
    with campaign_dir(mc):
        (mc / "trials").mkdir()
    with pytest.raises(OutputError, match="holds a single run"):
        with campaign_dir(run):
            pass
    with pytest.raises(OutputError, match="holds a Monte Carlo campaign"):
        with output_dir(mc, "run", force=True):
            pass
    # a campaign that never got to run a trial leaves nothing
    fresh = tmp_path / "fresh" / "mc"
    with pytest.raises(RuntimeError):
        with campaign_dir(fresh):
            raise RuntimeError
    assert not (tmp_path / "fresh").exists()


def test_directories_of_earlier_versions_count_as_relnavs(tmp_path: Path):
    from relnav.results import OutputError, output_dir

    legacy = tmp_path / "legacy"
    legacy.mkdir()
    for n in ("run.parquet", "summary.json", "scenario.json", "nis.png"):
        (legacy / n).write_text("x")
    with pytest.raises(OutputError, match="already holds results"):
        with output_dir(legacy, "run"):
            pass
    with output_dir(legacy, "run", force=True) as st:
        (st.path / "run.parquet").write_text("new")
    assert sorted(x.name for x in legacy.iterdir()) == [".relnav-output", "run.parquet"]
    odd = tmp_path / "odd"
    odd.mkdir()
    for n in ("run.parquet", "thesis.tex"):
        (odd / n).write_text("x")
    with pytest.raises(OutputError, match="not written by relnav"):
        with output_dir(odd, "run", force=True):
            pass


def test_register_file_lets_force_replace_a_report(tmp_path: Path):
    from relnav.results import output_dir, register_file

    out = tmp_path / "out"
    with output_dir(out, "run") as st:
        (st.path / "run.parquet").write_text("x")
    (out / "report.html").write_text("<html>")
    register_file(out, "report.html")
    with output_dir(out, "run", force=True) as st:
        (st.path / "run.parquet").write_text("y")
    assert not (out / "report.html").exists()
    assert np.array_equal(sorted(x.name for x in out.iterdir()), [".relnav-output", "run.parquet"])
