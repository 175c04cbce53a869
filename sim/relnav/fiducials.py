"""Fiducial markers on the target and what the camera sees of them.

The target carries planar *faces*, each with at least four coplanar point markers and an
outward normal, all in target-body axes with the origin at the centre of mass. The
default is SPHERES-like: a 0.2 m cube (the satellite is about 0.2 m across) with a
0.12 m square of four markers centred on each of its six faces.

A marker is *visible* in an image when all of these hold (judged on its true, noise-free
image position):

- it is in front of the camera (positive depth along the optical axis);
- its projection falls inside the image, ``-0.5 <= u <= width - 0.5`` and likewise for
  ``v`` (OpenCV's convention: pixel centres at integer coordinates);
- its face points towards the camera: the angle between the face's outward normal and the
  line of sight from the marker to the camera is below ``max_view_angle_deg`` (a marker
  seen edge-on cannot be detected; a marker on a face turned away is hidden by the body).

A face is *detected* when at least ``min_markers_per_face`` of its markers are visible:
a fiducial pattern has to be seen whole enough to be identified. Only the markers of
detected faces are given to the pose solver. Occlusion of one face by another is not
modelled; for a convex target (the default cube) the face-normal test already hides
everything the body would hide.

This module only does geometry (numpy, vectorised over frames); noise, the pose solver
and the measurement bookkeeping are in :mod:`relnav.camera`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

#: Default SPHERES-like layout: cube half-size (m) and marker offset from the face centre (m).
SPHERES_HALF_SIZE_M = 0.1
SPHERES_MARKER_OFFSET_M = 0.06

#: Markers further than this from their face's best-fit plane are rejected (m).
COPLANAR_TOL_M = 1e-6


@dataclass(frozen=True)
class FiducialLayout:
    """Markers on the target, flattened over faces (``K`` markers in total)."""

    #: (K, 3) marker positions in body axes, relative to the centre of mass (m)
    markers_b_m: np.ndarray
    #: (K, 3) unit outward normal of each marker's face, body axes
    normals_b: np.ndarray
    #: (K,) index of each marker's face, 0 .. n_faces - 1
    face: np.ndarray

    @property
    def n_markers(self) -> int:
        return int(self.markers_b_m.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.face.max()) + 1 if self.face.size else 0

    def face_markers(self, f: int) -> np.ndarray:
        """Indices of the markers on face ``f``."""
        return np.flatnonzero(self.face == f)


def spheres_faces(
    half_size_m: float = SPHERES_HALF_SIZE_M, offset_m: float = SPHERES_MARKER_OFFSET_M
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The default layout as ``(normal_b, markers_b_m)`` pairs: one square of four markers
    centred on each face of a cube, faces in the order +x, -x, +y, -y, +z, -z."""
    faces = []
    for axis in range(3):
        u, v = [a for a in range(3) if a != axis]
        for sign in (1.0, -1.0):
            n = np.zeros(3)
            n[axis] = sign
            pts = np.zeros((4, 3))
            pts[:, axis] = sign * half_size_m
            # a square around the face centre; the order does not matter to the solver
            for i, (a, b) in enumerate(((1, 1), (-1, 1), (-1, -1), (1, -1))):
                pts[i, u] = a * offset_m
                pts[i, v] = b * offset_m * sign
            faces.append((n, pts))
    return faces


def check_face(normal_b: np.ndarray, markers_b_m: np.ndarray) -> tuple[np.ndarray, str, str | None]:
    """Validate one face; returns ``(unit normal, key, problem)`` with ``problem`` None when
    the face is fine, else what was expected of ``key`` (``normal_b`` or ``markers_b_m``).

    A face needs at least four markers, coplanar to ``COPLANAR_TOL_M``, not all on one
    line, with ``normal_b`` perpendicular to their plane and pointing away from the centre
    of mass (the body origin), as an outward normal of a convex body does.
    """
    n_norm = float(np.linalg.norm(normal_b))
    if n_norm < 1e-12:
        return normal_b, "normal_b", "a non-zero normal"
    n = normal_b / n_norm
    if markers_b_m.shape[0] < 4:
        return n, "markers_b_m", f"at least 4 markers per face (got {markers_b_m.shape[0]})"
    centroid = markers_b_m.mean(axis=0)
    _, s, vt = np.linalg.svd(markers_b_m - centroid)
    if s[1] <= 1e-3 * s[0]:
        return n, "markers_b_m", "markers that are not all on one line"
    off_plane = np.abs((markers_b_m - centroid) @ vt[2])
    if float(off_plane.max()) > COPLANAR_TOL_M:
        return n, "markers_b_m", f"coplanar markers (one is {off_plane.max():.3g} m off the face's best-fit plane)"
    if float(np.linalg.norm(np.cross(n, vt[2]))) > 1e-6:
        return n, "normal_b", "a normal perpendicular to the plane of the face's markers"
    if float(n @ centroid) <= 0.0:
        return n, "normal_b", "an outward normal (pointing away from the centre of mass at the body origin)"
    return n, "", None


def layout_from_faces(faces: Sequence[tuple[np.ndarray, np.ndarray]]) -> FiducialLayout:
    """Flatten validated ``(normal_b, markers_b_m)`` faces into a :class:`FiducialLayout`.

    Raises ``ValueError`` naming the face and the problem (see :func:`check_face`).
    """
    if not faces:
        raise ValueError("a fiducial layout needs at least one face")
    pts, nrm, idx = [], [], []
    for f, (normal, markers) in enumerate(faces):
        n, key, problem = check_face(np.asarray(normal, float), np.asarray(markers, float))
        if problem is not None:
            raise ValueError(f"face {f}: {key}: expected {problem}")
        pts.append(np.asarray(markers, float))
        nrm.append(np.repeat(n[None, :], len(markers), axis=0))
        idx.append(np.full(len(markers), f))
    return FiducialLayout(np.vstack(pts), np.vstack(nrm), np.concatenate(idx))


@dataclass(frozen=True)
class Views:
    """What the camera sees in ``M`` images of a ``K``-marker layout."""

    #: (M, K, 2) true (noise-free) pixel coordinates ``(u, v)``; NaN behind the camera
    pixels: np.ndarray
    #: (M, K, 3) marker positions in camera axes (m)
    points_cam_m: np.ndarray
    #: (M, K) cosine between each marker's face normal and its line of sight to the camera
    cos_view: np.ndarray
    #: (M, K) in front of the camera, inside the image and facing the camera
    visible: np.ndarray
    #: (M, K) visible and on a detected face: the markers given to the solver
    used: np.ndarray


def observe(
    layout: FiducialLayout,
    r_obs_m: np.ndarray,
    rot_obs_from_body: np.ndarray,
    *,
    position_obs_m: np.ndarray,
    rot_obs_from_cam: np.ndarray,
    camera_matrix: np.ndarray,
    width_px: int,
    height_px: int,
    max_view_angle_deg: float,
    min_markers_per_face: int,
) -> Views:
    """Project every marker in every image and decide which are visible and used.

    ``r_obs_m`` (M, 3) is the target's centre of mass in observer axes and
    ``rot_obs_from_body`` (M, 3, 3) its attitude matrix ``R(q_obs_from_body)``. The camera
    sits at ``position_obs_m`` with axes ``rot_obs_from_cam`` (OpenCV: z forward along the
    optical axis, x right, y down in the image).
    """
    # marker positions and face normals in observer axes: p = r + R m, n_obs = R n_b
    p_obs = r_obs_m[:, None, :] + np.einsum("mij,kj->mki", rot_obs_from_body, layout.markers_b_m)
    n_obs = np.einsum("mij,kj->mki", rot_obs_from_body, layout.normals_b)
    los = position_obs_m[None, None, :] - p_obs  # marker -> camera
    dist = np.linalg.norm(los, axis=2)
    cos_view = np.einsum("mki,mki->mk", n_obs, los) / np.maximum(dist, 1e-300)
    # camera axes: X_c = R_co (p - c)
    xc = np.einsum("ji,mkj->mki", rot_obs_from_cam, p_obs - position_obs_m[None, None, :])
    z = xc[:, :, 2]
    in_front = z > 0.0
    zs = np.where(in_front, z, np.nan)
    fx, fy = camera_matrix[0, 0], camera_matrix[1, 1]
    cx, cy = camera_matrix[0, 2], camera_matrix[1, 2]
    u = fx * xc[:, :, 0] / zs + cx
    v = fy * xc[:, :, 1] / zs + cy
    with np.errstate(invalid="ignore"):
        in_image = (u >= -0.5) & (u <= width_px - 0.5) & (v >= -0.5) & (v <= height_px - 0.5)
    facing = cos_view > np.cos(np.deg2rad(max_view_angle_deg))
    visible = in_front & in_image & facing
    # a face is detected when enough of its markers are visible
    used = np.zeros_like(visible)
    for f in range(layout.n_faces):
        cols = layout.face_markers(f)
        need = min(min_markers_per_face, cols.size)
        detected = visible[:, cols].sum(axis=1) >= need
        used[:, cols] = visible[:, cols] & detected[:, None]
    return Views(np.stack([u, v], axis=2), xc, cos_view, visible, used)
