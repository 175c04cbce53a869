"""``relnav tune``: the innovation likelihood against a dense textbook Kalman filter, and
recovery of known intensities from simulated logs (tests/logsim_support.py: a numpy RK4
rigid body driven by white force and torque, numpy noise, 3 % wild poses)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

import logsim_support as ls

QF, QT, SR, ST = 5e-3, 1.5e-5, 0.002, 0.02  # the intensities the logs are made with


def _scenario():
    from relnav.scenario import scenario_from_dict

    # the lab's mass properties; noise guesses off by 5x (PSDs) and 2x, 1.5x (sigmas)
    return scenario_from_dict({"body": {"mass_kg": ls.MASS_KG, "inertia_kg_m2": ls.INERTIA_KG_M2.tolist()},
                               "filter": {"force_psd_n2_s": [QF * 5] * 3, "torque_psd_n2m2_s": [QT / 5] * 3},
                               "camera": {"white_sigma_position_m": SR / 2, "white_sigma_attitude_rad": ST * 1.5}},
                              source="<test>")


def test_log_det_s_from_the_posterior_equals_the_prior_form():
    """The likelihood's S_k from P_k+ and R (Woodbury) against S = H P- H^T + R of relnav.Mekf
    stepped by hand."""
    from relnav import _relnav
    from relnav.replay import PoseLog
    from relnav.tune import POSE_ROWS, Problem

    rng = np.random.default_rng(4)
    t, x = ls.random_walks(1, 1.0, 0.01, QF, QT, rng, substeps=1)
    r, q = ls.noisy_poses(x[0], SR, ST, rng)
    n = len(t)
    sc = _scenario()
    prob = Problem(sc, PoseLog(t, r, q, np.ones(n, bool), None), 0.0)
    theta = np.log([QF, QT, 3.0, 0.5])
    out, rr = prob.run(theta, prob.valid, None)
    rows = np.arange(1, n)
    logdet, nis = prob.terms(out, rr, rows, 3.0, 0.5)
    # the prior covariance: predict the posterior of row k-1 to row k with the bindings' MEKF
    kw = dict(mass_kg=ls.MASS_KG, inertia_kg_m2=ls.INERTIA_KG_M2, force_psd_n2_s=np.eye(3) * QF,
              torque_psd_n2m2_s=np.eye(3) * QT)
    for k in (1, 2, 10, 50, 99):
        f = _relnav.Mekf(x0=out["states"][k - 1], P0=out["covariances"][k - 1], t0_s=float(t[k - 1]), **kw)
        f.predict_to(float(t[k]))
        p_minus = np.asarray(f.covariance)
        s = p_minus[np.ix_(POSE_ROWS, POSE_ROWS)] + rr[k]
        assert logdet[k - 1] == pytest.approx(np.linalg.slogdet(s)[1], rel=1e-9, abs=1e-9), k


@pytest.mark.slow
def test_tune_recovers_known_intensities_over_20_seeds(tmp_path: Path):
    """Measurement sigma within 10 % and PSDs within a factor of 1.5 on every one of 20
    seeds of a 30 s, 100 Hz log with 3 % wild poses; the 95 % intervals are not
    overconfident: of the 80 intervals, misses are Binomial(80, 0.05) (mean 4) if the
    intervals are right, and more than 10 happen with probability 0.2 %."""
    from relnav.replay import PoseLog
    from relnav.tune import tune

    rng = np.random.default_rng(2026)
    t, xs = ls.random_walks(20, 30.0, 0.01, QF, QT, rng)
    sc = _scenario()
    rows, misses = [], 0
    for seed, x in enumerate(xs):
        r, q = ls.noisy_poses(x, SR, ST, rng)
        bad = ls.with_outliers(r, q, 0.03, rng)
        res = tune(sc, PoseLog(t, r, q, np.ones(len(t), bool), None))
        s_r, s_t = res.sigma()
        ratios = (res.estimate[0] / QF, res.estimate[1] / QT, s_r / SR, s_t / ST)
        rows.append(ratios)
        assert 1 / 1.5 < ratios[0] < 1.5 and 1 / 1.5 < ratios[1] < 1.5, (seed, ratios)
        assert abs(ratios[2] - 1) < 0.1 and abs(ratios[3] - 1) < 0.1, (seed, ratios)
        assert abs(res.trimmed - int(bad.sum())) <= max(3, 0.1 * bad.sum()), (seed, res.trimmed, int(bad.sum()))
        truth = np.array([QF, QT, (SR / sc.camera.white_sigma_position_m) ** 2, (ST / sc.camera.white_sigma_attitude_rad) ** 2])
        misses += int(np.sum((truth < res.ci_low) | (truth > res.ci_high)))
    assert misses <= 10, misses
    (tmp_path / "recovery.json").write_text(json.dumps(rows))


@pytest.mark.slow
def test_cli_tune_writes_a_fragment_that_loads(tmp_path: Path):
    """relnav tune on a Parquet log: tune.toml parses as a scenario with the estimates in it."""
    import tomllib

    from cli_support import relnav
    from relnav.scenario import scenario_from_dict

    rng = np.random.default_rng(9)
    t, xs = ls.random_walks(1, 10.0, 0.01, QF, QT, rng, substeps=2)
    r, q = ls.noisy_poses(xs[0], SR, ST, rng)
    log = ls.write_log(tmp_path / "lab.parquet", ls.pose_columns(t, r, q))
    cfg = tmp_path / "start.toml"
    cfg.write_text(f"[body]\nmass_kg = {ls.MASS_KG}\ninertia_kg_m2 = {ls.INERTIA_KG_M2.tolist()}\n"
                   f"[filter]\nforce_psd_n2_s = [{QF * 5}, {QF * 5}, {QF * 5}]\n")
    p = relnav("tune", str(log), "--config", str(cfg), "--out", str(tmp_path / "t"))
    assert p.returncode == 0, p.stderr
    frag = tomllib.loads((tmp_path / "t" / "tune.toml").read_text())
    sc = scenario_from_dict(frag, source="tune.toml")
    f, _ = sc.filter.psds(sc.disturbance)
    assert 1 / 2 < f[0, 0] / QF < 2  # 10 s only: a wider margin than the 30 s recovery test
    assert abs(sc.camera.white_sigma_position_m / SR - 1) < 0.1
    s = json.loads((tmp_path / "t" / "summary.json").read_text())
    assert [row["name"] for row in s["parameters"]][:2] == ["force_psd_n2_s", "torque_psd_n2m2_s"]
    bad = relnav("tune", str(tmp_path / "missing.csv"), "--out", str(tmp_path / "t2"))
    assert bad.returncode == 2 and "no such log file" in bad.stderr
    assert not (tmp_path / "t2").exists()


@pytest.mark.slow
def test_tune_scales_a_logs_own_covariance_per_block_and_the_replay_then_fits(tmp_path: Path):
    """A log whose sigma columns understate the position noise by 1.3 and overstate the
    attitude noise by 1/0.8: the scales come out about 1.69 and 0.64, and a replay with the
    fragment has NIS in its band."""
    import tomllib

    from relnav.health import mean_nis_band
    from relnav.replay import read_log
    from relnav.replay_run import replay
    from relnav.scenario import scenario_from_dict
    from relnav.tune import fragment, tune

    rng = np.random.default_rng(12)
    t, xs = ls.random_walks(1, 20.0, 0.01, QF, QT, rng, substeps=2)
    n = len(t)
    k = 1.0 + 0.5 * np.sin(np.linspace(0, 9, n))[:, None] * np.ones((1, 3))
    sig_r, sig_t = SR * k, ST * k
    r, q = ls.noisy_poses(xs[0], 1.3 * sig_r, 0.8 * sig_t, rng)
    cols = ls.pose_columns(t, r, q) | {f"sigma_r{a}": sig_r[:, i] for i, a in enumerate("xyz")} | \
        {f"sigma_th{a}": sig_t[:, i] for i, a in enumerate("xyz")}
    log = read_log(ls.write_log(tmp_path / "cov.csv", cols))
    body = {"mass_kg": ls.MASS_KG, "inertia_kg_m2": ls.INERTIA_KG_M2.tolist()}
    sc = scenario_from_dict({"body": body, "filter": {"force_psd_n2_s": [QF] * 3, "torque_psd_n2m2_s": [QT] * 3,
                                                      "meas_cov_scale_attitude": 2.0}}, source="<test>")
    res = tune(sc, log)
    assert res.has_log_covariance and res.sigma() is None
    # the attitude scale is estimated on top of the configured 2.0
    assert abs(math.sqrt(res.estimate[2]) / 1.3 - 1) < 0.1, res.estimate
    assert abs(math.sqrt(res.estimate[3] * 2.0) / 0.8 - 1) < 0.1, res.estimate
    frag = tomllib.loads(fragment(res, "cov.csv"))
    assert frag["filter"]["meas_cov_scale_attitude"] == pytest.approx(res.estimate[3] * 2.0, rel=1e-3)
    tuned = scenario_from_dict({"body": body, "filter": frag["filter"] | {"gate_probability": 0.9999}}, source="tuned")
    nis = replay(tuned, log)["mekf_nis"]
    updates = int(np.sum(np.isfinite(nis)))
    lo, hi = mean_nis_band(updates)
    assert lo < np.nanmean(nis) < hi, np.nanmean(nis)
