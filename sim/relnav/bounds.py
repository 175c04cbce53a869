"""Posterior Cramér–Rao bounds for a campaign (Tichavský et al. 1998, covariance form in
``relnav_core::pcrb``), named for what they are:

* ``"nominal"``: the **linear-Gaussian PCRB for the nominal R**: the measurement information
  ``Hᵀ R⁻¹ H`` with R the covariance the camera could know (``[camera]
  covariance_frame = "observer"``, rotated into body axes with the *true* attitude), as if
  the noise were Gaussian with that covariance;
* ``"simulated"``: the PCRB of the noise actually simulated, where it is finite: the Type I
  scale mixture on a Gaussian base has information ``c Hᵀ R⁻¹ H`` with ``c < 1``
  (:mod:`relnav.fisher`; ``white``: n = 6, ``fiducial``: n = 2N pixel coordinates, at first
  order); the ``student_t`` camera's multivariate t (ν, one scale per image) has
  ``(ν+6)/(ν+8) · ν/(ν−2) Hᵀ R⁻¹ H`` (``c > 1``: more information than the Gaussian of the
  same covariance; with Type I on top, numerically). For the ``euler`` pixel law it is not
  finite (the tilt density has unbounded Fisher information) and none is returned.

Each trajectory's information ``J_k`` comes from the covariance-form recursion along it.
Over the campaign's trajectories the bound is reported two ways: ``inv(mean J)`` (the
information averaged, as the PCRB's expectation; the smaller, by Jensen) and
``mean(inv J)`` (the per-trajectory bounds averaged). They agree when the trajectories are
alike (``spin_x``) and part when they are not: in ``paper_regime`` the drafts randomise
the tumble, the camera's precise roll axis falls on different body axes in different
trials, and averaging the information makes every axis look precise (attitude bound 0.008
against 0.028 rad per trajectory).

Both use the true process noise (the truth's drafts; a zero intensity floored far below any
filter's) and the prior the truth is drawn from: the truth's x0 is fixed and unknown to the
filters, so the prior is **diffuse**, ``J0 = diag(1 / DIFFUSE_SIGMA²)`` at t = 0 plus the
first image's information. The result does not depend on the diffuse value once the
state is observed (a few images; ``tests/test_bounds.py`` shows it).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from relnav.fisher import student_t_fisher_factor, student_t_mixture_fisher_factor, type1_fisher_factor
from relnav.scenario import Scenario, scenario_from_dict

#: 1-σ of the diffuse prior, every error state (m, m/s, rad, rad/s): information 1e-6.
DIFFUSE_SIGMA = 1e3
#: a zero process-noise intensity would make the bound singular; far below any filter's
PSD_FLOOR = 1e-30

BOUND_KINDS = ("nominal", "simulated")


def bound_names(scenario: Scenario) -> dict[str, str]:
    """Table labels of the bounds this scenario has (``simulated`` only where finite)."""
    out = {"nominal": "linear-Gaussian PCRB for the nominal R"}
    if simulated_is_finite(scenario):
        cam = scenario.camera
        if cam.model == "student_t":
            out["simulated"] = (f"PCRB of the simulated noise (Student-t, nu {cam.student_t_dof:g}; Type I rate "
                                f"{cam.type1_rate:g}, x{cam.type1_variance_factor:g})")
        else:
            out["simulated"] = (f"PCRB of the simulated noise (Type I mixture, rate {cam.type1_rate:g}, "
                                f"x{cam.type1_variance_factor:g})")
    return out


def simulated_is_finite(scenario: Scenario) -> bool:
    """The simulated noise has finite Fisher information: not the ``euler`` pixel law, and
    a Type I mode that is a scale mixture (``variance``)."""
    cam = scenario.camera
    return cam.model in ("white", "fiducial", "student_t") and cam.type1_mode == "variance"


def knowable_scenario(scenario: Scenario) -> Scenario:
    """The scenario with the camera covariance a real camera could know (observer frame)."""
    if scenario.camera.covariance_frame == "observer":
        return scenario
    return scenario_from_dict(scenario.raw, source=scenario.source, overrides={"camera.covariance_frame": "observer"})


def body_measurement_covariances(q_true: np.ndarray, cov_obs: np.ndarray) -> np.ndarray:
    """(M, 6, 6) observer-frame pose covariances into the body-axes error state with the
    *true* attitude: ``δθ_b = R_trueᵀ δθ_o``."""
    from relnav.quat import rotation_matrix

    t = np.zeros(cov_obs.shape)
    t[:, :3, :3] = np.eye(3)
    t[:, 3:, 3:] = np.swapaxes(rotation_matrix(q_true), 1, 2)
    out = t @ cov_obs @ np.swapaxes(t, 1, 2)
    return 0.5 * (out + np.swapaxes(out, 1, 2))


def information_factors(scenario: Scenario, n_markers: np.ndarray) -> np.ndarray:
    """(M,) Fisher-information factor ``c`` of each image's simulated noise (module doc)."""
    cam = scenario.camera
    if cam.model == "white":
        return np.full(n_markers.shape, type1_fisher_factor(cam.type1_rate, cam.type1_variance_factor, 6))
    if cam.model == "student_t":
        return np.full(n_markers.shape, student_t_information_factor(cam.student_t_dof, cam.type1_rate,
                                                                     cam.type1_variance_factor, 6))
    dims = 2 * np.asarray(n_markers, int)
    out = np.ones(dims.shape)
    for d in np.unique(dims[dims > 0]):
        out[dims == d] = type1_fisher_factor(cam.type1_rate, cam.type1_variance_factor, int(d))
    return out


def student_t_information_factor(dof: float, rate: float, factor: float, dim: int) -> float:
    """The information factor against the inverse *covariance* ``R⁻¹`` of the ``student_t``
    camera's noise: the t's ``c`` against its scale matrix times ``ν/(ν−2)`` (the covariance
    is ``ν/(ν−2)`` times the scale); closed form without Type I, numerical with it."""
    if rate == 0.0 or factor == 1.0:
        c = student_t_fisher_factor(dof, dim)
    else:
        c = student_t_mixture_fisher_factor(dof, [1.0 - rate, rate], [1.0, factor], dim)
    return c * dof / (dof - 2.0)


def pcrb_sigma(scenario: Scenario, seeds: Sequence[int], kind: str = "nominal", *,
               diffuse_sigma: float = DIFFUSE_SIGMA, average: str = "information") -> tuple[np.ndarray, np.ndarray]:
    """√diag of the PCRB on the truth grid (T, 12) over the truth of ``seeds`` (module
    doc). ``kind``: ``"nominal"`` or ``"simulated"``; ``average``: ``"information"``
    (``inv(mean J)``) or ``"trajectory"`` (``mean(inv J)``)."""
    if average not in ("information", "trajectory"):
        raise ValueError(f"average = {average!r}: expected 'information' or 'trajectory'")
    from relnav import _relnav
    from relnav.camera import simulate_measurements
    from relnav.runs import image_steps
    from relnav.truth import simulate_truth

    if kind not in BOUND_KINDS:
        raise ValueError(f"kind = {kind!r}: expected one of {BOUND_KINDS}")
    if kind == "simulated" and not simulated_is_finite(scenario):
        raise ValueError(f"{scenario.name}: camera.model = {scenario.camera.model!r} has no finite Fisher information")
    sc = knowable_scenario(scenario)
    dist = sc.disturbance
    on = 1.0 if dist.enabled else 0.0
    f_true = np.diag(dist.force_intensity_n2_s * on) + PSD_FLOOR * np.eye(3)
    tau_true = np.diag(dist.torque_intensity_n2m2_s * on) + PSD_FLOOR * np.eye(3)
    info_sum = None
    t = np.zeros(0)
    for s in seeds:
        truth = simulate_truth(sc, seed=s)
        meas = simulate_measurements(sc, truth, seed=s)
        steps = image_steps(truth, meas)
        n = len(truth.t)
        v = np.asarray(meas.valid, bool)
        cov = np.broadcast_to(np.eye(6), (n, 6, 6)).copy()
        valid = np.zeros(n, bool)
        cb = body_measurement_covariances(truth.x[steps[v], 6:10], meas.cov[v])
        if kind == "simulated":
            cb = cb / information_factors(sc, meas.n_markers[v])[:, None, None]
        cov[steps[v]] = cb
        valid[steps[v]] = True
        # diffuse prior at t = 0, plus the first image's information when there is one
        j0 = np.eye(12) / diffuse_sigma**2
        if valid[0]:
            h_idx = [0, 1, 2, 6, 7, 8]
            j0[np.ix_(h_idx, h_idx)] += np.linalg.inv(cov[0])
        p0 = np.linalg.inv(j0)
        p0 = 0.5 * (p0 + p0.T)
        info = _relnav.pcrb_information(
            np.ascontiguousarray(truth.x), truth.dt_s, truth.mass_kg, truth.inertia_kg_m2, f_true, tau_true, p0,
            np.ascontiguousarray(cov), np.ascontiguousarray(valid), start=0,
            force_body_n=np.ascontiguousarray(truth.thrust_force_body_n),
            torque_body_nm=np.ascontiguousarray(truth.thrust_torque_body_nm),
        )
        # "trajectory": each row's own bound (every row is past the diffuse start: invertible)
        term = np.linalg.inv(info) if average == "trajectory" else info
        info_sum = term if info_sum is None else info_sum + term
        t = truth.t
    assert info_sum is not None
    mean = info_sum / len(seeds)
    sig = np.full((len(t), 12), np.nan)
    ok = np.array([np.all(np.isfinite(m)) and np.any(m) for m in mean])
    cov = np.linalg.inv(mean[ok]) if average == "information" else mean[ok]
    sig[ok] = np.sqrt(np.diagonal(cov, axis1=1, axis2=2))
    return t, sig
