"""Every user error of issue 16 on the real CLI: one line on stderr naming what was wrong,
exit 2, no traceback, nothing written, found before the work starts (each child is given
a 4 GB address space and a timeout, so a command that would build 1e9 image times or run
for hours fails the test instead of hanging it)."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from cli_support import SHORT, assert_one_line_error, first_fast, relnav, snapshot, unwritable


@pytest.mark.parametrize(
    "override, needles",
    first_fast([
        ("camera.rate_hz=1e9", ("camera.rate_hz = 1e+09", "above the truth rate", "100 Hz")),
        ("camera.rate_hz=30", ("camera.rate_hz = 30", "whole number of truth steps")),
        ("filter.max_dt_s=1e-9", ("filter.max_dt_s = 1e-09", "over the limit of 12 h")),
        ("filter.max_dt_s=1e-10", ("filter.max_dt_s = 1e-10", "refuse more than 10000000")),
        ("scenario.duration_s=100000", ("10000000 truth steps", "of memory", "refused above 70 %")),
        ("initial.omega_b_rad_s=[1e6, 0, 0]", ("rad per truth step", "1 rad per step")),
        ("body.mass_kg=1e-300", ("body.mass_kg = 1e-300", "mjMINVAL")),
        ("body.inertia_kg_m2=[[1e-300, 0, 0], [0, 1e-300, 0], [0, 0, 1e-300]]", ("body.inertia_kg_m2", "mjEPS")),
    ]),
)
def test_run_preflight_refuses_before_any_work(tmp_path: Path, override: str, needles: tuple[str, ...]):
    out = tmp_path / "out"
    t0 = time.monotonic()
    p = relnav("run", "configs/spin_x.toml", "--out", str(out), "--set", override, timeout=60)
    assert_one_line_error(p, "configs/spin_x.toml", *needles)
    assert time.monotonic() - t0 < 30, "the preflight answers at once"
    assert not out.exists() and sorted(x.name for x in tmp_path.iterdir()) == []


@pytest.mark.slow
@pytest.mark.parametrize("override, needles", [
    ("camera.rate_hz=30", ("camera.rate_hz = 30",)),
    ("body.mass_kg=1e-300", ("body.mass_kg",)),
    ("scenario.duration_s=100000", ("trials of 10000000 truth steps", "of memory")),
])
def test_montecarlo_preflight_refuses_before_the_cluster_starts(tmp_path: Path, override: str, needles: tuple[str, ...]):
    out = tmp_path / "mc"
    p = relnav("montecarlo", "configs/spin_x.toml", "--out", str(out), "--trials", "4", "--quiet", "--set", override,
               timeout=60)
    assert_one_line_error(p, *needles)
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_mjcf_refuses_what_mujoco_would(tmp_path: Path):
    out = tmp_path / "spheres.xml"
    p = relnav("mjcf", "configs/spin_x.toml", "--out", str(out), "--set", "body.mass_kg=1e-300", timeout=60)
    assert_one_line_error(p, "body.mass_kg", "mjMINVAL")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args, needles",
    first_fast([
        (["run", "configs/spin_x.toml", "--seed", "-1"], ("--seed", "-1", ">= 0")),
        (["montecarlo", "configs/spin_x.toml", "--trials", "3", "--workers", "0"], ("--workers", "0", ">= 1")),
        (["montecarlo", "configs/spin_x.toml", "--trials", "3", "--workers", "-1"], ("--workers", "-1")),
        (["montecarlo", "configs/spin_x.toml", "--trials", "3", "--seed", "-1"], ("--seed", "-1")),
        (["run", "configs/spin_x.toml", "--seed", "x"], ("--seed", "'x' is not an integer")),
        (["run", "configs/spin_x.toml", "--time-limit-h", "-1"], ("--time-limit-h",)),
    ]),
)
def test_bad_arguments_are_one_line(tmp_path: Path, args: list[str], needles: tuple[str, ...]):
    out = tmp_path / "out"
    p = relnav(*args, "--out", str(out), *SHORT, timeout=60)
    assert_one_line_error(p, *needles)
    assert not out.exists()


@pytest.mark.parametrize(
    "cmd",
    first_fast([
        (["run", "configs/spin_x.toml"],),
        (["montecarlo", "configs/spin_x.toml", "--trials", "3", "--quiet"],),
        (["propagate", "configs/spin_x.toml"],),
        (["replay", "LOG"],),
    ]),
)
def test_out_that_is_a_file_is_refused_before_computing(tmp_path: Path, cmd: list[str]):
    log = tmp_path / "poses.csv"
    log.write_text("t_s,rx,ry,rz,qw,qx,qy,qz\n0,1,0,0,1,0,0,0\n0.01,1,0,0,1,0,0,0\n")
    target = tmp_path / "afile"
    target.write_text("the user's file\n")
    before = snapshot(tmp_path)
    # a long scenario: refusing it after the computation would take far longer than the limit
    args = [str(log) if a == "LOG" else a for a in cmd]
    t0 = time.monotonic()
    p = relnav(*args, "--out", str(target), "--set", "scenario.duration_s=2000", timeout=120)
    assert_one_line_error(p, str(target), "is a file")
    assert time.monotonic() - t0 < 20, "checked before any computation"
    assert snapshot(tmp_path) == before and sorted(x.name for x in tmp_path.iterdir()) == ["afile", "poses.csv"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "cmd",
    [
        ["run", "configs/spin_x.toml"],
        ["montecarlo", "configs/spin_x.toml", "--trials", "3", "--quiet"],
    ],
)
def test_unwritable_out_is_refused_before_computing(tmp_path: Path, cmd: list[str]):
    with unwritable(tmp_path / "ro") as ro:
        target = ro / "out"
        t0 = time.monotonic()
        p = relnav(*cmd, "--out", str(target), "--set", "scenario.duration_s=2000", timeout=120)
        elapsed = time.monotonic() - t0
        assert_one_line_error(p, str(target), "cannot write")
        assert elapsed < 20, "checked before any computation"
        assert list(ro.iterdir()) == []


@pytest.mark.slow
def test_unreachable_scheduler_is_one_line_within_seconds(tmp_path: Path):
    out = tmp_path / "mc"
    t0 = time.monotonic()
    # port 9 (discard) on loopback: nothing listens, the connection is refused
    p = relnav("montecarlo", "configs/white_noise.toml", "--out", str(out), "--trials", "3", "--quiet",
               "--scheduler", "tcp://127.0.0.1:9", *SHORT, timeout=120)
    assert_one_line_error(p, "--scheduler tcp://127.0.0.1:9", "cannot connect")
    assert time.monotonic() - t0 < 20
    assert not out.exists() and list(tmp_path.iterdir()) == []


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli_errors") / "run"
    p = relnav("run", "configs/spin_x.toml", "--out", str(out), "--no-figures", *SHORT)
    assert p.returncode == 0, p.stderr
    return out


@pytest.mark.slow
@pytest.mark.parametrize(
    "extra, needles",
    [
        (["--frames", "0"], ("--frames", "0", ">= 1")),
        (["--fps", "0"], ("--fps", "0", ">= 1")),
        (["--out", "{tmp}/x.txt"], ("x.txt", ".gif or .mp4")),
        (["--out", "{tmp}/afile/x.gif"], ("afile", "is a file")),
    ],
)
def test_animate_bad_arguments_before_rendering(run_dir: Path, tmp_path: Path, extra: list[str], needles: tuple[str, ...]):
    (tmp_path / "afile").write_text("x")
    before = snapshot(run_dir)
    t0 = time.monotonic()
    p = relnav("animate", str(run_dir), *[a.format(tmp=tmp_path) for a in extra], timeout=120)
    assert_one_line_error(p, *needles)
    assert time.monotonic() - t0 < 20, "refused before rendering"
    assert snapshot(run_dir) == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["afile"]


@pytest.mark.slow
@pytest.mark.parametrize(
    "content, needles",
    [
        ("[1, 2, 3]", ("expected a JSON object", "list")),
        ('"a string"', ("expected a JSON object", "str")),
        ('{"tables": {"x": 3}}', ('"tables"',)),
    ],
)
def test_report_of_a_summary_that_is_not_an_object(tmp_path: Path, content: str, needles: tuple[str, ...]):
    (tmp_path / "summary.json").write_text(content)
    before = snapshot(tmp_path)
    p = relnav("report", str(tmp_path), timeout=60)
    assert_one_line_error(p, "summary.json", *needles)
    assert snapshot(tmp_path) == before


def test_replay_of_a_log_with_a_huge_gap(tmp_path: Path):
    log = tmp_path / "gap.csv"
    log.write_text("t_s,rx,ry,rz,qw,qx,qy,qz\n0,1,0,0,1,0,0,0\n0.1,1,0,0,1,0,0,0\n1000000.1,1,0,0,1,0,0,0\n")
    out = tmp_path / "out"
    p = relnav("replay", str(log), "--out", str(out), timeout=60)
    assert_one_line_error(p, str(log), "line 4, column t_s", "a gap of 1e+06 s", "refuse more than 10000000")
    assert not out.exists() and sorted(x.name for x in tmp_path.iterdir()) == ["gap.csv"]


@pytest.mark.slow
def test_replay_messages_show_plain_numbers(tmp_path: Path):
    log = tmp_path / "dup.csv"
    log.write_text("t_s,rx,ry,rz,qw,qx,qy,qz\n0,1,0,0,1,0,0,0\n0.05,1,0,0,1,0,0,0\n0.05,1,0,0,1,0,0,0\n")
    p = relnav("replay", str(log), "--out", str(tmp_path / "out"), timeout=60)
    assert_one_line_error(p, "line 4, column t_s: 0.05 s does not increase (previous 0.05 s)")
    assert "np.float64" not in p.stderr


@pytest.mark.slow
def test_replay_of_a_log_that_is_a_directory_or_missing(tmp_path: Path):
    assert_one_line_error(relnav("replay", str(tmp_path), "--out", str(tmp_path / "o"), timeout=60), "is a directory")
    assert_one_line_error(relnav("replay", str(tmp_path / "no.csv"), "--out", str(tmp_path / "o"), timeout=60),
                          "no such log file")
    assert not (tmp_path / "o").exists()
