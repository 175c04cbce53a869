"""The two replay paths on the same log: ``relnav replay`` (in-process) and ``python -m
relnav.bus replay`` (the estimator process on a loopback bus) read the same file (a log
written by tests/logsim_support.py: scipy's rigid body, a burn logged as body force and
torque, per-row covariance columns with the attitude about the camera axes, camera-frame
poses, missed frames) and give the same estimates bit for bit; the old .npz/JSON input is
refused with a pointer to the format."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import logsim_support as ls
from bus_support import bus_command, running_estimator
from cli_support import relnav

ROOT = Path(__file__).resolve().parents[1]


def _log(tmp_path: Path) -> Path:
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(41)
    t = np.arange(301) * 0.01
    f = np.zeros((len(t), 3))
    tau = np.zeros((len(t), 3))
    f[80:200] = [0.15, 0.05, -0.1]
    tau[100:150] = [0.001, -0.002, 0.0005]
    m = ls.integrate(t, ls.tumbling_x0(), f, tau)
    q_oc = ls._wxyz(Rotation.from_euler("xyz", [-90, 0, -90], degrees=True))[0]
    r_oc = np.array([-0.2, 0.1, 0.05])
    R_oc = ls._rot(q_oc).as_matrix()[0]
    n = len(t)
    sig = np.column_stack([np.full(n, 0.002), np.full(n, 0.002), np.full(n, 0.005), np.full((n, 3), 0.01)])
    sig *= (1 + 0.5 * np.sin(np.linspace(0, 5, n)))[:, None]
    d = sig * rng.standard_normal((n, 6))
    r_cam = (m.x[:, 0:3] - r_oc) @ R_oc + d[:, 0:3]
    q_cam = ls._wxyz(Rotation.from_rotvec(d[:, 3:6]) * Rotation.from_matrix(np.broadcast_to(R_oc.T, (n, 3, 3)))
                     * ls._rot(m.x[:, 6:10]))
    r_cam[[40, 41, 120, 250]] = np.nan
    q_cam[[40, 41, 120, 250]] = np.nan
    cols = ls.pose_columns(t, r_cam, q_cam)
    cols |= {f"sigma_{a}": sig[:, i] for i, a in enumerate(("rx", "ry", "rz", "thx", "thy", "thz"))}
    cols |= dict(zip(("fx_body_n", "fy_body_n", "fz_body_n", "tx_body_nm", "ty_body_nm", "tz_body_nm"),
                     np.hstack([f, tau]).T))
    side = {"pose_frame": "camera", "q_obs_from_cam": q_oc.tolist(), "r_obs_cam_m": r_oc.tolist(),
            "covariance_attitude_axes": "pose"}
    return ls.write_log(tmp_path / "lab.csv", cols, sidecar=side)


@pytest.mark.slow
def test_the_two_replay_paths_give_the_same_estimates(tmp_path: Path):
    import subprocess

    from relnav.bus import load_run_file
    from relnav.runs import read_parquet

    log = _log(tmp_path)
    cfg = tmp_path / "lab.toml"
    cfg.write_text(f"[body]\nmass_kg = {ls.MASS_KG}\ninertia_kg_m2 = {ls.INERTIA_KG_M2.tolist()}\n"
                   "[filter]\ngate_probability = 0.999\nforce_psd_n2_s = [1e-6, 1e-6, 1e-6]\n")
    p = relnav("replay", str(log), "--config", str(cfg), "--out", str(tmp_path / "inproc"), "--no-figures")
    assert p.returncode == 0, p.stderr
    inproc = read_parquet(tmp_path / "inproc" / "run.parquet")
    with running_estimator(tmp_path) as (_, ep):
        done = subprocess.run(bus_command("replay", str(log), "--config", str(cfg), "--connect", ep, "--mode", "peer",
                                          "--target", "lab", "--out", str(tmp_path / "bus.npz"), "--timeout", "30"),
                              capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 0, done.stdout + done.stderr
    far = load_run_file(tmp_path / "bus.npz")
    valid = inproc["meas_valid"]
    assert valid.sum() == 297
    np.testing.assert_array_equal(far["t_s"], inproc["t_s"])
    for kind in ("mekf", "ukf"):
        states = np.column_stack([inproc[f"{kind}_{s}"] for s in ("rx", "ry", "rz", "vx", "vy", "vz", "qw", "qx", "qy",
                                                                    "qz", "wx", "wy", "wz")])
        np.testing.assert_array_equal(far[f"{kind}_states"][valid], states[valid], err_msg=kind)
        np.testing.assert_array_equal(far[f"{kind}_nis"][valid], inproc[f"{kind}_nis"][valid], err_msg=kind)
    assert far["status"]["received"] == 297 and far["status"]["rejected"] == 0


def test_the_old_npz_and_json_input_is_refused_with_a_pointer(tmp_path: Path):
    import subprocess

    done = subprocess.run(bus_command("replay", "--poses", "p.npz", "--setup", "s.json", "--connect", "tcp/127.0.0.1:1",
                                      "--out", str(tmp_path / "x.npz")),
                          capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert done.returncode == 2
    assert "no longer read" in done.stderr and "docs/data-format.md" in done.stderr
    assert not (tmp_path / "x.npz").exists()
