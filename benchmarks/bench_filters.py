"""Filter benchmark: relnav's UKF (USQUE, Rust) against the same UKF written with filterpy's
``UnscentedKalmanFilter`` and attitude hooks, on the same model and the same data, measured
side by side in one run; and relnav's MEKF.

The filterpy filter is USQUE as relnav runs it: a 12-element state ``[r, v, phi, omega]``
with the attitude held as the rotation vector ``phi`` of ``q_obs_from_body``; the hooks
compose and compare attitudes multiplicatively with the same generalized Rodrigues
parameters (a = 1, f = 4): ``subtract`` (filterpy's sigma-point "x - (-U)") is
``x ⊞ U`` = ``q ⊗ dq(g)``, ``residual_x``/``residual_z`` are ``GRP(q_b* ⊗ q_a)``,
``x_mean_fn``/``z_mean_fn`` average the GRPs about the first sigma point, ``state_add``
is ``⊞``. ``fx`` is RK4 of the same equations (6)-(9) with the full inertia tensor, in
numpy; ``JulierSigmaPoints(12, kappa=1)`` has relnav's weights (lambda = 1). Process noise
is the leading-order discrete noise of the same PSDs (relnav's series adds terms ~1e-4
smaller), so the two filters' estimates agree closely; the run prints how closely.

Timings are per 100 Hz step (predict 10 ms + update), medians over repeats:

- relnav via ``relnav.run_filter`` (the loop in Rust, GIL released): the filter's own cost;
- relnav via ``Ukf.process`` called from Python once per step: what a Python loop pays;
- filterpy, per ``predict`` + ``update``.

    .venv/bin/python benchmarks/bench_filters.py            # ~30 s
    .venv/bin/python benchmarks/bench_filters.py --quick    # a smoke run
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import numpy as np
from filterpy.kalman import JulierSigmaPoints, UnscentedKalmanFilter

import relnav
from relnav.results import machine_description

#: the SPHERES body of the paper's scenario (the numbers live in the config, not here)
_BODY = relnav.load_scenario(Path(__file__).resolve().parents[1] / "configs" / "spin_x.toml").body
MASS, J = _BODY.mass_kg, _BODY.inertia_kg_m2
J_INV = np.linalg.inv(J)
X0 = np.array([1.0, 0, 0, -0.1, 0, 0, 0, 0, 0, 1.0, 0.1, -0.02, -0.0001])
DT = 0.01
FORCE_PSD, TORQUE_PSD = 1e-8, 1e-10
SIG_R, SIG_TH = 0.002, 0.02
R = np.diag([SIG_R**2] * 3 + [SIG_TH**2] * 3)
P0 = np.diag([0.01**2] * 3 + [0.2**2] * 3 + [0.05**2] * 3 + [0.3**2] * 3)


# --- quaternion helpers (scalar first, Hamilton) ---------------------------------------


def qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def qconj(q):
    return np.array([q[0], -q[1], -q[2], -q[3]])


def q_from_rotvec(p):
    a = np.linalg.norm(p)
    if a < 1e-12:
        return np.array([1.0, 0.5 * p[0], 0.5 * p[1], 0.5 * p[2]]) / np.sqrt(1 + 0.25 * a * a)
    return np.concatenate([[np.cos(a / 2)], np.sin(a / 2) * p / a])


def rotvec_from_q(q):
    q = q if q[0] >= 0 else -q
    n = np.linalg.norm(q[1:])
    if n < 1e-12:
        return 2 * q[1:]
    return 2 * np.arctan2(n, q[0]) * q[1:] / n


def grp(q):  # a = 1, f = 4
    q = q if q[0] >= 0 else -q
    return 4.0 * q[1:] / (1.0 + q[0])


def q_from_grp(g):
    g2 = g @ g
    w = (-g2 + 4.0 * np.sqrt(16.0)) / (16.0 + g2)
    return np.concatenate([[w], (1.0 + w) * g / 4.0])


# --- the model (eqs. 6-9), RK4 --------------------------------------------------------


def deriv(x):
    q, w = x[6:10], x[10:13]
    qd = 0.5 * qmul(q, np.array([0.0, *w]))
    wd = J_INV @ (-np.cross(w, J @ w))
    return np.concatenate([x[3:6], np.zeros(3), qd, wd])


def rk4(x, dt):
    k1 = deriv(x)
    k2 = deriv(x + 0.5 * dt * k1)
    k3 = deriv(x + 0.5 * dt * k2)
    k4 = deriv(x + dt * k3)
    y = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    y[6:10] /= np.linalg.norm(y[6:10])
    return y


# --- filterpy hooks ---------------------------------------------------------------------


def to13(x):
    return np.concatenate([x[0:6], q_from_rotvec(x[6:9]), x[9:12]])


def to12(y):
    return np.concatenate([y[0:6], rotvec_from_q(y[6:10]), y[10:13]])


def boxplus(x, dx):
    out = x + dx
    out[6:9] = rotvec_from_q(qmul(q_from_rotvec(x[6:9]), q_from_grp(dx[6:9])))
    return out


def sp_subtract(x, y):  # filterpy's sigma points call subtract(x, -U) for x + U
    return boxplus(x, -y)


def attitude_residual(att: slice):
    """filterpy's residual hook for a vector whose ``att`` entries are a rotation vector:
    additive elsewhere, the GRP of ``q_b* ⊗ q_a`` in the attitude."""
    def residual(a, b):
        d = a - b
        d[att] = grp(qmul(qconj(q_from_rotvec(b[att])), q_from_rotvec(a[att])))
        return d
    return residual


def attitude_mean(att: slice):
    """filterpy's mean hook: weighted mean elsewhere, the GRPs averaged about the first
    sigma point in the attitude (``att``)."""
    def mean(sigmas, wm):
        m = wm @ sigmas
        q0 = q_from_rotvec(sigmas[0, att])
        g = sum(w * grp(qmul(qconj(q0), q_from_rotvec(s[att]))) for w, s in zip(wm, sigmas))
        m[att] = rotvec_from_q(qmul(q0, q_from_grp(g)))
        return m
    return mean


STATE_ATT, MEAS_ATT = slice(6, 9), slice(3, 6)
residual_x, x_mean = attitude_residual(STATE_ATT), attitude_mean(STATE_ATT)
residual_z, z_mean = attitude_residual(MEAS_ATT), attitude_mean(MEAS_ATT)


def fx(x, dt):
    return to12(rk4(to13(x), dt))


def hx(x):
    return np.concatenate([x[0:3], x[6:9]])


def qd_leading(dt):
    qa = np.eye(3) * FORCE_PSD / MASS**2
    qw = J_INV @ (np.eye(3) * TORQUE_PSD) @ J_INV.T
    q = np.zeros((12, 12))
    q[0:3, 0:3], q[0:3, 3:6], q[3:6, 3:6] = qa * dt**3 / 3, qa * dt**2 / 2, qa * dt
    q[6:9, 6:9], q[6:9, 9:12], q[9:12, 9:12] = qw * dt**3 / 3, qw * dt**2 / 2, qw * dt
    q[3:6, 0:3], q[9:12, 6:9] = q[0:3, 3:6].T, q[6:9, 9:12].T
    return q


def filterpy_ukf(x0_13):
    pts = JulierSigmaPoints(12, kappa=1.0, subtract=sp_subtract)
    f = UnscentedKalmanFilter(12, 6, DT, hx, fx, pts, x_mean_fn=x_mean, z_mean_fn=z_mean,
                              residual_x=residual_x, residual_z=residual_z, state_add=boxplus)
    f.x = to12(x0_13)
    f.P = P0.copy()
    f.Q = qd_leading(DT)
    f.R = R.copy()
    return f


# --- data -------------------------------------------------------------------------------


def data(steps: int, seed: int = 1):
    rng = np.random.default_rng(seed)
    f_obs = rng.normal(0, np.sqrt(FORCE_PSD / DT), (steps, 3))
    tau = rng.normal(0, np.sqrt(TORQUE_PSD / DT), (steps, 3))
    truth = relnav.propagate(X0, DT, steps, MASS, J, torque_body_nm=tau, force_obs_n=f_obs)
    t = np.arange(steps + 1) * DT
    r = truth[:, :3] + rng.normal(0, SIG_R, (steps + 1, 3))
    q = np.array([qmul(truth[k, 6:10], q_from_rotvec(rng.normal(0, SIG_TH, 3))) for k in range(steps + 1)])
    return t, truth, r, q


def median_per_step(fn, steps: int, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append((time.perf_counter() - t0) / steps)
    return statistics.median(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    steps = 500 if a.quick else 2000
    fp_steps = 50 if a.quick else 300
    repeats = 3 if a.quick else 11
    t, truth, r, q = data(steps)
    x0 = relnav.init_from_measurement(r[0], q[0])
    args = (t, r, q, R, MASS, J, FORCE_PSD, TORQUE_PSD, P0)

    def rn(kind):
        return lambda: relnav.run_filter(kind, *args)

    ukf_batch = median_per_step(rn("ukf"), steps, repeats)
    mekf_batch = median_per_step(rn("mekf"), steps, repeats)

    def ukf_loop():
        f = relnav.Ukf(x0, P0, MASS, J, FORCE_PSD, TORQUE_PSD)
        for k in range(1, steps + 1):
            f.process(t[k], r[k], q[k], R)

    ukf_class = median_per_step(ukf_loop, steps, repeats)

    fp_est = []

    def fp_loop():
        f = filterpy_ukf(x0)
        fp_est.clear()
        for k in range(1, fp_steps + 1):
            f.predict()
            f.update(np.concatenate([r[k], rotvec_from_q(q[k])]))
            fp_est.append(to13(f.x))

    fp = median_per_step(fp_loop, fp_steps, max(1, repeats // 4))

    # same model, same data: how far apart are the two UKFs?
    ref = relnav.run_filter("ukf", *args)["states"][1 : fp_steps + 1]
    fpx = np.array(fp_est)
    sd = np.sqrt(np.diagonal(relnav.run_filter("ukf", *args)["covariances"][1 : fp_steps + 1], axis1=1, axis2=2))
    dq = np.array([rotvec_from_q(qmul(qconj(a[6:10]), b[6:10])) for a, b in zip(ref, fpx)])
    d = np.concatenate([fpx[:, 0:6] - ref[:, 0:6], dq, fpx[:, 10:13] - ref[:, 10:13]], axis=1)
    worst = float(np.max(np.abs(d) / sd))

    import filterpy

    print("machine: " + machine_description(f"filterpy {filterpy.__version__}"))
    print(f"data: paper scenario (spin_x), white noise, {steps} steps at 100 Hz (filterpy: {fp_steps})")
    print(f"{'per 100 Hz step (predict 10 ms + update)':44s} {'median':>12s}")
    print(f"{'relnav MEKF (run_filter)':44s} {mekf_batch * 1e6:10.2f} µs")
    print(f"{'relnav UKF (run_filter)':44s} {ukf_batch * 1e6:10.2f} µs")
    print(f"{'relnav UKF (Ukf.process from Python)':44s} {ukf_class * 1e6:10.2f} µs")
    print(f"{'filterpy UKF, same model + attitude hooks':44s} {fp * 1e6:10.1f} µs")
    print(f"ratio filterpy / relnav UKF (run_filter): {fp / ukf_batch:8.0f}x")
    print(f"ratio filterpy / relnav UKF (Python loop): {fp / ukf_class:8.0f}x")
    print(f"same-model check: worst |filterpy - relnav| over {fp_steps} steps = {worst:.2e} of relnav's 1-sigma")


if __name__ == "__main__":
    main()
