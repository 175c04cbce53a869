"""The replay log format (docs/data-format.md, "Replay logs") on logs written by another
program than relnav (tests/logsim_support.py: scipy's DOP853 rigid body, numpy noise):
covariance columns used (NIS in its band; without them it is not), thrust columns used (a
manoeuvre replayed with the errors of the coasting case; without them it is not), truth
columns giving errors and NEES, the frames of the sidecar, t_ns, Parquet = CSV, and the
refusals (line or row and column named)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

import logsim_support as ls
from relnav.health import mean_nis_band

DT_S = 0.01


def _scenario(**filter_keys: object):
    from relnav.scenario import scenario_from_dict

    f = {"force_psd_n2_s": [1e-8] * 3, "torque_psd_n2m2_s": [1e-10] * 3} | filter_keys
    body = {"mass_kg": ls.MASS_KG, "inertia_kg_m2": ls.INERTIA_KG_M2.tolist()}  # the lab's mass properties
    return scenario_from_dict({"filter": f, "body": body}, source="<test>")


def _replay(sc, log: Path, tmp_path: Path, name: str = "out"):
    from relnav.replay import scan_log
    from relnav.replay_run import replay_to

    out = tmp_path / name
    out.mkdir()
    info = scan_log(log, tmp_path / f"{name}.spool")
    return replay_to(sc, info, out, figures=False)


def _row(res, kind: str) -> dict:
    return next(r for r in res.summary["tables"]["what the filters did"] if r["filter"] == kind)


def _motion(seconds: float = 10.0, manoeuvre: bool = False):
    t = np.arange(int(round(seconds / DT_S)) + 1) * DT_S
    f = np.zeros((len(t), 3))
    tau = np.zeros((len(t), 3))
    if manoeuvre:  # 0.2 N along body x and a torque, from 2 s to 6 s (rows 200 .. 599)
        f[200:600] = [0.2, -0.1, 0.05]
        tau[200:600] = [0.002, 0.001, -0.0015]
    return ls.integrate(t, ls.tumbling_x0(), f, tau)


@pytest.mark.slow
def test_covariance_columns_are_used_nis_in_its_band(tmp_path: Path):
    rng = np.random.default_rng(3)
    m = _motion(10.0)
    n = len(m.t_s)
    # a camera whose noise grows and shrinks over the log (per-row sigma, 4x range)
    k = 1.0 + 1.5 * (1 + np.sin(np.linspace(0, 6, n)))[:, None] * np.ones((1, 3))
    sig_r, sig_th = 0.0002 * k, 0.001 * k
    r, q = ls.noisy_poses(m.x, sig_r, sig_th, rng)
    cols = ls.pose_columns(m.t_s, r, q)
    with_cov = cols | {f"sigma_r{a}": sig_r[:, i] for i, a in enumerate("xyz")} | \
        {f"sigma_th{a}": sig_th[:, i] for i, a in enumerate("xyz")}
    sc = _scenario(gate_probability=0.9999)
    res = _replay(sc, ls.write_log(tmp_path / "cov.csv", with_cov), tmp_path, "cov")
    for kind in ("mekf", "ukf"):
        row = _row(res, kind)
        lo, hi = mean_nis_band(row["updates"])
        assert lo <= row["mean_nis"] <= hi, (kind, row)
        assert row["refused_by_gate"] <= 3, row
    assert not res.summary.get("warnings"), res.summary.get("warnings")
    # the same poses without the columns: the scenario's fixed white_sigma_* (2 mm, 20 mrad;
    # the camera gave 0.2-0.8 mm, 1-4 mrad) do not fit, and the replay says so
    res2 = _replay(sc, ls.write_log(tmp_path / "nocov.csv", cols), tmp_path, "nocov")
    row = _row(res2, "mekf")
    lo, hi = mean_nis_band(row["updates"])
    assert not lo <= row["mean_nis"] <= hi, (row, res2.summary)
    assert any("far outside its 95 % band" in w for w in res2.summary.get("warnings", [])), row


def _camera_sidecar() -> tuple[dict, np.ndarray, np.ndarray]:
    from scipy.spatial.transform import Rotation

    q_oc = ls._wxyz(Rotation.from_euler("xyz", [-90, 0, -90], degrees=True))[0]
    r_oc = np.array([-0.2, 0.1, 0.05])
    return {"relnav_log": 1, "pose_frame": "camera", "q_obs_from_cam": q_oc.tolist(), "r_obs_cam_m": r_oc.tolist(),
            "covariance_attitude_axes": "pose"}, q_oc, r_oc


def test_camera_frame_log_with_full_covariance_equals_the_observer_frame_log(tmp_path: Path):
    """Poses ``T_cam_target`` with a correlated camera-axes covariance (attitude about the
    camera axes) through the sidecar's extrinsics: the estimates equal those of the same log
    written in observer axes (rotated here, by scipy), and NIS is in its band."""
    from scipy.spatial.transform import Rotation

    from relnav.runs import read_parquet

    rng = np.random.default_rng(5)
    m = _motion(8.0)
    n = len(m.t_s)
    side, q_oc, r_oc = _camera_sidecar()
    R_oc = ls._rot(q_oc).as_matrix()[0]
    # camera-axes covariance: depth (z) worse, correlated with the attitude about x
    a = np.diag([0.001, 0.001, 0.004, 0.004, 0.004, 0.002])
    a[2, 3] = 0.5 * 0.004  # a Cholesky factor with a cross term
    c_cam = a @ a.T
    draws = rng.standard_normal((n, 6)) @ a.T
    # truth in camera axes, then the draws: position in camera axes, attitude left (camera axes)
    rot_t = ls._rot(m.x[:, 6:10])
    q_cam_true = Rotation.from_matrix(np.broadcast_to(R_oc.T, (n, 3, 3))) * rot_t
    r_cam = (m.x[:, 0:3] - r_oc) @ R_oc + draws[:, 0:3]
    q_cam = ls._wxyz(Rotation.from_rotvec(draws[:, 3:6]) * q_cam_true)
    iu = np.triu_indices(6)
    cov_cols = {f"cov_{i}{j}": np.full(n, c_cam[i, j]) for i, j in zip(*iu)}
    cam_log = ls.write_log(tmp_path / "cam.csv", ls.pose_columns(m.t_s, r_cam, q_cam) | cov_cols, sidecar=side)
    # the same numbers in observer axes, by scipy
    r_obs = r_oc + r_cam @ R_oc.T
    q_obs = ls._wxyz(Rotation.from_matrix(np.broadcast_to(R_oc, (n, 3, 3))) * ls._rot(q_cam))
    t6 = np.zeros((6, 6))
    t6[:3, :3] = t6[3:, 3:] = R_oc
    c_obs = t6 @ c_cam @ t6.T
    obs_cov = {f"cov_{i}{j}": np.full(n, c_obs[i, j]) for i, j in zip(*iu)}
    obs_log = ls.write_log(tmp_path / "obs.csv", ls.pose_columns(m.t_s, r_obs, q_obs) | obs_cov,
                           sidecar={"pose_frame": "observer", "covariance_attitude_axes": "pose"})
    sc = _scenario()
    res = _replay(sc, cam_log, tmp_path, "cam")
    _replay(sc, obs_log, tmp_path, "obs")
    a_cols, b_cols = read_parquet(tmp_path / "cam" / "run.parquet"), read_parquet(tmp_path / "obs" / "run.parquet")
    for k in ("mekf_rx", "mekf_qw", "ukf_wz", "ukf_vy", "mekf_nis"):
        np.testing.assert_allclose(a_cols[k], b_cols[k], rtol=1e-9, atol=1e-12, err_msg=k)
    for kind in ("mekf", "ukf"):
        row = _row(res, kind)
        lo, hi = mean_nis_band(row["updates"])
        assert lo <= row["mean_nis"] <= hi, (kind, row)


def _errors_rms(res, kind: str, after_rows: int = 0) -> dict[str, float]:
    return {r["state"]: r[kind] for r in res.summary["tables"]["RMS error against the log's truth"]}


def test_thrust_columns_are_used_a_manoeuvre_replays_like_coasting(tmp_path: Path):
    from relnav.runs import read_parquet

    rng = np.random.default_rng(11)
    sig_r, sig_th = 0.002, 0.02
    logs = {}
    for name, man in (("coast", False), ("burn", True)):
        m = _motion(10.0, manoeuvre=man)
        r, q = ls.noisy_poses(m.x, sig_r, sig_th, rng)
        cols = ls.pose_columns(m.t_s, r, q) | ls.truth_columns(m.x)
        u = {c: v for c, v in zip(("fx_body_n", "fy_body_n", "fz_body_n"), m.force_body_n.T)}
        u |= {c: v for c, v in zip(("tx_body_nm", "ty_body_nm", "tz_body_nm"), m.torque_body_nm.T)}
        logs[name] = ls.write_log(tmp_path / f"{name}.csv", cols | u)
        logs[name + "_no_inputs"] = ls.write_log(tmp_path / f"{name}_no_inputs.csv", cols)
    sc = _scenario()
    rms = {}
    for name, p in logs.items():
        _replay(sc, p, tmp_path, name)
        c = read_parquet(tmp_path / name / "run.parquet")
        late = c["t_s"] >= 2.0  # after the start-up transient, through the burn and after it
        rms[name] = {e: float(np.sqrt(np.mean(c[f"mekf_err_{e}"][late] ** 2))) for e in ("rx", "vx", "thx", "wx")}
    for e in ("rx", "vx", "thx", "wx"):
        assert rms["burn"][e] < 1.5 * rms["coast"][e], (e, rms)
    # without the columns the burn is not seen: far larger velocity and rate errors
    assert rms["burn_no_inputs"]["vx"] > 5 * rms["coast"]["vx"], rms
    assert rms["burn_no_inputs"]["wx"] > 5 * rms["coast"]["wx"], rms
    # coasting, the columns are all zero and change nothing
    assert rms["coast_no_inputs"] == rms["coast"]


def _pulses(seconds: float = 6.0):
    """Short thruster pulses (0.3 N, 60 ms; a torque pulse) every second from 1 s: what a
    PWM-fired thruster does."""
    t = np.arange(int(round(seconds / DT_S)) + 1) * DT_S
    f = np.zeros((len(t), 3))
    tau = np.zeros((len(t), 3))
    for k in range(100, len(t) - 50, 100):
        f[k:k + 6] = [0.3, -0.2, 0.1]
        tau[k + 2:k + 5] = [0.004, -0.003, 0.002]
    return ls.integrate(t, ls.tumbling_x0(), f, tau)


def test_inputs_across_missed_frames_are_the_interval_means(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Across missed frames a row's input is the mean of the logged inputs since the last
    pose (the filters hold one input from pose to pose): against relnav-core's
    interval_inputs (relnav run's, another implementation), chunks of 7 rows so that gaps
    cross chunk boundaries; exact on the rows right after a pose."""
    import relnav
    from relnav import logformat
    from relnav.replay import read_log

    monkeypatch.setattr(logformat, "CHUNK_LINES", 7)
    m = _pulses(3.0)
    n = len(m.t_s)
    rng = np.random.default_rng(5)
    missed = np.zeros(n, dtype=bool)
    missed[[0, 1, 2]] = True  # before the first pose
    for a in rng.choice(np.arange(5, n - 20), 25, replace=False):
        missed[a:a + rng.integers(1, 15)] = True
    missed[98:110] = True  # a whole pulse (rows 100..105) inside the gap
    r, q = ls.noisy_poses(m.x, 0.002, 0.02, rng)
    r[missed] = np.nan
    q[missed] = np.nan
    u = np.hstack([m.force_body_n, m.torque_body_nm])
    cols = ls.pose_columns(m.t_s, r, q) | dict(zip(("fx_body_n", "fy_body_n", "fz_body_n", "tx_body_nm", "ty_body_nm",
                                                    "tz_body_nm"), u.T))
    pl = read_log(ls.write_log(tmp_path / "gaps.csv", cols))
    got = np.hstack([pl.force_body_n, pl.torque_body_nm])
    first = int(np.flatnonzero(~missed)[0])
    ref = np.hstack([relnav.interval_inputs(m.t_s, np.ascontiguousarray(u[:-1, s]), m.t_s, ~missed)
                     for s in (slice(0, 3), slice(3, 6))])
    np.testing.assert_allclose(got[first + 1:], ref[first + 1:], rtol=1e-12, atol=1e-15)
    after_pose = np.r_[False, ~missed[:-1]]
    assert np.array_equal(got[after_pose], u[np.flatnonzero(after_pose) - 1]), "right after a pose: the logged input"
    k = 110  # the first pose after the pulse: it carries the pulse's whole impulse
    assert np.allclose(got[k, 0] * (m.t_s[k] - m.t_s[97]), 0.3 * 6 * DT_S)


@pytest.mark.slow
def test_a_pulse_inside_missed_frames_is_not_lost(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """Pulses logged on rows without a pose still move the filters: every pulse falls in a
    gap of 26 missed frames, and at the first pose after each gap the velocity error is at
    the level of the complete log's; reading the inputs as before (each pose's row's own
    input held over the whole gap: the pulse lost, 4.3 mm/s) it is not."""
    from relnav import logformat
    from relnav.runs import read_parquet

    m = _pulses(6.0)
    n = len(m.t_s)
    r, q = ls.noisy_poses(m.x, 0.002, 0.02, np.random.default_rng(8))
    u = dict(zip(("fx_body_n", "fy_body_n", "fz_body_n", "tx_body_nm", "ty_body_nm", "tz_body_nm"),
                 np.hstack([m.force_body_n, m.torque_body_nm]).T))
    missed = np.zeros(n, dtype=bool)
    ends = []
    for k in range(100, n - 50, 100):
        missed[k - 12:k + 14] = True
        ends.append(k + 14)  # the first pose after the gap
    r2, q2 = r.copy(), q.copy()
    r2[missed] = np.nan
    q2[missed] = np.nan
    sc = _scenario()
    logs = {"all": (r, q), "gaps": (r2, q2), "gaps_old_reading": (r2, q2)}
    err = {}
    for name, (rr, qq) in logs.items():
        if name == "gaps_old_reading":
            monkeypatch.setattr(logformat._Scan, "_interval_means", lambda self, t, u_int, valid: u_int)
        _replay(sc, ls.write_log(tmp_path / f"{name}.csv", ls.pose_columns(m.t_s, rr, qq) | ls.truth_columns(m.x) | u),
                tmp_path, name)
        c = read_parquet(tmp_path / name / "run.parquet")
        err[name] = float(np.max(np.linalg.norm(np.column_stack([c[f"mekf_err_v{a}"][ends] for a in "xyz"]), axis=1)))
    assert err["gaps"] < 2 * err["all"], err  # measured: 2.5 and 1.8 mm/s
    assert err["gaps_old_reading"] > 4 * err["all"], err  # measured: 16 mm/s


@pytest.mark.slow
def test_truth_columns_give_errors_and_nees(tmp_path: Path, monkeypatch: pytest.MonkeyPatch):
    """The error and NEES columns against a dense numpy NEES of the filters' own P (the
    stream cut into chunks of 37 rows); over 8 seeds of noise on the same motion the mean
    NEES is about 12 (the model is exact here: no disturbance, Q nearly 0)."""
    from relnav import _relnav, replay_run
    from relnav.metrics import error_state
    from relnav.replay import read_log
    from relnav.runs import read_parquet

    monkeypatch.setattr(replay_run, "CHUNK_ROWS", 37)
    sc = _scenario(force_psd_n2_s=[1e-14] * 3, torque_psd_n2m2_s=[1e-16] * 3)
    m = _motion(10.0)
    late_means = {"mekf": [], "ukf": []}
    for seed in range(8):
        rng = np.random.default_rng(100 + seed)
        r, q = ls.noisy_poses(m.x, 0.002, 0.02, rng)
        log = ls.write_log(tmp_path / f"truth{seed}.csv", ls.pose_columns(m.t_s, r, q) | ls.truth_columns(m.x))
        res = _replay(sc, log, tmp_path, f"out{seed}")
        c = read_parquet(tmp_path / f"out{seed}" / "run.parquet")
        for kind in ("mekf", "ukf"):
            nees = c[f"{kind}_nees"]
            late_means[kind].append(float(np.mean(nees[c["t_s"] >= 3.0])))
            if seed:
                continue
            est = np.column_stack([c[f"{kind}_{s}"] for s in ("rx", "ry", "rz", "vx", "vy", "vz", "qw", "qx", "qy", "qz",
                                                               "wx", "wy", "wz")])
            e = error_state(est, m.x)
            np.testing.assert_allclose(c[f"{kind}_err_thy"], e[:, 7], atol=1e-12)
            pl = read_log(log)
            out = _relnav.run_filter(kind, pl.t_s, pl.r_m, pl.q, np.diag([0.002**2] * 3 + [0.02**2] * 3),
                                     **replay_run.log_filter_kwargs(sc, pl), omega0_b_rad_s=sc.filter.init_omega_b_rad_s)
            dense = np.einsum("ni,ni->n", e, np.linalg.solve(out["covariances"], e[:, :, None])[:, :, 0])
            np.testing.assert_allclose(nees, dense, rtol=1e-6)
            cons = {row["filter"]: row for row in res.summary["tables"][
                "consistency against the log's truth (NEES: 12 dof, NIS: 6 dof when consistent)"]}
            assert cons[kind]["mean_nees"] == pytest.approx(float(np.mean(nees)), rel=1e-9)
    for kind, v in late_means.items():
        assert 12 * 0.7 < np.mean(v) < 12 * 1.5, (kind, v)
    # a truth off by 1 cm (5 sigma of the measurement): the NEES sees it
    bad = ls.truth_columns(m.x)
    bad["truth_rx"] = bad["truth_rx"] + 0.01
    r, q = ls.noisy_poses(m.x, 0.002, 0.02, np.random.default_rng(100))
    res2 = _replay(sc, ls.write_log(tmp_path / "bad.csv", ls.pose_columns(m.t_s, r, q) | bad), tmp_path, "bad")
    cons2 = {row["filter"]: row for row in
             res2.summary["tables"]["consistency against the log's truth (NEES: 12 dof, NIS: 6 dof when consistent)"]}
    assert cons2["mekf"]["mean_nees"] > 5 * np.mean(late_means["mekf"])


def test_t_ns_and_parquet_give_the_csv_estimates_bit_for_bit(tmp_path: Path):
    from relnav.runs import read_parquet

    rng = np.random.default_rng(23)
    m = _motion(3.0)
    ns0 = 1_765_000_000_123_456_789  # an epoch in ns: beyond float64's integers
    k = np.arange(len(m.t_s), dtype=np.int64)
    t_ns = ns0 + k * 10_000_000
    t_s = (t_ns - ns0).astype(np.float64) * 1e-9
    r, q = ls.noisy_poses(m.x, 0.002, 0.02, rng)
    base = ls.pose_columns(t_s, r, q) | {f"sigma_r{a}": np.full(len(t_s), 0.002) for a in "xyz"} | \
        {f"sigma_th{a}": np.full(len(t_s), 0.02) for a in "xyz"}
    csv_s = ls.write_log(tmp_path / "s.csv", base)
    ns_cols = {"t_ns": t_ns} | {k2: v for k2, v in base.items() if k2 != "t_s"}
    csv_ns = ls.write_log(tmp_path / "ns.csv", ns_cols)
    pq_ns = ls.write_log(tmp_path / "ns.parquet", ns_cols, parquet_metadata={"pose_frame": "observer"})
    sc = _scenario()
    outs = {}
    for name, p in (("s", csv_s), ("ns", csv_ns), ("pq", pq_ns)):
        res = _replay(sc, p, tmp_path, name)
        outs[name] = read_parquet(tmp_path / name / "run.parquet")
        if name != "s":
            assert res.summary["log"]["t0_ns"] == ns0
    for name in ("ns", "pq"):
        assert list(outs[name]) == list(outs["s"])
        for col, v in outs["s"].items():
            np.testing.assert_array_equal(outs[name][col], v, err_msg=f"{name}: {col}")


@pytest.mark.parametrize("edit, message", [
    (lambda c: c.pop("qz"), "header lacks column(s) qz"),
    (lambda c: c.update(sigma_rx=c["rx"]), "lacks sigma_ry"),
    (lambda c: c.update(t_ns=np.arange(len(c["t_s"]))), "exactly one of t_s, t_ns"),
    (lambda c: c.update(bogus=c["rx"]), "unknown column(s) bogus"),
])
def test_bad_headers_are_refused_with_the_reason(tmp_path: Path, edit, message):
    from relnav.replay import LogError, scan_log

    m = _motion(0.1)
    cols = ls.pose_columns(m.t_s, m.x[:, 0:3], m.x[:, 6:10])
    edit(cols)
    p = ls.write_log(tmp_path / "bad.csv", cols)
    with pytest.raises(LogError) as e:
        scan_log(p)
    assert message in str(e.value)


def test_bad_cells_name_the_line_or_row_and_column(tmp_path: Path):
    from relnav.replay import LogError, scan_log

    m = _motion(0.2)
    n = len(m.t_s)
    cols = ls.pose_columns(m.t_s, m.x[:, 0:3], m.x[:, 6:10]) | {f"sigma_r{a}": np.full(n, 0.002) for a in "xyz"} | \
        {f"sigma_th{a}": np.full(n, 0.02) for a in "xyz"}
    cols["sigma_thy"] = cols["sigma_thy"].copy()
    cols["sigma_thy"][7] = -1.0
    with pytest.raises(LogError, match=r"line 9, column sigma_thy: -1 is not a positive standard deviation"):
        scan_log(ls.write_log(tmp_path / "neg.csv", cols))
    with pytest.raises(LogError, match=r"row 8, column sigma_thy: -1 is not a positive"):
        scan_log(ls.write_log(tmp_path / "neg.parquet", cols))
    iu = np.triu_indices(6)
    cov = np.diag([1e-6] * 3 + [1e-4] * 3)
    full = ls.pose_columns(m.t_s, m.x[:, 0:3], m.x[:, 6:10]) | {f"cov_{i}{j}": np.full(n, cov[i, j]) for i, j in zip(*iu)}
    full["cov_01"] = full["cov_01"].copy()
    full["cov_01"][4] = 5e-6  # |rho| > 1: not a covariance
    with pytest.raises(LogError, match=r"line 6: the covariance \(cov_00, cov_01, \.\.\.\) is not positive definite"):
        scan_log(ls.write_log(tmp_path / "spd.csv", full))
    ns = {"t_ns": np.array([5, 6, 6, 7] + list(range(8, 8 + n - 4)))} | {
        k: v for k, v in ls.pose_columns(m.t_s, m.x[:, 0:3], m.x[:, 6:10]).items() if k != "t_s"}
    with pytest.raises(LogError, match=r"line 4, column t_ns: 6 ns does not increase"):
        scan_log(ls.write_log(tmp_path / "ns.csv", ns))
    text = (tmp_path / "ns.csv").read_text().replace("\n7,", "\n7.5,", 1)
    (tmp_path / "ns2.csv").write_text(text)
    with pytest.raises(LogError, match=r"line 5, column t_ns: '7.5' is not an integer"):
        scan_log(tmp_path / "ns2.csv")


@pytest.mark.parametrize("side, message", [
    ({"pose_frame": "camera"}, "needs q_obs_from_cam"),
    ({"pose_frame": "camera", "q_obs_from_cam": [1, 0, 0, 0.1], "r_obs_cam_m": [0, 0, 0]}, "unit quaternion"),
    ({"pose_frame": "lab"}, "pose_frame = 'lab'"),
    ({"pose_fram": "camera"}, "unknown key(s) pose_fram"),
    ({"q_obs_from_cam": [1, 0, 0, 0]}, "pose_frame is 'observer'"),
    ({"relnav_log": 2}, "reads version 1"),
])
def test_bad_sidecars_are_refused(tmp_path: Path, side, message):
    from relnav.replay import LogError, scan_log

    m = _motion(0.1)
    p = ls.write_log(tmp_path / "log.csv", ls.pose_columns(m.t_s, m.x[:, 0:3], m.x[:, 6:10]), sidecar=side)
    with pytest.raises(LogError) as e:
        scan_log(p)
    assert message in str(e.value) and "log.json" in str(e.value)


def test_the_old_npz_pose_files_are_refused_clearly(tmp_path: Path):
    from relnav.replay import LogError, scan_log

    p = tmp_path / "poses.npz"
    np.savez(p, t_s=np.arange(3.0))
    with pytest.raises(LogError, match="old pose files of `python -m relnav.bus replay` are no longer read"):
        scan_log(p)


@pytest.mark.slow
def test_cli_replay_with_truth_prints_errors_and_nees(tmp_path: Path):
    from cli_support import relnav

    rng = np.random.default_rng(2)
    m = _motion(3.0)
    r, q = ls.noisy_poses(m.x, 0.002, 0.02, rng)
    log = ls.write_log(tmp_path / "t.parquet", ls.pose_columns(m.t_s, r, q) | ls.truth_columns(m.x))
    out = relnav("replay", str(log), "--out", str(tmp_path / "o"), "--no-figures")
    assert out.returncode == 0, out.stderr
    assert "RMS error against the log's truth" in out.stdout and "mean_nees" in out.stdout
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["log"]["truth"] is True
    bad = tmp_path / "bad.csv"
    bad.write_text("t_s,rx,ry,rz,qw,qx,qy,qz\n0,1,0,0,1,0,0,0\n0.01,1,0,0,1,0,0,x\n")
    out = relnav("replay", str(bad), "--out", str(tmp_path / "o2"))
    assert out.returncode == 2
    assert out.stderr.strip().count("\n") == 0 and "line 3, column qz: 'x' is not a number" in out.stderr
    assert not (tmp_path / "o2").exists()


def test_thruster_command_columns_equal_their_body_wrench(tmp_path: Path):
    """A burn logged as thruster open fractions replays as the same burn logged as body
    force and torque (the wrench from the thrusters' positions and directions, computed
    here with numpy); a fraction outside [0, 1] or a wrong count is refused."""
    from relnav.replay import LogError, read_log, scan_log
    from relnav.replay_run import replay

    sc = _scenario()
    geo = sc.thrusters.geometry
    n_thr = geo.count
    m0 = _motion(4.0)
    n = len(m0.t_s)
    duty = np.zeros((n, n_thr))
    duty[100:250, 0] = 1.0
    duty[150:300, 3] = 0.5
    f = geo.directions * geo.force_n[:, None]
    wrench = np.hstack([duty @ f, duty @ np.cross(geo.positions_m, f)])  # body force | torque
    m = ls.integrate(m0.t_s, ls.tumbling_x0(), wrench[:, 0:3], wrench[:, 3:6])
    rng = np.random.default_rng(31)
    r, q = ls.noisy_poses(m.x, 0.002, 0.02, rng)
    cols = ls.pose_columns(m.t_s, r, q)
    thr = cols | {f"thruster_{k}": duty[:, k] for k in range(n_thr)}
    body = cols | dict(zip(("fx_body_n", "fy_body_n", "fz_body_n", "tx_body_nm", "ty_body_nm", "tz_body_nm"), wrench.T))
    a = replay(sc, read_log(ls.write_log(tmp_path / "thr.csv", thr), geo.wrench_matrix()))
    b = replay(sc, read_log(ls.write_log(tmp_path / "body.csv", body)))
    for k in ("mekf_vx", "mekf_wz", "ukf_vy", "ukf_qw"):
        np.testing.assert_allclose(a[k], b[k], rtol=1e-10, atol=1e-14, err_msg=k)
    with pytest.raises(LogError, match="need the thrusters' geometry"):
        scan_log(tmp_path / "thr.csv")
    bad = dict(thr)
    bad["thruster_2"] = bad["thruster_2"].copy()
    bad["thruster_2"][5] = 1.5
    with pytest.raises(LogError, match=r"line 7, column thruster_2: 1.5 is not an open fraction"):
        scan_log(ls.write_log(tmp_path / "bad.csv", bad), thruster_wrench=geo.wrench_matrix())
    few = {k: v for k, v in thr.items() if k != f"thruster_{n_thr - 1}"}
    with pytest.raises(LogError, match=f"{n_thr - 1} thruster_<k> columns but the scenario has {n_thr}"):
        scan_log(ls.write_log(tmp_path / "few.csv", few), thruster_wrench=geo.wrench_matrix())


def test_the_streamed_nis_window_test_equals_the_whole_run_one(monkeypatch: pytest.MonkeyPatch):
    """Divergence counts of the streamed replay: the windowed NIS test over chunks of 37
    rows gives the alarm time and divergences of relnav.metrics.nis_window_test over the
    whole series (a series with two divergences, one across a chunk boundary, and a short
    alarm that is not one)."""
    from relnav.metrics import nis_window_test
    from relnav.replay_run import _NisWindow

    rng = np.random.default_rng(8)
    t = np.arange(1500) * 0.01
    nis = rng.chisquare(6, len(t))
    nis[200:500] *= 8  # 3 s
    nis[700:760] *= 8  # 0.6 s: an alarm, not a divergence
    nis[1000:1300] *= 6
    nis[::7] = np.nan  # rows without an update
    whole = nis_window_test(t, nis)
    assert len(whole.divergences) == 2
    w = _NisWindow()
    for a in range(0, len(t), 37):
        w.add(t[a:a + 37], nis[a:a + 37])
    w.finish()
    assert w.divergences == whole.divergences
    assert w.alarm_s == pytest.approx(whole.alarm_s, abs=1e-12)
