"""Logs written by a program other than relnav: a rigid body integrated with
scipy.integrate.solve_ivp (its own equations, not relnav's propagator) and noise drawn here
with numpy, written as CSV or Parquet in the replay log format (docs/data-format.md)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

MASS_KG = 4.16  # the scenario default body (relnav.scenario), restated
INERTIA_KG_M2 = np.diag([0.02836, 0.02602, 0.02318])
POSE = ("rx", "ry", "rz", "qw", "qx", "qy", "qz")
TRUTH = tuple(f"truth_{s}" for s in ("rx", "ry", "rz", "vx", "vy", "vz", "qw", "qx", "qy", "qz", "wx", "wy", "wz"))


def _wxyz(r: Rotation) -> np.ndarray:
    q = np.atleast_2d(r.as_quat())
    return np.column_stack([q[:, 3], q[:, :3]])


def _rot(q_wxyz: np.ndarray) -> Rotation:
    q = np.atleast_2d(q_wxyz)
    return Rotation.from_quat(np.column_stack([q[:, 1:], q[:, 0]]))


def _rhs(force_b: np.ndarray, torque_b: np.ndarray, force_o: np.ndarray, torque_o: np.ndarray):
    jinv = np.linalg.inv(INERTIA_KG_M2)

    def f(_t: float, y: np.ndarray) -> np.ndarray:
        q = y[6:10] / np.linalg.norm(y[6:10])
        w = y[10:13]
        rot = _rot(q).as_matrix()[0]
        acc = (rot @ force_b + force_o) / MASS_KG
        tau = torque_b + rot.T @ torque_o
        qw, qx, qy, qz = q
        # q' = 1/2 q ⊗ [0, w]
        dq = 0.5 * np.array([-qx * w[0] - qy * w[1] - qz * w[2],
                             qw * w[0] + qy * w[2] - qz * w[1],
                             qw * w[1] + qz * w[0] - qx * w[2],
                             qw * w[2] + qx * w[1] - qy * w[0]])
        dw = jinv @ (tau - np.cross(w, INERTIA_KG_M2 @ w))
        return np.concatenate([y[3:6], acc, dq, dw])

    return f


@dataclass
class Motion:
    t_s: np.ndarray
    x: np.ndarray  # (N, 13) truth
    force_body_n: np.ndarray  # (N, 3) held from row k to k+1
    torque_body_nm: np.ndarray


def integrate(t_s: np.ndarray, x0: np.ndarray, force_body_n: np.ndarray | None = None,
              torque_body_nm: np.ndarray | None = None, force_obs_n: np.ndarray | None = None,
              torque_obs_nm: np.ndarray | None = None) -> Motion:
    """Truth at ``t_s`` from ``x0``, inputs (N, 3) held from each row's time to the next
    (DOP853, tight tolerances; one solve per stretch of constant inputs)."""
    n = len(t_s)
    z = np.zeros((n, 3))
    fb, tb = (z if a is None else a for a in (force_body_n, torque_body_nm))
    fo, to = (z if a is None else a for a in (force_obs_n, torque_obs_nm))
    u = np.hstack([fb, tb, fo, to])
    change = np.flatnonzero(np.any(np.diff(u, axis=0) != 0, axis=1)) + 1
    bounds = np.concatenate([[0], change, [n - 1]])
    x = np.empty((n, 13))
    x[0] = x0
    y = np.asarray(x0, dtype=float)
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b <= a:
            continue
        sol = solve_ivp(_rhs(fb[a], tb[a], fo[a], to[a]), (t_s[a], t_s[b]), y, method="DOP853",
                        t_eval=t_s[a:b + 1], rtol=1e-11, atol=1e-12)
        assert sol.success, sol.message
        x[a:b + 1] = sol.y.T
        y = sol.y[:, -1]
    x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
    return Motion(t_s, x, fb, tb)


def noisy_poses(x: np.ndarray, sigma_r_m: np.ndarray, sigma_th_rad: np.ndarray, rng: np.random.Generator
                ) -> tuple[np.ndarray, np.ndarray]:
    """Observer-axes position with N(0, σ_r²) noise and attitude ``q ⊗ exp(δθ)`` with body
    δθ ~ N(0, σ_θ²); σ per row (N, 3)."""
    n = len(x)
    r = x[:, 0:3] + sigma_r_m * rng.standard_normal((n, 3))
    dth = sigma_th_rad * rng.standard_normal((n, 3))
    q = _wxyz(_rot(x[:, 6:10]) * Rotation.from_rotvec(dth))
    return r, q


def write_log(path: Path, columns: dict[str, np.ndarray], *, sidecar: dict | None = None,
              parquet_metadata: dict | None = None) -> Path:
    """``columns`` as CSV (``repr`` of every float: exact) or Parquet (by the suffix)."""
    if path.suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.parquet as pq

        table = pa.table({k: np.asarray(v) for k, v in columns.items()})
        if parquet_metadata is not None:
            table = table.replace_schema_metadata({b"relnav": json.dumps(parquet_metadata).encode()})
        pq.write_table(table, path, row_group_size=1000)
    else:
        names = list(columns)
        arrays = [np.asarray(columns[k]) for k in names]
        lines = [",".join(names)]
        for i in range(len(arrays[0])):
            cells = []
            for a in arrays:
                v = a[i]
                if np.issubdtype(a.dtype, np.integer):
                    cells.append(str(int(v)))
                else:
                    cells.append("" if np.isnan(v) else repr(float(v)))
            lines.append(",".join(cells))
        path.write_text("\n".join(lines) + "\n")
    if sidecar is not None:
        path.with_suffix(".json").write_text(json.dumps(sidecar))
    return path


def pose_columns(t_s: np.ndarray, r: np.ndarray, q: np.ndarray) -> dict[str, np.ndarray]:
    cols: dict[str, np.ndarray] = {"t_s": t_s}
    for i, c in enumerate(POSE):
        cols[c] = r[:, i] if i < 3 else q[:, i - 3]
    return cols


def truth_columns(x: np.ndarray) -> dict[str, np.ndarray]:
    return {c: x[:, i] for i, c in enumerate(TRUTH)}


def tumbling_x0() -> np.ndarray:
    """1.5 m away, drifting, tumbling (a paper-like relative state)."""
    q0 = _wxyz(Rotation.from_rotvec([0.3, -0.2, 0.5]))[0]
    return np.concatenate([[1.5, 0.1, -0.05], [0.002, -0.001, 0.0005], q0, [0.05, -0.08, 0.12]])


def _quat_mul_n(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw], axis=-1)


def random_walks(trials: int, seconds: float, dt_s: float, force_psd_n2_s: float, torque_psd_n2m2_s: float,
                 rng: np.random.Generator, substeps: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """``trials`` rigid bodies driven by white force (observer axes) and torque (body axes)
    of the given PSDs: the noise is held over ``dt_s / substeps`` with variance PSD / h, and
    the equations integrated by a fixed-step RK4 of that step (numpy, all trials at once;
    not relnav's propagator). Returns ``(t_s (N,), x (trials, N, 13))`` at the row times."""
    n = int(round(seconds / dt_s)) + 1
    h = dt_s / substeps
    jinv = np.linalg.inv(INERTIA_KG_M2)
    y = np.tile(tumbling_x0(), (trials, 1))
    out = np.empty((trials, n, 13))
    out[:, 0] = y

    def f(y: np.ndarray, fo: np.ndarray, tb: np.ndarray) -> np.ndarray:
        q = y[:, 6:10] / np.linalg.norm(y[:, 6:10], axis=1, keepdims=True)
        w = y[:, 10:13]
        dq = 0.5 * _quat_mul_n(q, np.concatenate([np.zeros((len(y), 1)), w], axis=1))
        jw = w @ INERTIA_KG_M2.T
        dw = (tb - np.cross(w, jw)) @ jinv.T
        return np.concatenate([y[:, 3:6], fo / MASS_KG, dq, dw], axis=1)

    sf, st = math.sqrt(force_psd_n2_s / h), math.sqrt(torque_psd_n2m2_s / h)
    for k in range(1, n):
        for _ in range(substeps):
            fo = sf * rng.standard_normal((trials, 3))
            tb = st * rng.standard_normal((trials, 3))
            k1 = f(y, fo, tb)
            k2 = f(y + 0.5 * h * k1, fo, tb)
            k3 = f(y + 0.5 * h * k2, fo, tb)
            k4 = f(y + h * k3, fo, tb)
            y = y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            y[:, 6:10] /= np.linalg.norm(y[:, 6:10], axis=1, keepdims=True)
        out[:, k] = y
    return np.arange(n) * dt_s, out


def with_outliers(r: np.ndarray, q: np.ndarray, fraction: float, rng: np.random.Generator) -> np.ndarray:
    """Replace ``fraction`` of the poses (in place) by wild ones (5-30 cm off, attitude
    turned by 20-90 degrees); returns the mask."""
    n = len(r)
    bad = rng.random(n) < fraction
    k = int(np.sum(bad))
    d = rng.standard_normal((k, 3))
    r[bad] += d / np.linalg.norm(d, axis=1, keepdims=True) * rng.uniform(0.05, 0.3, (k, 1))
    axis = rng.standard_normal((k, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    turn = Rotation.from_rotvec(axis * np.radians(rng.uniform(20, 90, (k, 1))))
    q[bad] = _wxyz(_rot(q[bad]) * turn)
    return bad
