"""Quaternion helpers in numpy, vectorised over leading axes.

Hamilton product, scalar-first ``[w, x, y, z]``, ``q = q_obs_from_body`` rotates body
vectors into the observer frame, attitude errors are body-frame rotation vectors with
``q_true = q_est ⊗ exp(dtheta)`` (``docs/conventions.md``). These mirror relnav-core's
``attitude`` module for array work on the Python side; ``tests/test_quat.py`` checks them
against scipy and against the Rust propagator's conventions.
"""

from __future__ import annotations

import numpy as np


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (..., 4) arrays."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_conj(q: np.ndarray) -> np.ndarray:
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def rotation_matrix(q: np.ndarray) -> np.ndarray:
    """``R(q)`` (..., 3, 3) of unit quaternions (..., 4): ``v_obs = R v_body``."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Unit quaternion of rotation matrices (..., 3, 3), from the largest of the four
    diagonal combinations (Shepperd's method, well conditioned for every rotation)."""
    r = np.asarray(r, float)
    shape = r.shape[:-2]
    m = r.reshape(-1, 3, 3)
    r00, r11, r22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    cand = np.stack([r00 + r11 + r22, r00, r11, r22], axis=1)
    pick = np.argmax(cand, axis=1)
    q = np.empty((m.shape[0], 4))
    d21, d02, d10 = m[:, 2, 1] - m[:, 1, 2], m[:, 0, 2] - m[:, 2, 0], m[:, 1, 0] - m[:, 0, 1]
    s01, s02, s12 = m[:, 0, 1] + m[:, 1, 0], m[:, 0, 2] + m[:, 2, 0], m[:, 1, 2] + m[:, 2, 1]
    for case in range(4):
        i = pick == case
        if not np.any(i):
            continue
        if case == 0:
            k = 0.5 * np.sqrt(np.maximum(1.0 + cand[i, 0], 0.0))
            q[i] = np.stack([k, d21[i] / (4 * k), d02[i] / (4 * k), d10[i] / (4 * k)], 1)
        elif case == 1:
            k = 0.5 * np.sqrt(np.maximum(1.0 + r00[i] - r11[i] - r22[i], 0.0))
            q[i] = np.stack([d21[i] / (4 * k), k, s01[i] / (4 * k), s02[i] / (4 * k)], 1)
        elif case == 2:
            k = 0.5 * np.sqrt(np.maximum(1.0 - r00[i] + r11[i] - r22[i], 0.0))
            q[i] = np.stack([d02[i] / (4 * k), s01[i] / (4 * k), k, s12[i] / (4 * k)], 1)
        else:
            k = 0.5 * np.sqrt(np.maximum(1.0 - r00[i] - r11[i] + r22[i], 0.0))
            q[i] = np.stack([d10[i] / (4 * k), s02[i] / (4 * k), s12[i] / (4 * k), k], 1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return q.reshape(shape + (4,))


def quat_from_rotvec(theta: np.ndarray) -> np.ndarray:
    """``exp(theta)`` for rotation vectors (..., 3) in rad."""
    angle = np.linalg.norm(theta, axis=-1, keepdims=True)
    # sin(a/2)/a with its series near zero
    small = angle < 1e-6
    k = np.where(small, 0.5 - angle**2 / 48.0, np.sin(0.5 * angle) / np.where(small, 1.0, angle))
    return np.concatenate([np.cos(0.5 * angle), k * theta], axis=-1)


def rotvec_from_quat(q: np.ndarray) -> np.ndarray:
    """Shortest rotation vector (..., 3) of unit quaternions; ``q`` and ``-q`` agree."""
    s = np.where(q[..., :1] < 0, -1.0, 1.0)
    w = s * q[..., :1]
    v = s * q[..., 1:]
    vn = np.linalg.norm(v, axis=-1, keepdims=True)
    small = vn < 1e-8
    factor = np.where(small, 2.0 / np.maximum(w, 1e-300), 2.0 * np.arctan2(vn, w) / np.where(small, 1.0, vn))
    return v * factor


def quat_from_euler123(phi_rad: np.ndarray, theta_rad: np.ndarray, psi_rad: np.ndarray) -> np.ndarray:
    """The paper's eq. (85), Diebel's 1-2-3 Euler angles, equal to
    ``q_z(psi) ⊗ q_y(theta) ⊗ q_x(phi)`` (``docs/conventions.md``).

    The printed third row reads ``cφ/2 cφ/2 sθ/2 + ...``; the second ``cφ/2`` is a typo
    for ``cψ/2`` (the identity above and relnav-core's ``quat_from_euler123`` agree).
    """
    cp, sp = np.cos(0.5 * np.asarray(phi_rad)), np.sin(0.5 * np.asarray(phi_rad))
    ct, st = np.cos(0.5 * np.asarray(theta_rad)), np.sin(0.5 * np.asarray(theta_rad))
    cs, ss = np.cos(0.5 * np.asarray(psi_rad)), np.sin(0.5 * np.asarray(psi_rad))
    return np.stack(
        [
            cp * ct * cs + sp * st * ss,
            -cp * st * ss + sp * ct * cs,
            cp * st * cs + sp * ct * ss,
            cp * ct * ss - sp * st * cs,
        ],
        axis=-1,
    )


def attitude_error(q_meas: np.ndarray, q_true: np.ndarray) -> np.ndarray:
    """Body-frame ``dtheta`` (rad) with ``q_true = q_meas ⊗ exp(dtheta)``."""
    return rotvec_from_quat(quat_mul(quat_conj(q_meas), q_true))


def sign_continuous(q: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Flip rows of ``q`` so that each valid row has ``q · q_prev >= 0`` with the previous
    valid row; the first valid row is given ``w >= 0``.

    Vectorised: with ``s_i = sign(q_i · q_{i-1})`` between consecutive valid rows (and
    ``s_0 = sign(w_0)``), the flip of row ``i`` is the running product ``s_0 s_1 ... s_i``.
    """
    out = q.copy()
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return out
    v = q[idx]
    dots = np.empty(idx.size)
    dots[0] = v[0, 0]
    dots[1:] = np.sum(v[1:] * v[:-1], axis=1)
    flips = np.cumprod(np.where(dots < 0.0, -1.0, 1.0))
    out[idx] = v * flips[:, None]
    return out


def align_sign(q: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``q`` or ``-q`` row by row, whichever is on the side of ``ref`` (``q · ref >= 0``)."""
    s = np.sign(np.sum(q * ref, axis=-1, keepdims=True))
    return q * np.where(s == 0, 1.0, s)
