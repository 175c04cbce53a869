"""The campaign as a dataset (campaign.nc, relnav.open_campaign), summary.json's stable keys,
and run.parquet's actuation, draft and covariance columns and metadata."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from relnav import dispersion as disp
from relnav.dataset import ERROR_UNITS, dispersion_variable, git_commit, open_campaign
from relnav.metrics import ERROR_NAMES
from relnav.montecarlo import RECORD_EVERY, aggregate, run_trial, trial_path
from relnav.runs import read_parquet, read_parquet_metadata, run_once, write_run
from relnav.scenario import scenario_from_dict

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SEEDS = [3, 4, 5]


def _scenario(dispersion: dict | None = None):
    raw = tomllib.loads((CONFIGS / "thruster_manoeuvre.toml").read_text())
    raw["scenario"]["duration_s"] = 8.0
    raw["thrusters"]["manoeuvre"][1]["duration_s"] = 1.5  # the burn: 6 s to 7.5 s
    raw["statistics"] = {"from_s": 4.0}
    raw["filter"]["gate_probability"] = 0.99
    if dispersion:
        raw["dispersion"] = dispersion
    return scenario_from_dict(raw, source="thruster_manoeuvre.toml")


DISP = {"thrusters": {"force_scale": {"sigma": 0.05}, "misalignment_rad": {"sigma": 0.02}},
        "initial": {"r_m": {"sigma": 0.005}}}


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    sc = _scenario(DISP)
    out = tmp_path_factory.mktemp("campaign")
    (out / "trials").mkdir()
    for s in SEEDS:
        run_trial(sc.raw, sc.source, s, str(out))
    summary = aggregate(sc, out, SEEDS, figures=False)
    return sc, out, summary


@pytest.mark.slow  # the module's campaign takes ~3 s
def test_open_campaign_has_the_documented_layout_and_provenance(campaign):
    sc, out, _ = campaign
    ds = open_campaign(out)
    n_rec = sc.timing.steps // RECORD_EVERY + 1
    assert dict(ds.sizes) == {"filter": 2, "trial": 3, "time": n_rec, "state": 12, "thruster": 12, "axis": 3, "tilt": 2}
    assert ds.error.dims == ("filter", "trial", "time", "state")
    assert list(ds.trial.values) == SEEDS
    assert list(ds["filter"].values) == ["mekf", "ukf"]
    assert list(ds.state.values) == list(ERROR_NAMES)
    assert list(ds.state_unit.values) == list(ERROR_UNITS)
    assert ds.time.attrs["units"] == "s"
    np.testing.assert_allclose(ds.time.values, np.arange(n_rec) * RECORD_EVERY * sc.timing.dt_s)
    assert ds.attrs["relnav_version"]
    assert ds.attrs["git_commit"] == git_commit() and ds.attrs["git_commit"] != ""
    resolved = json.loads(ds.attrs["scenario_resolved"])
    # defaults filled in: the camera rate is not in the file, the resolved scenario has it
    assert "rate_hz" not in json.loads(ds.attrs["scenario_raw"]).get("camera", {})
    assert resolved["camera"]["rate_hz"] == sc.camera.rate_hz
    assert resolved["filter"]["actuator_knowledge"] == "commanded"
    assert {r["item"] for r in resolved["dispersion"]} == set(DISP_KEYS)
    assert ds.dispersion_thrusters_force_scale.attrs["dispersed"] == 1
    assert ds.dispersion_body_mass_kg.attrs["dispersed"] == 0
    assert ds.dispersion_thrusters_misalignment_rad.dims == ("trial", "thruster", "tilt")


DISP_KEYS = ("thrusters.force_scale", "thrusters.misalignment_rad", "initial.r_m")


@pytest.mark.slow  # the module's campaign takes ~3 s
def test_the_dataset_holds_each_trials_own_errors_sigmas_and_draws(campaign):
    """Recomputed independently: the same trial run again in-process, its errors, its
    covariance diagonal and its NEES from e^T P^-1 e with numpy's solver."""
    sc, out, _ = campaign
    ds = open_campaign(out)
    seed = SEEDS[1]
    res = run_once(sc, seed=seed)
    rec = slice(0, None, RECORD_EVERY)
    for kind in ("mekf", "ukf"):
        e = res.errors(kind)[rec]
        got = ds.error.sel(filter=kind, trial=seed).values
        ok = np.isfinite(e[:, 0])
        np.testing.assert_allclose(got[ok], e[ok], rtol=1e-6, atol=1e-7)
        p = res.tracks[kind].covariances[rec]
        np.testing.assert_allclose(ds.sigma.sel(filter=kind, trial=seed).values[ok],
                                   np.sqrt(np.diagonal(p, axis1=1, axis2=2))[ok], rtol=1e-6)
        nees = np.einsum("ki,ki->k", e[ok], np.linalg.solve(p[ok], e[ok][..., None])[..., 0])
        np.testing.assert_allclose(ds.nees.sel(filter=kind, trial=seed).values[ok], nees, rtol=1e-4)
    want = disp.draw(sc.dispersion, seed, 12).values
    np.testing.assert_array_equal(ds.dispersion_thrusters_force_scale.sel(trial=seed).values,
                                  want["thrusters.force_scale"][:, 0])
    np.testing.assert_array_equal(ds[dispersion_variable("initial.r_m")].sel(trial=seed).values, want["initial.r_m"])
    np.testing.assert_array_equal(ds.dispersion_body_mass_kg.values, 0.0)
    # firings: the spin-up starts at 1 s
    firing = ds.firing.sel(trial=seed).values
    t = ds.time.values
    assert not np.any(firing[t < 0.99]) and np.all(firing[(t >= 1.0) & (t < 1.05)])
    assert int(ds.gated.sum()) >= 0 and ds.gated.dtype == np.int8


@pytest.mark.slow  # the module's campaign takes ~3 s
def test_summary_json_has_stable_keys_and_separate_headings(campaign):
    sc, out, summary = campaign
    s = json.loads((out / "summary.json").read_text())
    assert set(s["tables"]) == {
        "rms_per_state_steady", "rms_per_state_whole", "error_state_rms_steady", "error_state_rms_whole",
        "consistency_steady", "consistency_whole", "filter_health", "bound_nominal_steady", "bound_nominal_whole",
        "bound_simulated_note"}  # the euler camera has no simulated-noise bound
    assert set(s["headings"]) == set(s["tables"])
    assert s["headings"]["consistency_steady"].startswith("consistency, t >= 4 s")
    row = s["tables"]["consistency_steady"][0]
    assert set(row) == {"filter", "mean_nees", "nees_in_band_pct", "mean_nis", "nis_in_band_pct"}
    r0 = s["tables"]["rms_per_state_steady"][0]
    assert {"state_number", "state", "mekf_rms", "ukf_rms", "mekf_minus_ukf", "ci95_low", "ci95_high",
            "relative_pct", "verdict"} <= set(r0)
    assert s["actuator_knowledge"] == "commanded"
    assert [d["item"] for d in s["dispersion"]] == ["initial.r_m", "thrusters.force_scale", "thrusters.misalignment_rad"]
    # every column name is an identifier: machine-readable without parsing prose
    for rows in s["tables"].values():
        for r in rows:
            assert all(k.replace("_", "").isalnum() for k in r), list(r)
    # the mean over trials of each filter's steady RMS is the dataset's
    ds = open_campaign(out)
    for i, name in enumerate(ERROR_NAMES):
        row = s["tables"]["error_state_rms_steady"][i]
        assert row["state"] == name
        assert row["mekf_rms"] == pytest.approx(float(ds.rms_steady.sel(filter="mekf", state=name).mean()), rel=1e-12)


@pytest.mark.slow  # the module's campaign takes ~3 s
def test_a_trial_file_is_written_once_and_read_back_whole(campaign):
    sc, out, _ = campaign
    with np.load(trial_path(out, SEEDS[0])) as z:
        assert z["mekf_err12"].dtype == np.float32 and z["mekf_sig12"].shape == z["mekf_err12"].shape
    assert not list((out / "trials").glob(".*tmp*"))


def test_open_campaign_of_a_directory_without_one(tmp_path):
    with pytest.raises(FileNotFoundError, match="no campaign dataset"):
        open_campaign(tmp_path)


def test_run_parquet_has_actuation_draft_covariance_columns_and_metadata(tmp_path):
    sc = _scenario({"thrusters": {"force_scale": {"sigma": 0.05}}})
    res = run_once(sc, seed=2)
    write_run(res, tmp_path / "run", figures=False)
    cols = read_parquet(tmp_path / "run" / "run.parquet")
    md = read_parquet_metadata(tmp_path / "run" / "run.parquet")
    n = len(res.t_s)
    # applied thrust is the dispersed one; the known one is the commanded through the nominal geometry
    np.testing.assert_array_equal(cols["thrust_force_body_n_z"][: n - 1], res.truth.thrust_force_body_n[:, 2])
    assert np.isnan(cols["thrust_force_body_n_z"][-1])
    assert np.max(np.abs(cols["known_force_body_n_z"][:-1] - cols["thrust_force_body_n_z"][:-1])) > 1e-4
    np.testing.assert_array_equal(cols["thruster_04_on"][: n - 1], res.truth.thruster_on[:, 4])
    np.testing.assert_array_equal(cols["thruster_04_cmd"][: n - 1], res.truth.commanded_on[:, 4])
    np.testing.assert_array_equal(cols["draft_force_obs_n_x"][: n - 1], res.truth.disturbance_force_obs_n[:, 0])
    v = np.asarray(res.meas.valid, bool)
    k = res.meas_step[v][3]
    assert cols["meas_cov_rx_rx"][k] == res.meas.cov[v][3][0, 0]
    assert cols["meas_cov_ry_thz"][k] == res.meas.cov[v][3][1, 5]
    assert "meas_cov_thz_rx" not in cols  # upper triangle only
    assert np.isnan(cols["meas_cov_rx_rx"][~cols["meas_valid"]]).all()
    units = json.loads(md["units"])
    assert set(units) == set(cols)
    assert units["meas_cov_rx_rx"] == "m^2" and units["meas_cov_rx_thx"] == "m rad"
    assert units["truth_vx"] == "m/s" and units["mekf_err_thx"] == "rad" and units["known_torque_body_nm_x"] == "N m"
    assert md["git_commit"] == git_commit()
    assert md["seed"] == "2" and md["actuator_knowledge"] == "commanded"
    assert json.loads(md["scenario_resolved"])["timing"]["duration_s"] == 8.0
    draws = json.loads(md["dispersion_draws"])
    np.testing.assert_array_equal(np.array(draws["thrusters.force_scale"]), res.truth.dispersion["thrusters.force_scale"])
    # pandas reads it as a frame with the same columns
    import pandas as pd

    df = pd.read_parquet(tmp_path / "run" / "run.parquet")
    assert list(df.columns) == list(cols)
