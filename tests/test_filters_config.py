"""The ``[filter]`` section of a scenario: defaults, the PSD rules, and errors naming the key."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav.scenario import ConfigError, FilterSettings, scenario_from_dict

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def load(filter_table: dict | None = None, **extra) -> relnav.scenario.Scenario:
    raw = {"scenario": {"name": "t"}, **extra}
    if filter_table is not None:
        raw["filter"] = filter_table
    return scenario_from_dict(raw, source="t.toml")


def test_defaults() -> None:
    f = load().filter
    assert f.kinds == ("mekf", "ukf") and f.init == "measurement" and f.gate_probability is None
    assert f.meas_cov_scale == 1.0 and f.max_dt_s == 0.01
    np.testing.assert_allclose(np.sqrt(np.diag(f.p0())), [0.01] * 3 + [0.2] * 3 + [0.05] * 3 + [0.3] * 3)
    sc = load()
    fpsd, tpsd = f.psds(sc.disturbance)
    np.testing.assert_array_equal(fpsd, np.diag(sc.disturbance.force_intensity_n2_s))
    np.testing.assert_array_equal(tpsd, np.diag(sc.disturbance.torque_intensity_n2m2_s))


def test_psd_scale_explicit_and_disabled_drafts() -> None:
    sc = load({"force_psd_scale": 2.0, "torque_psd_n2m2_s": [1e-9, 2e-9, 3e-9]})
    fpsd, tpsd = sc.filter.psds(sc.disturbance)
    np.testing.assert_allclose(fpsd, 2.0 * np.diag(sc.disturbance.force_intensity_n2_s))
    np.testing.assert_array_equal(np.diag(tpsd), [1e-9, 2e-9, 3e-9])
    sc = load({"force_psd_n2_s": 3e-8}, disturbance={"enabled": False})
    fpsd, tpsd = sc.filter.psds(sc.disturbance)
    np.testing.assert_array_equal(np.diag(fpsd), [3e-8] * 3)
    # the PSDs are the config's whether or not the truth's drafts are on (issue 14: Q = 0
    # aborted the run at t = 11.46 s): scale 1 of the switched-off drafts' intensity
    np.testing.assert_array_equal(tpsd, np.diag(sc.disturbance.torque_intensity_n2m2_s))


def test_p0_sigmas_scalar_or_per_axis() -> None:
    f = load({"p0_sigma_theta_rad": [0.1, 0.2, 0.3], "p0_sigma_r_m": 0.5, "gate_probability": 0.999, "init": "truth"}).filter
    np.testing.assert_allclose(np.sqrt(np.diag(f.p0()))[6:9], [0.1, 0.2, 0.3])
    np.testing.assert_allclose(np.sqrt(np.diag(f.p0()))[0:3], [0.5] * 3)
    assert f.gate_probability == 0.999 and f.init == "truth"


def test_override_from_command_line_form() -> None:
    sc = scenario_from_dict({"scenario": {"name": "t"}}, source="t.toml", overrides={"filter.gate_probability": "0.99", "filter.kinds": '["ukf"]'})
    assert sc.filter.gate_probability == 0.99 and sc.filter.kinds == ("ukf",)


@pytest.mark.parametrize(
    "table, message",
    [
        ({"gate_probability": 1.5}, r"filter.gate_probability = 1.5: expected a probability strictly between 0 and 1"),
        ({"gate_probability": 0}, r"filter.gate_probability = 0.0: expected a probability"),
        ({"kinds": ["ekf"]}, r"filter.kinds = \['ekf'\]: expected a non-empty list"),
        ({"kinds": []}, r"filter.kinds = \[\]"),
        ({"kinds": ["mekf", "mekf"]}, r"filter.kinds"),
        ({"init": "guess"}, r"filter.init = 'guess': expected one of 'measurement', 'truth'"),
        ({"p0_sigma_r_m": 0.0}, r"filter.p0_sigma_r_m = 0.0: expected a positive number in m"),
        ({"p0_sigma_v_m_s": [0.1, -0.1, 0.1]}, r"filter.p0_sigma_v_m_s"),
        ({"force_psd_n2_s": -1e-8}, r"filter.force_psd_n2_s = -1e-08: expected a number >= 0.0"),
        ({"torque_psd_n2m2_s": 1e-9, "torque_psd_scale": 2.0}, r"filter.torque_psd_scale = 2.0: expected no scale when the PSD itself is given"),
        ({"meas_cov_scale": 0.0}, r"filter.meas_cov_scale = 0.0: expected a positive number"),
        ({"max_dt_s": -0.01}, r"filter.max_dt_s = -0.01: expected a positive number in s"),
        ({"gate": 0.99}, r"unknown key\(s\) filter.gate"),
    ],
)
def test_bad_values_name_the_key(table: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        load(table)


def test_rmekf_settings_and_the_student_t_camera():
    """issue 19's keys: ``filter.kinds`` takes "rmekf", its ``[filter]`` settings are read
    and validated, ``camera.model = "student_t"`` with ``camera.student_t_dof``."""
    sc = relnav.load_scenario(CONFIGS / "student_t.toml")
    f = sc.filter
    assert f.kinds == ("mekf", "ukf", "rmekf") and f.rmekf_dof == 3.0 and f.rmekf_r_is_covariance
    assert (f.rmekf_max_iterations, f.rmekf_tolerance) == (10, 1e-3)
    assert sc.camera.model == "student_t" and sc.camera.student_t_dof == 3.0
    d = FilterSettings.default()
    assert (d.rmekf_dof, d.rmekf_r_is_covariance) == (20.0, False)
    for key, value, words in [
        ("filter.rmekf_dof", "0", "filter.rmekf_dof = 0: expected a positive number"),
        ("filter.rmekf_max_iterations", "0", "filter.rmekf_max_iterations = 0"),
        ("filter.rmekf_max_iterations", "101", "an integer from 1 to 100"),
        ("filter.rmekf_tolerance", "1.0", "strictly between 0 and 1"),
        ("filter.rmekf_r_is_covariance", "1", "true or false"),
        ("camera.student_t_dof", "2.0", "degrees of freedom > 2"),
    ]:
        with pytest.raises(relnav.ConfigError, match=re.escape(words)):
            relnav.load_scenario(CONFIGS / "student_t.toml", overrides={key: value})
    with pytest.raises(relnav.ConfigError, match=r"filter.rmekf_dof = 2.0: expected degrees of freedom > 2"):
        relnav.load_scenario(CONFIGS / "student_t.toml", overrides={"filter.rmekf_dof": "2.0"})
    # ν = 2 is fine when R is the scale
    ok = relnav.load_scenario(CONFIGS / "student_t.toml",
                              overrides={"filter.rmekf_dof": "2.0", "filter.rmekf_r_is_covariance": "false"})
    assert ok.filter.rmekf_dof == 2.0
    with pytest.raises(relnav.ConfigError, match=r"camera.student_t_dof = 4.*no value unless model = 'student_t'"):
        relnav.load_scenario(CONFIGS / "white_noise.toml", overrides={"camera.student_t_dof": "4.0"})
