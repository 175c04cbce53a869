"""The camera covariance floor's Gershgorin shortcut (relnav.cov_floor): the blocks it
leaves undecomposed are exactly those the eigendecomposition leaves unchanged."""

from __future__ import annotations

import numpy as np

from relnav.cov_floor import COV_FLOOR_ATTITUDE_RAD, COV_FLOOR_POSITION_M, floor_covariance


def _floor_every_block(cov: np.ndarray) -> np.ndarray:
    """The covariance floor by an eigendecomposition of every block (the rule of
    relnav.cov_floor.floor_covariance without its Gershgorin shortcut)."""
    out = cov.copy()
    for k in np.flatnonzero(np.all(np.isfinite(cov), axis=(1, 2))):
        for sl, floor in ((slice(0, 3), COV_FLOOR_POSITION_M**2), (slice(3, 6), COV_FLOOR_ATTITUDE_RAD**2)):
            blk = cov[k, sl, sl]
            lam, vec = np.linalg.eigh(0.5 * (blk + blk.T))
            if np.any(lam < floor):
                add = vec @ np.diag(np.maximum(floor - lam, 0.0)) @ vec.T
                out[k, sl, sl] += 0.5 * (add + add.T)
    return out


def test_the_covariance_floor_skips_only_blocks_far_above_it():
    rng = np.random.default_rng(7)
    m = 400
    rot = np.linalg.qr(rng.standard_normal((m, 6, 6)))[0]
    # eigenvalues from far below to far above the floors (1e-10), some exactly at them
    lam = 10.0 ** rng.uniform(-13, -4, (m, 6))
    lam[::7, 2] = 1e-10
    lam[::11, 5] = 1e-10 * (1 + 1e-13)
    cov = np.einsum("sij,sj,skj->sik", rot, lam, rot)
    cov[::5] = np.einsum("sj,ij->sij", lam[::5], np.eye(6))  # diagonal: Gershgorin exact
    cov[::13] = np.nan
    got = floor_covariance(cov)
    want = _floor_every_block(cov)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-24)
    # the blocks that are left as they are, are exactly those with no eigenvalue below the floor
    changed = np.any(got != cov, axis=(1, 2)) & np.all(np.isfinite(cov), axis=(1, 2))
    assert np.array_equal(changed, np.any(want != cov, axis=(1, 2)) & np.all(np.isfinite(cov), axis=(1, 2)))
    assert 0 < changed.sum() < m
