"""Bad scenario files: one clear message naming key, value and what was expected; no
traceback from the CLI, exit status 2, and nothing written."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import relnav
from relnav import cli

HEAD = '[scenario]\nname = "bad"\nduration_s = 2.0\ndt_s = 0.01\n'
MANOEUVRE = "[[thrusters.manoeuvre]]\nstart_s = 0.5\nduration_s = 0.5\n"

# (id, file text, fragments the message must contain)
CASES = [
    # unknown keys
    ("unknown-thrusters-key", HEAD + "[thrusters]\nforce = 0.1\n", ["unknown key(s) thrusters.force"]),
    ("unknown-disturbance-key", HEAD + "[disturbance]\nwc1 = 1e-8\n", ["unknown key(s) disturbance.wc1"]),
    ("unknown-firing-key", HEAD + "[[thrusters.firing]]\nthrusters = [0]\nstart_s = 0.0\nduration_s = 0.1\npulse = 1\n",
     ["unknown key(s) thrusters.firing[0].pulse"]),
    ("unknown-table", HEAD + "[thruster]\nforce_n = 0.1\n", ["unknown key(s) thruster"]),
    ("unknown-body-key", HEAD + "[body]\nmass = 4.6\n", ["unknown key(s) body.mass"]),
    # shapes
    ("positions-shape", HEAD + "[thrusters]\npositions_m = [[0.1, 0.0], [0.0, 0.1]]\ndirections = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]\n",
     ["thrusters.positions_m = [[0.1, 0.0], [0.0, 0.1]]", "expected a N x 3 array of numbers in m"]),
    ("directions-count", HEAD + "[thrusters]\npositions_m = [[0.1, 0.0, 0.0]]\ndirections = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]\n",
     ["thrusters.directions", "expected a 1 x 3 array (one per position)"]),
    ("manoeuvre-force-shape", HEAD + MANOEUVRE + "force_body_n = [0.1, 0.0]\n",
     ["thrusters.manoeuvre[0].force_body_n = [0.1, 0.0]", "expected a 3-element array of numbers in N"]),
    ("intensity-scalar", HEAD + "[disturbance]\nforce_intensity_n2_s = 1e-8\n",
     ["disturbance.force_intensity_n2_s = 1e-08", "expected a 3-element array"]),
    ("initial-q-shape", HEAD + "[initial]\nq = [1.0, 0.0, 0.0]\n", ["initial.q", "4-element"]),
    # units given as text
    ("force-with-unit", HEAD + '[thrusters]\nforce_n = "0.112 N"\n', ["thrusters.force_n = '0.112 N'", "expected a number in N"]),
    ("dt-with-unit", '[scenario]\nduration_s = 2.0\ndt_s = "10 ms"\n', ["scenario.dt_s = '10 ms'", "expected a number in s"]),
    ("enabled-not-bool", HEAD + '[disturbance]\nenabled = "yes"\n', ["disturbance.enabled = 'yes'", "expected true or false"]),
    # inertia
    ("inertia-not-pd", HEAD + "[body]\ninertia_kg_m2 = [[0.02, 0.0, 0.0], [0.0, -0.01, 0.0], [0.0, 0.0, 0.02]]\n",
     ["body.inertia_kg_m2 = [[0.02", "expected a positive definite matrix"]),
    ("inertia-triangle", HEAD + "[body]\ninertia_kg_m2 = [[0.01, 0.0, 0.0], [0.0, 0.01, 0.0], [0.0, 0.0, 0.03]]\n",
     ["body.inertia_kg_m2", "expected principal moments satisfying I1 + I2 >= I3"]),
    ("inertia-asymmetric", HEAD + "[body]\ninertia_kg_m2 = [[0.02, 0.001, 0.0], [0.0, 0.02, 0.0], [0.0, 0.0, 0.02]]\n",
     ["body.inertia_kg_m2", "expected a symmetric matrix"]),
    ("mass-negative", HEAD + "[body]\nmass_kg = -4.6\n", ["body.mass_kg = -4.6", "expected a positive number in kg"]),
    # negative or zero rates and durations
    ("dt-negative", '[scenario]\nduration_s = 2.0\ndt_s = -0.01\n', ["scenario.dt_s = -0.01", "expected a positive number in s"]),
    ("duration-negative", '[scenario]\nduration_s = -2.0\ndt_s = 0.01\n', ["scenario.duration_s = -2.0", "expected a positive number in s"]),
    ("firing-duration-negative", HEAD + "[[thrusters.firing]]\nthrusters = [0]\nstart_s = 0.5\nduration_s = -0.1\n",
     ["thrusters.firing[0].duration_s = -0.1", "expected a positive number in s"]),
    ("firing-start-negative", HEAD + "[[thrusters.firing]]\nthrusters = [0]\nstart_s = -0.5\nduration_s = 0.1\n",
     ["thrusters.firing[0].start_s = -0.5", "expected a number >= 0.0 s"]),
    ("period-zero", HEAD + "[thrusters]\ncontrol_period_s = 0.0\n", ["thrusters.control_period_s = 0.0", "expected a positive number in s"]),
    ("intensity-negative", HEAD + "[disturbance]\ntorque_intensity_n2m2_s = [1e-10, -1e-10, 1e-10]\n",
     ["disturbance.torque_intensity_n2m2_s", "non-negative numbers in N^2 m^2 s"]),
    ("moment-arm-negative", HEAD + "[thrusters]\nmoment_arm_m = -0.0965\n", ["thrusters.moment_arm_m = -0.0965", "positive number in m"]),
    # schedule
    ("start-off-step", HEAD + "[[thrusters.firing]]\nthrusters = [0]\nstart_s = 0.105\nduration_s = 0.1\n",
     ["thrusters.firing[0].start_s = 0.105", "expected a whole number of steps of dt_s = 0.01 s"]),
    ("firing-past-end", HEAD + "[[thrusters.firing]]\nthrusters = [0]\nstart_s = 1.5\nduration_s = 1.0\n",
     ["thrusters.firing[0].duration_s = 1.0", "ends by the end of the run"]),
    ("thruster-index", HEAD + "[[thrusters.firing]]\nthrusters = [3, 12]\nstart_s = 0.0\nduration_s = 0.1\n",
     ["thrusters.firing[0].thrusters = [3, 12]", "expected a non-empty list of thruster indices 0..11"]),
    ("thruster-index-fraction", HEAD + "[[thrusters.firing]]\nthrusters = [1.5]\nstart_s = 0.0\nduration_s = 0.1\n",
     ["thrusters.firing[0].thrusters", "thruster indices"]),
    ("period-off-step", HEAD + "[thrusters]\ncontrol_period_s = 0.025\n", ["thrusters.control_period_s = 0.025", "whole number of steps"]),
    ("manoeuvre-infeasible", HEAD + MANOEUVRE + "torque_body_nm = [0.0, 0.0, 0.05]\n",
     ["thrusters.manoeuvre[0].torque_body_nm = [0.0, 0.0, 0.05]", "expected a wrench the thrusters can produce"]),
    ("manoeuvres-overlap", HEAD + MANOEUVRE + "force_body_n = [0.1, 0.0, 0.0]\n" + "[[thrusters.manoeuvre]]\nstart_s = 0.8\nduration_s = 0.5\n",
     ["thrusters.manoeuvre[1].start_s = 0.8", "does not overlap thrusters.manoeuvre[0]"]),
    ("directions-not-unit", HEAD + "[thrusters]\npositions_m = [[0.1, 0.0, 0.0]]\ndirections = [[0.0, 2.0, 0.0]]\n",
     ["thrusters.directions", "expected unit vectors (row 0 has norm 2)"]),
    ("arm-with-custom-layout", HEAD + "[thrusters]\nmoment_arm_m = 0.1\npositions_m = [[0.1, 0.0, 0.0]]\ndirections = [[0.0, 1.0, 0.0]]\n",
     ["thrusters.moment_arm_m = 0.1", "only shapes the default SPHERES layout"]),
    ("not-toml", HEAD + "[thrusters\n", ["not valid TOML"]),
]


@pytest.mark.parametrize("text, fragments", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_file_gives_one_message_naming_key_value_and_expectation(tmp_path, text, fragments):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(relnav.ConfigError) as info:
        relnav.load_scenario(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: "), msg
    assert "\n" not in msg, f"message should be one line: {msg!r}"
    for f in fragments:
        assert f in msg, f"expected {f!r} in the message {msg!r}"


@pytest.mark.parametrize("text, fragments", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_cli_mjcf_reports_bad_file_in_one_line_and_writes_nothing(tmp_path, capsys, text, fragments):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    out = tmp_path / "out" / "spheres.xml"
    status = cli.main(["mjcf", str(path), "--out", str(out)])
    captured = capsys.readouterr()
    assert status == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("relnav: error: "), captured.err
    assert fragments[0] in lines[0]
    assert captured.out == ""
    assert not out.exists() and not (tmp_path / "out").exists(), "nothing may be written for a bad file"


@pytest.mark.parametrize("args, fragment", [
    (["--set", "thrusters.force_n=-1"], "thrusters.force_n = -1: expected a positive number in N"),
    # a second subprocess (~1 s): in the full run only
    pytest.param(["--set", "disturbance.steady_force_obs_n=[1, 2]"], "disturbance.steady_force_obs_n = [1, 2]",
                 marks=pytest.mark.slow),
])
def test_cli_subprocess_bad_override_no_traceback(tmp_path, args, fragment):
    """The installed command, as a user runs it: exit 2, one stderr line, no traceback."""
    out = tmp_path / "spheres.xml"
    proc = subprocess.run(
        [sys.executable, "-m", "relnav.cli", "mjcf", "configs/spin_x.toml", "--out", str(out), *args],
        capture_output=True, text=True, timeout=120, cwd=Path(__file__).resolve().parents[1],
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and fragment in proc.stderr, proc.stderr
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_defaults_when_sections_are_absent():
    sc = relnav.load_scenario("configs/spin_x.toml")
    assert sc.thrusters.pulses == () and sc.thrusters.geometry.count == 12
    d = sc.disturbance
    assert d.enabled and d.active
    np.testing.assert_array_equal(d.force_intensity_n2_s, [1e-8] * 3)
    np.testing.assert_array_equal(d.torque_intensity_n2m2_s, [1e-10] * 3)
    assert not relnav.load_scenario("configs/spin_x.toml", {"disturbance.enabled": False}).disturbance.active
