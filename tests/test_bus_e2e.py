"""End to end: the paper's scenario (MuJoCo truth, the camera model) through the real
estimator binary on loopback equals the in-process filters (``relnav.run_filter``) on the
same measurements bit for bit, with no message lost."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav import bus
from bus_support import connected_bus, default_setup, observer_stream, running_estimator
from relnav.track import CORE_FIELDS

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def scenario_stream(config: str, seed: int) -> tuple[bus.PoseStream, object, np.ndarray]:
    """The valid camera poses of a scenario with the thrust in effect over the interval that
    ends at each image (``relnav.interval_inputs``, as the run pipeline does; the same arrays
    go to both paths), and the truth states at the image times."""
    sc = relnav.load_scenario(CONFIGS / config)
    truth = relnav.simulate_truth(sc, seed=seed)
    meas = relnav.simulate_measurements(sc, truth, seed=seed)
    idx = np.rint(np.asarray(meas.t_s) / truth.dt_s).astype(int)
    valid = np.asarray(meas.valid, dtype=bool)
    force = relnav.interval_inputs(truth.t, truth.thrust_force_body_n, meas.t_s, valid)
    torque = relnav.interval_inputs(truth.t, truth.thrust_torque_body_nm, meas.t_s, valid)
    stream = bus.PoseStream.from_measurements(meas, force, torque)
    return stream, sc, np.asarray(truth.x)[idx[valid]]


def setup_for(sc, init: str, gate: float | None) -> bus.FilterSetup:
    x0 = np.asarray(sc.initial.x0, dtype=float)
    p0 = np.diag([1e-4] * 3 + [1e-4] * 3 + [1e-3] * 3 + [1e-4] * 3)
    return bus.FilterSetup(
        mass_kg=sc.body.mass_kg,
        inertia_kg_m2=np.asarray(sc.body.inertia_kg_m2),
        force_psd_n2_s=1e-8,
        torque_psd_n2m2_s=1e-9,
        x0=x0,
        p0=p0,
        t0_s=0.0,
        init=init,
        gate_probability=gate,
        max_substep_s=0.01,
        filters=("mekf", "ukf", "rmekf"),
        # not the defaults, so that the settings are seen to travel in the configure
        rmekf_dof=4.5,
        rmekf_r_is_covariance=True,
        rmekf_max_iterations=7,
        rmekf_tolerance=1e-4,
    )


def in_process(kind: str, s: bus.PoseStream, st: bus.FilterSetup) -> dict:
    args = dict(
        force_body_n=s.force_body_n,
        torque_body_nm=s.torque_body_nm,
        gate_probability=st.gate_probability,
        max_dt_s=st.max_substep_s,
        attitude_cov_frame=s.attitude_cov_frame,
        mekf_mean_propagation=st.mekf_mean_propagation,
        rmekf_dof=st.rmekf_dof,
        rmekf_r_is_covariance=st.rmekf_r_is_covariance,
        rmekf_max_iterations=st.rmekf_max_iterations,
        rmekf_tolerance=st.rmekf_tolerance,
    )
    if st.init == "given":
        args.update(x0=st.x0, t0_s=st.t0_s)
    else:
        args.update(omega0_b_rad_s=st.x0[10:13])
    return relnav.run_filter(
        kind, s.t_s, s.r_m, s.q, s.cov, st.mass_kg, st.inertia_kg_m2,
        st.force_psd_n2_s, st.torque_psd_n2m2_s, st.p0, **args,
    )


CASES = [
    # the paper's scenario: torque-free spin about x, the fiducial camera (many frames missed)
    ("spin_x.toml", 3, "given", None),
    ("spin_x.toml", 4, "first_measurement", None),
    # thrusters firing (inputs on the wire) and the chi-square gate on
    ("thruster_manoeuvre.toml", 5, "given", 0.99),
]


@pytest.mark.parametrize("config, seed, init, gate", CASES)
def test_val_bus_estimates_equal_in_process_bit_for_bit(tmp_path, config, seed, init, gate):
    assert hasattr(relnav, "run_filter"), "relnav.run_filter (issue 5) is the in-process reference"
    stream, sc, truth = scenario_stream(config, seed)
    setup = setup_for(sc, init, gate)
    n = len(stream)
    assert n > 300, f"{config}: only {n} valid poses"
    if config.startswith("thruster"):
        assert np.abs(stream.force_body_n).max() > 0 and np.abs(stream.torque_body_nm).max() > 0, "inputs travel on the wire"
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b:
            run = b.run("spheres", stream, setup, pace="flow", window=16)
        assert est.alive(), "estimator exited during the run"

    st = run.status
    assert (st["received"], st["rejected"], st["lost"], st["missing"], st["filter_errors"]) == (n, 0, 0, 0, 0), f"no loss: {st}"
    assert run.sent == n
    for kind in ("mekf", "ukf", "rmekf"):
        tr = run.tracks[kind]
        ref = in_process(kind, stream, setup)
        assert np.array_equal(tr.seq, np.arange(n)), f"{kind}: every pose answered exactly once"
        np.testing.assert_array_equal(tr.t_s, stream.t_s)
        # Bit for bit: compare the IEEE-754 patterns, not values within a tolerance.
        assert np.array_equal(tr.states.view(np.uint64), ref["states"].view(np.uint64)), (
            f"{kind}: bus states differ from in-process, max |diff| {np.abs(tr.states - ref['states']).max():.3e}"
        )
        assert np.array_equal(tr.covariances.view(np.uint64), ref["covariances"].view(np.uint64)), (
            f"{kind}: bus covariances differ, max |diff| {np.abs(tr.covariances - ref['covariances']).max():.3e}"
        )
        first = 1 if init == "first_measurement" else 0  # the initialising row has no update
        assert np.array_equal(tr.nis[first:].view(np.uint64), ref["nis"][first:].view(np.uint64)), f"{kind}: NIS differ"
        assert np.array_equal(tr.accepted[first:], ref["accepted"][first:]), f"{kind}: gating decisions differ"
        if init == "first_measurement":
            assert tr.initialised[0] and not tr.initialised[1:].any()
        # The bus results in run_filter's shape (what `relnav run --bus` hands on).
        same = run.as_run_filter(kind)
        for key in ("states", "covariances", "accepted", "updated"):
            assert np.array_equal(same[key], ref[key]), f"{kind}: as_run_filter()[{key!r}] differs"
        assert np.array_equal(same["nis"], ref["nis"], equal_nan=True), f"{kind}: as_run_filter() NIS differ"
        gated = int((~tr.accepted[first:]).sum())
        if kind != "rmekf":  # the status counts the MEKF's and the UKF's gate
            assert st[f"gated_{kind}"] == gated, f"{kind}: status counts {st[f'gated_{kind}']} gated, estimates say {gated}"
        # And the filters did their job (the thruster scenario's camera has outliers, which
        # the gate removes): the second half of the run tracks the MuJoCo truth.
        err = np.linalg.norm(tr.states[n // 2 :, 0:3] - truth[n // 2 :, 0:3], axis=1)
        assert np.median(err) < 0.01, f"{kind}: median position error {np.median(err):.4f} m against truth"


@pytest.mark.parametrize("mean", ["rk4", "first_order"])
@pytest.mark.parametrize("init", ["given", "first_measurement"])
def test_observer_frame_first_order_and_restarts_equal_in_process_bit_for_bit(tmp_path, mean, init):
    """The options of issue 14 through the bus: an observer-frame covariance (pose flag),
    the MEKF's first-order mean (configure), and filters lost on degenerate poses and
    restarted from the next (estimate flags): every field of every filter's track, the lost
    rows' NaN and the restart rows included, equals ``relnav.run_filter`` bit for bit."""
    t, r, q, cov, _ = observer_stream(400, degenerate=range(200, 260))
    stream = bus.PoseStream(t_s=t, r_m=r, q=q, cov=cov, attitude_cov_frame="observer")
    setup = default_setup(
        init=init, mekf_mean_propagation=mean, t0_s=0.0, filters=("mekf", "ukf", "rmekf"), rmekf_dof=3.0, rmekf_max_iterations=20
    )
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b:
            run = b.run("issue14", stream, setup, pace="flow", window=16)
        assert est.alive()
    st = run.status
    for kind in ("mekf", "ukf", "rmekf"):
        ref = in_process(kind, stream, setup)
        assert ref["reinit_count"] >= 1, f"{kind}: the degenerate poses must break the filter at least once"
        tr = run.as_run_filter(kind)
        for name in CORE_FIELDS:
            a, b_ = tr[name], (stream.t_s if name == "t_s" else ref[name])
            same = np.array_equal(a.view(np.uint64), b_.view(np.uint64)) if a.dtype == float else np.array_equal(a, b_)
            assert same, f"{kind} ({mean}, {init}): {name} differs between the bus and in-process"
        if kind != "rmekf":  # (the status counts the MEKF's and the UKF's restarts)
            assert st[f"reinitialised_{kind}"] == ref["reinit_count"]
        assert ref["reinit_count"] == tr.reinit_count
    assert st["filter_errors"] == sum(int(run.as_run_filter(k).lost.sum()) for k in ("mekf", "ukf", "rmekf"))
    assert (st["received"], st["rejected"], st["lost"], st["missing"]) == (400, 0, 0, 0)


def test_val_relnav_run_over_the_bus_equals_in_process(tmp_path):
    """The experiment pipeline (`relnav run` and `relnav run --bus`, `relnav.runs.run_once`)
    with the scenario's own [filter] settings gives the same track either way on every row:
    the measurement rows are the estimator's, the rows between them the predictions made
    from its published estimates (``BusRun.on_grid``), bit for bit the in-process ones."""
    from relnav.runs import run_once

    sc = relnav.load_scenario(CONFIGS / "spin_x.toml")
    local = run_once(sc, seed=2)
    with bus.estimator_bus(log_path=tmp_path / "estimator.log") as b:
        remote = run_once(sc, seed=2, bus=b)
    st = remote.bus_status
    valid = np.asarray(remote.meas.valid)
    n_meas = int(np.count_nonzero(valid))
    assert (st["received"], st["rejected"], st["lost"], st["missing"]) == (n_meas, 0, 0, 0), st
    assert n_meas < len(local.t_s), "the scenario has rows without a measurement"
    for kind in sc.filter.kinds:
        a, r = local.tracks[kind], remote.tracks[kind]
        for name in CORE_FIELDS:
            x, y = r[name], a[name]
            same = np.array_equal(x.view(np.uint64), y.view(np.uint64)) if x.dtype == float else np.array_equal(x, y)
            assert same, f"{kind}: {name} differs between the bus and in-process"
        np.testing.assert_array_equal(remote.nees(kind), local.nees(kind))
