"""relnav.track.FilterTrack: the one track type of in-process runs and bus runs.

The bus side (every estimate, bit for bit, also through ``BusRun.as_run_filter``) is checked
against in-process filters in test_bus_e2e.py; here the type's own rules, on a real
``relnav.run_filter`` result."""

from __future__ import annotations

import numpy as np
import pytest

import relnav
from bus_support import connected_bus, default_setup, running_estimator, white_pose_stream
from relnav import bus, runs
from relnav.track import CORE_FIELDS, FilterTrack


def run_filter_out(first_measurement: bool, gate: float | None = None) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    stream, _ = white_pose_stream(60)
    s = default_setup()
    start = {} if first_measurement else {"x0": s.x0, "t0_s": s.t0_s}
    out = relnav.run_filter(
        "ukf", stream.t_s, stream.r_m, stream.q, stream.cov, s.mass_kg, s.inertia_kg_m2,
        s.force_psd_n2_s, s.torque_psd_n2m2_s, s.p0, gate_probability=gate, **start,
    )
    return stream.t_s, out


def test_one_type_everywhere():
    assert runs.FilterTrack is FilterTrack and bus.FilterTrack is FilterTrack


def test_from_run_filter_keeps_the_arrays_and_their_meaning():
    t, out = run_filter_out(first_measurement=True)
    tr = FilterTrack.from_run_filter(t, out)
    for name in ("states", "covariances", "nis"):
        assert getattr(tr, name) is out[name], f"{name}: taken as it is, not copied"
        assert tr[name] is out[name], "a track reads like run_filter's dict"
    assert not tr.updated[0] and tr.updated[1:].all(), "the initialising row has no update"
    assert np.isnan(tr.nis[0]) and not tr.accepted[0]
    assert np.isnan(tr.acceptance[0]) and set(np.unique(tr.acceptance[1:])) <= {0.0, 1.0}
    assert tr.sigma.shape == (60, 12)
    assert np.allclose(tr.sigma[5] ** 2, np.diag(out["covariances"][5]), rtol=1e-14, atol=0)


def test_acceptance_counts_what_the_gate_refused():
    # A tight gate (p = 0.5) refuses about half of the consistent updates.
    t, out = run_filter_out(first_measurement=False, gate=0.5)
    tr = FilterTrack.from_run_filter(t, out)
    refused = int(np.sum(out["updated"] & ~out["accepted"]))
    assert 5 < refused < 55, f"{refused} of 60 refused at p = 0.5"
    assert int(np.sum(tr.acceptance == 0.0)) == refused
    assert int(np.sum(tr.acceptance == 1.0)) == int(np.sum(out["accepted"] & out["updated"]))


def test_placed_puts_rows_on_a_grid_and_leaves_the_others_empty():
    t, out = run_filter_out(first_measurement=True)
    tr = FilterTrack.from_run_filter(t, out)
    rows = 2 * np.arange(60) + 1  # every other row of a 120-row grid
    grid = 0.005 * np.arange(1, 121)
    on = tr.placed(rows, 120, grid)
    assert on.t_s is grid
    assert np.array_equal(on.states[rows], tr.states) and np.isnan(on.states[::2]).all()
    assert np.array_equal(on.covariances[rows], tr.covariances) and np.isnan(on.covariances[::2]).all()
    assert np.array_equal(on.nis[rows], tr.nis, equal_nan=True) and np.isnan(on.nis[::2]).all()
    assert not on.updated[::2].any() and not on.accepted[::2].any()
    assert np.array_equal(on.acceptance[rows], tr.acceptance, equal_nan=True)
    # without a grid the track's own times, NaN where it has no row
    own = tr.placed(rows, 120)
    assert np.array_equal(own.t_s[rows], t) and np.isnan(own.t_s[::2]).all()
    # nothing moves: the same arrays
    same = tr.placed(np.arange(60), 60)
    assert same.states is tr.states and same.nis is tr.nis


def test_placed_refuses_rows_that_do_not_fit():
    t, out = run_filter_out(first_measurement=False)
    tr = FilterTrack.from_run_filter(t, out)
    with pytest.raises(ValueError, match="one index per row"):
        tr.placed(np.arange(59), 100)
    with pytest.raises(ValueError, match=r"t_s must have shape \(100,\)"):
        tr.placed(np.arange(60), 100, np.zeros(99))


def test_unknown_keys_and_missing_bus_fields_are_clear_errors():
    t, out = run_filter_out(first_measurement=False)
    tr = FilterTrack.from_run_filter(t, out)
    assert set(CORE_FIELDS) == {"t_s", "states", "covariances", "nis", "accepted", "updated", "reinit", "lost"}
    with pytest.raises(KeyError, match="'seq' is not one of"):
        tr["seq"]
    with pytest.raises(ValueError, match="no bus field 'seq'"):
        tr.bus_field("seq")
    with pytest.raises(ValueError, match="no bus field 'states'"):
        tr.bus_field("states")


def test_a_bus_track_means_what_an_in_process_one_means(tmp_path):
    """The estimator's own flags (initialised, failed) become the same rows as in-process:
    the initialising row has no update, NIS NaN, not accepted; every field agrees bit for
    bit with ``FilterTrack.from_run_filter`` of the in-process filter."""
    stream, _ = white_pose_stream(60)
    setup = default_setup(init="first_measurement", gate_probability=0.5)
    with running_estimator(tmp_path) as (_, ep), connected_bus(ep) as b:
        run = b.run("track", stream, setup)
    for kind in ("mekf", "ukf"):
        out = relnav.run_filter(
            kind, stream.t_s, stream.r_m, stream.q, stream.cov, setup.mass_kg, setup.inertia_kg_m2,
            setup.force_psd_n2_s, setup.torque_psd_n2m2_s, setup.p0, gate_probability=0.5,
            omega0_b_rad_s=setup.x0[10:13],
        )
        ref = FilterTrack.from_run_filter(stream.t_s, out)
        tr = run.tracks[kind]
        assert tr.initialised[0] and not tr.updated[0] and np.isnan(tr.nis[0]) and not tr.accepted[0]
        assert (~tr.accepted[1:]).sum() > 5, "the tight gate refused some updates"
        for name in CORE_FIELDS:
            a, r = tr[name], ref[name]
            same = np.array_equal(a.view(np.uint64), r.view(np.uint64)) if a.dtype == float else np.array_equal(a, r)
            assert same, f"{kind}: {name} differs between the bus track and the in-process one"
