"""The streamed replay (relnav.replay_run) and what the summaries say the filters did:
chunked equals one call over the whole log bit for bit, the figure envelope keeps every
bucket's extremes, and the CLI warns when the gate refuses clean data, when NIS is far
outside its band and when an outlier went in."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from cli_support import SHORT, relnav

SIGMA_R_M, SIGMA_TH_RAD = 0.002, 0.02  # the scenario defaults (camera.white_sigma_*)


def pose_log(path: Path, rows: int, *, seed: int = 0, missed: tuple[int, ...] = (), eta2: bool = False,
             outlier_row: int | None = None) -> None:
    """A static target 1 m away seen at 100 Hz with the default white noise."""
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    r = np.array([1.0, 0.0, 0.0]) + SIGMA_R_M * rng.standard_normal((rows, 3))
    q_xyzw = Rotation.from_rotvec(SIGMA_TH_RAD * rng.standard_normal((rows, 3))).as_quat()
    q = np.column_stack([q_xyzw[:, 3], q_xyzw[:, :3]])
    if outlier_row is not None:
        r[outlier_row, 0] += 100.0
    lines = ["t_s,rx,ry,rz,qw,qx,qy,qz" + (",eta2" if eta2 else "")]
    for k in range(rows):
        tail = f",{rng.uniform(0, 0.05):.4f}" if eta2 else ""
        if k in missed:
            lines.append(f"{k * 0.01:.2f}" + ",," * 3 + "," + (",nan" if eta2 else ""))
        else:
            lines.append(f"{k * 0.01:.2f}," + ",".join(repr(float(v)) for v in (*r[k], *q[k])) + tail)
    path.write_text("\n".join(lines) + "\n")


def test_streamed_replay_equals_one_call_over_the_whole_log(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    from relnav import replay_run
    from relnav.replay import read_log, replay, scan_log
    from relnav.runs import read_parquet
    from relnav.scenario import scenario_from_dict

    log = tmp_path / "poses.csv"
    # missed frames: a leading run longer than a chunk, one at a chunk boundary, a run across one
    missed = tuple(range(0, 45)) + (74, 111) + tuple(range(145, 160))
    pose_log(log, 400, missed=missed, eta2=True)
    sc = scenario_from_dict({"filter": {"gate_probability": 0.999}}, source="<test>")
    monkeypatch.setattr(replay_run, "CHUNK_ROWS", 37)
    info = scan_log(log, tmp_path / "spool")
    out = tmp_path / "out"
    out.mkdir()
    res = replay_run.replay_to(sc, info, out, figures=False)
    streamed = read_parquet(out / "run.parquet")
    whole = replay(sc, read_log(log))
    assert list(streamed) == list(whole), "the same columns in the same order"
    for k, v in whole.items():  # bit for bit, both filters, across chunk boundaries
        np.testing.assert_array_equal(streamed[k], v, err_msg=k)
    diff = {s: float(np.sqrt(np.nanmean((whole[f"mekf_{s}"] - whole[f"ukf_{s}"]) ** 2))) for s in ("rx", "qw", "wz")}
    for s, v in diff.items():  # differences of near-equal numbers: the MEKF's last bits show
        assert res.rms_diff[s] == pytest.approx(v, rel=1e-8)
    mekf = next(h for h in res.health if h.kind == "mekf")
    assert mekf.updates == int(np.sum(whole["mekf_accepted"] >= 0))
    assert mekf.gated == int(np.sum(whole["mekf_accepted"] == 0))


def test_every_scenario_setting_of_run_filter_is_passed():
    """Runs and the streamed replay take their settings from ``relnav.filter_settings``; it
    must name every ``run_filter`` argument that is not per-call data (a setting added to
    the binding but not there would silently keep its default in every run and replay)."""
    import inspect

    from relnav import _relnav
    from relnav.filter_settings import filter_kwargs
    from relnav.scenario import scenario_from_dict

    per_call = {"kind", "t_s", "r_m", "q", "R", "x0", "t0_s", "omega0_b_rad_s", "force_body_n", "torque_body_nm",
                "valid"}
    params = set(inspect.signature(_relnav.run_filter).parameters)
    sc = scenario_from_dict({"filter": {"gate_probability": 0.99, "mekf_mean_propagation": "first_order"}},
                            source="<test>")
    kw = filter_kwargs(sc)
    assert set(kw) == params - per_call
    assert kw["gate_probability"] == 0.99 and kw["mekf_mean_propagation"] == "first_order"


def test_the_figure_envelope_keeps_every_buckets_extremes(monkeypatch: pytest.MonkeyPatch):
    from relnav import replay_run
    from relnav.metrics import STATE_NAMES

    monkeypatch.setattr(replay_run, "FIGURE_ALL_ROWS", 100)
    rows = 20_003
    rng = np.random.default_rng(1)
    cols = {"t_s": np.arange(rows) * 0.01}
    for s in STATE_NAMES:  # noisy measurements, smooth estimates (as a filter gives)
        cols[f"meas_{s}"] = rng.standard_normal(rows)
        for f in ("mekf", "ukf"):
            cols[f"{f}_{s}"] = np.cumsum(rng.standard_normal(rows)) * 1e-3
    for f in ("mekf", "ukf"):
        nis = rng.chisquare(6, rows)
        nis[rng.random(rows) < 0.3] = np.nan
        cols[f"{f}_nis"] = nis
    cols["ukf_nis"][4000] = 1e9  # one spike
    env = replay_run._envelopes(rows)
    for start in range(0, rows, 777):  # chunks that cut buckets
        for e in env:
            e.add(start, {k: v[start:start + 777] for k, v in cols.items()})
    tracking, difference, nis = (e.table() for e in env)
    series = 7 + 26  # the measured pose and both filters' states
    assert len(tracking["t_s"]) <= replay_run.TRACKING_BUCKETS * (2 * series + 1) + 777 and np.all(np.diff(tracking["t_s"]) > 0)
    assert 1e9 in nis["ukf_nis"]
    b = env[0].bucket
    for k in range(0, rows, b):
        inside = (tracking["t_s"] >= cols["t_s"][k]) & (tracking["t_s"] <= cols["t_s"][min(rows, k + b) - 1])
        for c in ("meas_rx", "ukf_qz"):
            seg = cols[c][k:k + b]
            assert np.max(seg) in tracking[c][inside] and np.min(seg) in tracking[c][inside], (c, k)
        d = cols["mekf_wy"][k:k + b] - cols["ukf_wy"][k:k + b]
        kept = difference["mekf_wy"] - difference["ukf_wy"]
        ins = (difference["t_s"] >= cols["t_s"][k]) & (difference["t_s"] <= cols["t_s"][min(rows, k + b) - 1])
        assert np.max(d) in kept[ins] and np.min(d) in kept[ins]


def test_health_counts_and_warnings():
    from relnav.health import FilterHealth, outlier_threshold

    rng = np.random.default_rng(2)
    n = 2000
    t = np.arange(n) * 0.01
    nis = rng.chisquare(6, n)
    h = FilterHealth("mekf", 0.99)
    h.add(t, nis, nis < 16.81, np.ones(n, bool))
    assert h.updates == n and abs(h.gated - 0.01 * n) < 0.006 * n and h.warnings() == []
    gated = FilterHealth("ukf", 0.99)
    loose = FilterHealth("ukf", None)
    for a in range(0, n, 300):  # in chunks, as the replay adds them
        s = slice(a, a + 300)
        big = 4 * nis[s]
        gated.add(t[s], big, big < 16.81, np.ones(len(big), bool))
        loose.add(t[s], big, np.ones(len(big), bool), np.ones(len(big), bool))
    w = gated.warnings()
    assert len(w) == 1 and w[0].startswith("UKF: the gate refused") and "; a consistent filter" in w[0], w
    w = loose.warnings()
    assert len(w) == 2 and "UKF: mean NIS 2" in w[0] and "far outside its 95 % band" in w[0], w
    spike = FilterHealth("mekf", None)
    x = nis.copy()
    x[1234] = 1e8
    spike.add(t, x, np.ones(n, bool), np.ones(n, bool))
    assert spike.outliers_applied == 1 and spike.max_applied_t_s == pytest.approx(12.34)
    assert "1e+08 at t = 12.34 s" in spike.warnings()[-1] and "gate_probability" in spike.warnings()[-1]
    assert not any("outliers went in" in w for w in spike.warnings(expect_outliers=True))
    robust = FilterHealth("rmekf", None)
    robust.add(t, x, np.ones(n, bool), np.ones(n, bool))
    assert robust.outliers_applied == 1 and not any("outliers went in" in w for w in robust.warnings())
    assert 40 < outlier_threshold() < 70


@pytest.mark.slow
def test_replay_warns_when_the_gate_refuses_clean_measurements(tmp_path: Path):
    log = tmp_path / "clean.csv"
    pose_log(log, 800, seed=3)
    out = tmp_path / "out"
    # R scaled to 0.4 of the truth: NIS ~ 15 on clean data, a 0.99 gate refuses a third
    p = relnav("replay", str(log), "--out", str(out), "--set", "filter.gate_probability=0.99",
               "--set", "filter.meas_cov_scale=0.4", "--no-figures")
    assert p.returncode == 0, p.stderr
    assert "refused by the gate" in p.stdout
    lines = p.stderr.strip().splitlines()
    assert [ln.split(":")[2] for ln in lines] == [" MEKF", " UKF"], p.stderr
    assert all(ln.startswith("relnav: warning:") and "the gate refused" in ln for ln in lines), p.stderr
    s = json.loads((out / "summary.json").read_text())
    rows = s["tables"]["what the filters did"]
    assert all(r["refused_by_gate"] > 0.2 * r["updates"] for r in rows) and len(s["warnings"]) == 2
    # the same log with the settings that fit it: nothing to say
    p = relnav("replay", str(log), "--out", str(tmp_path / "fit"), "--set", "filter.gate_probability=0.99", "--no-figures")
    assert p.returncode == 0 and p.stderr.strip() == "", p.stderr


@pytest.mark.slow
def test_replay_warns_when_an_outlier_went_in(tmp_path: Path):
    log = tmp_path / "outlier.csv"
    pose_log(log, 400, seed=4, outlier_row=250)
    p = relnav("replay", str(log), "--out", str(tmp_path / "out"), "--no-figures")
    assert p.returncode == 0, p.stderr
    warn = [ln for ln in p.stderr.splitlines() if "outliers went in" in ln]
    assert len(warn) == 2 and "t = 2.5 s" in warn[0] and "filter.gate_probability" in warn[0], p.stderr
    # with the gate on, the outlier is refused and nothing is said about it
    p = relnav("replay", str(log), "--out", str(tmp_path / "gated"), "--no-figures", "--set", "filter.gate_probability=0.9999")
    assert p.returncode == 0 and p.stderr.strip() == "", p.stderr


@pytest.mark.slow
def test_run_prints_what_the_filters_did(tmp_path: Path):
    p = relnav("run", "configs/white_noise.toml", "--out", str(tmp_path / "run"), "--no-figures", *SHORT)
    assert p.returncode == 0, p.stderr
    block = [ln.strip() for ln in p.stdout.split("what the filters did", 1)[1].strip().splitlines()]
    assert block[0].startswith("MEKF: ") and "refused by the gate" in block[0] and "mean NIS" in block[0]
    assert block[1].startswith("UKF: ")
    assert p.stderr.strip() == "", "a consistent run warns about nothing"


@pytest.mark.slow
def test_replay_of_a_long_log_draws_its_envelope(tmp_path: Path):
    log = tmp_path / "long.csv"
    pose_log(log, 12_000, seed=5)
    out = tmp_path / "out"
    p = relnav("replay", str(log), "--out", str(out), "-v")
    assert p.returncode == 0, p.stderr
    s = json.loads((out / "summary.json").read_text())
    assert "time buckets" in s["figures"] and "relnav: info: figures show tracking" in p.stderr
    for n in ("tracking_position", "tracking_quaternion", "mekf_minus_ukf", "nis"):
        assert (out / f"{n}.png").stat().st_size > 10_000
