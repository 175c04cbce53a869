"""The camera model (relnav.camera, relnav.fiducials): geometry, the pose solver, image
times, bad input. Noise statistics are in test_camera_noise.py.

Truth comes from the real propagators: ``relnav.propagate`` (Rust RK4) for most tests,
``relnav.simulate_truth`` (MuJoCo) for the end-to-end one. Independent references: scipy's
Rotation for attitudes, OpenCV's own projection and LM refinement for the solver.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import relnav
from relnav.camera import image_indices, pose_jacobian, project, refine_pose
from relnav.scenario import ConfigError, load_scenario, scenario_from_dict

NO_NOISE = {"camera.model": "fiducial", "camera.pixel_sigma_px": 0.0, "camera.type1_rate": 0.0, "camera.type2_rate": 0.0}


@dataclass
class Truth:
    t: np.ndarray
    x: np.ndarray


def scenario(initial: dict | None = None, camera: dict | None = None, duration_s: float = 10.0, dt_s: float = 0.01):
    raw = {"scenario": {"duration_s": duration_s, "dt_s": dt_s}, "initial": initial or {}, "camera": camera or {}}
    return scenario_from_dict(raw)


def propagated(sc) -> Truth:
    steps = sc.timing.steps
    x = relnav.propagate(sc.initial.x0, sc.timing.dt_s, steps, sc.body.mass_kg, sc.body.inertia_kg_m2)
    return Truth(np.arange(steps + 1) * sc.timing.dt_s, x)


def rot_obs_from_body(q: np.ndarray) -> np.ndarray:
    """scipy's matrices (scalar-last input), independent of relnav.quat."""
    return Rotation.from_quat(q[..., [1, 2, 3, 0]]).as_matrix()


def attitude_error_scipy(q_meas: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Body-frame dtheta with q_true = q_meas ⊗ exp(dtheta), via scipy."""
    rm = Rotation.from_quat(q_meas[..., [1, 2, 3, 0]])
    rt = Rotation.from_quat(q_true[..., [1, 2, 3, 0]])
    return (rm.inv() * rt).as_rotvec()


#: a tumbling target seen from a corner: one, two and three faces come into view
CORNER_Q = (Rotation.from_rotvec([0, 0, np.pi + 0.7]) * Rotation.from_rotvec([0, 0.5, 0])).as_quat()[[3, 0, 1, 2]]
TUMBLE = {"r_m": [1.0, 0.05, -0.03], "v_m_s": [0.0, 0.0, 0.0], "q": CORNER_Q.tolist(), "omega_b_rad_s": [0.3, -0.5, 0.4]}


# ---------------------------------------------------------------------------------------
# Zero noise reproduces truth
# ---------------------------------------------------------------------------------------


def test_zero_noise_reproduces_truth_paper_scenario():
    """The paper's scenario (one face towards the camera, spinning about the line of
    sight, approaching at 0.1 m/s): every solved image gives the truth to 1e-9."""
    sc = load_scenario("configs/spin_x.toml", NO_NOISE)
    truth = propagated(sc)
    m = relnav.simulate_measurements(sc, truth)
    v = m.valid
    assert v.sum() > 600, f"the target should be seen for the first ~7 s, got {v.sum()} images"
    dr = float(np.max(np.abs(m.r_m[v] - truth.x[v, 0:3])))
    dth = float(np.max(np.abs(attitude_error_scipy(m.q[v], truth.x[v, 6:10]))))
    assert dr < 1e-9, f"position should equal truth to 1e-9 m, max error {dr:.3e} m"
    assert dth < 1e-9, f"attitude should equal truth to 1e-9 rad, max error {dth:.3e} rad"
    assert float(np.max(m.eta2[v])) < 1e-18, f"eta^2 should vanish without noise, got {np.max(m.eta2[v]):.3e}"


@pytest.mark.parametrize("refine", ["gauss_newton", "opencv"])
def test_zero_noise_reproduces_truth_multi_face(refine):
    """A tumbling target seen with 4, 8 and 12 markers (one to three faces), with either
    refinement: truth to 1e-9."""
    sc = scenario(TUMBLE, {"pixel_sigma_px": 0.0, "type1_rate": 0.0, "type2_rate": 0.0, "refine": refine})
    truth = propagated(sc)
    m = relnav.simulate_measurements(sc, truth)
    assert m.valid.all(), f"every image should be solved, {np.sum(~m.valid)} were not"
    counts = set(np.unique(m.n_markers).tolist())
    assert {4, 8, 12} <= counts, f"the run should see one, two and three faces, saw marker counts {counts}"
    dr = float(np.max(np.abs(m.r_m - truth.x[:, 0:3])))
    dth = float(np.max(np.abs(attitude_error_scipy(m.q, truth.x[:, 6:10]))))
    assert dr < 1e-9, f"position error {dr:.3e} m should be below 1e-9"
    assert dth < 1e-9, f"attitude error {dth:.3e} rad should be below 1e-9"


def test_end_to_end_with_mujoco_truth():
    """MuJoCo truth (relnav.simulate_truth, air drafts on) through the camera with zero
    pixel noise: truth to 1e-9 wherever the target is seen, and only ``t``/``x`` are used."""
    sc = load_scenario("configs/spin_x.toml", {**NO_NOISE, "scenario.duration_s": 8.0})
    truth = relnav.simulate_truth(sc, seed=3)
    m = relnav.simulate_measurements(sc, Truth(np.asarray(truth.t), np.asarray(truth.x)), seed=3)
    v = m.valid
    assert v.sum() > 600, f"expected ~700 solved images in the first 7 s, got {v.sum()}"
    np.testing.assert_array_equal(m.t_s, truth.t, err_msg="at 100 Hz every truth sample is imaged")
    dr = float(np.max(np.abs(m.r_m[v] - truth.x[v, 0:3])))
    dth = float(np.max(np.abs(attitude_error_scipy(m.q[v], truth.x[v, 6:10]))))
    assert dr < 1e-9 and dth < 1e-9, f"errors {dr:.3e} m, {dth:.3e} rad should be below 1e-9"


# ---------------------------------------------------------------------------------------
# The solver against OpenCV
# ---------------------------------------------------------------------------------------


def noisy_frames(sigma_px: float = 0.3):
    sc = scenario(TUMBLE, {"pixel_sigma_px": sigma_px, "type1_rate": 0.0, "type2_rate": 0.0}, duration_s=3.0)
    return sc, propagated(sc)


def test_val_refinement_matches_opencv_lm():
    """relnav's batched Levenberg-Marquardt and OpenCV's solvePnPRefineLM minimise the same
    reprojection error from the same IPPE start: the poses agree to 1e-6 (OpenCV's LM stops
    on its own criteria; a few 1e-8 here) and relnav's cost is not higher."""
    sc, truth = noisy_frames()
    a = relnav.simulate_measurements(sc, truth, seed=11)
    sc_cv = scenario(TUMBLE, {"pixel_sigma_px": 0.3, "type1_rate": 0.0, "type2_rate": 0.0, "refine": "opencv"},
                     duration_s=3.0)
    b = relnav.simulate_measurements(sc_cv, truth, seed=11)
    np.testing.assert_array_equal(a.valid, b.valid)
    dr = float(np.nanmax(np.abs(a.r_m - b.r_m)))
    dth = float(np.nanmax(np.abs(attitude_error_scipy(a.q[a.valid], b.q[b.valid]))))
    assert dr < 1e-6 and dth < 1e-6, f"GN vs OpenCV LM differ by {dr:.3e} m, {dth:.3e} rad"
    worse = float(np.nanmax((a.eta2 - b.eta2) / b.eta2))
    assert worse < 1e-9, f"relnav's reprojection error should not exceed OpenCV's, relative excess {worse:.3e}"


def test_val_eta2_is_opencv_reprojection_error():
    """eta^2 is the mean squared reprojection error of the used markers: recomputed here
    with cv2.projectPoints from the reported pose and the blob positions the solver saw.
    The blobs themselves are the true projections (cv2.projectPoints of the truth) plus
    noise of the configured size."""
    sc, truth = noisy_frames()
    cam = sc.camera
    m = relnav.simulate_measurements(sc, truth, seed=5)
    r_co = cam.rot_obs_from_cam.T
    noise = []
    for i in np.flatnonzero(m.valid):
        used = np.flatnonzero(m.marker_used[i])
        pix = m.pixels_px[i, used]
        r_cb = r_co @ rot_obs_from_body(m.q[i])
        t_c = r_co @ (m.r_m[i] - cam.position_obs_m)
        img, _ = cv2.projectPoints(cam.layout.markers_b_m[used], cv2.Rodrigues(r_cb)[0], t_c, cam.camera_matrix, None)
        eta2 = float(np.mean(np.sum((img.reshape(-1, 2) - pix) ** 2, axis=1)))
        assert abs(eta2 - m.eta2[i]) <= 1e-9 * eta2, f"frame {i}: eta^2 {m.eta2[i]:.12g} vs OpenCV {eta2:.12g}"
        r_cb_true = r_co @ rot_obs_from_body(truth.x[i, 6:10])
        t_true = r_co @ (truth.x[i, 0:3] - cam.position_obs_m)
        img_true, _ = cv2.projectPoints(cam.layout.markers_b_m[used], cv2.Rodrigues(r_cb_true)[0], t_true,
                                        cam.camera_matrix, None)
        noise.append(pix - img_true.reshape(-1, 2))
    noise = np.concatenate(noise).ravel()
    assert noise.size > 2000
    sd = float(noise.std())
    # the sample standard deviation of n normals is within ~3.3 sqrt(1/(2n)) relative (p = 0.999)
    assert abs(sd / 0.3 - 1) < 3.3 / np.sqrt(2 * noise.size), f"blob noise sd {sd:.4f} px, configured 0.3 px"
    assert abs(float(noise.mean())) < 3.3 * 0.3 / np.sqrt(noise.size), f"blob noise mean {noise.mean():.4f} px"


def test_val_pose_jacobian_against_opencv_projection():
    """The analytic d(pixels)/d[dt, dtheta] against central differences of
    cv2.projectPoints with the body-frame perturbation R -> R exp(dtheta)."""
    rng = np.random.default_rng(2)
    k = scenario().camera.camera_matrix
    pts = rng.uniform(-0.1, 0.1, (6, 3))
    r = Rotation.from_rotvec(rng.normal(size=3)).as_matrix()
    t = np.array([0.05, -0.02, 1.0])
    jac = pose_jacobian(r[None], t[None], pts, k)[0]  # (6, 2, 6)

    def pix(dt, dth):
        rr = r @ Rotation.from_rotvec(dth).as_matrix()
        img, _ = cv2.projectPoints(pts, cv2.Rodrigues(rr)[0], t + dt, k, None)
        return img.reshape(-1, 2)

    h = 1e-6
    for j in range(6):
        e = np.zeros(6)
        e[j] = h
        num = (pix(e[:3], e[3:]) - pix(-e[:3], -e[3:])) / (2 * h)
        err = float(np.max(np.abs(num - jac[:, :, j])))
        scale = float(np.max(np.abs(jac[:, :, j])))
        assert err < 1e-6 * max(scale, 1.0), f"column {j}: analytic vs numeric differ by {err:.3e} (scale {scale:.3g})"


def test_refine_pose_recovers_a_perturbed_pose():
    """From a start 0.05 rad / 5 cm off, the refinement returns to the exact pose."""
    k = scenario().camera.camera_matrix
    pts = scenario().camera.layout.markers_b_m[:12]
    r_true = Rotation.from_rotvec([0.2, -0.4, 2.9]).as_matrix()
    t_true = np.array([0.02, -0.01, 1.1])
    pixels = project(r_true[None], t_true[None], pts, k)
    r0 = r_true @ Rotation.from_rotvec([0.05, -0.03, 0.02]).as_matrix()
    r, t, iters = refine_pose(r0[None], (t_true + [0.05, -0.03, 0.04])[None], np.broadcast_to(pts, (1,) + pts.shape),
                              pixels, np.ones((1, pts.shape[0])), k)
    err = float(np.linalg.norm(Rotation.from_matrix(r_true.T @ r[0]).as_rotvec()))
    assert err < 1e-10 and np.max(np.abs(t[0] - t_true)) < 1e-10, f"pose error {err:.3e} rad after {iters[0]} steps"


# ---------------------------------------------------------------------------------------
# Visibility
# ---------------------------------------------------------------------------------------


def independent_visibility(sc, truth, idx):
    """Which markers face the camera, are in front of it and inside the image, from
    scipy rotations and the pinhole equations written out here."""
    cam = sc.camera
    r_ob = rot_obs_from_body(truth.x[idx, 6:10])
    p = truth.x[idx, None, 0:3] + np.einsum("nij,kj->nki", r_ob, cam.layout.markers_b_m)
    n = np.einsum("nij,kj->nki", r_ob, cam.layout.normals_b)
    los = cam.position_obs_m - p
    cosang = np.sum(n * los, axis=2) / np.linalg.norm(los, axis=2)
    pc = (p - cam.position_obs_m) @ cam.rot_obs_from_cam  # rows: R_co (p - c)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = cam.fx_px * pc[..., 0] / pc[..., 2] + cam.cx_px
        v = cam.fy_px * pc[..., 1] / pc[..., 2] + cam.cy_px
        inside = (pc[..., 2] > 0) & (u >= -0.5) & (u <= cam.width_px - 0.5) & (v >= -0.5) & (v <= cam.height_px - 0.5)
    return cosang, inside


@pytest.mark.parametrize("case", ["paper", "tumble"])
def test_markers_facing_away_are_never_used(case):
    """Every marker given to the solver faces the camera (within max_view_angle_deg), is
    in front of it and inside the image, checked independently; markers on faces turned
    away exist in every image and none is ever used."""
    if case == "paper":
        sc = load_scenario("configs/spin_x.toml", {"camera.model": "fiducial", "camera.type2_rate": 0.0})
    else:
        sc = scenario(TUMBLE, {"type2_rate": 0.0})
    truth = propagated(sc)
    m = relnav.simulate_measurements(sc, truth, seed=1)
    idx = image_indices(truth.t, sc.camera.rate_hz)
    cosang, inside = independent_visibility(sc, truth, idx)
    used = m.marker_used
    assert used.any(), "some markers should be used"
    facing_away = cosang <= 0.0
    assert facing_away.sum(axis=1).min() >= 8, "at least two faces point away in every image"
    assert not np.any(used & facing_away), "a marker on a face turned away from the camera was used"
    limit = np.cos(np.deg2rad(sc.camera.max_view_angle_deg))
    assert np.all(cosang[used] > limit), f"used markers must be within the view angle, min cos {cosang[used].min():.3f}"
    assert np.all(inside[used]), "a used marker was outside the image or behind the camera"
    # and the converse: where a whole face is cleanly visible, it is used
    for f in range(sc.camera.layout.n_faces):
        cols = sc.camera.layout.face_markers(f)
        clean = np.all((cosang[:, cols] > limit + 1e-6) & inside[:, cols], axis=1)
        assert np.all(used[clean][:, cols]), f"face {f} was fully visible but not used in some image"


def test_face_turned_away_gives_no_measurement():
    """A single fiducial face on the body's -x side while +x faces the camera: nothing is
    seen, no measurement; spinning about z, the face is seen only while it faces the camera
    (the angle to the line of sight below 75 degrees), as predicted here in closed form."""
    a = 0.06
    face = {"normal_b": [-1.0, 0.0, 0.0], "markers_b_m": [[-0.1, a, a], [-0.1, -a, a], [-0.1, -a, -a], [-0.1, a, -a]]}
    # q = [0,0,0,1]: body +x points to observer -x, towards the camera; the face points away
    still = scenario({"v_m_s": [0.0, 0.0, 0.0], "omega_b_rad_s": [0.0, 0.0, 0.0]},
                     {"faces": [face], "type2_rate": 0.0}, duration_s=1.0)
    m = relnav.simulate_measurements(still, propagated(still))
    assert not m.valid.any(), f"a face turned away must give no measurement, got {m.valid.sum()}"
    assert not m.marker_used.any()
    # spin about body z at 1 rad/s: body -x turns towards the camera after a half turn
    spin = scenario({"v_m_s": [0.0, 0.0, 0.0], "omega_b_rad_s": [0.0, 0.0, 1.0]},
                    {"faces": [face], "type2_rate": 0.0, "pixel_sigma_px": 0.0}, duration_s=6.28)
    truth = propagated(spin)
    m = relnav.simulate_measurements(spin, truth)
    # face normal in observer axes: R(q) [-1,0,0] with q = qz(pi) ⊗ qz(t): angle from -x is t
    # ... the line of sight from the face centre to the camera: compute it here
    r_ob = rot_obs_from_body(truth.x[:, 6:10])
    centre = truth.x[:, 0:3] + r_ob @ np.array([-0.1, 0.0, 0.0])
    los = -centre / np.linalg.norm(centre, axis=1, keepdims=True)
    cos_c = np.einsum("ni,ni->n", r_ob @ np.array([-1.0, 0.0, 0.0]), los)
    # the corner markers see the camera at slightly different angles: compare away from the edges
    firm_in = cos_c > np.cos(np.deg2rad(70))
    firm_out = cos_c < np.cos(np.deg2rad(80))
    assert firm_in.sum() > 100 and firm_out.sum() > 100
    assert np.all(m.valid[firm_in]), "the face was turned towards the camera but not measured"
    assert not np.any(m.valid[firm_out]), "the face was turned away but a measurement was made"


def test_target_out_of_view_in_paper_scenario():
    """In the paper's scenario the target approaches the camera at 0.1 m/s; its markers
    leave the 640x480 image at about 0.29 m (t = 7.1 s) and it reaches the camera at t = 10 s.
    The camera stops measuring exactly when fewer than four markers of a face are inside."""
    sc = load_scenario("configs/spin_x.toml", {"camera.model": "fiducial", "camera.type2_rate": 0.0})
    truth = propagated(sc)
    m = relnav.simulate_measurements(sc, truth, seed=0)
    cosang, inside = independent_visibility(sc, truth, np.arange(truth.t.size))
    seen = np.zeros(truth.t.size, bool)
    for f in range(sc.camera.layout.n_faces):
        cols = sc.camera.layout.face_markers(f)
        ok = (cosang[:, cols] > np.cos(np.deg2rad(75))) & inside[:, cols]
        seen |= ok.sum(axis=1) >= 4
    np.testing.assert_array_equal(m.valid, seen, err_msg="valid images should be exactly those with a whole face seen")
    last = float(m.t_s[m.valid].max())
    assert 6.5 < last < 7.5, f"the last image with the target in view should be near 7.1 s, got {last}"


# ---------------------------------------------------------------------------------------
# Output layout, sign continuity, image times
# ---------------------------------------------------------------------------------------


def test_output_fields_and_nan_rows():
    sc = scenario(TUMBLE, {"type2_rate": 0.2})
    truth = propagated(sc)
    m = relnav.simulate_measurements(sc, truth, seed=4)
    n = truth.t.size
    assert m.r_m.shape == (n, 3) and m.q.shape == (n, 4) and m.cov.shape == (n, 6, 6)
    assert m.eta2.shape == (n,) and m.valid.dtype == bool and m.outlier.dtype == bool
    v = m.valid
    assert 0 < (~v).sum() < n
    for name in ("r_m", "q", "eta2", "cov"):
        a = getattr(m, name)
        assert np.all(np.isnan(a[~v])), f"{name} should be NaN on invalid rows"
        assert np.all(np.isfinite(a[v])), f"{name} should be finite on valid rows"
    assert np.all(m.n_markers[~v] == 0) and not m.marker_used[~v].any()
    np.testing.assert_allclose(np.linalg.norm(m.q[v], axis=1), 1.0, atol=1e-12)
    sym = float(np.max(np.abs(m.cov[v] - np.swapaxes(m.cov[v], 1, 2))))
    assert sym == 0.0, f"covariances should be exactly symmetric, asymmetry {sym:.3e}"
    eig = np.linalg.eigvalsh(m.cov[v])
    assert eig.min() > 0, f"covariances should be positive definite, smallest eigenvalue {eig.min():.3e}"


@pytest.mark.parametrize("model", ["fiducial", "euler", "white"])
def test_quaternion_sign_is_continuous(model):
    """The tumble takes q through w = 0 and beyond; consecutive valid measurements keep
    q · q_prev >= 0 (the truth itself is not sign-continuous in this run)."""
    sc = scenario({**TUMBLE, "omega_b_rad_s": [1.5, -1.0, 1.2]}, {"model": model, "type2_rate": 0.1}, duration_s=8.0)
    truth = propagated(sc)
    m = relnav.simulate_measurements(sc, truth, seed=2)
    q = m.q[m.valid]
    dots = np.sum(q[1:] * q[:-1], axis=1)
    assert dots.min() >= 0.0, f"sign flip between consecutive measurements, min q·q_prev = {dots.min():.3f}"
    assert np.any(q[:, 0] < 0), "the run should take the measured w negative (a real test of continuity)"


def test_image_times_rate_and_latency():
    sc = scenario(TUMBLE, {"rate_hz": 20.0, "latency_s": 0.035}, duration_s=2.0)
    truth = propagated(sc)
    m = relnav.simulate_measurements(sc, truth)
    np.testing.assert_array_equal(m.t_s, truth.t[::5], err_msg="20 Hz on a 0.01 s truth grid: every fifth sample")
    np.testing.assert_allclose(m.t_pub_s - m.t_s, 0.035, rtol=0, atol=1e-15)
    bad = scenario(TUMBLE, {"rate_hz": 30.0}, duration_s=2.0)
    with pytest.raises(ValueError, match=r"camera.rate_hz = 30.0: image time .* whole number of truth steps"):
        relnav.simulate_measurements(bad, truth)


@pytest.mark.parametrize(
    "t, x, match",
    [
        (np.zeros((3, 2)), np.zeros((3, 13)), "1-D"),
        (np.arange(3.0), np.zeros((3, 12)), r"shape \(3, 13\)"),
        (np.array([0.0, 0.02, 0.01]), np.tile([1, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0.0], (3, 1)), "increasing"),
        (np.arange(3.0), np.zeros((3, 13)), "unit quaternion"),
        (np.arange(3.0), np.full((3, 13), np.nan), "finite"),
    ],
)
def test_bad_truth_is_rejected(t, x, match):
    with pytest.raises(ValueError, match=match):
        relnav.simulate_measurements(scenario(), Truth(t, x))


def test_bad_seed_is_rejected():
    sc = scenario(duration_s=0.1)
    with pytest.raises(ValueError, match="seed"):
        relnav.simulate_measurements(sc, propagated(sc), seed=-1)


# ---------------------------------------------------------------------------------------
# Configuration
# ---------------------------------------------------------------------------------------


def test_default_camera_is_documented_geometry():
    cam = scenario().camera
    # optical axis along observer +x, image right along observer -y, image down along -z
    np.testing.assert_allclose(cam.rot_obs_from_cam, [[0, 0, 1], [-1, 0, 0], [0, -1, 0]], atol=1e-15)
    assert cam.layout.n_faces == 6 and cam.layout.n_markers == 24
    assert abs(cam.hfov_deg - 65.24) < 0.01 and abs(cam.vfov_deg - 51.28) < 0.01
    # markers lie on the faces of a 0.2 m cube, 0.12 m apart, normals outward
    np.testing.assert_allclose(np.max(np.abs(cam.layout.markers_b_m), axis=1), 0.1)
    assert np.all(np.sum(cam.layout.markers_b_m * cam.layout.normals_b, axis=1) > 0)


@pytest.mark.parametrize(
    "camera, match",
    [
        ({"model": "gaussian"}, r"camera.model = 'gaussian': expected one of 'fiducial', 'euler', 'white'"),
        ({"cx_px": 700.0}, r"camera.cx_px = 700.0: expected a principal point inside the image"),
        ({"q_obs_from_cam": [1.0, 0.0, 0.0, 0.1]}, r"camera.q_obs_from_cam = .*unit quaternion"),
        ({"pixel_sigma_px": -0.1}, r"camera.pixel_sigma_px = -0.1: expected a number >= 0.0 px"),
        ({"type1_rate": 1.5}, r"camera.type1_rate = 1.5: expected a number <= 1.0"),
        ({"max_view_angle_deg": 95.0}, r"camera.max_view_angle_deg = 95.0: expected a number <= 90.0"),
        ({"min_markers_per_face": 5}, r"camera.min_markers_per_face = 5: expected at most 4"),
        ({"model": "white", "covariance": "eta2"}, r"camera.covariance = 'eta2': expected 'pixel' with model = 'white'"),
        ({"model": "euler", "type1_mode": "spurious"}, r"camera.type1_mode = 'spurious': expected 'variance'"),
        ({"rate_hz": 0}, r"camera.rate_hz = 0: expected a positive number in Hz"),
        ({"fps": 30}, r"unknown key\(s\) camera.fps"),
        ({"faces": [{"normal_b": [1, 0, 0], "markers_b_m": [[0.1, 0, 0], [0.1, 0.1, 0], [0.1, 0, 0.1]]}]},
         r"camera.faces\[0\].markers_b_m = .*at least 4 markers"),
        ({"faces": [{"normal_b": [1, 0, 0], "markers_b_m": [[0.1, 0, 0], [0.1, 0.1, 0], [0.1, 0, 0.1], [0.11, 0.1, 0.1]]}]},
         r"camera.faces\[0\].markers_b_m = .*coplanar markers \(one is 0.0025\d* m off"),
        ({"faces": [{"normal_b": [-1, 0, 0], "markers_b_m": [[0.1, 0, 0], [0.1, 0.1, 0], [0.1, 0, 0.1], [0.1, 0.1, 0.1]]}]},
         r"camera.faces\[0\].normal_b = \[-1.0, 0.0, 0.0\]: expected an outward normal"),
        ({"faces": [{"normal_b": [0, 1, 0], "markers_b_m": [[0.1, 0, 0], [0.1, 0.1, 0], [0.1, 0, 0.1], [0.1, 0.1, 0.1]]}]},
         r"camera.faces\[0\].normal_b = .*perpendicular to the plane"),
        ({"faces": [{"normal_b": [1, 0, 0]}]}, r"missing required key camera.faces\[0\].markers_b_m"),
    ],
)
def test_bad_camera_config_names_the_key(camera, match):
    with pytest.raises(ConfigError, match=match):
        scenario(camera=camera)


def test_camera_override_from_the_command_line_syntax():
    """--set camera.model=white style overrides reach the camera section and are validated."""
    sc = load_scenario("configs/spin_x.toml", {"camera.model": "white", "camera.rate_hz": "50"})
    assert sc.camera.model == "white" and sc.camera.rate_hz == 50.0
    with pytest.raises(ConfigError, match="camera.rate_hz"):
        load_scenario("configs/spin_x.toml", {"camera.rate_hz": "-5"})
