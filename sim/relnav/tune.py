"""``relnav tune LOG``: the filters' noise intensities from a recorded log, by maximum
likelihood on the innovations (``docs/filters.md``, "Tuning from a log").

Four parameters, estimated in logarithms: the force PSD ``q_f`` (N² s, isotropic, observer
axes), the torque PSD ``q_τ`` (N² m² s, isotropic, body axes), and a scale of the
measurement covariance per block, ``s_r`` (position) and ``s_θ`` (attitude): the filters get
``R = D R₀ D`` with ``D = diag(√s_r I₃, √s_θ I₃)``, ``R₀`` the log's covariance columns or,
without them, the scenario's ``camera.white_sigma_*`` (and ``eta2`` scaling).

**The likelihood** is the prediction-error decomposition of a state-space model (Schweppe
1965; Shumway & Stoffer, *Time Series Analysis*, ch. 6; Särkkä 2013, *Bayesian Filtering
and Smoothing*, ch. 12): the filter's innovations ``ν_k`` are, for the right parameters,
independent and ``N(0, S_k)``, so ``−log L(θ) = ½ Σ_k (log det S_k + ν_kᵀ S_k⁻¹ ν_k) +
const``. The MEKF (``relnav.run_filter``, Rust, GIL released) gives ``ν_kᵀ S_k⁻¹ ν_k`` (its
NIS) and its updated covariance ``P_k⁺``; ``S_k`` follows exactly from them: the pose
measurement selects ``r`` and ``θ``, so the measured 6 × 6 block obeys ``A⁺ = (A⁻¹ +
R⁻¹)⁻¹`` with ``A = H P⁻ Hᵀ``, and Woodbury's identity gives ``S⁻¹ = (A + R)⁻¹ = R⁻¹ −
R⁻¹ A⁺ R⁻¹`` (an update the gate refused leaves ``A⁺ = A``: ``S = A⁺ + R``). The first
``burn_in_s`` of the log are left out of the sum (the start from one measurement with v = 0
is not the model's prior).

**Outliers** (a few percent of wild poses) would inflate ``s_r``, ``s_θ`` and the PSDs in a
Gaussian likelihood. They are handled by *iterative trimming by NIS*: a first, robust fit
uses the likelihood of a Student-t innovation (``ν = 4``: each pose adds ``½ log det S +
½ (ν + 6) log(1 + NIS/ν)``, which grows only logarithmically for a wild pose) with the
filter's χ² gate on, so that wild poses neither move the state nor dominate the sum; then
the poses whose NIS at the current estimate exceeds ``χ²₆(1 − TRIM_TAIL)`` are marked
missing and the exact Gaussian likelihood is maximised with that set held fixed (a fixed
set keeps the likelihood smooth and comparable between parameters, which a gate inside the
likelihood does not); the NIS are recomputed at the new estimate and the fit repeated
until the set stops changing. Trimming at a tail of 1e-4 removes one clean pose in ten
thousand, a negligible bias. The t fit alone would not do: its scale is not the Gaussian
covariance (it is biased on clean data; a Huber loss, tried first, let the 3 % of wild
poses of a test log multiply ``s_r`` by about 8), which is why it only starts the search.

**Confidence intervals** from the observed information: the Hessian of ``−log L`` in the
log-parameters by central differences at the optimum; ``θ̂ ± 1.96 σ`` in logarithms, so
the intervals are multiplicative. They assume the model (white noise, the filter's
linearisation) and ignore the trimming.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from relnav.replay import LogError, PoseLog, measurement_covariances

if TYPE_CHECKING:
    from relnav.scenario import Scenario

#: indices of r and θ in the 12 error states
POSE_ROWS = np.array([0, 1, 2, 6, 7, 8])
#: poses whose NIS is beyond χ²₆(1 − TRIM_TAIL) at the estimate are trimmed
TRIM_TAIL = 1e-4
#: degrees of freedom of the Student-t likelihood of the robust first pass
ROBUST_DOF = 4.0
#: gate of the robust first pass
ROBUST_GATE = 0.9999
MAX_TRIM_PASSES = 5
PARAMS = ("force_psd_n2_s", "torque_psd_n2m2_s", "meas_scale_position", "meas_scale_attitude")


class TuneError(ValueError):
    """``relnav tune`` cannot estimate from this log (the message says why)."""


@dataclass
class TuneResult:
    """What :func:`tune` found (parameters in :data:`PARAMS` order)."""

    estimate: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray
    std_log: np.ndarray
    neg_log_likelihood: float
    trimmed: int
    used: int
    passes: int
    evaluations: int
    runtime_s: float
    base_sigma_r_m: float | None
    base_sigma_theta_rad: float | None
    has_log_covariance: bool
    notes: list[str] = field(default_factory=list)
    #: the scenario's meas_cov_scale_position, _attitude the scales were estimated on top of
    base_scales: tuple[float, float] = (1.0, 1.0)

    def sigma(self) -> tuple[float, float] | None:
        """``(σ_r, σ_θ)`` the scales give on the scenario's white noise (no covariance columns)."""
        if self.base_sigma_r_m is None or self.base_sigma_theta_rad is None:
            return None
        return (self.base_sigma_r_m * math.sqrt(self.estimate[2]), self.base_sigma_theta_rad * math.sqrt(self.estimate[3]))


def _chi2(p: float, dof: float) -> float:
    from relnav import _relnav

    return float(_relnav.chi2_quantile(p, dof))


class Problem:
    """The log and settings a likelihood evaluation needs."""

    def __init__(self, scenario: "Scenario", log: PoseLog, burn_in_s: float) -> None:
        from relnav.replay_run import log_filter_kwargs

        idx = np.flatnonzero(log.valid)
        if idx.size < 50:
            raise TuneError(f"only {idx.size} poses in the log: too few to estimate four noise intensities")
        start = int(idx[0])
        sl = slice(start, None)
        self.t_s = np.ascontiguousarray(log.t_s[sl])
        self.valid = np.ascontiguousarray(log.valid[sl])
        self.r = np.ascontiguousarray(np.where(self.valid[:, None], log.r_m[sl], 0.0))
        self.q = np.ascontiguousarray(np.where(self.valid[:, None], log.q[sl], np.array([1.0, 0.0, 0.0, 0.0])))
        n = len(self.t_s)
        z = np.zeros((n, 3))
        self.force = np.ascontiguousarray(log.force_body_n[sl] if log.force_body_n is not None else z)
        self.torque = np.ascontiguousarray(log.torque_body_nm[sl] if log.torque_body_nm is not None else z)
        self.r0 = np.ascontiguousarray(measurement_covariances(scenario, log)[sl])
        self.logdet_r0 = np.linalg.slogdet(self.r0)[1]
        kw = log_filter_kwargs(scenario, log)
        for k in ("force_psd_n2_s", "torque_psd_n2m2_s", "gate_probability", "attitude_cov_frame"):
            kw.pop(k, None)
        self.kw = kw
        self.observer_axes = log_filter_kwargs(scenario, log)["attitude_cov_frame"] == "observer"
        self.omega0 = scenario.filter.init_omega_b_rad_s
        self.counted = self.valid & (self.t_s >= self.t_s[0] + burn_in_s)
        if int(np.sum(self.counted)) < 50:
            raise TuneError(f"only {int(np.sum(self.counted))} poses after the burn-in of {burn_in_s:g} s")
        self.evaluations = 0

    def covariances(self, s_r: float, s_th: float) -> np.ndarray:
        d = np.sqrt(np.array([s_r] * 3 + [s_th] * 3))
        return self.r0 * (d[:, None] * d[None, :])[None]

    def run(self, theta: np.ndarray, mask: np.ndarray, gate: float | None) -> tuple[dict[str, Any], np.ndarray]:
        """The MEKF with the parameters ``exp(theta)``, poses ``mask`` only."""
        from relnav import _relnav

        q_f, q_t, s_r, s_th = np.exp(theta)
        rr = self.covariances(s_r, s_th)
        self.evaluations += 1
        out = _relnav.run_filter("mekf", self.t_s, self.r, self.q, rr, force_psd_n2_s=np.eye(3) * q_f,
                                 torque_psd_n2m2_s=np.eye(3) * q_t, force_body_n=self.force, torque_body_nm=self.torque,
                                 valid=np.ascontiguousarray(mask), gate_probability=gate,
                                 attitude_cov_frame="observer" if self.observer_axes else "body",
                                 omega0_b_rad_s=self.omega0, **self.kw)
        return out, rr

    def terms(self, out: dict[str, Any], rr: np.ndarray, rows: np.ndarray, s_r: float, s_th: float
              ) -> tuple[np.ndarray, np.ndarray]:
        """``(log det S_k, NIS_k)`` at ``rows`` (module doc)."""
        from relnav.quat import rotation_matrix

        p = out["covariances"][rows][:, POSE_ROWS[:, None], POSE_ROWS[None, :]]
        r = rr[rows]
        if self.observer_axes:  # the filter rotated R's attitude block into body axes
            rot_t = np.swapaxes(rotation_matrix(out["states"][rows, 6:10]), 1, 2)
            t = np.zeros((len(rows), 6, 6))
            t[:, 0:3, 0:3] = np.eye(3)
            t[:, 3:6, 3:6] = rot_t
            r = t @ r @ np.swapaxes(t, 1, 2)
        acc = np.asarray(out["accepted"], dtype=bool)[rows]
        logdet = np.empty(len(rows))
        ld_r = self.logdet_r0[rows] + 3.0 * (math.log(s_r) + math.log(s_th))
        if np.any(acc):
            # S⁻¹ = R⁻¹ (R − A⁺) R⁻¹: log det S = 2 log det R − log det(R − A⁺)
            sign, ld = np.linalg.slogdet(r[acc] - p[acc])
            logdet[acc] = np.where(sign > 0, 2.0 * ld_r[acc] - ld, np.inf)
        if np.any(~acc):
            sign, ld = np.linalg.slogdet(p[~acc] + r[~acc])
            logdet[~acc] = np.where(sign > 0, ld, np.inf)
        return logdet, np.asarray(out["nis"])[rows]

    def neg_log_likelihood(self, theta: np.ndarray, mask: np.ndarray, robust: bool) -> float:
        if not np.all(np.isfinite(theta)) or np.any(np.abs(theta) > 200):
            return math.inf
        try:
            out, rr = self.run(theta, mask, ROBUST_GATE if robust else None)
        except ValueError:
            return math.inf
        rows = np.flatnonzero(self.counted & mask & np.asarray(out["updated"], dtype=bool))
        if rows.size == 0:
            return math.inf
        logdet, nis = self.terms(out, rr, rows, float(np.exp(theta[2])), float(np.exp(theta[3])))
        if robust:  # the multivariate t's -2 log density, up to a constant (module doc)
            rho = (ROBUST_DOF + 6.0) * np.log1p(np.maximum(nis, 0.0) / ROBUST_DOF)
        else:
            rho = nis
        v = 0.5 * float(np.sum(logdet + rho))
        return v if math.isfinite(v) else math.inf

    def outliers(self, theta: np.ndarray) -> np.ndarray:
        """Poses whose NIS at ``theta`` (the gated filter over every pose) is beyond the trim threshold."""
        out, _ = self.run(theta, self.valid, ROBUST_GATE)
        nis = np.asarray(out["nis"])
        return self.valid & np.isfinite(nis) & (nis > _chi2(1.0 - TRIM_TAIL, 6))


def _minimise(prob: Problem, theta0: np.ndarray, mask: np.ndarray, robust: bool) -> tuple[np.ndarray, float]:
    """The robust pass (gated, not smooth): Nelder-Mead from wide steps; the Gaussian passes
    (a fixed trimmed set, smooth): L-BFGS-B on central differences."""
    from scipy.optimize import minimize

    f = lambda th: prob.neg_log_likelihood(th, mask, robust)  # noqa: E731
    if robust:
        res = minimize(f, theta0, method="Nelder-Mead",
                       options={"xatol": 0.05, "fatol": 0.5, "maxfev": 400, "initial_simplex": _simplex(theta0, 1.0)})
    else:
        res = minimize(f, theta0, method="L-BFGS-B", options={"maxiter": 100, "ftol": 1e-10, "gtol": 1e-3, "eps": 1e-6})
        if not res.success or not np.isfinite(res.fun):
            res = minimize(f, theta0, method="Nelder-Mead",
                           options={"xatol": 1e-3, "fatol": 1e-4, "maxfev": 1500, "initial_simplex": _simplex(theta0, 0.3)})
    return np.asarray(res.x), float(res.fun)


def _simplex(theta0: np.ndarray, step: float) -> np.ndarray:
    s = np.tile(theta0, (len(theta0) + 1, 1))
    for i in range(len(theta0)):
        s[i + 1, i] += step
    return s


def _hessian(prob: Problem, theta: np.ndarray, mask: np.ndarray, h: float = 0.05) -> np.ndarray:
    n = len(theta)
    f0 = prob.neg_log_likelihood(theta, mask, False)
    hess = np.zeros((n, n))
    e = np.eye(n) * h
    fp = [prob.neg_log_likelihood(theta + e[i], mask, False) for i in range(n)]
    fm = [prob.neg_log_likelihood(theta - e[i], mask, False) for i in range(n)]
    for i in range(n):
        hess[i, i] = (fp[i] - 2 * f0 + fm[i]) / h**2
        for j in range(i + 1, n):
            fpp = prob.neg_log_likelihood(theta + e[i] + e[j], mask, False)
            fmm = prob.neg_log_likelihood(theta - e[i] - e[j], mask, False)
            hess[i, j] = hess[j, i] = (fpp - fp[i] - fp[j] + 2 * f0 - fm[i] - fm[j] + fmm) / (2 * h**2)
    return hess


def start_values(scenario: "Scenario") -> np.ndarray:
    """``log`` of the scenario's own intensities (the search starts there)."""
    f, t = scenario.filter.psds(scenario.disturbance)
    q_f = float(np.trace(f)) / 3.0
    q_t = float(np.trace(t)) / 3.0
    if not (q_f > 0 and q_t > 0):
        raise TuneError("the scenario's force or torque PSD is 0: give filter.force_psd_n2_s / torque_psd_n2m2_s > 0 "
                        "to start the search from")
    return np.log([q_f, q_t, 1.0, 1.0])


def tune(scenario: "Scenario", log: PoseLog, *, burn_in_s: float = 2.0) -> TuneResult:
    """The module doc's estimate of :data:`PARAMS` from ``log``."""
    t0 = time.perf_counter()
    prob = Problem(scenario, log, burn_in_s)
    theta = start_values(scenario)
    notes = []
    theta, _ = _minimise(prob, theta, prob.valid, robust=True)
    trimmed = prob.outliers(theta)
    passes = 0
    for passes in range(1, MAX_TRIM_PASSES + 1):
        mask = prob.valid & ~trimmed
        theta, nll = _minimise(prob, theta, mask, robust=False)
        again = prob.outliers(theta)
        if np.array_equal(again, trimmed):
            break
        trimmed = again
    else:
        notes.append(f"the trimmed set still changed after {MAX_TRIM_PASSES} passes")
    mask = prob.valid & ~trimmed
    hess = _hessian(prob, theta, mask)
    try:
        cov = np.linalg.inv(hess)
        std = np.sqrt(np.where(np.diag(cov) > 0, np.diag(cov), np.nan))
    except np.linalg.LinAlgError:
        std = np.full(4, np.nan)
    if not np.all(np.isfinite(std)):
        notes.append("the observed information is not positive definite: an intensity is not identifiable from this "
                     "log (no interval given)")
    est = np.exp(theta)
    cam = scenario.camera
    fs0 = scenario.filter
    base_r = base_th = None
    if log.cov is None:
        fs = scenario.filter
        base_r = cam.white_sigma_position_m * math.sqrt(fs.meas_cov_scale * fs.meas_cov_scale_position)
        base_th = cam.white_sigma_attitude_rad * math.sqrt(fs.meas_cov_scale * fs.meas_cov_scale_attitude)
        if log.eta2 is not None:
            notes.append("the log has eta2: the sigmas are those at eta2 <= pixel_sigma_px^2 (R is scaled above it)")
    return TuneResult(est, np.exp(theta - 1.96 * std), np.exp(theta + 1.96 * std), std, float(nll), int(np.sum(trimmed)),
                      int(np.sum(prob.counted & mask)), passes, prob.evaluations, time.perf_counter() - t0, base_r, base_th,
                      log.cov is not None, notes, (fs0.meas_cov_scale_position, fs0.meas_cov_scale_attitude))


def _g(v: float) -> str:
    return f"{v:.4g}"


def fragment(res: TuneResult, log_name: str) -> str:
    """The config fragment to paste (TOML)."""
    lo, hi = res.ci_low, res.ci_high
    lines = [f"# relnav tune {log_name}: maximum innovation likelihood, {res.used} poses ({res.trimmed} trimmed as "
             "outliers)", "# 95 % intervals from the observed information in [brackets]", "[filter]"]
    lines.append(f"force_psd_n2_s = [{_g(res.estimate[0])}, {_g(res.estimate[0])}, {_g(res.estimate[0])}]  "
                 f"# N^2 s, observer axes [{_g(lo[0])}, {_g(hi[0])}]")
    lines.append(f"torque_psd_n2m2_s = [{_g(res.estimate[1])}, {_g(res.estimate[1])}, {_g(res.estimate[1])}]  "
                 f"# N^2 m^2 s, body axes [{_g(lo[1])}, {_g(hi[1])}]")
    sig = res.sigma()
    if sig is not None:
        s_r, s_t = sig
        f = lambda i, b: (b * math.sqrt(lo[i]), b * math.sqrt(hi[i]))  # noqa: E731
        (rl, rh), (tl, th) = f(2, res.base_sigma_r_m or 0.0), f(3, res.base_sigma_theta_rad or 0.0)
        lines += ["meas_cov_scale = 1.0  # the sigmas below are the measurement covariance",
                  "meas_cov_scale_position = 1.0", "meas_cov_scale_attitude = 1.0"]
        lines += ["[camera]", f"white_sigma_position_m = {_g(s_r)}  # m [{_g(rl)}, {_g(rh)}]",
                  f"white_sigma_attitude_rad = {_g(s_t)}  # rad [{_g(tl)}, {_g(th)}]"]
    else:
        cur = res.base_scales
        lines.append(f"meas_cov_scale_position = {_g(res.estimate[2] * cur[0])}  # on the log's position covariance "
                     f"[{_g(lo[2] * cur[0])}, {_g(hi[2] * cur[0])}]")
        lines.append(f"meas_cov_scale_attitude = {_g(res.estimate[3] * cur[1])}  # on the log's attitude covariance "
                     f"[{_g(lo[3] * cur[1])}, {_g(hi[3] * cur[1])}]")
    for n in res.notes:
        lines.append(f"# note: {n}")
    return "\n".join(lines) + "\n"


def summary(res: TuneResult, log_path: Path, command: str) -> dict[str, Any]:
    return {
        "title": f"tune of {log_path.name}",
        "command": command,
        "method": "maximum innovation likelihood (prediction-error decomposition), MEKF; Huber start, trimming by NIS",
        "parameters": [{"name": n, "estimate": float(res.estimate[i]), "ci95_low": float(res.ci_low[i]),
                        "ci95_high": float(res.ci_high[i]), "std_of_log": float(res.std_log[i])}
                       for i, n in enumerate(PARAMS)],
        "sigma_position_m": None if res.sigma() is None else res.sigma()[0],  # type: ignore[index]
        "sigma_attitude_rad": None if res.sigma() is None else res.sigma()[1],  # type: ignore[index]
        "poses_used": res.used,
        "trimmed_outliers": res.trimmed,
        "trim_passes": res.passes,
        "likelihood_evaluations": res.evaluations,
        "runtime_s": res.runtime_s,
        "neg_log_likelihood": res.neg_log_likelihood,
        "notes": res.notes,
    }


__all__ = ["LogError", "TuneError", "TuneResult", "tune", "fragment", "summary", "PARAMS"]
