"""Camera measurements of the target's pose (the paper's sections 4 and 7).

A pinhole camera fixed on the inertially still observer takes images of the target at
``rate_hz``. Each image gives a pose measurement: position ``r_m`` of the target's centre
of mass in observer axes, attitude ``q`` (``q_obs_from_body``, scalar first), the mean
squared reprojection error ``eta2`` and a covariance on ``[position (m), attitude error
(rad)]``. The attitude error is, by default (``covariance_frame = "observer"``), an
observer-axes rotation vector ``dtheta_o`` with ``q_true = exp(dtheta_o) ⊗ q_meas``: the
frame a real camera knows, so the covariance does not depend on the noise draw, and the
filters rotate it into their body-axes error with their own predicted attitude. The old
``covariance_frame = "measured_body"`` (``q_true = q_meas ⊗ exp(dtheta_b)``, rotated into
body axes with the *noisy measured* attitude) is kept as a labelled artefact for the
decomposition in the README. Four noise models (``[camera] model``):

``fiducial`` (default)
    The hardware chain: project the visible markers (:mod:`relnav.fiducials`), add
    Gaussian pixel noise, solve the exterior orientation problem with OpenCV's planar
    IPPE solver, refine by least squares on all used markers, report the refined pose,
    its ``eta2`` and the first-order covariance ``sigma^2 (J^T J)^-1``. The non-Gaussian
    attitude noise the paper describes comes out of the geometry here; it is not put in.
``euler``
    The paper's model (eqs. 66-68, 85): pixel noise ``w`` over a marker baseline of ``d``
    pixels gives an in-plane angle ``w / d`` about the line of sight and out-of-plane
    angles ``sign(w) sqrt(2 |w| / d)`` on the second and third 1-2-3 Euler angles.
``white``
    The paper's simplified case (section 8.3): additive Gaussian noise on the position
    and on the attitude (a rotation vector).
``student_t``
    Beyond the paper (issue 19): the ``white`` model's 6-vector error made multivariate
    Student-t with ``student_t_dof`` = ν > 2 degrees of freedom and one shared scale per
    image (a bad image degrades the whole pose), ``white_sigma_*`` its standard deviations.

Type I errors (``type1_rate``): the paper's emulation multiplies the variance of the pose
noise by ``type1_variance_factor`` (5) about 5 % of the time (``euler``, ``white``: the
position error and the attitude rotation vector exactly; ``fiducial``: the pixel noise,
so the pose noise to first order); with ``fiducial`` and
``type1_mode = "spurious"`` one marker's detection is replaced by a false blob instead.
Type II errors (``type2_rate``): a missed detection, no measurement (``valid`` False).

All randomness comes from one seed through independent streams
(``numpy.random.SeedSequence(seed, spawn_key=(CAMERA_STREAM, i))``), so a seed reproduces
the measurements bit for bit, and changing a rate does not change the pixel noise of the
other frames.

See ``docs/camera.md`` for the camera model, frames, defaults and the reasons for them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import cv2
import numpy as np

from relnav.cov_floor import COV_FLOOR_ATTITUDE_RAD, COV_FLOOR_POSITION_M, floor_covariance
from relnav.fiducials import FiducialLayout, observe
from relnav.quat import (
    attitude_error,
    quat_conj,
    quat_from_euler123,
    quat_from_matrix,
    quat_from_rotvec,
    quat_mul,
    rotation_matrix,
    rotvec_from_quat,
    sign_continuous,
)

__all__ = ["Measurements", "simulate_measurements", "attitude_error", "image_indices", "project",
           "pose_jacobian", "refine_pose", "floor_covariance", "COV_FLOOR_POSITION_M", "COV_FLOOR_ATTITUDE_RAD"]

if TYPE_CHECKING:
    from relnav.scenario import Camera, Scenario

#: Gauss-Newton / Levenberg-Marquardt refinement: stop when every step is below this (m, rad).
REFINE_STEP_TOL = 1e-9
REFINE_MAX_ITER = 100
#: OpenCV's LM refinement when ``refine = "opencv"``: as tight as doubles allow.
OPENCV_LM_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 100, 1e-15)
#: Spawn key of the camera's random streams, ``SeedSequence(seed, spawn_key=(CAMERA_STREAM, i))``
#: for i = Type I, Type II, pixel noise, spurious blobs, and (``student_t``) the per-image
#: precision ``STUDENT_T_STREAM``: independent of the truth's air drafts
#: (``relnav.truth.DRAFT_STREAM``) drawn from the same seed.
CAMERA_STREAM = 0xCA3E7A
#: The ``student_t`` model's stream of per-image precisions (``spawn_key=(CAMERA_STREAM, 4)``).
STUDENT_T_STREAM = 4
#: Image times must land on a truth sample to within this fraction of the image period.
TIME_MATCH_TOL = 1e-9
class Truth(Protocol):
    """Anything with ``t`` (N,) in seconds and ``x`` (N, 13) = ``[r, v, q(w,x,y,z), omega_b]``."""

    @property
    def t(self) -> np.ndarray: ...
    @property
    def x(self) -> np.ndarray: ...


@dataclass(frozen=True)
class Measurements:
    """``M`` camera measurements, one per image. Rows where ``valid`` is False are NaN."""

    #: (M,) image times (s): the truth sample the image shows
    t_s: np.ndarray
    #: (M,) times the measurement is published, ``t_s + latency_s + U(0, latency_jitter_s)``
    #: (s); with jitter, images may be delivered out of image-time order
    t_pub_s: np.ndarray
    #: (M, 3) measured position of the target's centre of mass, observer axes (m)
    r_m: np.ndarray
    #: (M, 4) measured ``q_obs_from_body``, scalar first, sign-continuous between valid rows
    q: np.ndarray
    #: (M,) a measurement exists (False: Type II dropout, or the target not seen / not solved)
    valid: np.ndarray
    #: (M,) a Type I error was injected into this image (only images with a detection,
    #: never a dropout). Such an image is ``valid`` unless its pose is rejected (behind the
    #: camera or degenerate: rare, and only seen with ``type1_mode = "spurious"``)
    outlier: np.ndarray
    #: (M,) a Type II error (missed detection) was injected
    dropout: np.ndarray
    #: (M,) mean squared reprojection error over the used markers (px^2); NaN for the
    #: ``euler`` and ``white`` models, which solve no image
    eta2: np.ndarray
    #: (M, 6, 6) covariance the filters should use: of the error ``[r_true - r_meas (m),
    #: dtheta (rad)]``; ``cov_frame`` says which attitude error: ``"observer"``:
    #: ``q_true = exp(dtheta_o) ⊗ q_meas`` (observer axes); ``"body"``: ``q_true = q_meas ⊗
    #: exp(dtheta_b)`` (body axes of the measured attitude). The same matrix is the
    #: covariance of ``[r_meas - r_true, -dtheta]``, i.e. of the noise in a filter residual
    cov: np.ndarray
    #: (M,) number of markers given to the pose solver (0 for ``euler``/``white`` and dropouts)
    n_markers: np.ndarray
    #: (M, K) which markers were given to the solver (K = markers in the layout)
    marker_used: np.ndarray
    #: (M, K, 2) the detected blob positions ``(u, v)`` given to the solver, noise (and a
    #: spurious blob) included (px); NaN where a marker was not used
    pixels_px: np.ndarray
    #: the noise model that made these measurements
    model: str
    #: the frame of ``cov``'s attitude block, ``"observer"`` or ``"body"`` (``run_filter``'s
    #: ``attitude_cov_frame``)
    cov_frame: str = "observer"

    def __len__(self) -> int:
        return int(self.t_s.shape[0])


# ---------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------


def _skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (..., 3, 3) of (..., 3) vectors: ``skew(a) b = a x b``."""
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    return np.stack(
        [np.stack([z, -w, y], -1), np.stack([w, z, -x], -1), np.stack([-y, x, z], -1)], axis=-2
    )


def _rot_exp(phi: np.ndarray) -> np.ndarray:
    """Rotation matrices of rotation vectors (..., 3) (Rodrigues' formula)."""
    return rotation_matrix(quat_from_rotvec(phi))


# ---------------------------------------------------------------------------------------
# Pinhole projection, its Jacobian, and the pose refinement
# ---------------------------------------------------------------------------------------


def _points_cam(rot_cam_from_body: np.ndarray, t_cam_m: np.ndarray, points_b_m: np.ndarray) -> np.ndarray:
    """``X_c = R_cb m + t`` (S, P, 3) for body points (S, P, 3) or (P, 3)."""
    return np.matmul(points_b_m, np.swapaxes(rot_cam_from_body, 1, 2)) + t_cam_m[:, None, :]


def project(rot_cam_from_body: np.ndarray, t_cam_m: np.ndarray, points_b_m: np.ndarray, k: np.ndarray) -> np.ndarray:
    """Pixels (S, P, 2) of body points (S, P, 3) or (P, 3) for S poses ``X_c = R_cb m + t``
    (pinhole, no distortion: ``u = fx X/Z + cx``, ``v = fy Y/Z + cy``)."""
    xc = _points_cam(rot_cam_from_body, t_cam_m, points_b_m)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = k[0, 0] * xc[..., 0] / xc[..., 2] + k[0, 2]
        v = k[1, 1] * xc[..., 1] / xc[..., 2] + k[1, 2]
    return np.stack([u, v], axis=-1)


def pose_jacobian(rot_cam_from_body: np.ndarray, t_cam_m: np.ndarray, points_b_m: np.ndarray, k: np.ndarray) -> np.ndarray:
    """d(pixels)/d[dt_cam, dtheta_body] (S, P, 2, 6) for the perturbation
    ``R_cb -> R_cb exp(dtheta)``, ``t -> t + dt`` (``dtheta`` in body axes, as the filters'
    attitude error): ``dX_c/dt = I``, ``dX_c/dtheta = -R_cb [m x]``."""
    xc = _points_cam(rot_cam_from_body, t_cam_m, points_b_m)
    x, y, z = xc[..., 0], xc[..., 1], xc[..., 2]
    fx, fy = k[0, 0], k[1, 1]
    zero = np.zeros_like(z)
    with np.errstate(divide="ignore", invalid="ignore"):
        # d(u, v)/dX_c
        a = np.stack(
            [np.stack([fx / z, zero, -fx * x / z**2], -1), np.stack([zero, fy / z, -fy * y / z**2], -1)], axis=-2
        )
        dx_dth = -np.matmul(rot_cam_from_body[:, None, :, :], _skew(points_b_m))
        return np.concatenate([a, np.matmul(a, dx_dth)], axis=-1)


def _normal_equations(jac: np.ndarray, e: np.ndarray, weight: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``H = J^T W J`` (S, 6, 6) and ``g = J^T W e`` (S, 6); W = diag(weight) per point."""
    sw = np.sqrt(weight)
    s, p = weight.shape
    jw = (jac * sw[:, :, None, None]).reshape(s, 2 * p, 6)
    ew = (e * sw[:, :, None]).reshape(s, 2 * p, 1)
    jt = np.swapaxes(jw, 1, 2)
    return jt @ jw, (jt @ ew)[..., 0]


def refine_pose(
    rot_cam_from_body: np.ndarray,
    t_cam_m: np.ndarray,
    points_b_m: np.ndarray,
    pixels: np.ndarray,
    weight: np.ndarray,
    k: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares pose refinement of S frames at once (Levenberg-Marquardt).

    Minimises ``sum_i w_i |pixels_i - project(R, t, m_i)|^2`` over ``(R, t)`` from the
    given start, with the step ``[dt, dtheta]`` of :func:`pose_jacobian` and a damping
    ``lam diag(H)`` that is relaxed ten-fold after an accepted step and raised ten-fold
    after a rejected one. ``points_b_m`` (S, P, 3) and ``pixels`` (S, P, 2) hold each
    frame's markers, ``weight`` (S, P) is 1 for a used marker and 0 for padding.
    A frame stops when a step changes its pose by less than ``REFINE_STEP_TOL`` (m, rad).
    Returns ``(R, t, iterations)``.
    """
    r = rot_cam_from_body.copy()
    t = t_cam_m.copy()
    s = r.shape[0]
    lam = np.full(s, 1e-6)
    active = np.ones(s, bool)
    iters = np.zeros(s, int)

    def residual(rr: np.ndarray, tt: np.ndarray, pts: np.ndarray, px: np.ndarray, ww: np.ndarray) -> np.ndarray:
        # padding may sit anywhere (even behind the camera): zero it instead of weighting a NaN
        return np.where(ww[..., None] > 0, px - project(rr, tt, pts, k), 0.0)

    def cost(rr: np.ndarray, tt: np.ndarray, pts: np.ndarray, px: np.ndarray, ww: np.ndarray) -> np.ndarray:
        e = residual(rr, tt, pts, px, ww)
        return np.einsum("sk,ska,ska->s", ww, e, e)

    c = cost(r, t, points_b_m, pixels, weight)
    for _ in range(REFINE_MAX_ITER):
        if not np.any(active):
            break
        ia = np.flatnonzero(active)
        ra, ta, pa, xa, wa = r[ia], t[ia], points_b_m[ia], pixels[ia], weight[ia]
        e = residual(ra, ta, pa, xa, wa)
        jac = np.where(wa[..., None, None] > 0, pose_jacobian(ra, ta, pa, k), 0.0)
        # (J^T W J + lam diag(J^T W J)) delta = J^T W e
        h, g = _normal_equations(jac, e, wa)
        hd = h + lam[ia, None, None] * (np.eye(6) * np.diagonal(h, axis1=1, axis2=2)[:, None, :])
        delta = np.linalg.solve(hd, g[..., None])[..., 0]
        r_new = ra @ _rot_exp(delta[:, 3:])
        t_new = ta + delta[:, :3]
        c_new = cost(r_new, t_new, pa, xa, wa)
        ok = c_new <= c[ia]
        r[ia[ok]], t[ia[ok]], c[ia[ok]] = r_new[ok], t_new[ok], c_new[ok]
        lam[ia] = np.where(ok, lam[ia] * 0.1, lam[ia] * 10.0)
        lam[ia] = np.clip(lam[ia], 1e-12, None)
        iters[ia] += 1
        step = np.max(np.abs(delta), axis=1)
        # done: a step too small to matter (accepted or not), or damping so large nothing moves
        done = (step < REFINE_STEP_TOL) | (lam[ia] > 1e12)
        active[ia[done]] = False
    # re-orthonormalise (products of exp steps drift at the 1e-16 level)
    u, _, vt = np.linalg.svd(r)
    return u @ vt, t, iters


# ---------------------------------------------------------------------------------------
# Truth sampling
# ---------------------------------------------------------------------------------------


def _check_truth(truth: Any) -> tuple[np.ndarray, np.ndarray]:
    try:
        t = np.asarray(truth.t, dtype=float)
        x = np.asarray(truth.x, dtype=float)
    except AttributeError:
        raise ValueError("truth must have arrays t (N,) and x (N, 13)") from None
    if t.ndim != 1 or t.size == 0:
        raise ValueError(f"truth.t must be a non-empty 1-D array of times, got shape {t.shape}")
    if x.shape != (t.size, 13):
        raise ValueError(f"truth.x must have shape ({t.size}, 13) to match truth.t, got {x.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x))):
        raise ValueError("truth.t and truth.x must be finite")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise ValueError("truth.t must be strictly increasing")
    qn = np.linalg.norm(x[:, 6:10], axis=1)
    if np.any(np.abs(qn - 1.0) > 1e-6):
        i = int(np.argmax(np.abs(qn - 1.0)))
        raise ValueError(f"truth.x[{i}, 6:10] is not a unit quaternion (norm {qn[i]:.9g})")
    return t, x


def image_indices(t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Indices of the truth samples the images show: ``t0, t0 + 1/rate, ...`` up to the end.

    Every image time must coincide with a truth sample (to ``TIME_MATCH_TOL`` of the image
    period), so that a measurement is of the exact state at its time stamp; otherwise
    ``ValueError`` (choose a rate whose period is a whole number of truth steps).
    """
    period = 1.0 / rate_hz
    n = int(math.floor((t[-1] - t[0]) / period * (1 + 1e-12) + 1e-9)) + 1
    wanted = t[0] + np.arange(n) * period
    j = np.clip(np.searchsorted(t, wanted), 1, max(t.size - 1, 1))
    j = np.where(np.abs(t[j - 1] - wanted) <= np.abs(t[np.minimum(j, t.size - 1)] - wanted), j - 1, j)
    j = np.minimum(j, t.size - 1)
    miss = np.abs(t[j] - wanted) > TIME_MATCH_TOL * period
    if np.any(miss):
        i = int(np.flatnonzero(miss)[0])
        raise ValueError(
            f"camera.rate_hz = {rate_hz}: image time {wanted[i]:.9g} s falls between truth samples "
            f"(nearest {t[j[i]]:.9g} s); the image period 1/rate_hz must be a whole number of truth steps"
        )
    return j


# ---------------------------------------------------------------------------------------
# The noise models
# ---------------------------------------------------------------------------------------


@dataclass
class _Draws:
    """Every random number one run uses, drawn up front from independent streams."""

    type1: np.ndarray  # (M,) uniform
    type2: np.ndarray  # (M,) uniform
    noise: np.ndarray  # model-specific standard normals
    spurious: np.ndarray  # (M, 3) uniform: which marker, blob u, blob v


def _draws(seed: int, m: int, noise_shape: tuple[int, ...]) -> _Draws:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r}: expected a non-negative integer")
    g1, g2, gn, gs = (
        np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(CAMERA_STREAM, i))) for i in range(4)
    )
    return _Draws(g1.random(m), g2.random(m), gn.standard_normal((m,) + noise_shape), gs.random((m, 3)))


def _jitter(seed: int, m: int) -> np.ndarray:
    """(m,) uniform draws in [0, 1) for the delivery jitter, from a stream of their own (the
    other draws do not change with ``latency_jitter_s``)."""
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(CAMERA_STREAM, 4))).random(m)


def simulate_measurements(scenario: "Scenario", truth: Truth, seed: int = 0) -> Measurements:
    """Camera measurements of ``truth`` (``t`` (N,), ``x`` (N, 13)) with ``scenario.camera``.

    Images are taken at ``camera.rate_hz`` starting at ``truth.t[0]``; each shows the truth
    sample at its time stamp (see :func:`image_indices`). ``seed`` reproduces the result
    exactly.
    """
    cam = scenario.camera
    t, x = _check_truth(truth)
    idx = image_indices(t, cam.rate_hz)
    ts, xs = t[idx], x[idx]
    xs = xs.copy()
    xs[:, 6:10] /= np.linalg.norm(xs[:, 6:10], axis=1, keepdims=True)
    m = ts.size
    k_markers = cam.layout.n_markers
    if cam.model == "fiducial":
        d = _draws(seed, m, (k_markers, 2))
        out = _fiducial(cam, xs, d)
    elif cam.model == "euler":
        d = _draws(seed, m, (6,))
        out = _euler(cam, xs, d)
    elif cam.model == "white":
        d = _draws(seed, m, (6,))
        out = _white(cam, xs, d)
    elif cam.model == "student_t":
        d = _draws(seed, m, (6,))
        out = _white(cam, xs, d, _student_t_scales(seed, m, cam.student_t_dof))
    else:  # guarded by the config loader
        raise ValueError(f"camera.model = {cam.model!r}: expected 'fiducial', 'euler', 'white' or 'student_t'")
    r, q, valid, outlier, dropout, eta2, cov, n_used, used, pixels = out
    cov = floor_covariance(cov)
    if cam.flip_180_window_s is not None:
        # the fault of [camera] flip_180_window_s: a half turn about the optical axis
        lo, hi = cam.flip_180_window_s
        flip = (ts >= lo) & (ts < hi)
        half_turn = np.r_[0.0, cam.rot_obs_from_cam[:, 2]]  # quaternion of pi about camera z
        q[flip] = quat_mul(np.broadcast_to(half_turn, q[flip].shape), q[flip])
    q = sign_continuous(q, valid)
    nan = ~valid
    r[nan] = np.nan
    q[nan] = np.nan
    eta2[nan] = np.nan
    cov[nan] = np.nan
    return Measurements(
        t_s=ts,
        t_pub_s=ts + cam.latency_s + cam.latency_jitter_s * _jitter(seed, m),
        r_m=r,
        q=q,
        valid=valid,
        outlier=outlier,
        dropout=dropout,
        eta2=eta2,
        cov=cov,
        n_markers=n_used,
        marker_used=used,
        pixels_px=pixels,
        model=cam.model,
        cov_frame="observer" if cam.covariance_frame == "observer" else "body",
    )


def _type1_scale(cam: "Camera", d: _Draws) -> tuple[np.ndarray, np.ndarray]:
    """Which frames carry a Type I error, and the noise standard-deviation factor
    ``sqrt(type1_variance_factor)`` there (``type1_mode = "variance"``): of the pixel noise
    (``fiducial``), of the pose noise (``euler``: position and the attitude rotation vector;
    ``white``)."""
    is_type1 = d.type1 < cam.type1_rate
    scale = np.where(is_type1 & (cam.type1_mode == "variance"), math.sqrt(cam.type1_variance_factor), 1.0)
    return is_type1, scale


#: What a camera model returns, one row per image: ``r`` (M, 3), ``q`` (M, 4), ``valid``,
#: ``outlier``, ``dropout`` (M,) bool, ``eta2`` (M,), ``cov`` (M, 6, 6), markers used (M,) int,
#: ``marker_used`` (M, K) bool, ``pixels`` (M, K, 2).
_ModelOutput = tuple[
    np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray
]


def _fiducial(cam: "Camera", xs: np.ndarray, d: _Draws) -> _ModelOutput:
    layout: FiducialLayout = cam.layout
    m = xs.shape[0]
    kmat = cam.camera_matrix
    r_oc = cam.rot_obs_from_cam
    r_ob = rotation_matrix(xs[:, 6:10])
    views = observe(
        layout,
        xs[:, 0:3],
        r_ob,
        position_obs_m=cam.position_obs_m,
        rot_obs_from_cam=r_oc,
        camera_matrix=kmat,
        width_px=cam.width_px,
        height_px=cam.height_px,
        max_view_angle_deg=cam.max_view_angle_deg,
        min_markers_per_face=cam.min_markers_per_face,
    )
    dropout = d.type2 < cam.type2_rate
    is_type1, scale = _type1_scale(cam, d)
    used = views.used & ~dropout[:, None]
    n_used = used.sum(axis=1)
    # the detected blobs: true pixels plus Gaussian noise (x sqrt(5) on a Type I frame)
    pix = views.pixels + (cam.pixel_sigma_px * scale)[:, None, None] * d.noise
    if cam.type1_mode == "spurious":
        _inject_spurious(cam, pix, views.pixels, used, is_type1 & (n_used > 0), d.spurious)
    pix = np.where(used[..., None], pix, 0.0)

    # each frame with a detected face is solved; its used markers gathered to the front
    # (padding repeats a used marker with weight 0)
    pts = layout.markers_b_m
    solve = np.flatnonzero(n_used >= 4)
    used_s = used[solve]
    width = int(used_s.sum(axis=1).max()) if solve.size else 4
    order = np.argsort(~used_s, axis=1, kind="stable")[:, :width]
    w = np.take_along_axis(used_s, order, axis=1).astype(float)
    order = np.where(w > 0, order, order[:, :1])
    pts_s = pts[order]
    pix_s = np.take_along_axis(pix[solve], order[..., None], axis=1)

    # initial pose: OpenCV's IPPE on the detected faces, the best candidate over all markers
    r_cb0, t0, ok = _ippe_start(layout, pts, pix[solve], used_s, pts_s, pix_s, w, kmat)
    solve, r_cb0, t0, w, pts_s, pix_s = solve[ok], r_cb0[ok], t0[ok], w[ok], pts_s[ok], pix_s[ok]
    if cam.refine == "opencv":
        r_cb, t_c = _refine_opencv(pts_s, pix_s, w, kmat, r_cb0, t0)
    else:
        r_cb, t_c, _ = refine_pose(r_cb0, t0, pts_s, pix_s, w, kmat)

    # a solution must put every used marker in front of the camera
    depth = _points_cam(r_cb, t_c, pts_s)[..., 2]
    good = np.all((depth > 0) | (w == 0), axis=1) & np.all(np.isfinite(t_c), axis=1)
    solve, r_cb, t_c, w, pts_s, pix_s = solve[good], r_cb[good], t_c[good], w[good], pts_s[good], pix_s[good]

    # eta^2: mean squared reprojection error over the used markers (px^2)
    e = np.where(w[..., None] > 0, pix_s - project(r_cb, t_c, pts_s, kmat), 0.0)
    n_pts = w.sum(axis=1)
    sse = np.einsum("sk,ska,ska->s", w, e, e)
    eta2_s = sse / n_pts
    # covariance, first order: cov[dt, dtheta] = sigma^2 (J^T J)^-1 at the estimate
    jac = np.where(w[..., None, None] > 0, pose_jacobian(r_cb, t_c, pts_s, kmat), 0.0)
    info, _ = _normal_equations(jac, e, w)
    sigma2 = _pixel_variance(cam, sse, n_pts)
    cov_c = sigma2[:, None, None] * _inverse_or_nan(info)
    # to [r_obs, dtheta]: dr_obs = R_oc dt_cam; the attitude error as solved is a body-axes
    # rotation (R_cb -> R_cb exp(dtheta_b)). "observer": dtheta_o = R_oc R_cb dtheta_b, the
    # same as sigma^2 (J_c^T J_c)^-1 with J_c the Jacobian on a camera-axes rotation at the
    # solution, mapped by the calibrated R_oc; "measured_body": left in the measured body axes
    tmat = np.zeros((len(solve), 6, 6))
    tmat[:, :3, :3] = r_oc
    tmat[:, 3:, 3:] = r_oc @ r_cb if cam.covariance_frame == "observer" else np.eye(3)
    cov_s = tmat @ cov_c @ np.swapaxes(tmat, 1, 2)
    cov_s = 0.5 * (cov_s + np.swapaxes(cov_s, 1, 2))
    # a degenerate view (no information on some pose direction) gives no measurement
    good = np.all(np.isfinite(cov_s), axis=(1, 2))
    solve, r_cb, t_c, eta2_s, cov_s = solve[good], r_cb[good], t_c[good], eta2_s[good], cov_s[good]

    r = np.full((m, 3), np.nan)
    q = np.full((m, 4), np.nan)
    eta2 = np.full(m, np.nan)
    cov = np.full((m, 6, 6), np.nan)
    r[solve] = cam.position_obs_m + t_c @ r_oc.T
    q[solve] = quat_mul(cam.q_obs_from_cam, quat_from_matrix(r_cb))
    eta2[solve] = eta2_s
    cov[solve] = cov_s
    valid = np.zeros(m, bool)
    valid[solve] = True
    used &= valid[:, None]
    pixels = np.where(used[..., None], pix, np.nan)
    # Type I errors exist in images with a detected face (a solve may still fail)
    outlier = is_type1 & (n_used >= 4)
    return r, q, valid, outlier, dropout, eta2, cov, np.where(valid, n_used, 0), used, pixels


def _inverse_or_nan(h: np.ndarray) -> np.ndarray:
    """Inverses of (S, 6, 6) information matrices; NaN for a numerically singular one."""
    out = np.full_like(h, np.nan)
    scale = np.max(np.abs(h), axis=(1, 2))
    cond_ok = np.linalg.cond(h) < 1e14 if h.shape[0] else np.zeros(0, bool)
    ok = cond_ok & (scale > 0)
    if np.any(ok):
        out[ok] = np.linalg.inv(h[ok])
    return out


def _pixel_variance(cam: "Camera", sse: np.ndarray, n_pts: np.ndarray) -> np.ndarray:
    """The per-coordinate pixel variance that scales the covariance (``[camera] covariance``).

    ``pixel``: the configured ``pixel_sigma_px^2``. ``eta2``: the a-posteriori estimate
    from the residuals, ``sum |e|^2 / (2N - 6) = eta^2 N / (2N - 6)`` (2N coordinates,
    6 pose parameters), the paper's "R is a function of eta^2". ``max``: the larger.
    """
    nominal = np.full(sse.shape, cam.pixel_sigma_px**2)
    if cam.covariance == "pixel":
        return nominal
    post = sse / (2.0 * n_pts - 6.0)
    if cam.covariance == "eta2":
        return post
    return np.maximum(nominal, post)


def _detected_faces(layout: FiducialLayout, used: np.ndarray) -> np.ndarray:
    """(S, F) bool: which faces have at least four used markers in each frame."""
    return np.stack([used[:, layout.face_markers(f)].sum(axis=1) >= 4 for f in range(layout.n_faces)], axis=1)


def _ippe_start(
    layout: FiducialLayout, pts: np.ndarray, pix: np.ndarray, used: np.ndarray, pts_s: np.ndarray, pix_s: np.ndarray,
    w: np.ndarray, kmat: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Start poses from OpenCV: ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE)`` on every
    detected face gives two poses each (the planar ambiguity). Of all candidates, keep the
    one with the smallest reprojection error over *all* used markers among those that put
    every used marker in front of the camera (a false blob can make a face's homography
    fold the pose behind the camera; another face then still gives a sound start). If no
    candidate is in front, or IPPE fails, ``SOLVEPNP_SQPNP`` on all used markers is tried.
    Returns ``(R_cb, t_cam, ok)``."""
    s = used.shape[0]
    faces = _detected_faces(layout, used)
    n_cand = 2 * max(int(faces.sum(axis=1).max()) if s else 1, 1) + 1  # + the SQPNP slot
    rv = np.zeros((s, n_cand, 3))
    tv = np.zeros((s, n_cand, 3))
    have = np.zeros((s, n_cand), bool)
    for n in range(s):
        c = 0
        for f in np.flatnonzero(faces[n]):
            cols = layout.face_markers(int(f))
            cols = cols[used[n, cols]]
            try:
                k, rvecs, tvecs, _ = cv2.solvePnPGeneric(
                    pts[cols].reshape(-1, 1, 3), pix[n, cols].reshape(-1, 1, 2), kmat, None, flags=cv2.SOLVEPNP_IPPE
                )
            except cv2.error:
                k = 0
            for j in range(min(k, 2)):
                rv[n, c], tv[n, c] = rvecs[j].reshape(3), tvecs[j].reshape(3)
                have[n, c] = bool(np.all(np.isfinite(rv[n, c])) and np.all(np.isfinite(tv[n, c])))
                c += 1
    rot = _rot_exp(np.where(have[..., None], rv, 0.0))  # OpenCV's rvec: rotation vector of R_cb
    err = _candidate_errors(rot, tv, have, pts_s, pix_s, w, kmat)
    # OpenCV's IPPE returns NaN for some exactly symmetric images (a face turned about an
    # image axis, noise-free), and no start may be in front: then SQPNP on all used markers
    for n in np.flatnonzero(~np.any(np.isfinite(err), axis=1)).tolist():
        allc = np.flatnonzero(used[n])
        try:
            found, rvec, tvec = cv2.solvePnP(
                pts[allc].reshape(-1, 1, 3), pix[n, allc].reshape(-1, 1, 2), kmat, None, flags=cv2.SOLVEPNP_SQPNP
            )
        except cv2.error:
            found = False
        if found and np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec)):
            rot[n, -1], tv[n, -1], have[n, -1] = _rot_exp(rvec.reshape(3)), tvec.reshape(3), True
            err[n] = _candidate_errors(rot[n : n + 1], tv[n : n + 1], have[n : n + 1], pts_s[n : n + 1],
                                       pix_s[n : n + 1], w[n : n + 1], kmat)[0]
    ok = np.any(np.isfinite(err), axis=1)
    pick = np.argmin(np.where(np.isfinite(err), err, np.inf), axis=1)
    return rot[np.arange(s), pick], tv[np.arange(s), pick], ok


def _candidate_errors(
    rot: np.ndarray, tv: np.ndarray, have: np.ndarray, pts_s: np.ndarray, pix_s: np.ndarray, w: np.ndarray, kmat: np.ndarray
) -> np.ndarray:
    """(S, C) sum of squared reprojection errors of each candidate pose over the used
    markers; inf for a missing candidate or one that puts a used marker behind the camera."""
    s, c = have.shape
    err = np.full((s, c), np.inf)
    for j in range(c):
        depth = _points_cam(rot[:, j], tv[:, j], pts_s)[..., 2]
        front = have[:, j] & np.all((depth > 0) | (w == 0), axis=1)
        e = np.where(w[..., None] > 0, pix_s - project(rot[:, j], tv[:, j], pts_s, kmat), 0.0)
        err[:, j] = np.where(front, np.einsum("sk,ska,ska->s", w, e, e), np.inf)
    return err


def _refine_opencv(
    pts_s: np.ndarray, pix_s: np.ndarray, w: np.ndarray, kmat: np.ndarray, r_cb0: np.ndarray, t0: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``refine = "opencv"``: ``cv2.solvePnPRefineLM`` per frame (slower, same minimum)."""
    r_cb = np.empty_like(r_cb0)
    t_c = np.empty_like(t0)
    for n in range(r_cb0.shape[0]):
        cols = np.flatnonzero(w[n] > 0)
        rvec = cv2.Rodrigues(r_cb0[n])[0]
        tvec = t0[n].reshape(3, 1).copy()
        rvec, tvec = cv2.solvePnPRefineLM(
            pts_s[n, cols].reshape(-1, 1, 3), pix_s[n, cols].reshape(-1, 1, 2), kmat, None, rvec, tvec,
            OPENCV_LM_CRITERIA,
        )
        r_cb[n] = cv2.Rodrigues(rvec)[0]
        t_c[n] = tvec.reshape(3)
    return r_cb, t_c


def _inject_spurious(
    cam: "Camera", pix: np.ndarray, true_pix: np.ndarray, used: np.ndarray, frames: np.ndarray, u3: np.ndarray
) -> None:
    """Type I with ``type1_mode = "spurious"``: in each chosen frame one used marker's
    detection is replaced by a false blob, uniform over the box of the used markers' image
    positions widened by half its size on every side (clipped to the image): a reflection
    or a bright spot on the target taken for that marker."""
    for i in np.flatnonzero(frames):
        cols = np.flatnonzero(used[i])
        j = cols[min(int(u3[i, 0] * cols.size), cols.size - 1)]
        lo = true_pix[i, cols].min(axis=0)
        hi = true_pix[i, cols].max(axis=0)
        pad = 0.5 * (hi - lo)
        lo = np.maximum(lo - pad, -0.5)
        hi = np.minimum(hi + pad, np.array([cam.width_px - 0.5, cam.height_px - 0.5]))
        pix[i, j] = lo + u3[i, 1:] * (hi - lo)


def _los_frame(cam: "Camera") -> np.ndarray:
    """``R_obs_from_L`` of the line-of-sight frame L = (camera z, camera x, camera y): its
    first axis is the optical axis, so the paper's first Euler angle is the in-plane roll
    and the second and third are the out-of-plane tilts. With the default camera (looking
    along observer +x) L is observer x, -y, -z: the paper's axes up to signs."""
    perm = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])  # L coords -> cam coords
    return cam.rot_obs_from_cam @ perm


def _euler(cam: "Camera", xs: np.ndarray, d: _Draws) -> _ModelOutput:
    """The paper's model, eqs. (66)-(68) and (85).

    With pixel noise ``w ~ N(0, s^2)`` on a fiducial baseline of ``d`` pixels
    (``d = f * euler_baseline_m / range``): a tilt ``theta`` out of the image plane
    shortens the baseline to ``d cos(theta)``, so ``cos(theta_w) = (d - w) / d`` (66),
    ``1 - theta_w^2 / 2 = 1 - w / d`` (67), ``theta_w = sqrt(2 w / d)`` (68). The sign of
    ``w`` gives the sign of the tilt: ``sign(w) sqrt(2 |w| / d)``. The roll about the line
    of sight moves the markers along the image circle, ``w / d``. The three angles are the
    1-2-3 Euler angles of a noise rotation ``dq_L = q123(roll, tilt2, tilt3)`` (85) in the
    line-of-sight frame L, applied on the observer side: ``q_meas = dq_obs ⊗ q_true``.
    Position: additive Gaussian, ``white_sigma_position_m``.
    """
    m = xs.shape[0]
    dropout = d.type2 < cam.type2_rate
    is_type1, scale = _type1_scale(cam, d)
    r_true, q_true = xs[:, 0:3], xs[:, 6:10]
    # a range below the floor's is clamped (the target at the camera); the covariance floor
    # keeps the reported variance finite and positive there
    rng_m = np.maximum(np.linalg.norm(r_true - cam.position_obs_m, axis=1), 1e-9)
    dpx = cam.mean_focal_px * cam.euler_baseline_m / rng_m
    s0 = cam.pixel_sigma_px
    w = s0 * d.noise[:, 0:3]
    roll = w[:, 0] / dpx  # in-plane, first order
    tilt2 = np.sign(w[:, 1]) * np.sqrt(2.0 * np.abs(w[:, 1]) / dpx)  # eq. 68
    tilt3 = np.sign(w[:, 2]) * np.sqrt(2.0 * np.abs(w[:, 2]) / dpx)
    dq_l = quat_from_euler123(roll, tilt2, tilt3)  # eq. 85
    # Type I: the pose noise's variance x type1_variance_factor, i.e. the rotation vector of
    # dq_L (and the position error) times sqrt(factor). (Scaling the pixel sigma instead
    # would grow the tilt variance, which is linear in s, by only sqrt(factor).)
    t1 = scale != 1.0
    if np.any(t1):
        dq_l[t1] = quat_from_rotvec(scale[t1, None] * rotvec_from_quat(dq_l[t1]))
    r_ol = _los_frame(cam)
    q_ol = quat_from_matrix(r_ol)
    dq_obs = quat_mul(quat_mul(np.broadcast_to(q_ol, dq_l.shape), dq_l), quat_conj(q_ol)[None, :])
    q = quat_mul(dq_obs, q_true)
    r = r_true + (cam.white_sigma_position_m * scale)[:, None] * d.noise[:, 3:6]
    # covariance (nominal, not told about Type I), of the rotation vector of dq_L:
    # var(tilt) = E[2|w|/d] = 2 s sqrt(2/pi) / d. The 1-2-3 composition adds a second-order
    # term to the roll, rotvec_1 = roll - tilt2 tilt3 / 2 + ... (Baker-Campbell-Hausdorff),
    # as large as the first-order roll itself at the defaults: var = s^2/d^2 + var(tilt)^2/4.
    # q_true = dq_obs* ⊗ q_meas, so the observer-axes error is dtheta_o = -R_oL rotvec(dq_L):
    # covariance R_oL diag(var_L) R_oL^T, known to the camera (the line of sight and the
    # range, not the noise draw).
    var_tilt = 2 * s0 * math.sqrt(2 / math.pi) / dpx
    var_l = np.stack([(s0 / dpx) ** 2 + 0.25 * var_tilt**2, var_tilt, var_tilt], 1)
    if cam.covariance_frame == "observer":
        a = np.broadcast_to(r_ol, (m, 3, 3))
    else:
        # the artefact: dtheta_body = -R_meas^T R_oL rotvec(dq_L), rotated with the noisy
        # measured attitude, so the precise roll axis is tilted by the noise itself
        a = np.swapaxes(rotation_matrix(q), 1, 2) @ r_ol
    cov = np.zeros((m, 6, 6))
    cov[:, 0:3, 0:3] = np.eye(3) * cam.white_sigma_position_m**2
    cov[:, 3:6, 3:6] = np.einsum("sij,sj,skj->sik", a, var_l, a)
    return _no_image(r, q, ~dropout, is_type1, dropout, cov, cam.layout.n_markers)


def _no_image(
    r: np.ndarray, q: np.ndarray, valid: np.ndarray, is_type1: np.ndarray, dropout: np.ndarray, cov: np.ndarray, k: int
) -> _ModelOutput:
    """The result tuple of a model that solves no image (``euler``, ``white``)."""
    m = r.shape[0]
    return (r, q, valid, is_type1 & valid, dropout, np.full(m, np.nan), cov, np.zeros(m, int), np.zeros((m, k), bool),
            np.full((m, k, 2), np.nan))


def _student_t_scales(seed: int, m: int, dof: float) -> np.ndarray:
    """(M,) per-image standard-deviation factors ``sqrt((ν − 2) / (ν λ))`` with
    ``λ ~ Gamma(ν/2, rate ν/2)`` from the camera's own ``STUDENT_T_STREAM``: a Gaussian times
    this is multivariate Student-t with ν degrees of freedom and unit covariance."""
    g = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(CAMERA_STREAM, STUDENT_T_STREAM)))
    lam = g.gamma(dof / 2.0, 2.0 / dof, m)
    return np.sqrt((dof - 2.0) / (dof * lam))


def _white(cam: "Camera", xs: np.ndarray, d: _Draws, t_scale: np.ndarray | None = None) -> _ModelOutput:
    """Additive Gaussian noise (section 8.3): ``r_meas = r_true - dr``,
    ``q_meas = q_true ⊗ exp(-dtheta)`` (so ``q_true = q_meas ⊗ exp(dtheta)``), with
    ``dr ~ N(0, sigma_r^2 I)``, ``dtheta ~ N(0, sigma_theta^2 I)`` in body axes; the
    covariance is exactly ``diag(sigma_r^2 I, sigma_theta^2 I)``, in either frame: the
    observer-axes error ``R_meas dtheta = R_true dtheta`` is the same isotropic Gaussian.

    With ``t_scale`` (M,) (``student_t``, :func:`_student_t_scales`) the whole 6-vector of
    image k is multiplied by ``t_scale[k]``: multivariate Student-t, the same covariance."""
    m = xs.shape[0]
    dropout = d.type2 < cam.type2_rate
    is_type1, scale = _type1_scale(cam, d)
    if t_scale is not None:
        scale = scale * t_scale
    dr = (cam.white_sigma_position_m * scale)[:, None] * d.noise[:, 0:3]
    dth = (cam.white_sigma_attitude_rad * scale)[:, None] * d.noise[:, 3:6]
    r = xs[:, 0:3] - dr
    q = quat_mul(xs[:, 6:10], quat_from_rotvec(-dth))
    cov = np.zeros((m, 6, 6))
    cov[:, 0:3, 0:3] = np.eye(3) * cam.white_sigma_position_m**2
    cov[:, 3:6, 3:6] = np.eye(3) * cam.white_sigma_attitude_rad**2
    return _no_image(r, q, ~dropout, is_type1, dropout, cov, cam.layout.n_markers)
