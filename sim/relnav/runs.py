"""One run of the testbed: MuJoCo truth → camera → both filters → comparison.

A run is fully determined by its scenario and seed. The pieces:

1. ``simulate_truth(scenario, seed)``: MuJoCo, the independent truth (air drafts seeded);
2. ``simulate_measurements(scenario, truth, seed)``: the camera (its own seeded streams);
3. each filter of ``[filter] kinds`` through ``relnav.run_filter`` in-process, or through
   the Zenoh estimator process (``bus=``) — the same Rust code either way;
4. the native Rust propagator from the true initial state with the known (thruster) inputs
   only, i.e. what dead reckoning without a camera would give.

Row ``k`` of every output is truth step ``k`` (``t = k dt``). The filters see one row per
truth step: a camera image at that step is a measurement (``valid``), any other step is
reported as a prediction made on a copy of the filter, so the filter itself only ever sees
the measurements, exactly as the estimator process does. A filter holds one thruster input
over each interval between measurements; it is given the mean of the truth's per-step
thruster inputs over that interval (``relnav.interval_inputs``): the same impulse.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from relnav import _relnav
from relnav.camera import Measurements, simulate_measurements
from relnav.metrics import ERROR_NAMES, STATE_NAMES, error_state, rms
from relnav.scenario import Scenario
from relnav.track import FilterTrack
from relnav.truth import TruthRun, simulate_truth


class RunError(RuntimeError):
    """A run could not be completed (the message says which stage and why)."""


@dataclass(frozen=True)
class RunResult:
    """Everything one run produced, on the truth grid."""

    scenario: Scenario
    seed: int
    truth: TruthRun
    meas: Measurements
    #: (M,) truth step of each image
    meas_step: np.ndarray
    #: (N, 13) the native propagator
    prop: np.ndarray
    tracks: dict[str, FilterTrack]
    #: what the estimator reported, for bus runs
    bus_status: dict[str, Any] = field(default_factory=dict)

    @property
    def t_s(self) -> np.ndarray:
        return self.truth.t

    def errors(self, kind: str) -> np.ndarray:
        """(N, 12) ``truth ⊟ estimate``."""
        return error_state(self.tracks[kind].states, self.truth.x)

    def nees(self, kind: str) -> np.ndarray:
        """(N,) NEES of ``kind`` against truth (NaN before initialisation)."""
        tr = self.tracks[kind]
        ok = np.all(np.isfinite(tr.states), axis=1)
        if np.all(ok):  # the usual case: no copies of the (N, 12, 12) covariances
            return _relnav.nees(tr.states, tr.covariances, np.ascontiguousarray(self.truth.x))
        out = np.full(len(self.t_s), np.nan)
        if np.any(ok):
            out[ok] = _relnav.nees(
                np.ascontiguousarray(tr.states[ok]),
                np.ascontiguousarray(tr.covariances[ok]),
                np.ascontiguousarray(self.truth.x[ok]),
            )
        return out


# ---------------------------------------------------------------------------------------
# Running
# ---------------------------------------------------------------------------------------


def image_steps(truth: TruthRun, meas: Measurements) -> np.ndarray:
    """Truth step index of each image (image times lie on the truth grid)."""
    k = np.rint(np.asarray(meas.t_s) / truth.dt_s).astype(np.int64)
    if np.any(np.abs(k * truth.dt_s - meas.t_s) > 1e-9 * max(1.0, float(truth.t[-1]))) or np.any(k >= len(truth.t)):
        raise RunError("camera image times do not lie on the truth time grid (camera.rate_hz must divide 1/dt_s)")
    return k


@dataclass(frozen=True)
class FilterInputs:
    """The arrays every filter gets, one row per truth step (``relnav.run_filter`` layout)."""

    t_s: np.ndarray
    r_m: np.ndarray
    q: np.ndarray
    cov: np.ndarray
    valid: np.ndarray
    force_body_n: np.ndarray
    torque_body_nm: np.ndarray


def filter_inputs(scenario: Scenario, truth: TruthRun, meas: Measurements, steps: np.ndarray) -> FilterInputs:
    n = len(truth.t)
    r = np.full((n, 3), np.nan)
    q = np.full((n, 4), np.nan)
    q[:, 0] = 1.0
    cov = np.broadcast_to(np.eye(6), (n, 6, 6)).copy()
    valid = np.zeros(n, dtype=bool)
    v = np.asarray(meas.valid, dtype=bool)
    r[steps[v]] = meas.r_m[v]
    q[steps[v]] = meas.q[v]
    cov[steps[v]] = meas.cov[v] * scenario.filter.meas_cov_scale
    valid[steps[v]] = True
    # one input per inter-measurement interval: the mean over it (relnav-core's
    # interval_mean_inputs), which keeps every thruster pulse across missed frames
    t = np.ascontiguousarray(truth.t)
    f = _relnav.interval_inputs(t, np.ascontiguousarray(truth.thrust_force_body_n), t, valid)
    tau = _relnav.interval_inputs(t, np.ascontiguousarray(truth.thrust_torque_body_nm), t, valid)
    # rows without a measurement still need finite placeholders for the binding
    r[~valid] = 0.0
    q[~valid] = [1.0, 0.0, 0.0, 0.0]
    return FilterInputs(truth.t, r, q, cov, valid, f, tau)


def _filter_kwargs(scenario: Scenario) -> dict[str, Any]:
    fs = scenario.filter
    f_psd, tau_psd = fs.psds(scenario.disturbance)
    return dict(
        mass_kg=scenario.body.mass_kg,
        inertia_kg_m2=scenario.body.inertia_kg_m2,
        force_psd_n2_s=f_psd,
        torque_psd_n2m2_s=tau_psd,
        P0=fs.p0(),
        gate_probability=fs.gate_probability,
        max_dt_s=fs.max_dt_s,
    )


def _first_valid(fi: FilterInputs, scenario: Scenario) -> int:
    if scenario.filter.init == "truth":
        return 0
    idx = np.flatnonzero(fi.valid)
    if idx.size == 0:
        raise RunError("the camera produced no valid measurement: the filters cannot start")
    return int(idx[0])


def run_filters_inprocess(scenario: Scenario, fi: FilterInputs) -> dict[str, FilterTrack]:
    n = len(fi.t_s)
    start = _first_valid(fi, scenario)
    kw = _filter_kwargs(scenario)
    fs = scenario.filter
    tracks = {}
    for kind in fs.kinds:
        extra: dict[str, Any] = {}
        if fs.init == "truth":
            extra = dict(x0=scenario.initial.x0, t0_s=0.0)
        else:
            extra = dict(omega0_b_rad_s=fs.init_omega_b_rad_s)
        sl = slice(start, None)
        out = _relnav.run_filter(
            kind,
            np.ascontiguousarray(fi.t_s[sl]),
            np.ascontiguousarray(fi.r_m[sl]),
            np.ascontiguousarray(fi.q[sl]),
            np.ascontiguousarray(fi.cov[sl]),
            force_body_n=np.ascontiguousarray(fi.force_body_n[sl]),
            torque_body_nm=np.ascontiguousarray(fi.torque_body_nm[sl]),
            valid=np.ascontiguousarray(fi.valid[sl]),
            **kw,
            **extra,
        )
        # the filter's rows start..n-1 of the truth grid; the rows before hold no estimate
        tracks[kind] = FilterTrack.from_run_filter(fi.t_s[sl], out).placed(np.arange(start, n), n, fi.t_s)
    return tracks


def run_filters_bus(scenario: Scenario, fi: FilterInputs, bus: Any, target: str) -> tuple[dict[str, FilterTrack], dict[str, Any]]:
    """Both filters through the Zenoh estimator on ``bus`` (a ready :class:`relnav.bus.Bus`).

    The estimator publishes estimates only for measurements; the rows without one hold the
    prediction from the last published estimate, made here with the same relnav-core code as
    in-process (:meth:`relnav.bus.BusRun.on_grid`), so the table equals the in-process one.
    """
    from relnav.bus import FilterSetup, PoseStream

    fs = scenario.filter
    kw = _filter_kwargs(scenario)
    v = fi.valid
    if not np.any(v):
        raise RunError("the camera produced no valid measurement: the filters cannot start")
    if fs.init == "truth":
        x0, init, t0 = scenario.initial.x0, "given", 0.0
    else:
        x0 = np.r_[np.zeros(10), fs.init_omega_b_rad_s]
        x0[6] = 1.0
        init, t0 = "first_measurement", 0.0
    setup = FilterSetup(
        mass_kg=kw["mass_kg"],
        inertia_kg_m2=kw["inertia_kg_m2"],
        force_psd_n2_s=kw["force_psd_n2_s"],
        torque_psd_n2m2_s=kw["torque_psd_n2m2_s"],
        x0=x0,
        p0=kw["P0"],
        t0_s=t0,
        init=init,
        gate_probability=kw["gate_probability"],
        max_substep_s=kw["max_dt_s"],
        filters=tuple(fs.kinds),
    )
    stream = PoseStream(
        t_s=np.ascontiguousarray(fi.t_s[v]),
        r_m=np.ascontiguousarray(fi.r_m[v]),
        q=np.ascontiguousarray(fi.q[v]),
        cov=np.ascontiguousarray(fi.cov[v]),
        force_body_n=np.ascontiguousarray(fi.force_body_n[v]),
        torque_body_nm=np.ascontiguousarray(fi.torque_body_nm[v]),
    )
    run = bus.run(target, stream, setup)
    n = len(fi.t_s)
    rows = np.flatnonzero(v)
    tracks = {kind: run.on_grid(kind, setup, rows, fi.t_s, fi.force_body_n, fi.torque_body_nm) for kind in fs.kinds}
    return tracks, dict(run.status)


def run_once(scenario: Scenario, seed: int = 0, *, bus: Any = None, target: str = "spheres") -> RunResult:
    """One complete run (see the module doc). ``bus``: a ready :class:`relnav.bus.Bus`."""
    truth = simulate_truth(scenario, seed=seed)
    meas = simulate_measurements(scenario, truth, seed=seed)
    steps = image_steps(truth, meas)
    fi = filter_inputs(scenario, truth, meas, steps)
    status: dict[str, Any] = {}
    if bus is None:
        tracks = run_filters_inprocess(scenario, fi)
    else:
        tracks, status = run_filters_bus(scenario, fi, bus, target)
    prop = _relnav.propagate(
        truth.x[0],
        truth.dt_s,
        len(truth.t) - 1,
        truth.mass_kg,
        truth.inertia_kg_m2,
        force_body_n=np.ascontiguousarray(truth.thrust_force_body_n),
        torque_body_nm=np.ascontiguousarray(truth.thrust_torque_body_nm),
    )
    return RunResult(scenario, seed, truth, meas, steps, prop, tracks, status)


# ---------------------------------------------------------------------------------------
# Tables and summaries
# ---------------------------------------------------------------------------------------


def run_table(res: RunResult) -> dict[str, np.ndarray]:
    """The columns of ``run.parquet`` (``docs/data-format.md``)."""
    n = len(res.t_s)
    cols: dict[str, np.ndarray] = {"t_s": res.t_s}
    for i, s in enumerate(STATE_NAMES):
        cols[f"truth_{s}"] = res.truth.x[:, i]
    meas = np.full((n, 13), np.nan)
    v = np.asarray(res.meas.valid, dtype=bool)
    meas[res.meas_step[v], 0:3] = res.meas.r_m[v]
    meas[res.meas_step[v], 6:10] = res.meas.q[v]
    for i, s in enumerate(STATE_NAMES):
        cols[f"meas_{s}"] = meas[:, i]
    valid = np.zeros(n, dtype=bool)
    valid[res.meas_step[v]] = True
    outl = np.zeros(n, dtype=bool)
    outl[res.meas_step] = np.asarray(res.meas.outlier, dtype=bool)
    eta2 = np.full(n, np.nan)
    eta2[res.meas_step[v]] = res.meas.eta2[v]
    cols["meas_valid"] = valid
    cols["meas_outlier"] = outl
    cols["meas_eta2"] = eta2
    for i, s in enumerate(STATE_NAMES):
        cols[f"prop_{s}"] = res.prop[:, i]
    for kind, tr in res.tracks.items():
        for i, s in enumerate(STATE_NAMES):
            cols[f"{kind}_{s}"] = tr.states[:, i]
        sig = tr.sigma
        err = res.errors(kind)
        for i, e in enumerate(ERROR_NAMES):
            cols[f"{kind}_sig_{e}"] = sig[:, i]
        for i, e in enumerate(ERROR_NAMES):
            cols[f"{kind}_err_{e}"] = err[:, i]
        cols[f"{kind}_nis"] = tr.nis
        cols[f"{kind}_accepted"] = tr.acceptance
        cols[f"{kind}_nees"] = res.nees(kind)
    return cols


def rms_table(res: RunResult, after_s: float = 0.0) -> list[dict[str, Any]]:
    """RMS error per error state for each filter (and the propagator), after ``after_s``."""
    t = res.t_s
    sel = t >= after_s
    rows = []
    errs = {k: res.errors(k)[sel] for k in res.tracks}
    errs["prop"] = error_state(res.prop, res.truth.x)[sel]
    units = ["m"] * 3 + ["m/s"] * 3 + ["rad"] * 3 + ["rad/s"] * 3
    for i, e in enumerate(ERROR_NAMES):
        row: dict[str, Any] = {"state": e, "unit": units[i]}
        for k, err in errs.items():
            row[f"{k}_rms"] = float(rms(err[:, i], axis=0))
        rows.append(row)
    return rows


def summary(res: RunResult, command: str = "") -> dict[str, Any]:
    t_conv = min(5.0, float(res.t_s[-1]) / 2)
    out: dict[str, Any] = {
        "title": f"run of {res.scenario.name}, seed {res.seed}",
        "description": res.scenario.description,
        "command": command,
        "scenario": res.scenario.name,
        "seed": res.seed,
        "camera_model": res.scenario.camera.model,
        "measurements": {
            "images": int(len(res.meas.t_s)),
            "valid": int(np.sum(res.meas.valid)),
            "outliers_injected": int(np.sum(res.meas.outlier)),
        },
        "tables": {f"RMS error after t = {t_conv:g} s": rms_table(res, after_s=t_conv)},
    }
    cons = []
    for k, tr in res.tracks.items():
        nees = res.nees(k)
        sel = res.t_s >= t_conv
        cons.append(
            {
                "filter": k,
                "mean_nees": float(np.nanmean(nees[sel])),
                "mean_nis": float(np.nanmean(tr.nis[sel])) if np.any(np.isfinite(tr.nis[sel])) else float("nan"),
                "updates": int(np.sum(np.isfinite(tr.nis))),
                "rejected_by_gate": int(np.sum(tr.updated & ~tr.accepted)),
            }
        )
    out["tables"]["consistency (NEES: 12 dof, NIS: 6 dof when consistent)"] = cons
    if res.bus_status:
        out["bus_status"] = res.bus_status
    return out


def print_summary(s: Mapping[str, Any], file: Any = None) -> None:
    import sys

    f = file or sys.stdout
    print(f"{s['title']}  ({s['measurements']['valid']}/{s['measurements']['images']} valid images, "
          f"{s['measurements']['outliers_injected']} outliers injected, camera model {s['camera_model']})", file=f)
    for name, rows in s["tables"].items():
        print(f"\n{name}", file=f)
        if not rows:
            continue
        cols = list(rows[0].keys())
        widths = [max(len(c), 10) for c in cols]
        print("  ".join(c.rjust(w) for c, w in zip(cols, widths)), file=f)
        for r in rows:
            cells = []
            for c, w in zip(cols, widths):
                v = r[c]
                cells.append((f"{v:.4g}" if isinstance(v, float) else str(v)).rjust(w))
            print("  ".join(cells), file=f)


def write_parquet(cols: Mapping[str, np.ndarray], path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({k: np.asarray(v) for k, v in cols.items()})
    pq.write_table(table, path)


def read_parquet(path: Path) -> dict[str, np.ndarray]:
    import pyarrow.parquet as pq

    t = pq.read_table(path)
    return {name: t.column(name).to_numpy() for name in t.column_names}


def write_run(res: RunResult, out_dir: Path, *, command: str = "", figures: bool = True) -> dict[str, Any]:
    """Write ``run.parquet``, ``summary.json``, ``scenario.json`` and the figures into
    ``out_dir`` atomically; returns the summary."""
    from relnav import plots
    from relnav.results import atomic_output_dir, json_default

    cols = run_table(res)
    s = summary(res, command)
    with atomic_output_dir(Path(out_dir)) as tmp:
        write_parquet(cols, tmp / "run.parquet")
        (tmp / "summary.json").write_text(json.dumps(s, indent=1, default=json_default), encoding="utf-8")
        (tmp / "scenario.json").write_text(json.dumps(res.scenario.raw, indent=1, default=json_default), encoding="utf-8")
        np.savetxt(tmp / "fiducials_body_m.csv", res.scenario.camera.layout.markers_b_m, delimiter=",",
                   header="x_m,y_m,z_m", comments="")
        if figures:
            plots.run_figures(cols, tmp)
    return s
