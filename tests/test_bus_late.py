"""Late and reordered images over the bus (issue 18, docs/wire.md "Late poses"): the real
estimator binary on loopback with a late-pose history, the poses sent in delivery order.
With 0, 10 and 50 ms of delivery jitter at 100 Hz (images overtaking up to five others),
for the MEKF, the UKF and the robust MEKF, the published answers equal
``relnav.latency.run_late``'s ``current_*`` bit for bit and every image time's last word
equals in-order processing bit for bit; a pose older than the history is refused with its
reason and the target goes on; another target is not harmed by one target's flood of late
poses; ``relnav run --bus`` with a late camera equals the in-process run on every row."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

import relnav
from relnav import _relnav as w
from relnav import bus
from bus_support import connected_bus, running_estimator
from relnav.latency import bus_run_late, run_late
from relnav.track import CORE_FIELDS
from test_bus_hostile import pose
from test_bus_mixture import Raw3, same_bits
from test_latency import _kwargs, _measurements, _scenario

CONFIGS = Path(__file__).resolve().parents[1] / "configs"
KINDS = ("mekf", "ukf", "rmekf")


def setup_from(kw: dict[str, Any], **extra: Any) -> bus.FilterSetup:
    """The bus configuration of ``relnav.filter_settings.filter_kwargs`` (a start from the
    first measurement with the rate ``omega0_b_rad_s``, as ``run_late`` makes it)."""
    x0 = np.r_[np.zeros(6), 1.0, 0.0, 0.0, 0.0, np.asarray(kw["omega0_b_rad_s"], dtype=float)]
    return bus.FilterSetup(
        mass_kg=kw["mass_kg"], inertia_kg_m2=np.asarray(kw["inertia_kg_m2"]), force_psd_n2_s=kw["force_psd_n2_s"],
        torque_psd_n2m2_s=kw["torque_psd_n2m2_s"], x0=x0, p0=kw["P0"], init="first_measurement",
        gate_probability=kw["gate_probability"], max_substep_s=kw["max_dt_s"], filters=KINDS,
        mekf_mean_propagation=kw["mekf_mean_propagation"], rmekf_dof=kw["rmekf_dof"],
        rmekf_r_is_covariance=kw["rmekf_r_is_covariance"], rmekf_max_iterations=kw["rmekf_max_iterations"],
        rmekf_tolerance=kw["rmekf_tolerance"], rmekf_noise=kw["rmekf_noise"], rmekf_outlier_rate=kw["rmekf_outlier_rate"],
        rmekf_outlier_factor=kw["rmekf_outlier_factor"], **extra,
    )


def late_case(jitter_s: float, seconds: float = 4.0, seed: int = 3):
    sc = _scenario(latency_jitter_s=jitter_s)
    meas = _measurements(sc, seconds, seed=seed)
    kw = _kwargs(sc)
    v = np.asarray(meas.valid, dtype=bool)
    cov = np.where(v[:, None, None], meas.cov, np.eye(6))
    rows = np.flatnonzero(v)
    stream = bus.PoseStream(t_s=meas.t_s[rows], r_m=meas.r_m[rows], q=meas.q[rows], cov=cov[rows],
                            attitude_cov_frame=kw["attitude_cov_frame"])
    return sc, meas, kw, v, cov, rows, stream


@pytest.mark.parametrize("jitter_s", [0.0, 0.01, 0.05])
def test_val_late_images_over_the_bus_equal_run_late_and_in_order_bit_for_bit(tmp_path, jitter_s):
    sc, meas, kw, v, cov, rows, stream = late_case(jitter_s)
    setup = setup_from(kw)
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b:
            sent, image, order = bus_run_late(b, "late", stream, setup, meas.t_pub_s[rows], history_len=16)
        assert est.alive()
    n = len(rows)
    st = sent.status
    assert (st["received"], st["rejected"], st["lost"], st["missing"], st["filter_errors"]) == (n, 0, 0, 0, 0), st
    if jitter_s > 0.01:
        assert np.count_nonzero(np.diff(order) < 0) > n // 10, "images overtook others"
    else:
        assert np.array_equal(order, np.arange(n))
    for kind in KINDS:
        late = run_late(kind, meas.t_s, meas.r_m, meas.q, cov, meas.t_pub_s, v, history_len=16, **kw)
        ref = relnav.run_filter(kind, meas.t_s[rows], meas.r_m[rows], meas.q[rows], cov[rows], **kw)
        assert not late["refused"].any()
        # what was published on each delivery: run_late's current estimates
        answers = sent.tracks[kind]
        assert np.array_equal(answers.bus_field("seq"), np.arange(n)), f"{kind}: one answer per pose"
        assert same_bits(answers.t_s, late["current_t_s"]), f"{kind}: answer times"
        assert same_bits(answers.states, late["current_states"]), (
            f"{kind}: answers differ from run_late's current states, max |diff| "
            f"{np.nanmax(np.abs(answers.states - late['current_states'])):.3e}"
        )
        # the last word on every image time: in-order processing (and run_late's states)
        last = image.as_run_filter(kind)
        for key in ("states", "covariances", "nis", "accepted", "updated"):
            assert same_bits(last[key], ref[key]), f"{kind}: {key} at the image times differ from in-order"
            assert same_bits(last[key], late[key][rows]), f"{kind}: {key} differ from run_late"
    # late deliveries (before the newest image time so far) exist only when images overtake
    # (at 10 ms of jitter and 10 ms between images none can)
    t_sent = stream.t_s[order]
    assert bool(np.any(t_sent < np.maximum.accumulate(t_sent))) == (jitter_s > 0.01)
    log = est.log_text()
    assert "older than the late-measurement history" not in log


def test_a_pose_older_than_the_history_is_refused_and_the_target_and_others_go_on(tmp_path):
    """History 16; image 20 held back until after image 60 (0.4 s, 40 newer images): refused
    ``older_than_history`` with its reason logged, not answered, nothing changed: the
    other images' last words are the in-order run's without image 20. A replayed sequence
    number is refused as before; a far-future time is refused and poisons nothing (a late
    pose after it is taken); a history longer than the estimator keeps is refused at
    configure time; a second target alongside is served untouched."""
    sc, meas, kw, v, cov, rows, stream = late_case(0.0, seconds=1.5)
    setup = setup_from(kw, history_len=16)
    n = len(stream)
    order = [k for k in range(n) if k != 20]
    order.insert(order.index(60) + 1, 20)
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b, connected_bus(ep) as b2:
            alone = b.run("other", stream, setup)
            t, other = Raw3(b, "late"), Raw3(b2, "other")
            t.configure(setup, run_id=1)
            other.configure(setup, run_id=2)
            for i, k in enumerate(order):  # "late" in the held-back order, "other" in image order
                t.pose(pose("late", i, stream.t_s[k], stream, k, attitude_cov_frame=stream.attitude_cov_frame))
                other.pose(pose("other", i, stream.t_s[i], stream, i, attitude_cov_frame=stream.attitude_cov_frame))
            seq = len(order)
            # a replay of the last sequence number, a far-future pose, then a late pose (just
            # after image n - 6, within the history): only the last is taken
            frame = {"attitude_cov_frame": stream.attitude_cov_frame}
            t.pose(pose("late", seq - 1, stream.t_s[n - 2], stream, n - 2, **frame))
            t.pose(pose("late", seq, 1e6, stream, n - 2, **frame))
            t.pose(pose("late", seq + 1, stream.t_s[n - 6] + 1e-3, stream, n - 6, **frame))
            held = order.index(20)  # image 20's sequence number
            assert t.wait(lambda: t.answered([s for s in range(n) if s != held] + [n + 1]), 20), "the target stopped"
            assert other.wait(lambda: other.answered(range(n)), 20)
            t.control(w.wire_encode_end_of_run("late", 1, seq + 2, False))
            fin = t.status(1, ("finished",), 5)
            assert fin is not None
            assert fin["rejected_by_reason"] == {"older_than_history": 1, "time_or_sequence_backwards": 1, "gap_too_long": 1}, fin
            answered = {int(e["seq"]) for e in t.estimates["mekf"] if not e["revision"]}
            assert answered == (set(range(n)) - {held}) | {n + 1}, sorted(set(range(n + 2)) ^ answered)
            # the estimator's cap on history_len, at configure time
            too_long = setup_from(kw, history_len=5000).encode("late", 3)
            t.control(too_long)
            s = t.status(3, ("config_refused",), 5)
            assert s is not None and s["reason"] == "out_of_range_or_enum", s
            for f in KINDS:
                es = sorted((e for e in other.estimates[f] if not e["revision"]), key=lambda e: e["seq"])
                assert same_bits(np.array([e["state"] for e in es]), alone.tracks[f].states), f"{f}: the other target was disturbed"
            t.close()
            other.close()
        assert est.alive()
    log = est.log_text()
    assert "older than the late-measurement history" in log and "16 entries" in log, log[-3000:]
    assert "history_len = 5000" in log


def test_a_flood_of_late_poses_of_one_target_does_not_harm_another(tmp_path):
    """Target ``flood`` (another session) sends 200 poses in order and then 100 late ones,
    each older than the 60 before it (each makes the three filters redo them); target
    ``quiet`` runs a normal stream through :class:`relnav.bus.Bus` meanwhile: its every
    estimate equals its run alone, every pose answered, none lost; the flood's late poses
    are all answered as late."""
    sc, meas, kw, v, cov, rows, stream = late_case(0.0, seconds=3.0)
    setup = setup_from(kw, history_len=64)
    quiet_stream = stream.slice(0, 250)
    with running_estimator(tmp_path) as (est, ep):
        with connected_bus(ep) as b, connected_bus(ep) as b2:
            alone = b.run("quiet", quiet_stream, setup)
            f = Raw3(b2, "flood")
            f.configure(setup, run_id=5)
            for k in range(200):
                f.pose(pose("flood", k, stream.t_s[k], stream, k, attitude_cov_frame=stream.attitude_cov_frame))
            for j in range(100):
                t_late = stream.t_s[140] + 1e-4 * (j + 1)  # inside the history, 60 images back
                f.pose(pose("flood", 200 + j, t_late, stream, 140, attitude_cov_frame=stream.attitude_cov_frame))
            together = b.run("quiet", quiet_stream, setup)
            assert f.wait(lambda: f.answered(range(300)), 60), "the flood was not answered in full"
            lates = [e for e in f.estimates["ukf"] if e["late"] and not e["revision"]]
            assert len(lates) == 100
            f.close()
        assert est.alive()
    for kind in KINDS:
        a, c = together.tracks[kind], alone.tracks[kind]
        assert np.array_equal(a.bus_field("seq"), np.arange(250))
        assert same_bits(a.states, c.states) and same_bits(a.covariances, c.covariances), f"{kind}: the flood changed quiet's estimates"
    assert together.status["lost"] == 0 and together.status["missing"] == 0 and together.status["rejected"] == 0


def test_val_relnav_run_over_the_bus_with_a_late_camera_equals_in_process(tmp_path):
    """``relnav.runs.run_once`` with ``camera.latency_s`` / ``latency_jitter_s`` set: over the
    bus the poses go out in delivery order (they overtake each other) and the table is built
    from each image time's last word, which equals the in-process (in-order) run on every
    row, every filter, bit for bit."""
    from relnav.runs import run_once

    over = {"camera.latency_s": "0.02", "camera.latency_jitter_s": "0.05", "scenario.duration_s": "6.0",
            "filter.kinds": '["mekf", "ukf", "rmekf"]'}
    sc = relnav.load_scenario(CONFIGS / "spin_x.toml", overrides=over)
    local = run_once(sc, seed=2)
    t_pub = local.meas.t_pub_s[np.asarray(local.meas.valid)]
    assert np.any(np.diff(t_pub) < 0), "images overtake each other"
    with bus.estimator_bus(log_path=tmp_path / "estimator.log") as b:
        remote = run_once(sc, seed=2, bus=b)
    st = remote.bus_status
    n_meas = int(np.count_nonzero(remote.meas.valid))
    assert (st["received"], st["rejected"], st["lost"], st["missing"]) == (n_meas, 0, 0, 0), st
    for kind in sc.filter.kinds:
        a, r = local.tracks[kind], remote.tracks[kind]
        for name in CORE_FIELDS:
            assert same_bits(r[name], a[name]), f"{kind}: {name} differs between the bus and in-process"
