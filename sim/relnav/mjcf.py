"""The MuJoCo model (MJCF) of the SPHERES target, generated from a scenario.

One free body ``spheres`` whose origin is its centre of mass, with the scenario's mass and
full inertia tensor, in a world with no gravity and no contacts, integrated by RK4 at the
scenario's ``dt_s``. MuJoCo's world frame is relnav's observer frame O.

- Inertia: ``fullinertia="Ixx Iyy Izz Ixy Ixz Iyz"`` takes the *matrix* elements, so the
  off-diagonals are written with the signs of ``inertia_kg_m2`` (minus the products of
  inertia). ``alignfree`` stays at its default (false), so ``qpos``/``qvel`` are in the
  geometric body frame B, not the principal frame MuJoCo diagonalises into.
- Thrusters: a site per thruster at its nozzle, its z axis along the direction of the force
  on the body, and a ``<motor site=... gear="0 0 F 0 0 0">`` with ``ctrl`` in [0, 1] (the
  valve's on-fraction over a step). MuJoCo applies the force along the site's *current* z
  axis at each RK4 stage, so thrust stays body-fixed, with the torque ``p x F d`` about the
  centre of mass.
- Air drafts are not in the model: they are world-frame wrenches written to
  ``xfrc_applied`` per step (:mod:`relnav.truth`).

The scenario's initial pose is the body's pose in the file, and its initial velocity a
keyframe ``initial``, so ``python -m mujoco.viewer --mjcf FILE`` opens the scenario as it
starts (load the keyframe to give it its velocity).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING, Sequence
from xml.sax.saxutils import quoteattr

import numpy as np

if TYPE_CHECKING:
    import mujoco

    from relnav.scenario import Scenario

#: Name of the target body (and of its free joint, with ``_free``) in the model.
BODY_NAME = "spheres"
#: Radius of the visual sphere, m (visual only: no contacts, no mass from geoms).
VISUAL_RADIUS_M = 0.11


def thruster_name(i: int) -> str:
    """Site and actuator name of thruster ``i``."""
    return f"thruster_{i:02d}"


def _num(x: float) -> str:
    # repr is the shortest text that reads back as the same float64: exact round trip
    return repr(float(x) + 0.0)  # + 0.0 turns -0.0 into 0.0


def _vec(v: np.ndarray) -> str:
    return " ".join(_num(x) for x in np.ravel(v))


def mjcf_xml(scenario: "Scenario", motors: "Sequence[int] | None" = None) -> str:
    """The MJCF text of ``scenario``'s target, thrusters and world.

    ``motors``: instead, the model a rollout steps (:mod:`relnav.truth`): only the thrusters
    in ``motors`` (their sites and motors; indices into the scenario's thrusters), without
    the visual geoms, the other sites and the light, which add nothing to the dynamics (no
    mass: ``inertiafromgeom="false"``; no contacts), and with MuJoCo's constraint stage off
    (there is no contact, joint limit or equality to constrain)."""
    j = scenario.body.inertia_kg_m2
    init = scenario.initial
    geo = scenario.thrusters.geometry
    full = [j[0, 0], j[1, 1], j[2, 2], j[0, 1], j[0, 2], j[1, 2]]
    visual = motors is None
    kept = range(geo.count) if motors is None else sorted({int(i) for i in motors})
    bad = [i for i in kept if not 0 <= i < geo.count]
    if bad:
        raise ValueError(f"motors {bad}: the scenario has thrusters 0..{geo.count - 1}")
    sites, motor_lines = [], []
    for i in kept:
        name = thruster_name(i)
        sites.append(
            f'      <site name="{name}" type="cylinder" size="0.006 0.008" rgba="0.9 0.5 0.1 1" '
            f'pos="{_vec(geo.positions_m[i])}" zaxis="{_vec(geo.directions[i])}"/>'
        )
        motor_lines.append(
            f'    <motor name="{name}" site="{name}" gear="0 0 {_num(geo.force_n[i])} 0 0 0" '
            f'ctrllimited="true" ctrlrange="0 1"/>'
        )
    qpos = np.concatenate([init.r_m, init.q])
    qvel = np.concatenate([init.v_m_s, init.omega_b_rad_s])
    description = quoteattr(f"relnav scenario {scenario.name} ({scenario.source})")
    world = [
        '    <light name="sun" pos="0 0 3" dir="0 0 -1" directional="true"/>',
        "    <!-- the observer, fixed at the origin of the world (observer) frame O -->",
        '    <site name="observer" type="box" size="0.03 0.03 0.03" rgba="0.2 0.6 0.9 1"/>',
    ]
    shell = [
        f'      <geom name="shell" type="sphere" size="{VISUAL_RADIUS_M}" rgba="0.8 0.8 0.8 0.35" '
        'contype="0" conaffinity="0"/>',
        '      <geom name="x_axis" type="capsule" fromto="0 0 0 0.15 0 0" size="0.004" rgba="1 0 0 1" contype="0" conaffinity="0"/>',
        '      <geom name="y_axis" type="capsule" fromto="0 0 0 0 0.15 0" size="0.004" rgba="0 1 0 1" contype="0" conaffinity="0"/>',
        '      <geom name="z_axis" type="capsule" fromto="0 0 0 0 0 0.15" size="0.004" rgba="0 0 1 1" contype="0" conaffinity="0"/>',
    ]
    return "\n".join(
        [
            f"<mujoco model={description}>",
            '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
            f'  <option timestep="{_num(scenario.timing.dt_s)}" gravity="0 0 0" integrator="RK4" '
            'density="0" viscosity="0">',
            '    <flag contact="disable"/>' if visual else '    <flag contact="disable" constraint="disable"/>',
            "  </option>",
            "  <visual><global offwidth=\"1280\" offheight=\"960\"/></visual>",
            "  <worldbody>",
            *(world if visual else []),
            f'    <body name="{BODY_NAME}" pos="{_vec(init.r_m)}" quat="{_vec(init.q)}">',
            f'      <freejoint name="{BODY_NAME}_free"/>',
            "      <!-- origin at the centre of mass; fullinertia takes the matrix elements -->",
            f'      <inertial pos="0 0 0" mass="{_num(scenario.body.mass_kg)}" fullinertia="{_vec(np.array(full))}"/>',
            *(shell if visual else []),
            *sites,
            "    </body>",
            "  </worldbody>",
            "  <actuator>",
            *motor_lines,
            "  </actuator>",
            "  <keyframe>",
            f'    <key name="initial" qpos="{_vec(qpos)}" qvel="{_vec(qvel)}"/>',
            "  </keyframe>",
            "</mujoco>",
            "",
        ]
    )


def build_model(scenario: "Scenario", motors: "Sequence[int] | None" = None) -> "mujoco.MjModel":
    """Compile ``scenario``'s MJCF (:func:`mjcf_xml`, ``motors`` as there) into a MuJoCo model."""
    import mujoco

    return mujoco.MjModel.from_xml_string(mjcf_xml(scenario, motors))


def write_mjcf(scenario: "Scenario", path: str | Path) -> Path:
    """Write the MJCF of ``scenario`` to ``path`` atomically (a temporary file in the same
    directory, then renamed), so a failure never leaves a half-written file."""
    dest = Path(path)
    text = mjcf_xml(scenario)
    dest.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", dir=dest.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return dest


def thruster_wrench_matrix(model: "mujoco.MjModel") -> np.ndarray:
    """The ``6 x nu`` body-frame wrench matrix ``[F d; p x F d]`` of the thrusters as MuJoCo
    compiled them (site positions, site z axes, gears): what it applies at ``ctrl = 1``."""
    import mujoco

    a = np.zeros((6, model.nu))
    for i in range(model.nu):
        site = int(model.actuator_trnid[i, 0])
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, model.site_quat[site])
        f = rot.reshape(3, 3) @ model.actuator_gear[i, :3]
        a[:3, i] = f
        a[3:, i] = np.cross(model.site_pos[site], f) + rot.reshape(3, 3) @ model.actuator_gear[i, 3:]
    return a
