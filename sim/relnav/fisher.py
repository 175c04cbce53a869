"""Fisher information of non-Gaussian measurement noise, for the Cramér–Rao bounds.

A spherically symmetric noise density on the whitened n-vector ``z = Σ^{-1/2} x``,
``p(z) = f(ρ)`` with ``ρ = |z|²``, has the location score ``∇ log p = 2 (d log f / dρ) z``
and so the Fisher information

    E[∇ log p ∇ log pᵀ] = (4 / n) E[ρ (d log f / dρ)²] I = c I,

i.e. ``c Σ⁻¹`` for ``x``. ``c = 1`` for the Gaussian; a Gaussian **scale mixture**
``p(x) = ∫ N(x; 0, s Σ) dG(s)`` has ``d log f / dρ = -E[1/s | ρ] / 2`` and

    c = E[ρ E[1/s | ρ]²] / n,

which is below 1 for any non-degenerate mixture of scales ≥ 1 (e.g. the paper's Type I
errors) and can exceed it (a Student-t of the same covariance has more information than the
Gaussian; issue 19). :func:`spherical_fisher_factor` takes any radial score, so a new
density needs only ``d log f / dρ`` and the law of ``ρ``; :func:`scale_mixture_fisher_factor`
is the discrete mixture, :func:`type1_fisher_factor` the Type I case: with probability
``rate`` the whole n-vector of one image has ``factor`` times the variance (one shared scale
per image, so ``c`` depends on n).

The multivariate **Student-t** with ν degrees of freedom and scale matrix Σ,
``f(ρ) ∝ (1 + ρ/ν)^(−(ν+n)/2)``, has ``d log f / dρ = −(ν+n) / (2 (ν+ρ))`` and the closed
form ``c = (ν+n)/(ν+n+2)`` (:func:`student_t_fisher_factor`), i.e. ``(ν+n)/(ν+n+2) Σ⁻¹``;
its covariance is ``ν/(ν−2) Σ``, so against the inverse covariance the factor is
``(ν+n)/(ν+n+2) · ν/(ν−2)`` (2.45 for ν = 3, n = 6). :func:`student_t_mixture_fisher_factor`
is the numerical form for a discrete mixture of scales of it (the ``student_t`` camera with
Type I errors on top), checked against the closed form in ``tests/test_fisher.py``.

Not every density has finite information: the ``euler`` pixel law's tilt density
``p(t) ∝ |t| exp(-d² t⁴ / 8 s²)`` vanishes at ``t = 0`` like ``|t|``, its score ``1/t - d² t³
/ 2 s²`` and ``E[1/t²] = ∫ |t|⁻¹ exp(...) dt`` diverge logarithmically at 0
(:func:`euler_tilt_fisher_truncated` shows the growth), so its Cramér–Rao bound on the tilts is
zero: not a useful bound (``docs/camera.md``).
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import numpy as np
from scipy import integrate, special, stats

__all__ = ["spherical_fisher_factor", "scale_mixture_fisher_factor", "type1_fisher_factor",
           "euler_tilt_fisher_truncated", "student_t_fisher_factor", "student_t_mixture_fisher_factor"]


def spherical_fisher_factor(
    dlogf_drho: Callable[[np.ndarray], np.ndarray],
    rho_components: Sequence[tuple[float, Callable[[float], float], tuple[float, float]]],
    dim: int,
) -> float:
    """``c = (4 / n) E[ρ (d log f / dρ)²]`` of a spherical density (module doc).

    ``dlogf_drho(ρ)``: the radial score; ``rho_components``: the law of ``ρ`` as a mixture,
    ``(weight, pdf, (lo, hi))`` per component (each integrated with ``scipy.integrate.quad``
    over its own support, so that components of very different scales are each resolved)."""
    if dim < 1:
        raise ValueError(f"dim = {dim}: expected a positive dimension")
    total = 0.0
    for weight, pdf, (lo, hi) in rho_components:
        if weight == 0.0:
            continue
        val, _ = integrate.quad(lambda r: r * float(dlogf_drho(np.array(r))) ** 2 * pdf(r), lo, hi,
                                limit=200, epsabs=0.0, epsrel=1e-10)
        total += weight * val
    return 4.0 * total / dim


def scale_mixture_fisher_factor(weights: Sequence[float], scales: Sequence[float], dim: int) -> float:
    """``c`` of ``Σ_j w_j N(0, s_j Σ)`` on an n-vector (``scales``: variance multipliers)."""
    w = np.asarray(weights, float)
    s = np.asarray(scales, float)
    if w.shape != s.shape or w.ndim != 1 or w.size == 0:
        raise ValueError("weights and scales must be 1-D arrays of the same non-zero length")
    if np.any(w < 0) or not math.isclose(float(w.sum()), 1.0, rel_tol=1e-12):
        raise ValueError(f"weights {w.tolist()}: expected non-negative weights summing to 1")
    if np.any(s <= 0):
        raise ValueError(f"scales {s.tolist()}: expected positive variance multipliers")
    log_norm = np.log(w, where=w > 0, out=np.full_like(w, -np.inf)) - 0.5 * dim * np.log(s)

    def dlogf(rho: np.ndarray) -> np.ndarray:
        # -E[1/s | rho] / 2, the posterior weights by log-sum-exp
        a = log_norm - rho[..., None] / (2.0 * s)
        post = np.exp(a - special.logsumexp(a, axis=-1, keepdims=True))
        return -0.5 * np.sum(post / s, axis=-1)

    comps = []
    for wj, sj in zip(w, s):
        chi = stats.chi2(dim, scale=sj)  # rho under component j
        comps.append((float(wj), chi.pdf, (0.0, float(chi.ppf(1.0 - 1e-15)))))
    return spherical_fisher_factor(dlogf, comps, dim)


def type1_fisher_factor(rate: float, factor: float, dim: int) -> float:
    """``c`` of the Type I mixture ``rate · N(0, factor Σ) + (1 − rate) · N(0, Σ)`` on an
    n-vector with one shared scale (module doc). 1 without Type I errors."""
    if not 0.0 <= rate <= 1.0 or factor < 1.0:
        raise ValueError(f"rate = {rate}, factor = {factor}: expected 0 <= rate <= 1 and factor >= 1")
    if rate == 0.0 or factor == 1.0:
        return 1.0
    if rate == 1.0:
        return 1.0 / factor
    return scale_mixture_fisher_factor([1.0 - rate, rate], [1.0, factor], dim)


def student_t_fisher_factor(dof: float, dim: int) -> float:
    """``c = (ν+n)/(ν+n+2)`` of the multivariate Student-t, against its scale matrix Σ⁻¹
    (module doc; multiply by ``ν/(ν−2)`` for the factor against the inverse covariance)."""
    if not dof > 0.0 or dim < 1:
        raise ValueError(f"dof = {dof}, dim = {dim}: expected dof > 0 and a positive dimension")
    return (dof + dim) / (dof + dim + 2.0)


def student_t_mixture_fisher_factor(dof: float, weights: Sequence[float], scales: Sequence[float], dim: int) -> float:
    """``c`` of ``Σ_j w_j t_ν(0, s_j Σ)`` on an n-vector, against Σ⁻¹, by
    :func:`spherical_fisher_factor` (``ρ/(s_j n)`` is F(n, ν) under component j)."""
    w = np.asarray(weights, float)
    s = np.asarray(scales, float)
    if not dof > 0.0 or w.shape != s.shape or w.ndim != 1 or w.size == 0 or np.any(s <= 0) or np.any(w < 0):
        raise ValueError(f"dof = {dof}, weights {w.tolist()}, scales {s.tolist()}: expected dof > 0 and "
                         "non-negative weights and positive scales of one length")
    if not math.isclose(float(w.sum()), 1.0, rel_tol=1e-12):
        raise ValueError(f"weights {w.tolist()}: expected weights summing to 1")
    a = 0.5 * (dof + dim)
    log_norm = np.log(w, where=w > 0, out=np.full_like(w, -np.inf)) - 0.5 * dim * np.log(s)

    def dlogf(rho: np.ndarray) -> np.ndarray:
        # f = Σ w_j s_j^(-n/2) (1 + ρ/(ν s_j))^(-a); the score is the posterior mean of each
        # component's -a / (ν s_j + ρ)
        u = rho[..., None] / (dof * s)
        lg = log_norm - a * np.log1p(u)
        post = np.exp(lg - special.logsumexp(lg, axis=-1, keepdims=True))
        return np.sum(post * (-a / (dof * s + rho[..., None])), axis=-1)

    comps = []
    for wj, sj in zip(w, s):
        law = stats.f(dim, dof, scale=sj * dim)
        # the whole half-line: the tail is polynomial (quantiles far out overflow for small ν)
        comps.append((float(wj), law.pdf, (0.0, math.inf)))
    return spherical_fisher_factor(dlogf, comps, dim)


def euler_tilt_fisher_truncated(eps: float, s_px: float = 1.0, d_px: float = 1.0) -> float:
    """``∫_{|t| > eps} p(t) (d log p / dt)² dt`` of the ``euler`` tilt density
    ``p(t) ∝ |t| exp(-d² t⁴ / 8 s²)``: finite for every ``eps > 0``, growing like
    ``log(1 / eps)`` as ``eps → 0`` (the information is unbounded)."""
    a = d_px**2 / (8.0 * s_px**2)
    norm = 2.0 * integrate.quad(lambda t: t * math.exp(-a * t**4), 0.0, np.inf)[0]

    def integrand(t: float) -> float:
        score = 1.0 / t - 4.0 * a * t**3
        return t * math.exp(-a * t**4) / norm * score**2

    hi = (50.0 / a) ** 0.25
    # the integrand is ~1/t near 0: integrate in log t for accuracy at small eps
    val = integrate.quad(lambda u: integrand(math.exp(u)) * math.exp(u), math.log(eps), math.log(hi), limit=400)[0]
    return 2.0 * val
