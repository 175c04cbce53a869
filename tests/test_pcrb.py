"""relnav.pcrb_information (the posterior Cramér–Rao bound in relnav-core) against an
independent closed-form Riccati recursion, and its argument checks."""

from __future__ import annotations

import numpy as np
import pytest

from relnav import _relnav

DT = 0.01
MASS = 4.0
J = np.diag([0.02, 0.02, 0.02])


def still_truth(n: int) -> np.ndarray:
    x = np.zeros((n, 13))
    x[:, 0] = 1.0
    x[:, 6] = 1.0
    return x


def closed_form_bound(n: int, q_acc: float, q_ang: float, r: np.ndarray, p0: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """For a body at rest (ω = 0, no inputs) the error dynamics are two decoupled double
    integrators per axis ([δr, δv] and [δθ, δω]); Φ and Qd are exact in closed form."""
    phi = np.eye(12)
    phi[0:3, 3:6] = DT * np.eye(3)
    phi[6:9, 9:12] = DT * np.eye(3)
    qd = np.zeros((12, 12))
    for (a, b), q in (((0, 3), q_acc), ((6, 9), q_ang)):
        i3 = np.eye(3)
        qd[a:a + 3, a:a + 3] = q * DT**3 / 3 * i3
        qd[a:a + 3, b:b + 3] = qd[b:b + 3, a:a + 3] = q * DT**2 / 2 * i3
        qd[b:b + 3, b:b + 3] = q * DT * i3
    h = np.zeros((6, 12))
    h[0:3, 0:3] = np.eye(3)
    h[3:6, 6:9] = np.eye(3)
    info = np.zeros((n, 12, 12))
    info[0] = np.linalg.inv(p0)
    p = p0
    for k in range(1, n):
        jk = np.linalg.inv(phi @ p @ phi.T + qd)
        if valid[k]:
            jk = jk + h.T @ np.linalg.inv(r) @ h
        info[k] = jk
        p = np.linalg.inv(jk)
    return info


def test_val_pcrb_equals_closed_form_riccati():
    n = 300
    f_psd, t_psd = 1e-6, 1e-8
    r = np.diag([1e-6] * 3 + [1e-4] * 3)
    p0 = np.diag([1e-4] * 3 + [1e-2] * 3 + [1e-2] * 3 + [1e-2] * 3)
    valid = np.random.default_rng(1).random(n) > 0.3
    got = _relnav.pcrb_information(still_truth(n), DT, MASS, J, f_psd * np.eye(3), t_psd * np.eye(3), p0,
                                   np.broadcast_to(r, (n, 6, 6)).copy(), valid)
    # the noise the error state sees: acceleration PSD W/m², angular acceleration J⁻¹ W J⁻¹
    ref = closed_form_bound(n, f_psd / MASS**2, t_psd / 0.02**2, r, p0, valid)
    sig_got = np.sqrt(np.diagonal(np.linalg.inv(got[1:]), axis1=1, axis2=2))
    sig_ref = np.sqrt(np.diagonal(np.linalg.inv(ref[1:]), axis1=1, axis2=2))
    rel = np.max(np.abs(sig_got / sig_ref - 1))
    assert rel < 1e-6, f"bound 1-sigma differs from the closed form by {rel:.2e} (relative)"
    # a bound that learns: the position bound ends far below its prior
    assert sig_got[-1, 0] < 0.1 * np.sqrt(p0[0, 0])


def test_start_row_and_argument_checks():
    n = 50
    r = np.broadcast_to(np.eye(6) * 1e-4, (n, 6, 6)).copy()
    ok = dict(x_true=still_truth(n), dt_s=DT, mass_kg=MASS, inertia_kg_m2=J, force_psd_n2_s=np.eye(3) * 1e-8,
              torque_psd_n2m2_s=np.eye(3) * 1e-10, p0=np.eye(12) * 1e-2, meas_cov=r, meas_valid=np.ones(n, bool))
    info = _relnav.pcrb_information(**ok, start=10)
    assert np.all(info[:10] == 0) and np.all(np.diagonal(info[10:], axis1=1, axis2=2) > 0)
    for bad, msg in (
        (dict(dt_s=0.0), "dt"),
        (dict(p0=np.eye(11)), "p0 must have shape (12, 12)"),
        (dict(meas_cov=r[:10]), "meas_cov must have shape (50, 6, 6)"),
        (dict(meas_valid=np.ones(3, bool)), "meas_valid must have shape (50,)"),
        (dict(x_true=still_truth(n)[:, :12]), "x_true must have shape (N, 13)"),
        (dict(mass_kg=-1.0), "mass_kg"),
        (dict(p0=-np.eye(12)), "P0"),
    ):
        with pytest.raises(ValueError) as e:
            _relnav.pcrb_information(**{**ok, **bad})
        assert msg in str(e.value), str(e.value)
