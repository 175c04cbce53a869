"""One run of the testbed: MuJoCo truth → camera → both filters → comparison.

A run is fully determined by its scenario and seed. The pieces:

1. ``simulate_truth(scenario, seed)``: MuJoCo, the independent truth (air drafts seeded);
2. ``simulate_measurements(scenario, truth, seed)``: the camera (its own seeded streams);
3. each filter of ``[filter] kinds`` through ``relnav.run_filter`` in-process, or through
   the Zenoh estimator process (``bus=``) — the same Rust code either way;
4. the native Rust propagator with the known (thruster) inputs only, i.e. what dead
   reckoning without a camera would give. By default (``[statistics] propagator_start =
   "filter"``) it starts from the filters' initial estimate at the filters' first time
   (NaN before): what a user without the filters' updates would have. ``"truth"`` starts
   it from the true initial state: an oracle no real system has, labelled so in every
   table.

Row ``k`` of every output is truth step ``k`` (``t = k dt``). The filters see one row per
truth step: a camera image at that step is a measurement (``valid``), any other step is
reported as a prediction made on a copy of the filter, so the filter itself only ever sees
the measurements, exactly as the estimator process does. A filter holds one thruster input
over each interval between measurements; it is given the mean of the *known* per-step
thruster inputs over that interval (``relnav.interval_inputs``): the same impulse. What is
known is ``[filter] actuator_knowledge``: by default the commanded valve schedule through
the nominal thruster geometry and forces (:func:`known_thrust`), which is exactly what
MuJoCo applied unless ``[dispersion]`` gave the trial's truth actuator errors; the filters'
mass and inertia are the nominal ``[body]`` unless ``[filter]`` gives its own.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from relnav import _relnav
from relnav.camera import Measurements, simulate_measurements
from relnav.filter_settings import filter_kwargs
from relnav.latency import grid_publish_times
from relnav.metrics import ERROR_NAMES, STATE_NAMES, error_state, nis_window_test, rms
from relnav.scenario import Scenario
from relnav.track import FilterTrack
from relnav.truth import TruthRun, commanded_thrust, simulate_truth, simulate_truth_batch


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
    #: (N, 13) the native propagator (NaN before its start, see ``prop_start``)
    prop: np.ndarray
    tracks: dict[str, FilterTrack]
    #: what the estimator reported, for bus runs
    bus_status: dict[str, Any] = field(default_factory=dict)
    #: where the propagator started: ``"filter"`` (the filters' initial estimate) or
    #: ``"truth"`` (the oracle)
    prop_start: str = "filter"

    @property
    def prop_label(self) -> str:
        """The propagator's name in tables: says where it started."""
        return "prop_oracle" if self.prop_start == "truth" else "prop"

    @property
    def t_s(self) -> np.ndarray:
        return self.truth.t

    def errors(self, kind: str) -> np.ndarray:
        """(N, 12) ``truth ⊟ estimate``."""
        return error_state(self.tracks[kind].states, self.truth.x)

    def nees(self, kind: str, rows: slice | None = None) -> np.ndarray:
        """(N,) NEES of ``kind`` against truth (NaN before initialisation); ``rows``: only
        those rows (each row's NEES is computed alone, so the values are the same)."""
        tr = self.tracks[kind]
        sel = slice(None) if rows is None else rows
        states, covs, truth = tr.states[sel], tr.covariances[sel], self.truth.x[sel]
        ok = np.all(np.isfinite(states), axis=1)
        if np.all(ok):  # the usual case: no copies of the (N, 12, 12) covariances
            return _relnav.nees(np.ascontiguousarray(states), np.ascontiguousarray(covs), np.ascontiguousarray(truth))
        out = np.full(len(states), np.nan)
        if np.any(ok):
            out[ok] = _relnav.nees(
                np.ascontiguousarray(states[ok]),
                np.ascontiguousarray(covs[ok]),
                np.ascontiguousarray(truth[ok]),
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


def known_thrust(scenario: Scenario, truth: TruthRun) -> tuple[np.ndarray, np.ndarray]:
    """``(force_body_n, torque_body_nm)`` per truth step, ``(N-1, 3)``: the thrust the
    filters know (``[filter] actuator_knowledge``): ``"commanded"``, the commanded valve
    schedule through the nominal geometry (:func:`relnav.truth.commanded_thrust`); or
    ``"applied"``, what MuJoCo applied (an oracle when the trial is dispersed)."""
    if scenario.filter.actuator_knowledge == "applied" or not truth.dispersion:
        return truth.thrust_force_body_n, truth.thrust_torque_body_nm
    return commanded_thrust(scenario)


def true_x0(scenario: Scenario, truth: TruthRun) -> np.ndarray:
    """The true initial state (the trial's dispersed one when there is a ``[dispersion]``)."""
    return np.array(truth.x[0]) if truth.dispersion else scenario.initial.x0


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
    cov[steps[v]] = meas.cov[v] * scenario.filter.meas_cov_factors()[None]
    valid[steps[v]] = True
    # one input per inter-measurement interval: the mean over it (relnav-core's
    # interval_mean_inputs), which keeps every thruster pulse across missed frames
    t = np.ascontiguousarray(truth.t)
    f_step, tau_step = known_thrust(scenario, truth)
    f = _relnav.interval_inputs(t, np.ascontiguousarray(f_step), t, valid)
    tau = _relnav.interval_inputs(t, np.ascontiguousarray(tau_step), t, valid)
    # rows without a measurement still need finite placeholders for the binding
    r[~valid] = 0.0
    q[~valid] = [1.0, 0.0, 0.0, 0.0]
    return FilterInputs(truth.t, r, q, cov, valid, f, tau)


def _first_valid(fi: FilterInputs, scenario: Scenario) -> int:
    if scenario.filter.init == "truth":
        return 0
    idx = np.flatnonzero(fi.valid)
    if idx.size == 0:
        raise RunError("the camera produced no valid measurement: the filters cannot start")
    return int(idx[0])


def run_filters_inprocess(scenario: Scenario, fi: FilterInputs, x0_true: np.ndarray | None = None) -> dict[str, FilterTrack]:
    """Each filter of ``[filter] kinds`` in-process; ``x0_true``: the true initial state for
    ``init = "truth"`` (default: the scenario's ``[initial]``)."""
    n = len(fi.t_s)
    start = _first_valid(fi, scenario)
    kw = filter_kwargs(scenario)
    fs = scenario.filter
    tracks = {}
    for kind in fs.kinds:
        extra: dict[str, Any] = {}
        if fs.init == "truth":
            extra = dict(x0=scenario.initial.x0 if x0_true is None else x0_true, t0_s=0.0)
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


def run_filters_bus(scenario: Scenario, fi: FilterInputs, bus: Any, target: str,
                    x0_true: np.ndarray | None = None,
                    t_pub_s: np.ndarray | None = None) -> tuple[dict[str, FilterTrack], dict[str, Any]]:
    """The filters through the Zenoh estimator on ``bus`` (a ready :class:`relnav.bus.Bus`).

    The estimator publishes estimates only for measurements; the rows without one hold the
    prediction from the last published estimate, made here with the same relnav-core code as
    in-process (:meth:`relnav.bus.BusRun.on_grid`), so the table equals the in-process one.
    With ``camera.latency_s`` or ``latency_jitter_s`` set, ``t_pub_s`` (the publish time of
    each grid row's measurement, :func:`relnav.latency.grid_publish_times`) is required: the
    poses go out in delivery order to an estimator keeping a late-pose history
    (:func:`relnav.latency.bus_run_late`), and the table is built from its estimate at each
    image time, which is the in-order one (the in-process table) bit for bit.
    """
    from relnav.bus import FilterSetup, PoseStream
    from relnav.latency import bus_run_late

    fs = scenario.filter
    kw = filter_kwargs(scenario)
    v = fi.valid
    if not np.any(v):
        raise RunError("the camera produced no valid measurement: the filters cannot start")
    if fs.init == "truth":
        x0, init, t0 = (scenario.initial.x0 if x0_true is None else x0_true), "given", 0.0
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
        mekf_mean_propagation=kw["mekf_mean_propagation"],
        rmekf_dof=kw["rmekf_dof"],
        rmekf_r_is_covariance=kw["rmekf_r_is_covariance"],
        rmekf_max_iterations=kw["rmekf_max_iterations"],
        rmekf_tolerance=kw["rmekf_tolerance"],
        rmekf_noise=kw["rmekf_noise"],
        rmekf_outlier_rate=kw["rmekf_outlier_rate"],
        rmekf_outlier_factor=kw["rmekf_outlier_factor"],
    )
    stream = PoseStream(
        t_s=np.ascontiguousarray(fi.t_s[v]),
        r_m=np.ascontiguousarray(fi.r_m[v]),
        q=np.ascontiguousarray(fi.q[v]),
        cov=np.ascontiguousarray(fi.cov[v]),
        force_body_n=np.ascontiguousarray(fi.force_body_n[v]),
        torque_body_nm=np.ascontiguousarray(fi.torque_body_nm[v]),
        attitude_cov_frame=kw["attitude_cov_frame"],
    )
    cam = scenario.camera
    if cam.latency_s > 0 or cam.latency_jitter_s > 0:
        if t_pub_s is None:
            raise RunError("camera.latency_s / latency_jitter_s are set: run_filters_bus needs the publish times (t_pub_s)")
        _, run, _ = bus_run_late(bus, target, stream, setup, np.asarray(t_pub_s, dtype=float)[v])
    else:
        run = bus.run(target, stream, setup)
    rows = np.flatnonzero(v)
    tracks = {kind: run.on_grid(kind, setup, rows, fi.t_s, fi.force_body_n, fi.torque_body_nm) for kind in fs.kinds}
    return tracks, dict(run.status)


def propagator_start(scenario: Scenario, fi: FilterInputs, x0_true: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """Where the bare propagator starts: ``(step, x)``. ``[statistics] propagator_start =
    "filter"``: the filters' own initial estimate at their first step (``init =
    "measurement"``: the first valid measurement's ``r``, ``q``, ``v = 0``, ``ω =
    init_omega_b_rad_s``; ``init = "truth"``: the true ``x0`` at 0). ``"truth"``: the true
    initial state at step 0, an oracle."""
    if scenario.statistics.propagator_start == "truth" or scenario.filter.init == "truth":
        return 0, scenario.initial.x0 if x0_true is None else x0_true
    k = _first_valid(fi, scenario)
    x = _relnav.init_from_measurement(np.ascontiguousarray(fi.r_m[k]), np.ascontiguousarray(fi.q[k]),
                                      np.ascontiguousarray(scenario.filter.init_omega_b_rad_s))
    return k, x


def run_propagator(scenario: Scenario, truth: TruthRun, fi: FilterInputs) -> np.ndarray:
    """(N, 13) dead reckoning from :func:`propagator_start` with the known thruster inputs
    and the filters' mass and inertia (NaN before the start)."""
    k, x0 = propagator_start(scenario, fi, true_x0(scenario, truth))
    mass, inertia = scenario.filter_body()
    f_step, tau_step = known_thrust(scenario, truth)
    n = len(truth.t)
    out = np.full((n, 13), np.nan)
    if k == n - 1:
        out[k] = x0
        return out
    out[k:] = _relnav.propagate(
        np.ascontiguousarray(x0),
        truth.dt_s,
        n - 1 - k,
        mass,
        inertia,
        force_body_n=np.ascontiguousarray(f_step[k:]),
        torque_body_nm=np.ascontiguousarray(tau_step[k:]),
    )
    return out


def run_once(scenario: Scenario, seed: int = 0, *, bus: Any = None, target: str = "spheres") -> RunResult:
    """One complete run (see the module doc). ``bus``: a ready :class:`relnav.bus.Bus`."""
    truth = simulate_truth(scenario, seed=seed)
    meas = simulate_measurements(scenario, truth, seed=seed)
    return _run_from(scenario, seed, truth, meas, bus, target)


def run_batch(scenario: Scenario, seeds: Sequence[int]) -> Iterator[RunResult]:
    """:func:`run_once` (in-process) for each of ``seeds``, in order, each result equal to
    ``run_once(scenario, seed)`` bit for bit: the truths of all seeds in one
    ``mujoco.rollout`` call (:func:`relnav.truth.simulate_truth_batch`), then the camera and
    the filters one run at a time (a generator: one run's arrays alive at a time; the
    camera batched over the runs was measured no faster, its arrays then outgrow the
    caches: ``docs/montecarlo.md``)."""
    for seed, truth in zip(seeds, simulate_truth_batch(scenario, seeds)):
        yield _run_from(scenario, seed, truth, simulate_measurements(scenario, truth, seed=seed), None, "")


def _run_from(scenario: Scenario, seed: int, truth: TruthRun, meas: Measurements, bus: Any, target: str) -> RunResult:
    """Stages 3 and 4 of the module doc on a run's truth and camera."""
    steps = image_steps(truth, meas)
    fi = filter_inputs(scenario, truth, meas, steps)
    status: dict[str, Any] = {}
    x0 = true_x0(scenario, truth)
    if bus is None:
        tracks = run_filters_inprocess(scenario, fi, x0)
    else:
        tracks, status = run_filters_bus(scenario, fi, bus, target, x0, grid_publish_times(meas.t_pub_s, meas.valid, steps, len(truth.t)))
    prop = run_propagator(scenario, truth, fi)
    start = "truth" if scenario.statistics.propagator_start == "truth" else "filter"
    return RunResult(scenario, seed, truth, meas, steps, prop, tracks, status, prop_start=start)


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
    # the camera's reported R (6 x 6 on [dr, dtheta]; the filters use meas_cov_scale x R),
    # upper triangle, NaN without a valid image
    r_cov = np.full((n, 6, 6), np.nan)
    r_cov[res.meas_step[v]] = res.meas.cov[v]
    for a in range(6):
        for b in range(a, 6):
            cols[f"meas_cov_{MEAS_AXES[a]}_{MEAS_AXES[b]}"] = r_cov[:, a, b]
    cols |= actuation_columns(res)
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
        cols[f"{kind}_reinit"] = _flags(tr.reinit, n)
        cols[f"{kind}_lost"] = _flags(tr.lost, n)
        cols[f"{kind}_nis_alarm"] = nis_window_test(res.t_s, tr.nis).alarm
    return cols


#: the measurement's error axes, in the order of its covariance
MEAS_AXES = ("rx", "ry", "rz", "thx", "thy", "thz")


def actuation_columns(res: RunResult) -> dict[str, np.ndarray]:
    """Per-step inputs as run.parquet columns (row k: held over [t_k, t_k+1); the last row
    NaN): each thruster's open fraction as applied (``thruster_<i>_on``) and as commanded
    (``thruster_<i>_cmd``), the applied thrust (``thrust_*``), the thrust the filters knew
    (``known_*``, :func:`known_thrust`) and the air drafts (``draft_*``)."""
    tr = res.truth
    n = len(tr.t)

    def pad(a: np.ndarray) -> np.ndarray:
        out = np.full((n,) + a.shape[1:], np.nan)
        out[: n - 1] = a
        return out

    cols: dict[str, np.ndarray] = {}
    on = pad(tr.thruster_on)
    cmd = pad(tr.commanded_on if tr.commanded_on is not None else tr.thruster_on)
    for i in range(on.shape[1]):
        cols[f"thruster_{i:02d}_on"] = on[:, i]
        cols[f"thruster_{i:02d}_cmd"] = cmd[:, i]
    f_known, tau_known = known_thrust(res.scenario, tr)
    for name, arr in (("thrust_force_body_n", tr.thrust_force_body_n), ("thrust_torque_body_nm", tr.thrust_torque_body_nm),
                      ("known_force_body_n", f_known), ("known_torque_body_nm", tau_known),
                      ("draft_force_obs_n", tr.disturbance_force_obs_n), ("draft_torque_obs_nm", tr.disturbance_torque_obs_nm)):
        full = pad(arr)
        for j, ax in enumerate("xyz"):
            cols[f"{name}_{ax}"] = full[:, j]
    return cols


def column_units(cols: Mapping[str, np.ndarray]) -> dict[str, str]:
    """The unit of each run.parquet column (``""``: dimensionless or a flag)."""
    state_units = dict(zip(STATE_NAMES, ["m"] * 3 + ["m/s"] * 3 + [""] * 4 + ["rad/s"] * 3))
    err_units = dict(zip(ERROR_NAMES, ["m"] * 3 + ["m/s"] * 3 + ["rad"] * 3 + ["rad/s"] * 3))
    out = {}
    for c in cols:
        unit = ""
        last = c.rsplit("_", 1)[-1]
        if c == "t_s":
            unit = "s"
        elif "_sig_" in c or "_err_" in c:
            unit = err_units.get(last, "")
        elif c.startswith(("truth_", "meas_", "prop_", "mekf_", "ukf_", "rmekf_")) and last in state_units:
            unit = state_units[last]
        if c.startswith("meas_cov_"):
            a, b = c[len("meas_cov_"):].split("_")
            ua, ub = ("m" if x.startswith("r") else "rad" for x in (a, b))
            unit = f"{ua}^2" if ua == ub else f"{ua} {ub}"
        for prefix, u in (("thrust_force", "N"), ("known_force", "N"), ("draft_force", "N"),
                          ("thrust_torque", "N m"), ("known_torque", "N m"), ("draft_torque", "N m")):
            if c.startswith(prefix):
                unit = u
        out[c] = unit
    return out


def _flags(v: np.ndarray, n: int) -> np.ndarray:
    return np.asarray(v, dtype=bool).reshape(n)


def rms_table(res: RunResult, after_s: float = 0.0) -> list[dict[str, Any]]:
    """RMS error per error state for each filter and the propagator (``prop``: from the
    filters' initial estimate; ``prop_oracle``: from the true x0), over ``t >= after_s``
    (rows with no estimate are left out)."""
    t = res.t_s
    sel = t >= after_s
    rows = []
    errs = {k: res.errors(k)[sel] for k in res.tracks}
    errs[res.prop_label] = error_state(res.prop, res.truth.x)[sel]
    units = ["m"] * 3 + ["m/s"] * 3 + ["rad"] * 3 + ["rad/s"] * 3
    for i, e in enumerate(ERROR_NAMES):
        row: dict[str, Any] = {"state": e, "unit": units[i]}
        for k, err in errs.items():
            row[f"{k}_rms"] = float(rms(err[:, i], axis=0))
        rows.append(row)
    return rows


def window_names(res_or_scenario: RunResult | Scenario) -> list[tuple[str, float]]:
    """The two statistics windows of every table: ``(label, from_s)``, the steady state
    from ``[statistics] from_s`` and the whole run."""
    sc = res_or_scenario.scenario if isinstance(res_or_scenario, RunResult) else res_or_scenario
    return [(f"t >= {sc.statistics.from_s:g} s", sc.statistics.from_s), ("whole run", 0.0)]


def _prop_note(res: RunResult) -> str:
    return ("propagator from the TRUE x0: an oracle" if res.prop_start == "truth"
            else "propagator from the filters' initial estimate")


def summary(res: RunResult, command: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {
        "title": f"run of {res.scenario.name}, seed {res.seed}",
        "description": res.scenario.description,
        "command": command,
        "scenario": res.scenario.name,
        "seed": res.seed,
        "camera_model": res.scenario.camera.model,
        "statistics_from_s": res.scenario.statistics.from_s,
        "propagator_start": res.prop_start,
        "measurements": {
            "images": int(len(res.meas.t_s)),
            "valid": int(np.sum(res.meas.valid)),
            "outliers_injected": int(np.sum(res.meas.outlier)),
        },
        "actuator_knowledge": res.scenario.filter.actuator_knowledge,
        "dispersion": {k: np.asarray(v).tolist() for k, v in res.truth.dispersion.items()},
        "tables": {},
        "headings": {},
    }
    keys = ("steady", "whole")
    for (label, t0), w in zip(window_names(res), keys):
        out["tables"][f"rms_{w}"] = rms_table(res, after_s=t0)
        out["headings"][f"rms_{w}"] = f"RMS error, {label} ({_prop_note(res)})"
    health: dict[str, Any] = {}
    for (label, t0), w in zip(window_names(res), keys):
        cons = []
        sel = res.t_s >= t0
        for k, tr in res.tracks.items():
            nees = res.nees(k)
            cons.append(
                {
                    "filter": k,
                    "mean_nees": float(np.nanmean(nees[sel])) if np.any(np.isfinite(nees[sel])) else float("nan"),
                    "mean_nis": float(np.nanmean(tr.nis[sel])) if np.any(np.isfinite(tr.nis[sel])) else float("nan"),
                    "updates": int(np.sum(np.isfinite(tr.nis[sel]))),
                    "rejected_by_gate": int(np.sum((tr.updated & ~tr.accepted)[sel])),
                }
            )
        out["tables"][f"consistency_{w}"] = cons
        out["headings"][f"consistency_{w}"] = f"consistency, {label} (NEES: 12 dof, NIS: 6 dof when consistent)"
    for k, tr in res.tracks.items():
        test = nis_window_test(res.t_s, tr.nis)
        reinit = _flags(tr.reinit, len(res.t_s))
        health[k] = {
            "reinitialisations": int(np.sum(reinit)),
            "reinit_times_s": [float(v) for v in res.t_s[reinit]],
            "lost_steps": int(np.sum(_flags(tr.lost, len(res.t_s)))),
            "nis_alarm_s": test.alarm_s,
            "diverged": test.diverged,
            "divergences_s": [list(d) for d in test.divergences],
        }
    out["filter_health"] = health
    if res.bus_status:
        out["bus_status"] = res.bus_status
    return out


def print_summary(s: Mapping[str, Any], file: Any = None) -> None:
    import sys

    f = file or sys.stdout
    print(f"{s['title']}  ({s['measurements']['valid']}/{s['measurements']['images']} valid images, "
          f"{s['measurements']['outliers_injected']} outliers injected, camera model {s['camera_model']})", file=f)
    headings = s.get("headings", {})
    for name, rows in s["tables"].items():
        print(f"\n{headings.get(name, name)}", file=f)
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
    for line in health_lines(s):
        print(line, file=f)


def health_lines(s: Mapping[str, Any]) -> list[str]:
    """Console lines for re-initialisations and windowed-NIS divergences (empty if none)."""
    lines = []
    for k, h in s.get("filter_health", {}).items():
        if h["reinitialisations"]:
            times = ", ".join(f"{t:.2f}" for t in h["reinit_times_s"][:5])
            more = " ..." if h["reinitialisations"] > 5 else ""
            lines.append(f"{k}: re-initialised {h['reinitialisations']} time(s) after a failed covariance check "
                         f"(t = {times}{more} s; {h['lost_steps']} steps without an estimate)")
        if h["diverged"]:
            spans = ", ".join(f"{a:.2f}-{b:.2f}" for a, b in h["divergences_s"])
            lines.append(f"{k}: DIVERGENCE flagged by the windowed NIS test (median NIS over 1 s above its "
                         f"limit for >= 2 s: t = {spans} s)")
    if lines:
        lines.insert(0, "")
    return lines


def write_parquet(cols: Mapping[str, np.ndarray], path: Path, metadata: Mapping[str, str] | None = None) -> None:
    """Write ``cols`` to ``path``; ``metadata``: the file's key-value metadata (strings)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({k: np.asarray(v) for k, v in cols.items()})
    if metadata:
        table = table.replace_schema_metadata({**(table.schema.metadata or {}), **{k: str(v) for k, v in metadata.items()}})
    pq.write_table(table, path)


def read_parquet_metadata(path: Path) -> dict[str, str]:
    """The key-value metadata of a parquet file (pandas' own ``pandas`` key left out)."""
    import pyarrow.parquet as pq

    md = pq.read_schema(path).metadata or {}
    return {k.decode(): v.decode() for k, v in md.items() if k != b"pandas"}


def run_metadata(res: RunResult, cols: Mapping[str, np.ndarray]) -> dict[str, str]:
    """run.parquet's key-value metadata: provenance, units, the seed and the trial's draws."""
    from relnav.dataset import provenance
    from relnav.results import json_default

    return {
        **provenance(res.scenario),
        "seed": str(res.seed),
        "units": json.dumps(column_units(cols)),
        "dispersion_draws": json.dumps(res.truth.dispersion, default=json_default),
        "actuator_knowledge": res.scenario.filter.actuator_knowledge,
        "meas_cov_scale": repr(res.scenario.filter.meas_cov_scale),
        "meas_cov_frame": res.meas.cov_frame,
    }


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
        write_parquet(cols, tmp / "run.parquet", run_metadata(res, cols))
        (tmp / "summary.json").write_text(json.dumps(s, indent=1, default=json_default), encoding="utf-8")
        (tmp / "scenario.json").write_text(json.dumps(res.scenario.raw, indent=1, default=json_default), encoding="utf-8")
        np.savetxt(tmp / "fiducials_body_m.csv", res.scenario.camera.layout.markers_b_m, delimiter=",",
                   header="x_m,y_m,z_m", comments="")
        if figures:
            plots.run_figures(cols, tmp)
    return s
