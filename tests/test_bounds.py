"""relnav.bounds: the two Cramér–Rao bounds of a campaign, their diffuse prior, and the
windowed NIS test of relnav.metrics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav.bounds import bound_names, body_measurement_covariances, pcrb_sigma
from relnav.fisher import type1_fisher_factor
from relnav.metrics import median_nis_limit, nis_window_test
from relnav.scenario import ConfigError

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
SHORT = {"scenario.duration_s": 3.0}


def test_bound_is_insensitive_to_the_diffuse_prior():
    """J0 = 1/sigma^2 with sigma 1e2 or 1e4 (information 1e-4 or 1e-8): once a few images
    are in, the bound agrees to 1e-6 relative; in the first images it does not (there the
    prior is all there is on v and omega), which is why the value is a diffuse one."""
    sc = relnav.load_scenario(CONFIGS / "spin_x.toml", SHORT)
    _, a = pcrb_sigma(sc, [0], diffuse_sigma=1e2)
    _, b = pcrb_sigma(sc, [0], diffuse_sigma=1e4)
    late = slice(50, None)  # after 0.5 s
    rel = np.abs(a[late] - b[late]) / b[late]
    assert np.max(rel) < 1e-6, f"the bound after 0.5 s moves by {np.max(rel):.2e} with the diffuse prior"
    np.testing.assert_allclose(a[0, 3:6] / b[0, 3:6], 1e-2, rtol=1e-9, err_msg="at t = 0 the velocity bound is the prior's")


def test_bound_uses_the_observer_covariance_whichever_frame_the_filters_get():
    """The bound takes the covariance the camera could know: the measured-body artefact in
    the scenario does not change it."""
    sc = relnav.load_scenario(CONFIGS / "spin_x.toml", SHORT)
    old = relnav.load_scenario(CONFIGS / "spin_x.toml", {**SHORT, "camera.covariance_frame": "measured_body"})
    np.testing.assert_array_equal(pcrb_sigma(sc, [1])[1], pcrb_sigma(old, [1])[1])


def test_simulated_noise_bound_is_the_nominal_one_divided_by_c_in_steady_state():
    """white with Type I: information c H^T R^-1 H with c(6) < 1, so the bound is above the
    nominal one; with measurements dominating, the position bound scales like c^(-3/4)
    (double integrator: sigma_p^2 ~ r^(3/4)) — between c^(-1/2) and c^(-1)."""
    sc = relnav.load_scenario(CONFIGS / "white_noise.toml", {**SHORT, "camera.type1_rate": 0.05})
    names = bound_names(sc)
    assert names["nominal"] == "linear-Gaussian PCRB for the nominal R" and "simulated" in names
    _, nom = pcrb_sigma(sc, [0], "nominal")
    _, sim = pcrb_sigma(sc, [0], "simulated")
    c = type1_fisher_factor(0.05, 5.0, 6)
    ratio = (sim[-1] / nom[-1]) ** 2
    assert np.all(ratio >= 1.0 - 1e-9) and np.all(ratio <= 1.0 / c + 1e-9), ratio
    assert 1.0 / c**0.5 - 1e-3 < ratio[0] < 1.0 / c + 1e-3


def test_euler_has_no_finite_simulated_bound():
    sc = relnav.load_scenario(CONFIGS / "spin_x.toml", SHORT)
    assert "simulated" not in bound_names(sc)
    with pytest.raises(ValueError, match="no finite Fisher information"):
        pcrb_sigma(sc, [0], "simulated")


def test_body_measurement_covariances_rotate_with_the_given_attitude():
    q = np.array([[np.cos(0.3), 0.0, 0.0, np.sin(0.3)]])  # 0.6 rad about z
    cov = np.zeros((1, 6, 6))
    cov[0, :3, :3] = np.eye(3)
    cov[0, 3:, 3:] = np.diag([1.0, 4.0, 9.0])
    out = body_measurement_covariances(q, cov)
    r = np.array([[np.cos(0.6), -np.sin(0.6), 0], [np.sin(0.6), np.cos(0.6), 0], [0, 0, 1]])
    np.testing.assert_allclose(out[0, 3:, 3:], r.T @ np.diag([1.0, 4.0, 9.0]) @ r, atol=1e-15)
    np.testing.assert_array_equal(out[0, :3, :3], np.eye(3))


# ---------------------------------------------------------------------------------------
# windowed NIS


def test_median_nis_limit_is_the_exact_order_statistic_quantile():
    """Against a Monte-Carlo of the median of m chi-square(6), at alpha = 1e-2 (checkable)."""
    rng = np.random.default_rng(3)
    m = 21
    med = np.median(rng.chisquare(6, size=(200_000, m)), axis=1)
    lim = median_nis_limit(m, 6, alpha=1e-2)
    frac = float(np.mean(med > lim))
    se = np.sqrt(1e-2 * (1 - 1e-2) / med.size)
    assert abs(frac - 1e-2) < 4 * se, f"exceedance {frac:.5f}, expected 0.01 ± {4 * se:.5f}"


def test_nis_window_flags_a_diverging_filter_but_not_outliers():
    rng = np.random.default_rng(5)
    t = np.arange(2000) * 0.01
    x = rng.chisquare(6, t.size)
    ok = nis_window_test(t, np.where(rng.random(t.size) < 0.15, 25 * x, x))  # robust's outliers
    assert not ok.diverged
    bad = x.copy()
    bad[1000:1400] *= 3.0  # 4 s of innovations 3x their predicted variance
    res = nis_window_test(t, bad)
    assert res.diverged and len(res.divergences) == 1
    t0, t1 = res.divergences[0]
    # the window median lags by up to half a window at each end
    assert 10.0 <= t0 < 11.0 and 13.5 < t1 <= 14.6
    burst = x.copy()
    burst[1000:1100] *= 1e4  # a 1 s burst: an alarm, not a divergence
    res = nis_window_test(t, burst)
    assert res.alarm.any() and not res.diverged
    # NaN rows (no update) are skipped
    gap = np.where(np.arange(t.size) % 3 == 0, np.nan, x)
    assert not nis_window_test(t, gap).diverged


def test_statistics_table_is_validated():
    sc = relnav.load_scenario(CONFIGS / "spin_x.toml", {"statistics.from_s": 2.5, "statistics.propagator_start": "truth"})
    assert sc.statistics.from_s == 2.5 and sc.statistics.propagator_start == "truth"
    assert relnav.load_scenario(CONFIGS / "spin_x.toml", SHORT).statistics.from_s == 1.5
    with pytest.raises(ConfigError, match=r"statistics.from_s = 20.0: expected a time before the end of the run"):
        relnav.load_scenario(CONFIGS / "spin_x.toml", {"statistics.from_s": 20.0})
    with pytest.raises(ConfigError, match=r"statistics.from_s = -1: expected a number >= 0.0"):
        relnav.load_scenario(CONFIGS / "spin_x.toml", {"statistics.from_s": -1})
    with pytest.raises(ConfigError, match=r"statistics.propagator_start = 'oracle'"):
        relnav.load_scenario(CONFIGS / "spin_x.toml", {"statistics.propagator_start": "oracle"})
    with pytest.raises(ConfigError, match=r"unknown key\(s\) statistics.window"):
        relnav.load_scenario(CONFIGS / "spin_x.toml", {"statistics.window": 1})


def test_python_rotation_matches_the_binding_observer_frame():
    """relnav.bounds rotates the observer-frame R with the true attitude in numpy; the
    binding's pcrb_information(attitude_cov_frame="observer") does it in Rust: the same."""
    from relnav import _relnav

    sc = relnav.load_scenario(CONFIGS / "spin_x.toml", {"scenario.duration_s": 1.0, "camera.type2_rate": 0.0})
    truth = relnav.simulate_truth(sc, seed=2)
    meas = relnav.simulate_measurements(sc, truth, seed=2)
    x = np.ascontiguousarray(truth.x)
    args = (x, truth.dt_s, truth.mass_kg, truth.inertia_kg_m2, 1e-8 * np.eye(3), 1e-10 * np.eye(3), np.eye(12) * 1e-2)
    valid = np.ones(len(truth.t), bool)
    a = _relnav.pcrb_information(*args, np.ascontiguousarray(meas.cov), valid, attitude_cov_frame="observer")
    b = _relnav.pcrb_information(*args, np.ascontiguousarray(body_measurement_covariances(x[:, 6:10], meas.cov)), valid)
    np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-6)


def test_trajectory_average_is_above_the_information_average():
    """mean(inv J) >= inv(mean J) (Jensen, matrix convexity of the inverse), per diagonal."""
    sc = relnav.load_scenario(CONFIGS / "paper_regime.toml", SHORT)
    _, a = pcrb_sigma(sc, [0, 1, 2], average="information")
    _, b = pcrb_sigma(sc, [0, 1, 2], average="trajectory")
    assert np.all(b[1:] >= a[1:] * (1 - 1e-9))
    with pytest.raises(ValueError, match="average"):
        pcrb_sigma(sc, [0], average="median")
