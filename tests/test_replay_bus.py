"""The two replay paths on the same log: ``relnav replay`` (in-process) and ``python -m
relnav.bus replay`` (the real relnav-estimator on a loopback bus: 127.0.0.1, explicit
endpoints, scouting off) read the same file and write the same files, bit for bit.

The logs are written by tests/logsim_support.py (scipy's DOP853 rigid body, numpy noise;
not relnav's camera): a camera-frame log with σ columns (attitude about the camera axes)
and an observer-frame log with the full 21-entry covariance, both with body force and
torque columns (a burn), missed frames (at the burn's edges too) and truth columns; the
MEKF, the UKF and the robust MEKF. Bad logs get the same one-line error through both paths;
an interrupted bus replay (SIGINT, the estimator killed by pid) leaves nothing half-written;
the old .npz/JSON input is refused with a pointer to the format."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import logsim_support as ls
from bus_support import bus_command, running_estimator
from cli_support import relnav

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("mekf", "ukf", "rmekf")
#: missed frames: coasting, at the burn's start and end (rows 80..199), inside it
MISSED = [40, 41, 79, 80, 120, 199, 200, 201, 250]


def _motion(n: int = 301):
    t = np.arange(n) * 0.01
    f = np.zeros((n, 3))
    tau = np.zeros((n, 3))
    f[80:200] = [0.15, 0.05, -0.1]
    tau[100:150] = [0.001, -0.002, 0.0005]
    return ls.integrate(t, ls.tumbling_x0(), f, tau)


def _common(m, r, q, sig_or_cov: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    r, q = r.copy(), q.copy()
    r[MISSED] = np.nan
    q[MISSED] = np.nan
    cols = ls.pose_columns(m.t_s, r, q) | sig_or_cov
    cols |= dict(zip(("fx_body_n", "fy_body_n", "fz_body_n", "tx_body_nm", "ty_body_nm", "tz_body_nm"),
                     np.hstack([m.force_body_n, m.torque_body_nm]).T))
    return cols | ls.truth_columns(m.x)


def camera_log(tmp_path: Path, n: int = 301) -> Path:
    """Camera-frame poses (``T_cam_target``), σ columns varying per row, attitude noise
    about the camera axes."""
    rng = np.random.default_rng(41)
    m = _motion(n)
    q_oc = ls._wxyz(Rotation.from_euler("xyz", [-90, 0, -90], degrees=True))[0]
    r_oc = np.array([-0.2, 0.1, 0.05])
    R_oc = ls._rot(q_oc).as_matrix()[0]
    sig = np.column_stack([np.full(n, 0.002), np.full(n, 0.002), np.full(n, 0.005), np.full((n, 3), 0.01)])
    sig *= (1 + 0.5 * np.sin(np.linspace(0, 5, n)))[:, None]
    d = sig * rng.standard_normal((n, 6))
    r_cam = (m.x[:, 0:3] - r_oc) @ R_oc + d[:, 0:3]
    q_cam = ls._wxyz(Rotation.from_rotvec(d[:, 3:6]) * Rotation.from_matrix(np.broadcast_to(R_oc.T, (n, 3, 3)))
                     * ls._rot(m.x[:, 6:10]))
    sigma = {f"sigma_{a}": sig[:, i] for i, a in enumerate(("rx", "ry", "rz", "thx", "thy", "thz"))}
    side = {"pose_frame": "camera", "q_obs_from_cam": q_oc.tolist(), "r_obs_cam_m": r_oc.tolist(),
            "covariance_attitude_axes": "pose"}
    return ls.write_log(tmp_path / "camera.csv", _common(m, r_cam, q_cam, sigma), sidecar=side)


def observer_log(tmp_path: Path, n: int = 301) -> Path:
    """Observer-frame poses with a full, correlated covariance (attitude about body axes),
    noise drawn from it."""
    rng = np.random.default_rng(42)
    m = _motion(n)
    a = rng.standard_normal((6, 6)) * np.array([0.002] * 3 + [0.01] * 3)[:, None]
    cov = a @ a.T + np.diag([1e-6] * 3 + [2e-5] * 3)
    d = rng.standard_normal((n, 6)) @ np.linalg.cholesky(cov).T
    r = m.x[:, 0:3] + d[:, 0:3]
    q = ls._wxyz(ls._rot(m.x[:, 6:10]) * Rotation.from_rotvec(d[:, 3:6]))
    iu = np.triu_indices(6)
    full = {f"cov_{i}{j}": np.full(n, cov[i, j]) for i, j in zip(*iu)}
    return ls.write_log(tmp_path / "observer.csv", _common(m, r, q, full))


def scenario_file(tmp_path: Path) -> Path:
    cfg = tmp_path / "lab.toml"
    cfg.write_text(f"[body]\nmass_kg = {ls.MASS_KG}\ninertia_kg_m2 = {ls.INERTIA_KG_M2.tolist()}\n"
                   f"[filter]\nkinds = {list(KINDS)}\ngate_probability = 0.999\nforce_psd_n2_s = [1e-6, 1e-6, 1e-6]\n")
    return cfg


def bus_replay(log: Path, cfg: Path, ep: str, out: Path, *extra: str, timeout: float = 120) -> subprocess.CompletedProcess:
    return subprocess.run(bus_command("replay", str(log), "--config", str(cfg), "--connect", ep, "--mode", "peer",
                                      "--target", "lab", "--out", str(out), "--timeout", "30", *extra),
                          capture_output=True, text=True, timeout=timeout, cwd=ROOT)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    if a.dtype.kind == "f":
        return a.shape == b.shape and b.dtype == a.dtype and np.array_equal(
            np.ascontiguousarray(a).view(np.uint64), np.ascontiguousarray(b).view(np.uint64))
    return a.shape == b.shape and np.array_equal(a, b)


def in_process_filters(cfg: Path, log: Path) -> dict[str, dict]:
    """``relnav.run_filter`` as the in-process replay calls it (its inputs and settings:
    replay.measurement_covariances, PoseLog.filter_arrays, replay_run.log_filter_kwargs),
    over the whole log from the first pose: states, covariances and NIS per row."""
    import relnav
    from relnav.replay import measurement_covariances, read_log
    from relnav.replay_run import log_filter_kwargs
    from relnav.scenario import load_scenario

    sc = load_scenario(cfg)
    pl = read_log(log)
    r, q, f, tau = pl.filter_arrays()
    first = int(np.flatnonzero(pl.valid)[0])
    sl = slice(first, None)
    c = np.ascontiguousarray
    out = {}
    for kind in KINDS:
        out[kind] = relnav.run_filter(kind, c(pl.t_s[sl]), c(r[sl]), c(q[sl]), c(measurement_covariances(sc, pl)[sl]),
                                      force_body_n=c(f[sl]), torque_body_nm=c(tau[sl]), valid=c(pl.valid[sl]),
                                      omega0_b_rad_s=sc.filter.init_omega_b_rad_s, **log_filter_kwargs(sc, pl))
        out[kind]["rows"] = np.arange(first, len(pl.t_s))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("make_log", [camera_log, observer_log], ids=["camera_frame", "observer_frame"])
def test_the_two_replay_paths_give_the_same_estimates_and_files(tmp_path: Path, make_log):
    from relnav.bus import load_run_file
    from relnav.runs import read_parquet

    log = make_log(tmp_path)
    cfg = scenario_file(tmp_path)
    figures = make_log is camera_log  # the figures once (they take seconds)
    fig_arg = () if figures else ("--no-figures",)
    p = relnav("replay", str(log), "--config", str(cfg), "--out", str(tmp_path / "inproc"), *fig_arg)
    assert p.returncode == 0, p.stderr
    with running_estimator(tmp_path) as (_, ep):
        done = bus_replay(log, cfg, ep, tmp_path / "bus", *fig_arg)
    assert done.returncode == 0, done.stdout + done.stderr

    # the same kind of output: relnav replay's files, plus the estimator's answers
    inproc_files = sorted(x.name for x in (tmp_path / "inproc").iterdir())
    bus_files = sorted(x.name for x in (tmp_path / "bus").iterdir())
    assert bus_files == sorted(inproc_files + ["bus.npz"])
    assert any(f.endswith(".png") for f in bus_files) == figures
    marker = json.loads((tmp_path / "bus" / ".relnav-output").read_text())
    assert marker["kind"] == "replay" and "bus.npz" in marker["files"]

    # run.parquet: every column, bit for bit (states, sigmas, NIS, acceptance, errors, NEES)
    a = read_parquet(tmp_path / "inproc" / "run.parquet")
    b = read_parquet(tmp_path / "bus" / "run.parquet")
    assert list(a) == list(b)
    for k in KINDS:
        assert {f"{k}_nis", f"{k}_nees", f"{k}_err_thx", f"{k}_sig_wz"} <= set(a)
    for col in a:
        assert same_bits(a[col], b[col]), f"run.parquet column {col} differs"
    valid = a["meas_valid"]
    assert valid.sum() == len(valid) - len(MISSED)
    for k in KINDS:  # the comparison has teeth: estimates on every row, updates on the poses
        assert np.all(np.isfinite(a[f"{k}_rx"])) and np.all(np.isfinite(a[f"{k}_nis"][valid][1:]))
        assert 2 < np.nanmean(a[f"{k}_nees"]) < 40, f"{k}: NEES {np.nanmean(a[f'{k}_nees'])}"

    # summary.json: the same tables and warnings; the bus replay adds what the bus did
    sa = json.loads((tmp_path / "inproc" / "summary.json").read_text())
    sb = json.loads((tmp_path / "bus" / "summary.json").read_text())
    assert set(sb) - set(sa) == {"bus"} and sa["command"] != sb["command"]
    assert {k: v for k, v in sa.items() if k != "command"} == {k: v for k, v in sb.items() if k not in ("command", "bus")}
    st = sb["bus"]["status"]
    assert (st["received"], st["rejected"], st["lost"], st["missing"], st["unanswered"]) == (int(valid.sum()), 0, 0, 0, 0)

    # the full covariances, states and NIS the estimator sent back (bus.npz, one row per
    # pose) against relnav.run_filter in-process, bit for bit
    far = load_run_file(tmp_path / "bus")
    ref = in_process_filters(cfg, log)
    assert same_bits(far["pose_row"], np.flatnonzero(valid))
    for k in KINDS:
        seq = far[f"{k}_seq"]
        assert same_bits(seq, np.arange(valid.sum())), f"{k}: every pose answered once, in order"
        at = np.searchsorted(ref[k]["rows"], far["pose_row"][seq])
        for field in ("states", "covariances", "nis"):
            assert same_bits(far[f"{k}_{field}"], ref[k][field][at]), f"{k}: {field} differ from in-process"


@pytest.mark.slow
def test_an_interrupted_bus_replay_leaves_nothing_half_written(tmp_path: Path):
    """SIGINT (status 130) or SIGTERM (143) mid-run, and the estimator killed by pid mid-run
    (status 2, the estimator's loss named): the
    output directory keeps the previous results, no staging directory or spool is left."""
    log = camera_log(tmp_path, n=1001)  # 10 s paced in real time
    cfg = scenario_file(tmp_path)
    out = tmp_path / "out"
    with running_estimator(tmp_path) as (est, ep):
        first = bus_replay(log, cfg, ep, out, "--no-figures")
        assert first.returncode == 0, first.stderr
    before = {p.name: p.read_bytes() for p in out.iterdir()}

    def started(p: subprocess.Popen, est_log: Path) -> None:
        deadline = time.monotonic() + 60
        while "configured target=lab" not in est_log.read_text(errors="replace"):
            assert p.poll() is None and time.monotonic() < deadline, "the bus replay did not start"
            time.sleep(0.05)
        time.sleep(1.0)  # about 100 poses in

    for how in ("sigint", "sigterm", "estimator_killed"):
        with running_estimator(tmp_path, name=how) as (est, ep):
            p = subprocess.Popen(bus_command("replay", str(log), "--config", str(cfg), "--connect", ep, "--mode", "peer",
                                             "--target", "lab", "--out", str(out), "--force", "--no-figures",
                                             "--pace", "realtime", "--timeout", "20"),
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
            try:
                started(p, tmp_path / f"{how}.log")
                if how in ("sigint", "sigterm"):
                    p.send_signal(signal.SIGINT if how == "sigint" else signal.SIGTERM)
                else:
                    os.kill(est.pid, signal.SIGKILL)
                _, err = p.communicate(timeout=60)
            finally:
                if p.poll() is None:
                    p.kill()
                    p.wait(10)
        assert p.returncode == {"sigint": 130, "sigterm": 143, "estimator_killed": 2}[how], f"{how}: {p.returncode} {err}"
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("relnav.bus: "), f"{how}: one line, no traceback: {err}"
        assert how != "estimator_killed" or "estimator disappeared" in lines[0], lines[0]
        assert {q.name: q.read_bytes() for q in out.iterdir()} == before, f"{how}: the previous results changed"
        assert sorted(x.name for x in tmp_path.iterdir() if x.name.startswith(".out")) == [], f"{how}: staging left"


def test_the_old_npz_and_json_input_is_refused_with_a_pointer(tmp_path: Path):
    done = subprocess.run(bus_command("replay", "--poses", "p.npz", "--setup", "s.json", "--connect", "tcp/127.0.0.1:1",
                                      "--out", str(tmp_path / "x")),
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "no longer read" in done.stderr and "docs/data-format.md" in done.stderr
    assert not (tmp_path / "x").exists()


# ---------------------------------------------------------------------------------------
# Bad logs: each refusal of the in-process path, through both command lines
# ---------------------------------------------------------------------------------------


def _good(n: int = 21) -> dict[str, np.ndarray]:
    m = _motion(n)
    r, q = ls.noisy_poses(m.x, np.full((n, 3), 0.002), np.full((n, 3), 0.01), np.random.default_rng(3))
    return ls.pose_columns(m.t_s, r, q)


def _sigma(n: int = 21) -> dict[str, np.ndarray]:
    return {f"sigma_{a}": np.full(n, 0.002 if a[0] == "r" else 0.01) for a in ("rx", "ry", "rz", "thx", "thy", "thz")}


def _edit(cols: dict[str, np.ndarray], name: str, row: int, value: float) -> dict[str, np.ndarray]:
    cols[name] = np.asarray(cols[name]).copy()
    cols[name][row] = value
    return cols


def _csv(p: Path, cols: dict[str, np.ndarray], sidecar: dict | None = None) -> Path:
    return ls.write_log(p.with_suffix(".csv"), cols, sidecar=sidecar)


def _text(p: Path, text: str | bytes) -> Path:
    (p.write_bytes if isinstance(text, bytes) else p.write_text)(text)  # type: ignore[operator]
    return p


def _parquet(p: Path, table_cols: dict, metadata: bytes | None = None) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    t = pa.table(table_cols)
    if metadata is not None:
        t = t.replace_schema_metadata({b"relnav": metadata})
    pq.write_table(t, p.with_suffix(".parquet"))
    return p.with_suffix(".parquet")


def _no_pose() -> dict[str, np.ndarray]:
    cols = _good()
    for c in ls.POSE:
        cols[c] = np.full(len(cols["t_s"]), np.nan)
    return cols


T_NS = {"t_ns": np.arange(21, dtype=np.int64) * 10_000_000}
TRUTH = ls.truth_columns(_motion(21).x)
#: name -> (writes the bad log into a path stem, a part of the message)
BAD_LOGS = {
    "header_lacks_qz": (lambda p: _csv(p, {k: v for k, v in _good().items() if k != "qz"}), "header lacks column(s) qz"),
    "partial_sigma": (lambda p: _csv(p, _good() | {"sigma_rx": np.full(21, 0.01)}), "lacks sigma_ry"),
    "t_s_and_t_ns": (lambda p: _csv(p, _good() | T_NS), "exactly one of t_s, t_ns"),
    "unknown_column": (lambda p: _csv(p, _good() | {"bogus": np.zeros(21)}), "unknown column(s) bogus"),
    "repeated_column": (lambda p: _text(p, _csv(p, _good()).read_text().replace("t_s,", "rx,", 1)), "more than once"),
    "sigma_and_cov": (lambda p: _csv(p, _good() | _sigma() | {f"cov_{i}{j}": np.full(21, float(i == j)) for i, j in
                                                            zip(*np.triu_indices(6))}), "both sigma_* and cov_*"),
    "thruster_gap": (lambda p: _csv(p, _good() | {"thruster_0": np.zeros(21), "thruster_2": np.zeros(21)}),
                     "expected thruster_0"),
    "thrusters_and_force": (lambda p: _csv(p, _good() | {f"thruster_{k}": np.zeros(21) for k in range(12)} | {
        c: np.zeros(21) for c in ("fx_body_n", "fy_body_n", "fz_body_n", "tx_body_nm", "ty_body_nm", "tz_body_nm")}),
        "both thruster_<k> and body force"),
    "thruster_count": (lambda p: _csv(p, _good() | {f"thruster_{k}": np.zeros(21) for k in range(3)}),
                       "3 thruster_<k> columns but the scenario has 12"),
    "thruster_duty": (lambda p: _csv(p, _good() | _edit({f"thruster_{k}": np.zeros(21) for k in range(12)}, "thruster_4",
                                                        6, 1.5)), "line 8, column thruster_4: 1.5 is not an open fraction"),
    "force_missing": (lambda p: _csv(p, _good() | _edit({c: np.zeros(21) for c in ("fx_body_n", "fy_body_n", "fz_body_n",
                                                                                    "tx_body_nm", "ty_body_nm",
                                                                                    "tz_body_nm")}, "ty_body_nm", 3,
                                                        np.nan)), "line 5, column ty_body_nm: a force and torque"),
    "t_s_decreases": (lambda p: _csv(p, _edit(_good(), "t_s", 5, 0.01)), "line 7, column t_s: 0.01 s does not increase"),
    "t_s_empty": (lambda p: _csv(p, _edit(_good(), "t_s", 2, np.nan)), "line 4, column t_s: a time is required"),
    "t_ns_repeats": (lambda p: _csv(p, {k: v for k, v in _good().items() if k != "t_s"} | {
        "t_ns": np.r_[0, 1, 1, np.arange(3, 21)].astype(np.int64)}), "line 4, column t_ns: 1 ns does not increase"),
    "t_ns_not_integer": (lambda p: _text(p, _csv(p, T_NS | {k: v for k, v in _good().items() if k != "t_s"}).read_text()
                                         .replace("\n20000000,", "\n20000000.5,", 1)), "is not an integer number"),
    "quaternion_norm": (lambda p: _csv(p, _edit(_good(), "qw", 4, 3.0)), "line 6: the pose quaternion norm"),
    "partial_pose": (lambda p: _csv(p, _edit(_good(), "ry", 9, np.nan)), "line 11: some pose cells are empty"),
    "covariance_missing": (lambda p: _csv(p, _good() | _edit(_sigma(), "sigma_thz", 2, np.nan)),
                           "line 4, column sigma_thz: a covariance is required"),
    "sigma_negative": (lambda p: _csv(p, _good() | _edit(_sigma(), "sigma_thy", 7, -1.0)),
                       "line 9, column sigma_thy: -1 is not a positive standard deviation"),
    "cov_not_spd": (lambda p: _csv(p, _good() | _edit({f"cov_{i}{j}": np.full(21, 1e-4 * (i == j)) for i, j in
                                                       zip(*np.triu_indices(6))}, "cov_01", 4, 5e-4)),
                    "line 6: the covariance (cov_00, cov_01, ...) is not positive definite"),
    "eta2_negative": (lambda p: _csv(p, _good() | _edit({"eta2": np.ones(21)}, "eta2", 3, -2.0)),
                      "line 5, column eta2: -2 is negative"),
    "truth_partial": (lambda p: _csv(p, _good() | _edit(dict(TRUTH), "truth_vy", 6, np.nan)),
                      "line 8: some truth cells are empty"),
    "truth_quaternion": (lambda p: _csv(p, _good() | _edit(dict(TRUTH), "truth_qx", 6, 2.0)),
                         "line 8: the truth quaternion norm"),
    "not_a_number": (lambda p: _text(p, _csv(p, _good()).read_text().replace("\n0.05,", "\n0.05x,", 1)),
                     "line 7, column t_s: '0.05x' is not a number"),
    "not_finite": (lambda p: _text(p, _csv(p, _good()).read_text().replace("\n0.05,", "\ninf,", 1)),
                   "line 7, column t_s: 'inf' is not finite"),
    "field_count": (lambda p: _text(p, _csv(p, _good()).read_text().replace("\n0.05,", "\n0.05,1,", 1)),
                    "line 7: 9 fields, expected 8"),
    "not_utf8": (lambda p: _text(p.with_suffix(".csv"), b"t_s,rx,ry,rz,qw,qx,qy,qz\n\xff\xfe,1\n"), "not UTF-8 text"),
    "empty": (lambda p: _text(p.with_suffix(".csv"), ""), "empty log"),
    "header_only": (lambda p: _text(p.with_suffix(".csv"), "t_s,rx,ry,rz,qw,qx,qy,qz\n"), "no data rows"),
    "no_pose": (lambda p: _csv(p, _no_pose()), "no row has a pose"),
    "a_directory": (lambda p: (p.mkdir(), p)[1], "is a directory"),
    "no_such_file": (lambda p: p.with_suffix(".csv"), "no such log file"),
    "old_npz": (lambda p: (np.savez(p.with_suffix(".npz"), t_s=np.arange(3.0)), p.with_suffix(".npz"))[1],
                "old pose files of `python -m relnav.bus replay` are no longer read"),
    "sidecar_not_json": (lambda p: _text(p.with_suffix(".json"), "{nope") and _csv(p, _good()), "not a JSON sidecar"),
    "sidecar_not_object": (lambda p: _csv(p, _good(), sidecar=[1]), "expected a JSON object"),  # type: ignore[arg-type]
    "sidecar_unknown_key": (lambda p: _csv(p, _good(), {"pose_fram": "camera"}), "unknown key(s) pose_fram"),
    "sidecar_version": (lambda p: _csv(p, _good(), {"relnav_log": 2}), "reads version 1"),
    "sidecar_frame": (lambda p: _csv(p, _good(), {"pose_frame": "lab"}), "pose_frame = 'lab'"),
    "sidecar_axes": (lambda p: _csv(p, _good(), {"covariance_attitude_axes": "cam"}), "covariance_attitude_axes = 'cam'"),
    "sidecar_camera_needs": (lambda p: _csv(p, _good(), {"pose_frame": "camera"}), "needs q_obs_from_cam"),
    "sidecar_unit": (lambda p: _csv(p, _good(), {"pose_frame": "camera", "q_obs_from_cam": [1, 0, 0, 0.1],
                                                 "r_obs_cam_m": [0, 0, 0]}), "expected a unit quaternion"),
    "sidecar_observer_extras": (lambda p: _csv(p, _good(), {"r_obs_cam_m": [0, 0, 0]}), "pose_frame is 'observer'"),
    "parquet_damaged": (lambda p: _text(p.with_suffix(".parquet"), b"PAR1 not really"), "cannot read as Parquet"),
    "parquet_t_ns_float": (lambda p: _parquet(p, {k: v for k, v in _good().items() if k != "t_s"} | {
        "t_ns": np.arange(21.0)}), "column t_ns is double, expected an integer type"),
    "parquet_strings": (lambda p: _parquet(p, _good() | {"eta2": ["a"] * 21}), "column eta2 is string"),
    "parquet_null_t_ns": (lambda p: _parquet(p, {k: v for k, v in _good().items() if k != "t_s"} | {
        "t_ns": __import__("pyarrow").array([None] + list(range(1, 21)), type=__import__("pyarrow").int64())}),
        "row 1, column t_ns: a time is required"),
    "parquet_inf": (lambda p: _parquet(p, _edit(_good(), "rz", 3, np.inf)), "row 4, column rz: inf is not finite"),
    "parquet_meta_not_json": (lambda p: _parquet(p, _good(), b"{nope"), "Parquet metadata 'relnav' is not JSON"),
    "parquet_meta_and_sidecar_differ": (lambda p: (_text(p.with_suffix(".json"), '{"pose_frame": "observer"}'),
                                                   _parquet(p, _good(), b'{"comment": "x"}'))[1],
                                        "differs from the Parquet metadata"),
    "preflight_gap": (lambda p: _csv(p, _edit(_good(), "t_s", 20, 1e6)), "prediction substeps of filter.max_dt_s"),
}


def _one_error(capsys: pytest.CaptureFixture[str], prefix: str) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(prefix), f"one line starting {prefix!r}: {err}"
    return err[0][len(prefix):]


@pytest.mark.parametrize("name", sorted(BAD_LOGS))
def test_a_bad_log_gets_the_same_one_line_error_through_both_paths(tmp_path: Path, name: str,
                                                                  capsys: pytest.CaptureFixture[str]):
    """Both command lines' entry points (``relnav.cli.main``, ``relnav.bus.cli.main``) on the
    same bad log: status 2, the same message, nothing written. The bus is never reached:
    the log is checked first (the endpoint has no one behind it)."""
    from relnav import cli
    from relnav.bus import cli as bus_cli
    from relnav.bus import free_tcp_port

    make, message = BAD_LOGS[name]
    log = make(tmp_path / "bad")
    cfg = scenario_file(tmp_path)
    a = cli.main(["replay", str(log), "--config", str(cfg), "--out", str(tmp_path / "a"), "--no-figures"])
    msg_a = _one_error(capsys, "relnav: error: ")
    b = bus_cli.main(["replay", str(log), "--config", str(cfg), "--connect", f"tcp/127.0.0.1:{free_tcp_port()}",
                      "--out", str(tmp_path / "b"), "--no-figures", "--timeout", "2"])
    msg_b = _one_error(capsys, "relnav.bus: error: ")
    assert (a, b) == (2, 2)
    assert message in msg_a, msg_a
    assert msg_b == msg_a
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()
    assert not [x for x in tmp_path.iterdir() if x.name.startswith((".a", ".b"))], "a staging directory was left"


def test_a_scenario_the_replay_refuses_is_refused_by_both_paths(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    from relnav import cli
    from relnav.bus import cli as bus_cli

    log = _csv(tmp_path / "ok", _good())
    for key, message in (("filter.init=truth", "replay has no truth to start from"), ("filter.kinds=['kf']", "kinds")):
        a = cli.main(["replay", str(log), "--set", key, "--out", str(tmp_path / "a")])
        msg_a = _one_error(capsys, "relnav: error: ")
        b = bus_cli.main(["replay", str(log), "--set", key, "--connect", "tcp/127.0.0.1:1", "--out", str(tmp_path / "b")])
        msg_b = _one_error(capsys, "relnav.bus: error: ")
        assert (a, b) == (2, 2) and message in msg_a and msg_b == msg_a, (msg_a, msg_b)


def test_bad_log_through_the_real_command_line(tmp_path: Path):
    """The same as a subprocess: ``python -m relnav.bus replay`` prints one line, status 2."""
    log = BAD_LOGS["sigma_negative"][0](tmp_path / "bad")
    done = subprocess.run(bus_command("replay", str(log), "--connect", "tcp/127.0.0.1:1", "--out", str(tmp_path / "x")),
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2 and done.stderr.count("\n") == 1, done.stderr
    assert "line 9, column sigma_thy: -1 is not a positive standard deviation" in done.stderr
    assert not (tmp_path / "x").exists()


@pytest.mark.parametrize("flag", ["--time-limit-h", "--timeout", "--recovery-timeout"])
@pytest.mark.parametrize("value", ["nan", "-1", "inf"])
def test_the_bus_replay_refuses_a_limit_that_is_not_a_finite_non_negative_number(
        tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str, value: str):
    """The same argument types as relnav's own command line: a NaN timeout would never expire."""
    from relnav.bus.cli import main

    with pytest.raises(SystemExit) as e:
        main(["replay", "x.csv", "--connect", "tcp/127.0.0.1:1", "--out", str(tmp_path / "o"), flag, value])
    assert e.value.code == 2
    assert f"argument {flag}: {value}: expected" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
