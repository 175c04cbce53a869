"""The camera's reported covariance (issue 14): a frame a real camera knows, independent of
the noise draw; its floor; and Type I errors that multiply the pose noise's variance by
``type1_variance_factor`` in every model (sample variances, within 4 standard errors of the
variance-ratio estimator)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import relnav
from relnav.camera import COV_FLOOR_ATTITUDE_RAD, COV_FLOOR_POSITION_M, floor_covariance
from relnav.scenario import ConfigError

from test_camera_noise import CORNER, FACE_ON, band_999, errors, still


def attitude_nees(m, truth):
    e = errors(m, truth)
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(m.cov[m.valid]), e)


@pytest.mark.parametrize("model", ["euler", "white"])
def test_observer_covariance_does_not_depend_on_the_noise_draw(model):
    """Same truth, two seeds: the observer-frame covariance is identical on every image
    measured in both; the old measured-body one differs (it is rotated with the noisy
    measured attitude)."""
    cam = {"model": model, "type1_rate": 0.0, "type2_rate": 0.0}
    sc, truth = still(cam, q=CORNER, n=200)
    a, b = (relnav.simulate_measurements(sc, truth, seed=s) for s in (1, 2))
    assert a.cov_frame == "observer"
    np.testing.assert_array_equal(a.cov, b.cov)
    if model == "euler":
        old, _ = still({**cam, "covariance_frame": "measured_body"}, q=CORNER, n=200)
        a, b = (relnav.simulate_measurements(old, truth, seed=s) for s in (1, 2))
        assert a.cov_frame == "body"
        rel = np.max(np.abs(a.cov[:, 3:, 3:] - b.cov[:, 3:, 3:])) / np.max(np.abs(a.cov[:, 3:, 3:]))
        assert rel > 1e-3, f"the measured-body covariance should move with the draw (rel. change {rel:.1e})"


def test_fiducial_observer_covariance_moves_only_at_first_order_in_the_noise():
    """fiducial: sigma^2 (J^T J)^-1 at the solved pose, in camera/observer axes. It depends
    on the draw only through the Jacobian at the solution: over 2000 draws the reported
    standard deviations spread by < 0.5 % where the pose problem is linear (three faces at
    1 m, one face at 0.5 m) and by ~5 % for one face at 1 m, where a solved tilt of
    0.02 rad changes the tilt's information (the foreshortening term) — docs/camera.md."""
    for q, rng, limit in ((CORNER, 1.0, 0.005), (FACE_ON, 0.5, 0.005), (FACE_ON, 1.0, 0.08)):
        sc, truth = still({"type1_rate": 0.0, "type2_rate": 0.0}, q=q, range_m=rng, n=2000)
        m = relnav.simulate_measurements(sc, truth, seed=1)
        sd = np.sqrt(np.diagonal(m.cov, axis1=1, axis2=2))
        spread = sd.std(axis=0) / sd.mean(axis=0)
        assert np.all(spread < limit), f"range {rng} m: reported sd spreads by {np.round(spread, 4)} between draws"


@pytest.mark.parametrize("model", ["euler", "white", "fiducial"])
def test_observer_covariance_is_consistent_with_its_own_errors(model):
    """NEES of the 6-d measurement error with the reported covariance in its own frame:
    the 99.9 % chi-square(6) band (euler: the exact second moment; fiducial: where the pose
    problem is linear, three faces at 1 m)."""
    cam = {"model": model, "type1_rate": 0.0, "type2_rate": 0.0}
    sc, truth = still(cam, q=CORNER, n=4000)
    m = relnav.simulate_measurements(sc, truth, seed=3)
    lo, hi = band_999(6, int(m.valid.sum()))
    mean = float(attitude_nees(m, truth).mean())
    assert lo < mean < hi, f"{model}: NEES mean {mean:.3f} outside [{lo:.3f}, {hi:.3f}]"


def variance_ratio(e1: np.ndarray, e0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ratio of mean-square errors (zero-mean noise) per column and its delta-method
    standard error from the sample fourth moments (valid for non-Gaussian noise)."""
    v1, v0 = np.mean(e1**2, axis=0), np.mean(e0**2, axis=0)
    var_v1 = (np.mean(e1**4, axis=0) - v1**2) / e1.shape[0]
    var_v0 = (np.mean(e0**4, axis=0) - v0**2) / e0.shape[0]
    r = v1 / v0
    return r, r * np.sqrt(var_v1 / v1**2 + var_v0 / v0**2)


@pytest.mark.parametrize("model", ["euler", "white", "fiducial"])
def test_type1_multiplies_the_pose_noise_variance_by_the_factor(model):
    """On Type I images the sample variance of every pose-error component (position and the
    attitude rotation vector) is ``type1_variance_factor`` times that of the other images,
    within 4 standard errors of the ratio. (The euler model used to scale the pixel sigma,
    which grows the tilt variance, linear in s, by only sqrt(5).) fiducial: the factor is on
    the pixel variance, so on the pose at first order: a near-linear view (three faces)."""
    factor = 5.0
    cam = {"model": model, "type1_rate": 0.5, "type2_rate": 0.0, "type1_variance_factor": factor}
    sc, truth = still(cam, q=CORNER, n=8000)
    m = relnav.simulate_measurements(sc, truth, seed=11)
    e = errors(m, truth)
    # observer axes -> line-of-sight / camera axes, where the components are uncorrelated
    e[:, 3:] = e[:, 3:] @ sc.camera.rot_obs_from_cam
    out = m.outlier[m.valid]
    r, se = variance_ratio(e[out], e[~out])
    z = (r - factor) / se
    assert np.all(np.abs(z) < 4.0), f"{model}: variance ratios {np.round(r, 3)} (se {np.round(se, 3)}), expected {factor}"
    if model == "euler":
        # and not sqrt(5): the old semantics is excluded by far
        assert np.all(np.abs(r[3:] - math.sqrt(factor)) > 10 * se[3:])


def test_floor_keeps_the_covariance_positive_at_zero_range():
    """The euler camera with the target at the camera (range clamped to 1e-9 m): the roll
    variance would be ~1e-24; the floor makes every eigenvalue of each block at least its
    floor, so the filters get a well-conditioned R."""
    sc, truth = still({"model": "euler", "type1_rate": 0.0, "type2_rate": 0.0}, range_m=0.0, n=50)
    m = relnav.simulate_measurements(sc, truth, seed=1)
    assert np.all(m.valid) and np.all(np.isfinite(m.cov))
    ev_att = np.linalg.eigvalsh(m.cov[:, 3:, 3:])
    ev_pos = np.linalg.eigvalsh(m.cov[:, :3, :3])
    assert ev_att.min() >= COV_FLOOR_ATTITUDE_RAD**2 * (1 - 1e-9)
    assert ev_pos.min() >= COV_FLOOR_POSITION_M**2 * (1 - 1e-9)
    np.testing.assert_allclose(ev_att.min(), COV_FLOOR_ATTITUDE_RAD**2, rtol=1e-6)


def test_floor_covariance_only_raises_and_keeps_nan_rows():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(20, 6, 6))
    cov = a @ np.swapaxes(a, 1, 2) * 1e-14  # tiny: below both floors
    cov[0] = np.nan
    cov[1] = np.diag([1.0, 1, 1, 1, 1, 1])  # above: unchanged
    out = floor_covariance(cov)
    assert np.all(np.isnan(out[0]))
    np.testing.assert_array_equal(out[1], cov[1])
    diff = out[2:] - cov[2:]
    assert np.linalg.eigvalsh(0.5 * (diff + np.swapaxes(diff, 1, 2))).min() > -1e-25, "the floor only adds"
    assert np.linalg.eigvalsh(out[2:, 3:, 3:]).min() >= COV_FLOOR_ATTITUDE_RAD**2 * (1 - 1e-9)


def test_covariance_frame_is_validated():
    with pytest.raises(ConfigError, match=r"camera.covariance_frame = 'body': expected one of 'observer', 'measured_body'"):
        still({"covariance_frame": "body"}, n=5)


def test_observer_frame_matches_the_body_frame_rotated_with_the_measured_attitude_for_fiducial():
    """fiducial: the observer-frame block is the old body-frame one rotated by the measured
    attitude, R_ob_meas C_b R_ob_measᵀ (the same first-order matrix; only the frame the
    filter rotates it back with changes)."""
    sc, truth = still({"type1_rate": 0.0, "type2_rate": 0.0}, q=CORNER, n=50)
    old, _ = still({"type1_rate": 0.0, "type2_rate": 0.0, "covariance_frame": "measured_body"}, q=CORNER, n=50)
    a = relnav.simulate_measurements(sc, truth, seed=4)
    b = relnav.simulate_measurements(old, truth, seed=4)
    r_ob = Rotation.from_quat(b.q[:, [1, 2, 3, 0]]).as_matrix()
    np.testing.assert_allclose(a.cov[:, 3:, 3:], r_ob @ b.cov[:, 3:, 3:] @ np.swapaxes(r_ob, 1, 2), rtol=1e-9, atol=1e-18)
    np.testing.assert_allclose(a.cov[:, :3, :3], b.cov[:, :3, :3], rtol=1e-12)
