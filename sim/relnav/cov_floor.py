"""The floor of the camera's reported covariance (:mod:`relnav.camera`).

Every eigenvalue of a measurement covariance's position block is raised to at least
``COV_FLOOR_POSITION_M**2`` and of its attitude block to ``COV_FLOOR_ATTITUDE_RAD**2``, so
that the filters always get a positive definite R, however close the target comes
(``docs/camera.md``). The raise for a block with eigen-decomposition ``V diag(lam) V^T`` is
``V diag(max(floor - lam, 0)) V^T``. A block whose Gershgorin discs all lie above the
floor has no eigenvalue below it and is left unchanged without being decomposed.
"""

from __future__ import annotations

import numpy as np

#: The reported covariance's floor, per block: every eigenvalue of the position block is at
#: least ``COV_FLOOR_POSITION_M**2`` and of the attitude block ``COV_FLOOR_ATTITUDE_RAD**2``
#: (10 um, 10 urad: far below what the camera resolves anywhere it sees the target; the
#: ``euler`` law's roll sd ``range / 600`` reaches it only within 6 mm of the camera, where
#: a range clamped to 1e-9 m once gave a roll variance of 1e-24 and an indefinite P).
COV_FLOOR_POSITION_M = 1e-5
COV_FLOOR_ATTITUDE_RAD = 1e-5


def floor_covariance(cov: np.ndarray) -> np.ndarray:
    """``cov`` (M, 6, 6) with every eigenvalue of its position block raised to at least
    ``COV_FLOOR_POSITION_M**2`` and of its attitude block to ``COV_FLOOR_ATTITUDE_RAD**2``.

    The raise is a positive semidefinite matrix added to each diagonal block, so the result
    stays positive definite and no variance goes down. NaN rows stay NaN.

    A block whose Gershgorin discs all lie above the floor by far more than ``eigh``'s
    rounding (:data:`_GERSHGORIN_MARGIN` of its largest entry) has no eigenvalue below it,
    computed or exact, and is left as it is without an eigendecomposition: the same result
    as decomposing it, faster (most blocks are far above the floor)."""
    out = cov.copy()
    rows_ok = np.flatnonzero(np.all(np.isfinite(cov), axis=(1, 2)))
    good = cov[rows_ok]
    for sl, floor in ((slice(0, 3), COV_FLOOR_POSITION_M**2), (slice(3, 6), COV_FLOOR_ATTITUDE_RAD**2)):
        blk = good[:, sl, sl]
        lowest, largest = _gershgorin(blk)
        near = np.flatnonzero(~(lowest >= floor + _GERSHGORIN_MARGIN * largest))
        if near.size == 0:
            continue
        sym = 0.5 * (blk[near] + np.swapaxes(blk[near], 1, 2))
        lam, vec = np.linalg.eigh(sym)
        low = lam < floor
        if not np.any(low):
            continue
        hit = np.any(low, axis=1)
        rows = rows_ok[near[hit]]
        lam_r, vec_r = lam[hit], vec[hit]
        add = np.einsum("sij,sj,skj->sik", vec_r, np.maximum(floor - lam_r, 0.0), vec_r)
        out[rows, sl, sl] += 0.5 * (add + np.swapaxes(add, 1, 2))
    return out


def _gershgorin(blk: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the symmetric part of each (3, 3) block (M,): a lower bound of its eigenvalues,
    the lowest Gershgorin disc ``min_i (a_ii - sum_{j != i} |a_ij|)``, and its largest entry
    in magnitude; written out per entry (numpy's reductions over axes of length 3 cost more
    than the arithmetic)."""
    o01 = np.abs(0.5 * (blk[:, 0, 1] + blk[:, 1, 0]))
    o02 = np.abs(0.5 * (blk[:, 0, 2] + blk[:, 2, 0]))
    o12 = np.abs(0.5 * (blk[:, 1, 2] + blk[:, 2, 1]))
    d0, d1, d2 = blk[:, 0, 0], blk[:, 1, 1], blk[:, 2, 2]
    lowest = np.minimum(np.minimum(d0 - o01 - o02, d1 - o01 - o12), d2 - o02 - o12)
    largest = np.maximum(np.maximum(np.maximum(np.abs(d0), np.abs(d1)), np.maximum(np.abs(d2), o01)), np.maximum(o02, o12))
    return lowest, largest


#: How far above the floor, as a fraction of a block's largest entry, its Gershgorin bound
#: must be for :func:`floor_covariance` to skip its eigendecomposition: ~10^4 times the
#: rounding of LAPACK's symmetric eigenvalues (a few ulps of the norm) and of the bound.
_GERSHGORIN_MARGIN = 1e-12
