"""The ``relnav`` command end to end: every subcommand on a short scenario, the files it
writes, and one-line errors (exit 2, no traceback, nothing written) for bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cli_support import REPO, SHORT, assert_one_line_error, first_fast
from relnav.metrics import ERROR_NAMES, STATE_NAMES
from relnav.runs import read_parquet


def relnav(*args: str, cwd: Path = REPO, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "relnav.cli", *args], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout)


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("cli") / "run"
    p = relnav("run", "configs/spin_x.toml", "--out", str(out), "--seed", "3", *SHORT)
    assert p.returncode == 0, p.stderr
    assert "RMS error" in p.stdout and "mekf_rms" in p.stdout and "ukf_rms" in p.stdout, p.stdout
    return out


def test_run_writes_the_documented_columns(run_dir: Path):
    cols = read_parquet(run_dir / "run.parquet")
    n = 201
    expected = ["t_s", "meas_valid", "meas_outlier", "meas_eta2"]
    for pre in ("truth", "meas", "mekf", "ukf", "prop"):
        expected += [f"{pre}_{s}" for s in STATE_NAMES]
    for f in ("mekf", "ukf"):
        expected += [f"{f}_sig_{e}" for e in ERROR_NAMES] + [f"{f}_err_{e}" for e in ERROR_NAMES]
        expected += [f"{f}_nis", f"{f}_accepted", f"{f}_nees"]
    missing = [c for c in expected if c not in cols]
    assert not missing, f"run.parquet lacks {missing}"
    for c in expected:
        assert len(cols[c]) == n, f"{c} has {len(cols[c])} rows, expected one per truth step ({n})"
    np.testing.assert_allclose(cols["t_s"], np.arange(n) * 0.01, atol=1e-12)
    # measurements exist only where valid; velocities and rates are never measured
    valid = cols["meas_valid"].astype(bool)
    assert np.all(np.isfinite(cols["meas_rx"][valid])) and np.all(np.isnan(cols["meas_rx"][~valid]))
    assert np.all(np.isnan(cols["meas_vx"]))
    # the filters converge on this scenario: position error well below the 1 m range
    assert np.nanmax(np.abs(cols["ukf_err_rx"][100:])) < 0.01
    assert np.all(cols["ukf_sig_thx"][100:] > 0)
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["seed"] == 3 and s["scenario"] == "spin_x"
    scenario = json.loads((run_dir / "scenario.json").read_text())
    assert scenario["scenario"]["duration_s"] == 2.0, "the override is recorded"


def test_run_figures_exist_and_report_references_them(run_dir: Path):
    figs = sorted(run_dir.glob("*.png"))
    names = {f.stem for f in figs}
    for n in ("tracking_position", "tracking_velocity", "tracking_quaternion", "tracking_rate",
              "errors_position", "errors_attitude", "mekf_minus_ukf", "nis", "nees"):
        assert n in names, f"missing figure {n}.png"
    assert all(f.stat().st_size > 10_000 for f in figs), "figures should not be empty"
    p = relnav("report", str(run_dir))
    assert p.returncode == 0, p.stderr
    html = (run_dir / "report.html").read_text()
    import base64

    for f in figs:  # embedded, byte for byte: a copied report.html shows every figure
        assert f"src='data:image/png;base64,{base64.b64encode(f.read_bytes()).decode()}'" in html, f.name
    assert "RMS error" in html and "<nav>" in html and "id='scenario'" in html


@pytest.mark.slow
def test_animate_writes_a_gif(run_dir: Path, tmp_path: Path):
    out = tmp_path / "a.gif"
    p = relnav("animate", str(run_dir), "--out", str(out), "--frames", "6")
    assert p.returncode == 0, p.stderr
    data = out.read_bytes()
    assert data[:6] in (b"GIF89a", b"GIF87a") and len(data) > 5_000


def test_run_refuses_to_overwrite(run_dir: Path):
    before = (run_dir / "run.parquet").stat().st_mtime_ns
    p = relnav("run", "configs/spin_x.toml", "--out", str(run_dir), *SHORT)
    assert_one_line_error(p, "already holds results", "--force")
    assert (run_dir / "run.parquet").stat().st_mtime_ns == before


@pytest.mark.slow
def test_replay_of_a_recorded_log(run_dir: Path, tmp_path: Path):
    cols = read_parquet(run_dir / "run.parquet")
    log = tmp_path / "poses.csv"
    rows = ["t_s,rx,ry,rz,qw,qx,qy,qz,eta2"]
    for k in range(len(cols["t_s"])):
        if cols["meas_valid"][k]:
            vals = [cols[f"meas_{s}"][k] for s in ("rx", "ry", "rz", "qw", "qx", "qy", "qz")]
            rows.append(",".join([f"{cols['t_s'][k]:.2f}"] + [repr(float(v)) for v in vals] + ["0.005"]))
        else:
            rows.append(f"{cols['t_s'][k]:.2f},,,,,,,,")
    log.write_text("\n".join(rows) + "\n")
    out = tmp_path / "replay"
    p = relnav("replay", str(log), "--out", str(out), "--config", "configs/spin_x.toml")
    assert p.returncode == 0, p.stderr
    assert "rms(MEKF - UKF)" in p.stdout
    r = read_parquet(out / "run.parquet")
    assert "truth_rx" not in r and "ukf_rx" in r and "mekf_wz" in r
    assert np.nanmax(np.abs(r["ukf_rx"][100:] - cols["truth_rx"][100:])) < 0.01, "replay tracks the target"
    for n in ("tracking_position", "mekf_minus_ukf", "nis"):
        assert (out / f"{n}.png").stat().st_size > 10_000
    assert not list(out.glob("errors_*.png")), "no error figures without truth"


@pytest.mark.parametrize(
    "content, needles",
    first_fast([
        ("t_s,rx,ry,rz,qw,qx,qy\n0,1,0,0,1,0,0\n", ("lacks column", "qz")),
        ("t_s,rx,ry,rz,qw,qx,qy,qz\n0,1,0,0,1,0,0,0\n0.1,1,0,0,1,0,x,0\n", ("line 3", "column qy", "'x'")),
        ("t_s,rx,ry,rz,qw,qx,qy,qz\n0,1,0,0,1,0,0,0\n0,1,0,0,1,0,0,0\n", ("line 3", "does not increase")),
        ("t_s,rx,ry,rz,qw,qx,qy,qz\n0,1,0,0,2,0,0,0\n", ("line 2", "norm")),
        ("t_s,rx,ry,rz,qw,qx,qy,qz,foo\n0,1,0,0,1,0,0,0,3\n", ("unknown column", "foo")),
        ("\x00\x01garbage", ("lacks column",)),
    ]),
)
def test_replay_bad_log_is_one_line_error(tmp_path: Path, content: str, needles: tuple[str, ...]):
    log = tmp_path / "bad.csv"
    log.write_text(content)
    out = tmp_path / "out"
    p = relnav("replay", str(log), "--out", str(out))
    assert_one_line_error(p, str(log), *needles)
    assert not out.exists(), "nothing may be written for a bad log"


@pytest.mark.parametrize(
    "cmd",
    first_fast([
        (["run", "{cfg}", "--out", "{out}"],),
        (["montecarlo", "{cfg}", "--trials", "3", "--out", "{out}"],),
    ]),
)
@pytest.mark.parametrize(
    "text, needles",
    first_fast([
        ("[scenario]\nduration_s = -1\n", ("scenario.duration_s", "-1")),
        ("[camera]\nmodel = 'laser'\n", ("camera.model", "laser")),
        ("[filter]\nkinds = ['kalman']\n", ("filter.kinds",)),
        ("[body]\nmass_kg = 4\nwings = 2\n", ("body.wings",)),
        ("this is = = not toml", ("not valid TOML",)),
    ]),
)
def test_bad_config_is_one_line_error(tmp_path: Path, cmd: list[str], text: str, needles: tuple[str, ...]):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    p = relnav(*[a.format(cfg=cfg, out=out) for a in cmd])
    assert_one_line_error(p, *needles)
    assert not out.exists(), "nothing may be written for a bad config"


@pytest.mark.slow
def test_bad_override_and_missing_file(tmp_path: Path):
    out = tmp_path / "out"
    assert_one_line_error(relnav("run", "configs/spin_x.toml", "--out", str(out), "--set", "camera.rate_hz"), "KEY=VALUE")
    assert_one_line_error(relnav("run", str(tmp_path / "nope.toml"), "--out", str(out)), "no such scenario file")
    assert_one_line_error(relnav("report", str(tmp_path)), "no summary.json")
    assert_one_line_error(relnav("animate", str(tmp_path)), "no run.parquet")
    assert not out.exists()


@pytest.mark.slow
def test_montecarlo_runs_resumes_and_aggregates(tmp_path: Path):
    out = tmp_path / "mc"
    args = ["montecarlo", "configs/white_noise.toml", "--out", str(out), "--workers", "2", "--quiet", *SHORT]
    p = relnav(*args, "--trials", "4")
    assert p.returncode == 0, p.stderr
    assert "4 trials run now (0 reused)" in p.stdout, p.stdout
    trials = sorted((out / "trials").glob("trial_*.npz"))
    assert len(trials) == 4
    mtimes = {t.name: t.stat().st_mtime_ns for t in trials}
    # resume with more trials: the first four are reused, not rerun
    p = relnav(*args, "--trials", "6")
    assert p.returncode == 0, p.stderr
    assert "2 trials run now (4 reused)" in p.stdout, p.stdout
    for t in trials:
        assert t.stat().st_mtime_ns == mtimes[t.name], f"{t.name} was rerun"
    s = json.loads((out / "summary.json").read_text())
    assert s["trials"] == 6
    rows = s["tables"]["rms_per_state_steady"]
    assert s["headings"]["rms_per_state_steady"].startswith("RMS error per state")
    assert [(r["state_number"], r["state"]) for r in rows] == [(i + 1, n) for i, n in enumerate(STATE_NAMES)]
    assert all(r["ukf_rms"] > 0 for r in rows)
    for n in ("mc_rms_per_state", "mc_nees", "mc_nis", "mc_pcrb", "mc_spaghetti_position", "mc_spaghetti_attitude",
              "mc_attitude_angle", "mc_mean_error", "mc_rms_vs_sigma", "mc_rms_groups"):
        assert (out / f"{n}.png").stat().st_size > 10_000
    z = np.load(out / "campaign.npz")
    assert z["ukf_rms13"].shape == (6, 13)
    assert np.all(np.isfinite(z["pcrb_sigma"][-1])) and np.all(z["pcrb_sigma"][-1] > 0)
    # a campaign directory belongs to one scenario
    p = relnav("montecarlo", "configs/spin_x.toml", "--out", str(out), "--trials", "6", "--quiet", *SHORT)
    assert_one_line_error(p, "different scenario")
