"""Camera noise statistics: Type I/II rates, seeds, the shape of the attitude noise of the
three models, eta^2 and the covariance, against closed forms (scipy.stats).

Most runs image a still target (a constant truth state, from the Rust propagator with
zero rates) many times, so that every frame is an independent draw of the same noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from scipy import stats
from scipy.spatial.transform import Rotation

import relnav
from relnav.scenario import scenario_from_dict

N_FRAMES = 4000


@dataclass
class Truth:
    t: np.ndarray
    x: np.ndarray


FACE_ON = [0.0, 0.0, 0.0, 1.0]  # body +x (a fiducial face) towards the camera
CORNER = (Rotation.from_rotvec([0, 0, np.pi + 0.6]) * Rotation.from_rotvec([0, 0.5, 0])).as_quat()[[3, 0, 1, 2]].tolist()


def still(camera: dict, q=FACE_ON, range_m: float = 1.0, n: int = N_FRAMES):
    """A still target imaged ``n`` times at 100 Hz; returns ``(scenario, truth)``."""
    raw = {
        "scenario": {"duration_s": (n - 1) * 0.01, "dt_s": 0.01},
        "initial": {"r_m": [range_m, 0.0, 0.0], "v_m_s": [0.0, 0.0, 0.0], "q": q, "omega_b_rad_s": [0.0, 0.0, 0.0]},
        "camera": camera,
    }
    sc = scenario_from_dict(raw)
    x = relnav.propagate(sc.initial.x0, 0.01, n - 1, sc.body.mass_kg, sc.body.inertia_kg_m2)
    return sc, Truth(np.arange(n) * 0.01, x)


def errors(m, truth, frame=None):
    """Measurement errors ``[r_true - r_meas, dtheta]`` in the convention of
    ``Measurements.cov`` (``m.cov_frame``, or ``frame``): ``"body"``: ``q_true = q_meas ⊗
    exp(dtheta)``; ``"observer"``: ``q_true = exp(dtheta) ⊗ q_meas``; valid rows only, via scipy."""
    v = m.valid
    rm = Rotation.from_quat(m.q[v][:, [1, 2, 3, 0]])
    rt = Rotation.from_quat(truth.x[v][:, [7, 8, 9, 6]])
    th = (rm.inv() * rt) if (frame or m.cov_frame) == "body" else (rt * rm.inv())
    return np.concatenate([truth.x[v, 0:3] - m.r_m[v], th.as_rotvec()], axis=1)


def attitude_error_camera_axes(sc, m, truth):
    """The attitude error as a rotation in camera axes (x right, y down: out of the image
    plane; z along the optical axis: in the plane)."""
    e = errors(m, truth, frame="observer")[:, 3:]
    return e @ sc.camera.rot_obs_from_cam


def nees(m, truth):
    e = errors(m, truth)
    return np.einsum("ni,nij,nj->n", e, np.linalg.inv(m.cov[m.valid]), e)


def band_999(dof: int, n: int) -> tuple[float, float]:
    """99.9 % band of the mean of n chi-square(dof) values."""
    return stats.chi2.ppf(0.0005, dof * n) / n, stats.chi2.ppf(0.9995, dof * n) / n


# ---------------------------------------------------------------------------------------
# Type I / Type II rates and seeds
# ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "camera",
    [
        {"model": "fiducial"},
        {"model": "fiducial", "type1_mode": "spurious", "type1_rate": 0.12, "type2_rate": 0.2},
        {"model": "euler", "type1_rate": 0.3, "type2_rate": 0.01},
        {"model": "white"},
    ],
    ids=["fiducial-defaults", "fiducial-spurious", "euler", "white"],
)
def test_type1_and_type2_rates_within_binomial_interval(camera):
    """Dropouts over all frames and Type I errors over the delivered measurements each fall
    inside the 99.9 % binomial interval of the configured rate."""
    sc, truth = still(camera)
    m = relnav.simulate_measurements(sc, truth, seed=21)
    n = len(m)
    p2 = sc.camera.type2_rate
    lo, hi = stats.binom.interval(0.999, n, p2)
    k2 = int(m.dropout.sum())
    assert lo <= k2 <= hi, f"{k2} Type II dropouts in {n} frames: outside [{lo}, {hi}] for rate {p2}"
    imaged = ~m.dropout  # the still face-on target is always in view
    nv = int(imaged.sum())
    p1 = sc.camera.type1_rate
    lo, hi = stats.binom.interval(0.999, nv, p1)
    k1 = int(m.outlier.sum())
    assert lo <= k1 <= hi, f"{k1} Type I errors in {nv} images: outside [{lo}, {hi}] for rate {p1}"
    assert not np.any(m.outlier & m.dropout), "a dropped image cannot carry a Type I error"
    if sc.camera.type1_mode == "variance":
        np.testing.assert_array_equal(m.valid, imaged, err_msg="every image with the target in view is measured")
    else:
        # a false blob can fold one face's IPPE pose behind the camera; the solver then
        # starts from another face or SQPNP, so spurious images still give a (wrong)
        # measurement, except the rare one whose least-squares pose is degenerate
        # (information matrix singular), which is rejected
        lost = imaged & ~m.valid
        assert np.all(m.outlier[lost]), "only images with a false blob may fail to solve"
        assert lost.sum() <= 0.01 * k1, f"{lost.sum()} of {k1} spurious images were not measured"


@pytest.mark.parametrize("camera", [{}, {"type1_mode": "spurious"}, {"model": "euler"}, {"model": "white"}])
def test_seed_reproduces_measurements_exactly(camera):
    sc, truth = still({**camera, "type1_rate": 0.2, "type2_rate": 0.2}, q=CORNER, n=300)
    a = relnav.simulate_measurements(sc, truth, seed=7)
    b = relnav.simulate_measurements(sc, truth, seed=7)
    c = relnav.simulate_measurements(sc, truth, seed=8)
    for name in ("t_s", "r_m", "q", "valid", "outlier", "dropout", "eta2", "cov", "n_markers", "pixels_px"):
        assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), f"{name} differs for the same seed"
    assert not np.array_equal(a.r_m, c.r_m, equal_nan=True), "another seed should give other measurements"
    assert not np.array_equal(a.dropout, c.dropout), "another seed should drop other frames"


def test_changing_a_rate_leaves_the_other_draws_alone():
    """Independent streams: raising the dropout rate removes frames but does not change
    the noise or the Type I draws of the frames that remain."""
    sc_a, truth = still({"type2_rate": 0.05}, q=CORNER, n=500)
    sc_b, _ = still({"type2_rate": 0.4}, q=CORNER, n=500)
    a = relnav.simulate_measurements(sc_a, truth, seed=3)
    b = relnav.simulate_measurements(sc_b, truth, seed=3)
    both = a.valid & b.valid
    assert both.sum() > 200 and b.valid.sum() < a.valid.sum()
    np.testing.assert_array_equal(a.r_m[both], b.r_m[both])
    np.testing.assert_array_equal(a.outlier[both], b.outlier[both])


# ---------------------------------------------------------------------------------------
# Shape of the attitude noise
# ---------------------------------------------------------------------------------------


def test_fiducial_out_of_plane_attitude_noise_is_non_gaussian():
    """The paper (eqs. 66-68): the same pixel noise gives larger, non-Gaussian noise on the
    two out-of-plane angles and not on the rotation about the line of sight. In the
    fiducial model this comes from the geometry alone (the pixels are Gaussian): at 2 m
    (default camera and noise) the tilts about the image axes are strongly platykurtic
    (the foreshortening of a face is second order in its tilt, and the planar pose has two
    nearby solutions), the roll about the optical axis is Gaussian.
    docs/camera.md tabulates the kurtosis against range and pixel noise."""
    sc, truth = still({"type1_rate": 0.0, "type2_rate": 0.0}, range_m=2.0)
    m = relnav.simulate_measurements(sc, truth, seed=1)
    e = attitude_error_camera_axes(sc, m, truth)
    k = stats.kurtosis(e, axis=0)  # excess kurtosis, 0 for a Gaussian
    p = stats.normaltest(e, axis=0).pvalue
    for axis, name in ((0, "tilt about image x"), (1, "tilt about image y")):
        assert k[axis] < -0.5, f"{name}: excess kurtosis {k[axis]:.2f} should be clearly negative"
        assert p[axis] < 1e-10, f"{name}: normality should be rejected, p = {p[axis]:.2e}"
    assert abs(k[2]) < 0.3 and p[2] > 1e-3, f"roll about the optical axis should be Gaussian: kurtosis {k[2]:.2f}, p {p[2]:.3g}"
    # and the out-of-plane noise is much larger than the in-plane one
    sd = e.std(axis=0)
    assert sd[0] > 10 * sd[2] and sd[1] > 10 * sd[2], f"tilt sd {sd[:2]} should dwarf roll sd {sd[2]:.2e} rad"


def test_white_attitude_and_position_noise_is_gaussian():
    """The white model: all six error components pass a normality test (seeded, p > 1e-3)
    and have the configured standard deviations (99.9 % chi-square bounds)."""
    sc, truth = still({"model": "white", "type1_rate": 0.0, "type2_rate": 0.0})
    m = relnav.simulate_measurements(sc, truth, seed=1)
    e = errors(m, truth)
    p = stats.normaltest(e, axis=0).pvalue
    assert np.all(p > 1e-3), f"white noise should look Gaussian, normaltest p = {p}"
    n = e.shape[0]
    lo, hi = np.sqrt(stats.chi2.ppf([0.0005, 0.9995], n) / n)
    for j, sigma in enumerate([sc.camera.white_sigma_position_m] * 3 + [sc.camera.white_sigma_attitude_rad] * 3):
        ratio = float(np.sqrt(np.mean(e[:, j] ** 2)) / sigma)
        assert lo < ratio < hi, f"component {j}: rms / sigma = {ratio:.4f}, expected within [{lo:.4f}, {hi:.4f}]"


def test_val_euler_model_angles_follow_eq_68():
    """The euler model's noise rotation, decomposed with scipy into 1-2-3 Euler angles in
    the line-of-sight frame: the tilts satisfy d tilt^2 / 2 = |w| with w ~ N(0, s^2), i.e.
    a half-normal (KS test), the roll times d is N(0, s^2), and the tilts' excess kurtosis
    is the closed form pi/2 - 3 of sign(w) sqrt(|w|)."""
    sc, truth = still({"model": "euler", "type1_rate": 0.0, "type2_rate": 0.0, "white_sigma_position_m": 0.0}, n=20000)
    m = relnav.simulate_measurements(sc, truth, seed=4)
    cam = sc.camera
    d = cam.mean_focal_px * cam.euler_baseline_m / 1.0  # baseline in pixels at 1 m
    s = cam.pixel_sigma_px
    # dq_obs = q_meas ⊗ q_true^-1; in L = (camera z, camera x, camera y)
    dq = Rotation.from_quat(m.q[:, [1, 2, 3, 0]]) * Rotation.from_quat(truth.x[:, [7, 8, 9, 6]]).inv()
    r_ol = cam.rot_obs_from_cam @ np.array([[0.0, 1, 0], [0, 0, 1], [1, 0, 0]])
    dq_l = Rotation.from_matrix(r_ol.T) * dq * Rotation.from_matrix(r_ol)
    roll, tilt2, tilt3 = dq_l.as_euler("xyz").T  # extrinsic x, y, z: R = Rz Ry Rx, eq. 85
    for name, tilt in (("tilt2", tilt2), ("tilt3", tilt3)):
        p = stats.kstest(d * tilt**2 / 2, stats.halfnorm(scale=s).cdf).pvalue
        assert p > 1e-3, f"{name}: d tilt^2 / 2 should be half-normal with scale {s} px, KS p = {p:.2e}"
        k = float(stats.kurtosis(tilt))
        assert abs(k - (np.pi / 2 - 3)) < 0.06, f"{name}: excess kurtosis {k:.3f}, closed form {np.pi / 2 - 3:.3f}"
        assert abs(np.mean(tilt > 0) - 0.5) < 0.02, f"{name}: the tilt sign should be symmetric"
    p = stats.kstest(roll * d, stats.norm(scale=s).cdf).pvalue
    assert p > 1e-3, f"roll * d should be N(0, {s}^2), KS p = {p:.2e}"
    # the reported attitude covariance is the second moment of dtheta, including the
    # second-order roll term of the 1-2-3 composition (position noise is off here)
    e = errors(m, truth)[:, 3:]
    na = np.einsum("ni,nij,nj->n", e, np.linalg.inv(m.cov[:, 3:, 3:]), e)
    lo, hi = band_999(3, len(m))
    assert lo < na.mean() < hi, f"attitude NEES mean {na.mean():.3f} outside the 99.9 % band [{lo:.3f}, {hi:.3f}]"


# ---------------------------------------------------------------------------------------
# eta^2 and the covariance
# ---------------------------------------------------------------------------------------


@pytest.mark.slow
def test_val_eta2_follows_chi_square():
    """With N markers and pixel noise s, N eta^2 / s^2 is chi-square with 2N - 6 degrees of
    freedom where the problem is linear (three faces, 12 markers): KS test, and the mean
    eta^2 = s^2 (2N - 6) / N. With the paper's single face (N = 4) that mean is 0.5 s^2;
    the paper's eta^2 ~ 0.005 px^2 gives the default s = 0.1 px."""
    sc, truth = still({"type1_rate": 0.0, "type2_rate": 0.0}, q=CORNER)
    m = relnav.simulate_measurements(sc, truth, seed=2)
    n = m.n_markers[m.valid]
    assert np.all(n == 12), f"the corner view should use three faces, got counts {np.unique(n)}"
    s2 = sc.camera.pixel_sigma_px**2
    x = 12 * m.eta2[m.valid] / s2
    p = stats.kstest(x, stats.chi2(18).cdf).pvalue
    assert p > 1e-3, f"12 eta^2 / s^2 should be chi-square(18), KS p = {p:.2e}"
    face, t_face = still({"type1_rate": 0.0, "type2_rate": 0.0})
    mf = relnav.simulate_measurements(face, t_face, seed=2)
    mean = float(np.mean(mf.eta2))
    assert 0.0045 < mean < 0.0052, f"single face at 1 m: mean eta^2 {mean:.5f} px^2, expected ~0.005 (paper)"


def test_val_first_order_covariance_is_consistent_where_linear():
    """sigma^2 (J^T J)^-1 against Monte Carlo: the mean NEES of the measurement errors lies
    in the 99.9 % chi-square(6) band where the pose problem is close to linear: three
    faces at 1 m, and one face at 0.5 m."""
    for q, rng in ((CORNER, 1.0), (FACE_ON, 0.5)):
        sc, truth = still({"type1_rate": 0.0, "type2_rate": 0.0}, q=q, range_m=rng)
        m = relnav.simulate_measurements(sc, truth, seed=9)
        lo, hi = band_999(6, int(m.valid.sum()))
        mean = float(nees(m, truth).mean())
        assert lo < mean < hi, f"range {rng} m: NEES mean {mean:.3f} outside [{lo:.3f}, {hi:.3f}]"


def test_first_order_covariance_is_optimistic_for_one_distant_face():
    """Where the tilt of a single face is nonlinear in the pixels (the non-Gaussian case
    above) the first-order covariance understates the errors: NEES mean above the band at
    1 m (the paper's scenario, about 6.9) and far above it at 2 m (about 14). Reported in
    docs/camera.md; if this changes the covariance model changed."""
    means = []
    for rng in (1.0, 2.0):
        sc, truth = still({"type1_rate": 0.0, "type2_rate": 0.0}, range_m=rng)
        m = relnav.simulate_measurements(sc, truth, seed=9)
        means.append(float(nees(m, truth).mean()))
    _, hi = band_999(6, N_FRAMES)
    assert hi < means[0] < 8.0, f"1 m: NEES mean {means[0]:.2f}, expected just above the band (< 8)"
    assert means[1] > 10.0, f"2 m: NEES mean {means[1]:.2f}, expected well above 6"


def test_covariance_modes_scale_by_eta2():
    """Same seed, same pixels: the eta2 covariance is the pixel one times
    (N eta^2 / (2N - 6)) / s^2, and max takes the larger of the two scales."""
    runs = {}
    for mode in ("pixel", "eta2", "max"):
        sc, truth = still({"covariance": mode, "type1_rate": 0.0, "type2_rate": 0.0}, q=CORNER, n=400)
        runs[mode] = relnav.simulate_measurements(sc, truth, seed=6)
    s2 = sc.camera.pixel_sigma_px**2
    n = runs["pixel"].n_markers.astype(float)
    post = n * runs["pixel"].eta2 / (2 * n - 6)
    np.testing.assert_allclose(runs["eta2"].cov, runs["pixel"].cov * (post / s2)[:, None, None], rtol=1e-12)
    np.testing.assert_allclose(runs["max"].cov, runs["pixel"].cov * (np.maximum(post, s2) / s2)[:, None, None], rtol=1e-12)


def test_type1_variance_mode_multiplies_pixel_variance_by_factor():
    """type1_mode = variance: on Type I frames the blobs scatter sqrt(5) times wider."""
    sc, truth = still({"type1_rate": 0.3, "type2_rate": 0.0}, q=CORNER, n=1500)
    clean, _ = still({"type1_rate": 0.0, "type2_rate": 0.0, "pixel_sigma_px": 0.0}, q=CORNER, n=1500)
    m = relnav.simulate_measurements(sc, truth, seed=5)
    exact = relnav.simulate_measurements(clean, truth, seed=5)  # noise-free blob positions
    dev = m.pixels_px - exact.pixels_px
    for flag, factor in ((m.outlier, 5.0), (~m.outlier, 1.0)):
        d = dev[flag][m.marker_used[flag]].ravel()
        var = float(np.mean(d**2))
        n = d.size
        lo, hi = stats.chi2.ppf([0.0005, 0.9995], n) / n * factor * sc.camera.pixel_sigma_px**2
        assert lo < var < hi, f"pixel variance {var:.5f} px^2 on {'Type I' if factor > 1 else 'clean'} frames, expected [{lo:.5f}, {hi:.5f}]"


def test_spurious_marker_shows_in_eta2_and_in_the_eta2_covariance():
    """type1_mode = spurious: one blob is replaced by a false one. The solver's eta^2 rises
    by orders of magnitude on those frames; the paper's eta^2-scaled covariance (``max``)
    then covers most of the error that the fixed pixel covariance misses."""
    outl = {}
    for mode in ("pixel", "max"):
        sc, truth = still({"type1_mode": "spurious", "type1_rate": 0.1, "type2_rate": 0.0, "covariance": mode}, q=CORNER,
                          n=2000)
        m = relnav.simulate_measurements(sc, truth, seed=12)
        o = m.outlier[m.valid]
        assert o.sum() > 100
        ratio = float(np.median(m.eta2[m.valid][o]) / np.median(m.eta2[m.valid][~o]))
        assert ratio > 100, f"median eta^2 on spurious frames should be >100x the clean one, got {ratio:.1f}"
        outl[mode] = float(np.median(nees(m, truth)[o]))
    assert outl["pixel"] > 1000, f"with the fixed covariance a spurious frame is a gross outlier, NEES {outl['pixel']:.0f}"
    assert outl["max"] < 0.05 * outl["pixel"], f"eta^2 scaling should shrink outlier NEES, got {outl}"
