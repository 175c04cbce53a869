"""The scenario preflight (relnav.preflight) against what it stands in for: the camera's own
image-time check, MuJoCo's compiler, RK4's accuracy, and a measured peak memory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cli_support import REPO

from relnav.preflight import (
    MEMORY_REFUSE_FRACTION,
    MEMORY_WARN_FRACTION,
    Estimate,
    PreflightError,
    check_budget,
    check_camera_rate,
    check_image_times,
    estimate_run,
    preflight_run,
)
from relnav.scenario import ConfigError, load_scenario, scenario_from_dict


def _scenario(**tables: dict) -> object:
    return scenario_from_dict(tables, source="<test>")


@pytest.mark.parametrize("dt, duration", [(0.01, 2.0), (0.01, 20.0), (0.005, 3.0), (0.002, 0.9)])
def test_the_grid_check_agrees_with_the_camera(dt: float, duration: float):
    """Accepted by the preflight exactly when the camera's image_indices accepts it."""
    from relnav.camera import image_indices

    rates = [1 / dt, 1 / dt / 2, 1 / dt / 3, 1 / dt / 7, 30.0, 25.0, 1 / dt * 0.999999, 1 / dt * 1.5, 2 / duration,
             1 / duration, 0.5 / duration, 1 / dt / 2 * (1 + 1e-12), 1 / dt / 2 * (1 + 1e-7)]
    for rate in rates:
        sc = _scenario(scenario={"duration_s": duration, "dt_s": dt}, camera={"rate_hz": rate})
        t = np.arange(sc.timing.steps + 1) * dt
        try:
            image_indices(t, rate)
            camera_ok = True
        except ValueError:
            camera_ok = False
        try:
            check_camera_rate(sc)
            check_image_times(sc)
            ours = True
        except PreflightError:
            ours = False
        assert ours == camera_ok, f"dt {dt}, {duration} s, rate {rate!r}: preflight {ours}, camera {camera_ok}"


def test_the_grid_check_builds_nothing_for_a_rate_above_the_truth_rate():
    sc = _scenario(camera={"rate_hz": 1e12})
    with pytest.raises(PreflightError, match=r"camera.rate_hz = 1e\+12: above the truth rate 1/dt_s = 100 Hz"):
        check_camera_rate(sc)


def _mujoco_error(mass: float, inertia: np.ndarray) -> str | None:
    """MuJoCo's compiler on a free body of these mass properties: its error, or None."""
    import mujoco

    j = inertia
    full = " ".join(repr(float(v)) for v in (j[0, 0], j[1, 1], j[2, 2], j[0, 1], j[0, 2], j[1, 2]))
    xml = (f'<mujoco><compiler inertiafromgeom="false"/><worldbody><body><freejoint/>'
           f'<inertial pos="0 0 0" mass="{mass!r}" fullinertia="{full}"/></body></worldbody></mujoco>')
    try:
        mujoco.MjModel.from_xml_string(xml)
        return None
    except ValueError as e:
        return str(e)


def _rotated(moments: tuple[float, float, float]) -> np.ndarray:
    rot = np.array([[0.36, 0.48, -0.8], [-0.8, 0.6, 0.0], [0.48, 0.64, 0.6]])  # a rotation
    j = rot @ np.diag(moments) @ rot.T
    return 0.5 * (j + j.T)


def test_body_limits_match_mujocos_compiler():
    """relnav's Body refuses every mass and inertia MuJoCo's compiler refuses for being too
    small (mjMINVAL, mjEPS), and accepts what is clearly inside (the inertia limit has a
    rounding margin)."""
    j0 = np.diag([0.0230, 0.0242, 0.0214])
    cases = [(m, j0) for m in (1e-300, 1e-16, 9.99e-16, 1e-15, 1.01e-15, 1e-3, 4.616, 1e300)]
    for small in (1e-300, 1e-15, 5e-15, 9.9e-15, 1e-14, 1.0001e-14, 1.1e-14, 2e-14, 1e-12):
        cases.append((4.616, np.diag([small, small, small])))
        cases.append((4.616, _rotated((small + 0.02, 0.02, 0.02))))  # fine: large moments
        cases.append((4.616, _rotated((0.02, 0.02, small))))  # one tiny moment, rotated
    refused_by_mujoco = 0
    for mass, j in cases:
        try:
            scenario_from_dict({"body": {"mass_kg": mass, "inertia_kg_m2": j.tolist()}}, source="<test>")
            ours = True
        except ConfigError:
            ours = False
        eig = np.linalg.eigvalsh(j)
        err = _mujoco_error(mass, j)
        if err is not None and ("mjMINVAL" in err or "positive eigenvalues" in err):
            refused_by_mujoco += 1
            assert not ours, f"relnav accepts what MuJoCo refuses ({err}): mass {mass}, eigenvalues {eig}"
        if mass >= 1e-15 and eig[0] >= 1e-14 + 2e-12 * eig[-1]:
            assert ours and err is None, f"mass {mass}, eigenvalues {eig}: relnav {ours}, MuJoCo {err}"
    assert refused_by_mujoco >= 10


def test_what_else_mujoco_refuses_is_one_line_before_the_run():
    """A thin plate (I3 = I1 + I2, a real body) that MuJoCo's rounding puts outside its
    triangle inequality: the model is compiled in the preflight, the key is named."""
    from scipy.spatial.transform import Rotation

    rot = Rotation.random(random_state=1).as_matrix()
    j = rot @ np.diag([0.01, 0.02, 0.03]) @ rot.T
    j = 0.5 * (j + j.T)
    err = _mujoco_error(4.616, j)
    sc = _scenario(body={"inertia_kg_m2": j.tolist()})  # relnav's own check takes it
    if err is None:
        pytest.skip("this MuJoCo build rounds this plate inside its triangle inequality")
    with pytest.raises(PreflightError, match=r"body.inertia_kg_m2: MuJoCo refuses the model: .*A \+ B >= C"):
        preflight_run(sc, mem_available=10**12)


def test_rk4_loses_accuracy_as_the_rotation_per_step_grows():
    """What the |omega| dt limits rest on: relnav.propagate against the same run at 1/64 of
    the step, a body turning 10 rad: the attitude error goes as (|omega| dt)^4, ~5e-3 rad
    over the 10 rad at 1 rad a step (refused), ~1e-5 at 0.2 (warned above: 1 % of the
    smallest camera attitude sigma shipped, 1e-3 rad) and ~5e-7 at 0.1."""
    import relnav

    j = np.diag([0.0230, 0.0242, 0.0214])

    def final(theta: float, refine: int) -> np.ndarray:
        w = 10.0
        n = int(round(1.0 / (theta / w)))
        x0 = np.r_[1, 0, 0, 0, 0, 0, 1, 0, 0, 0, w, 0.1, 0.0]
        return relnav.propagate(x0, 1.0 / n / refine, n * refine, 4.616, j)[-1, 6:10]

    err = {}
    for theta in (1.0, 0.2, 0.1):
        a, b = final(theta, 1), final(theta, 64)
        err[theta] = 2 * np.arccos(min(1.0, abs(float(np.dot(a, b))) / np.linalg.norm(a) / np.linalg.norm(b)))
    assert err[1.0] > 1e-3 and err[0.2] < 1e-5 and err[0.1] < 1e-6
    assert 3e3 < err[1.0] / err[0.1] < 3e4, err
    assert 8 < err[0.2] / err[0.1] < 32, err  # (|omega| dt)^4: 16


def test_rotation_limits_name_the_number():
    with pytest.raises(PreflightError, match=r"turns the body 2\d\.\d+ rad per truth step .* well under 1 rad per step"):
        preflight_run(_scenario(initial={"omega_b_rad_s": [2000.0, 0.0, 0.0]}), mem_available=10**12)
    pf = preflight_run(_scenario(initial={"omega_b_rad_s": [40.0, 0.0, 0.0]}), mem_available=10**12)
    assert len(pf.warnings) == 1 and "0.4" in pf.warnings[0] and "lose accuracy" in pf.warnings[0]


def test_budget_refuses_and_warns_at_its_fractions():
    avail = 10**9
    for frac, outcome in ((MEMORY_REFUSE_FRACTION * 1.05, "refuse"), (MEMORY_WARN_FRACTION * 1.05, "warn"),
                          (MEMORY_WARN_FRACTION * 0.9, "quiet")):
        est = Estimate(frac * avail, 1.0, "a run of 5 truth steps")
        if outcome == "refuse":
            with pytest.raises(PreflightError, match=r"needs about .* of memory, \d+ % of the 1 GB available"):
                check_budget(est, mem_available=avail)
        else:
            assert len(check_budget(est, mem_available=avail)) == (outcome == "warn")
    long = Estimate(1.0, 13 * 3600.0, "a run", "many substeps")
    with pytest.raises(PreflightError, match=r"takes about 13 h here, mostly many substeps, over the limit of 12 h"):
        check_budget(long, mem_available=avail)
    assert check_budget(long, mem_available=avail, time_limit_h=0) == [
        "a run: takes about 13 h here, mostly many substeps"]
    assert check_budget(long, mem_available=avail, time_limit_h=24) != []


def test_the_shipped_scenarios_pass_without_a_word():
    for cfg in sorted((REPO / "configs").glob("*.toml")):
        pf = preflight_run(load_scenario(cfg), mem_available=24 << 30)
        assert pf.warnings == [], (cfg.name, pf.warnings)
        assert pf.estimate.seconds < 120, (cfg.name, pf.estimate)


@pytest.mark.slow
def test_the_memory_estimate_is_near_a_measured_peak(tmp_path: Path):
    """The run estimate against the peak RSS of a real run of 3e4 steps (a fresh child)."""
    duration = 300.0
    sc = load_scenario(REPO / "configs" / "spin_x.toml", {"scenario.duration_s": str(duration)})
    est = estimate_run(sc, figures=True).peak_bytes
    p = subprocess.Popen([sys.executable, "-m", "relnav", "run", "configs/spin_x.toml", "--out", str(tmp_path / "r"),
                          "--set", f"scenario.duration_s={duration}"], cwd=REPO, stdout=subprocess.DEVNULL,
                         stderr=subprocess.PIPE)
    _, status, usage = os.wait4(p.pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0, p.stderr.read() if p.stderr else ""
    measured = usage.ru_maxrss * 1024
    assert 0.6 < measured / est < 1.4, f"measured {measured / 1e6:.0f} MB, estimated {est / 1e6:.0f} MB"
