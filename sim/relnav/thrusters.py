"""SPHERES thrusters: geometry, firing schedules and the mixer.

A thruster ``i`` sits at ``positions_m[i]`` (body axes, from the centre of mass) and, when
open, pushes the body with ``force_n[i]`` along the unit vector ``directions[i]``. Its
wrench on the body, about the centre of mass in body axes, is

    f_i = F_i d_i,        tau_i = p_i x (F_i d_i)

so ``n`` thrusters with on-fractions ``u`` (``0 <= u_i <= 1``) give ``[f; tau] = A u`` with
the ``6 x n`` wrench matrix ``A = [F d; F p x d]`` (:meth:`ThrusterGeometry.wrench_matrix`).

The default geometry (:func:`spheres_geometry`) has 12 thrusters in 6 opposed pairs. A pair
shares one line of action and pushes in opposite directions; the pairs are offset by the
moment arm ``L`` (0.0965 m) on either side of the centre of mass, so that two thrusters
pushing the same way from opposite offsets give a pure force, and two pushing opposite ways
from opposite offsets give a pure torque ``2 F L``:

    pair  thrusters  push   line of action     torque of the first (F = 1)
    0     0, 1       +x/-x  y = 0, z = +L      (0, +L, 0)
    1     2, 3       +x/-x  y = 0, z = -L      (0, -L, 0)
    2     4, 5       +y/-y  z = 0, x = +L      (0, 0, +L)
    3     6, 7       +y/-y  z = 0, x = -L      (0, 0, -L)
    4     8, 9       +z/-z  x = 0, y = +L      (+L, 0, 0)
    5     10, 11     +z/-z  x = 0, y = -L      (-L, 0, 0)

Each nozzle sits ``nozzle_axial_offset_m`` behind the centre along its push direction (on
the shell of the 0.22 m sphere); that offset is along the line of action and does not enter
the wrench. The force (0.112 N) and the moment arm are SPHERES flight-code figures; the index
order and the axial offset are relnav's own choice.

Valves are on/off. A :class:`Firing` opens some thrusters for a whole number of steps,
starting on a step boundary, so MuJoCo holds each command over whole steps exactly as the
propagator holds its inputs. The mixer (:func:`mix`) turns a requested body force and torque
into on-fractions by minimum-fuel linear programming (``min sum u`` subject to ``A u = w``,
``0 <= u <= 1``); :func:`manoeuvre_pulses` turns those fractions into pulses, one per
thruster per control period, rounded to whole steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: SPHERES thruster force (flight code, ISS, S/N 2), N.
SPHERES_FORCE_N = 0.112
#: SPHERES thruster moment arm (flight code), m.
SPHERES_MOMENT_ARM_M = 0.0965
#: Distance of each nozzle behind the centre of mass along its push direction, m (puts the
#: nozzle on a 0.11 m radius shell: 0.0965^2 + 0.0516^2 ~ 0.11^2). Not a flight-code figure.
SPHERES_NOZZLE_AXIAL_OFFSET_M = 0.0516


class MixerError(ValueError):
    """The requested wrench is beyond what the thrusters can give in one control period."""


@dataclass(frozen=True)
class ThrusterGeometry:
    """Where the thrusters are and how hard they push (body axes, from the centre of mass)."""

    #: (n, 3) nozzle positions, m
    positions_m: np.ndarray
    #: (n, 3) unit vectors: the direction of the force on the body
    directions: np.ndarray
    #: (n,) force of each thruster when open, N
    force_n: np.ndarray

    @property
    def count(self) -> int:
        return int(self.positions_m.shape[0])

    def wrench_matrix(self) -> np.ndarray:
        """The ``6 x n`` matrix ``A``: body force (rows 0-2) and torque about the centre of
        mass (rows 3-5) of each thruster fully open."""
        f = self.directions * self.force_n[:, None]
        return np.vstack([f.T, np.cross(self.positions_m, f).T])


def spheres_geometry(
    force_n: float | np.ndarray = SPHERES_FORCE_N,
    moment_arm_m: float = SPHERES_MOMENT_ARM_M,
    nozzle_axial_offset_m: float = SPHERES_NOZZLE_AXIAL_OFFSET_M,
) -> ThrusterGeometry:
    """The 12-thruster, 6-opposed-pair layout of the module docstring."""
    e = np.eye(3)
    positions, directions = [], []
    # (push axis, offset axis, offset sign) for the six pairs
    for push, off, sign in ((0, 2, +1), (0, 2, -1), (1, 0, +1), (1, 0, -1), (2, 1, +1), (2, 1, -1)):
        for d in (+1.0, -1.0):
            direction = d * e[push]
            positions.append(sign * moment_arm_m * e[off] - nozzle_axial_offset_m * direction)
            directions.append(direction)
    force = np.broadcast_to(np.asarray(force_n, dtype=float), (12,)).copy()
    return ThrusterGeometry(np.array(positions), np.array(directions), force)


@dataclass(frozen=True)
class Firing:
    """Thrusters ``thrusters`` open for ``[start_s, start_s + duration_s)``."""

    thrusters: tuple[int, ...]
    start_s: float
    duration_s: float


@dataclass(frozen=True)
class Manoeuvre:
    """A requested body force and torque held over ``[start_s, start_s + duration_s)``,
    realised by the mixer as pulses in each control period."""

    start_s: float
    duration_s: float
    force_body_n: np.ndarray
    torque_body_nm: np.ndarray


def step_index(time_s: float, dt_s: float) -> int | None:
    """The step boundary ``k`` with ``k dt = time_s`` (to 1e-9 steps), else ``None``."""
    k = time_s / dt_s
    n = round(k)
    return int(n) if abs(k - n) <= 1e-9 * max(1.0, abs(k)) else None


def mix(geometry: ThrusterGeometry, force_body_n: np.ndarray, torque_body_nm: np.ndarray) -> np.ndarray:
    """On-fractions ``u`` (``0 <= u <= 1``, fuel ``sum u`` minimal) with ``A u`` equal to the
    requested ``[force_body_n; torque_body_nm]``.

    Raises :class:`MixerError` when no such ``u`` exists (the request exceeds what the
    thrusters can give, or the geometry cannot produce that direction at all).
    """
    from scipy.optimize import linprog

    a = geometry.wrench_matrix()
    w = np.concatenate([np.asarray(force_body_n, float), np.asarray(torque_body_nm, float)])
    if not np.any(w):
        return np.zeros(geometry.count)
    # Scale torque rows to force units (divide by a typical arm) so that the equality
    # tolerance of the solver means the same in both.
    arm = float(np.max(np.linalg.norm(geometry.positions_m, axis=1))) or 1.0
    scale = np.r_[np.ones(3), np.full(3, 1.0 / arm)]
    res = linprog(
        c=np.ones(geometry.count),
        A_eq=a * scale[:, None],
        b_eq=w * scale,
        bounds=[(0.0, 1.0)] * geometry.count,
        method="highs",
    )
    if res.status != 0 or res.x is None:
        raise MixerError(
            f"force {w[:3].tolist()} N and torque {w[3:].tolist()} N m cannot be produced by the "
            f"thrusters (largest force per thruster {float(np.max(geometry.force_n))} N)"
        )
    u = np.clip(res.x, 0.0, 1.0)
    residual = float(np.max(np.abs((a @ u - w) * scale)))
    if residual > 1e-9 * max(1.0, float(np.max(np.abs(w * scale)))):
        raise MixerError(f"mixer residual {residual:.3e} N for force {w[:3].tolist()} N, torque {w[3:].tolist()} N m")
    return u


def manoeuvre_pulses(
    geometry: ThrusterGeometry, manoeuvre: Manoeuvre, control_period_s: float, dt_s: float
) -> list[Firing]:
    """Pulses that realise ``manoeuvre``: in each control period (the last one may be
    shorter), thruster ``i`` opens at the period's start for ``round(u_i * period / dt_s)``
    steps, ``u`` from :func:`mix`. The achieved wrench differs from the request by the
    rounding, at most ``F_i dt_s / period`` per thruster (see :func:`schedule_on`)."""
    u = mix(geometry, manoeuvre.force_body_n, manoeuvre.torque_body_nm)
    k0 = step_index(manoeuvre.start_s, dt_s)
    n_total = step_index(manoeuvre.duration_s, dt_s)
    n_period = step_index(control_period_s, dt_s)
    if k0 is None or n_total is None or n_period is None or n_period < 1:
        raise ValueError("manoeuvre start, duration and control period must be whole numbers of steps")
    pulses: list[Firing] = []
    for begin in range(0, n_total, n_period):
        length = min(n_period, n_total - begin)
        on_steps = np.rint(u * length).astype(int)
        for n_on in sorted(set(on_steps[on_steps > 0].tolist())):
            which = tuple(int(i) for i in np.flatnonzero(on_steps == n_on))
            pulses.append(Firing(which, (k0 + begin) * dt_s, n_on * dt_s))
    return pulses


def schedule_on(firings: list[Firing] | tuple[Firing, ...], n_thrusters: int, steps: int, dt_s: float) -> np.ndarray:
    """``(steps, n_thrusters)`` array of 0/1: thruster ``i`` open over step ``k``.

    A thruster commanded by overlapping firings is simply open (valves are on/off). Every
    firing must start and end on a step boundary within the run.
    """
    on = np.zeros((steps, n_thrusters))
    for f in firings:
        k0 = step_index(f.start_s, dt_s)
        n = step_index(f.duration_s, dt_s)
        if k0 is None or n is None or k0 < 0 or n < 0 or k0 + n > steps:
            raise ValueError(f"firing {f} is not a whole number of steps inside the run")
        on[k0 : k0 + n, list(f.thrusters)] = 1.0
    return on


def actuated_on(
    on: np.ndarray,
    dt_s: float,
    force_n: np.ndarray,
    valve_delay_s: np.ndarray | None = None,
    min_impulse_bit_n_s: np.ndarray | None = None,
) -> np.ndarray:
    """What the valves do with the commanded schedule ``on`` (``(steps, n)`` of 0/1, from
    :func:`schedule_on`): ``(steps, n)`` on-fractions in ``[0, 1]``.

    Each commanded pulse (a run of open steps of one thruster) whose impulse ``F_i t`` is
    below ``min_impulse_bit_n_s[i]`` does not fire; every other pulse opens and closes
    ``valve_delay_s[i]`` late (the same duration), and a step the valve is open for part of
    holds the open fraction (MuJoCo's ``ctrl``: the mean thrust over the step, the same
    impulse). A pulse delayed past the end of the run is cut there.
    """
    steps, n = on.shape
    if valve_delay_s is None and min_impulse_bit_n_s is None:
        return on
    delay = np.zeros(n) if valve_delay_s is None else np.asarray(valve_delay_s, float)
    mib = np.zeros(n) if min_impulse_bit_n_s is None else np.asarray(min_impulse_bit_n_s, float)
    out = np.zeros((steps, n))
    edges = np.arange(steps + 1) * dt_s
    for i in range(n):
        col = on[:, i] > 0.5
        if not np.any(col):
            continue
        d = np.diff(np.r_[0, col.astype(np.int8), 0])
        starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
        for k0, k1 in zip(starts, ends):
            if force_n[i] * (k1 - k0) * dt_s < mib[i]:
                continue
            a, b = k0 * dt_s + delay[i], k1 * dt_s + delay[i]
            overlap = np.clip(np.minimum(edges[1:], b) - np.maximum(edges[:-1], a), 0.0, None) / dt_s
            out[:, i] += overlap
    return np.clip(out, 0.0, 1.0)
