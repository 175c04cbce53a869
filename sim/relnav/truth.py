"""MuJoCo truth runs: the SPHERES target under its thrusters and the air drafts.

:func:`simulate_truth` builds the scenario's model (:mod:`relnav.mjcf`), turns the thruster
schedule into per-step controls and draws the air drafts from a seeded generator, then
steps MuJoCo (RK4) with ``mujoco.rollout``, which runs the whole open-loop trajectory in C.
Everything applied is held over each step: thruster valves through ``ctrl`` (0 or 1), the
drafts as a world-frame wrench at the centre of mass through ``xfrc_applied``.

State conversion (``docs/conventions.md``): MuJoCo's free joint has ``qpos = [r, q]`` with
``q = [w, x, y, z]`` rotating body vectors into the world (observer) frame, ``qvel[0:3]`` the
world-frame velocity of the body origin (the centre of mass) and ``qvel[3:6]`` the body-frame
angular velocity, so relnav's ``x = [r, v, q, omega_b]`` is ``[qpos[0:3], qvel[0:3],
qpos[3:7], qvel[3:6]]`` (tested in ``tests/test_truth_conventions.py``).

What acted on the body is returned per step in two forms:

- exactly as applied: ``thrust_*_body`` (body axes, constant over the step because the
  thrust turns with the body) and ``disturbance_*_obs`` (observer axes, constant over the
  step); ``relnav.propagate(..., force_body_n=thrust_force_body_n, torque_body_nm=
  thrust_torque_body_nm, force_obs_n=disturbance_force_obs_n, torque_obs_nm=
  disturbance_torque_obs_nm)`` then integrates the same model as MuJoCo;
- as one body-axes total (``force_body_n``, ``torque_body_nm``): the drafts rotated into body
  axes at the step's midpoint attitude ``q_mid = normalise(q_k + q_k+1)``. The body turns
  under a world-fixed draft during the step, so this is exact only to second order in
  ``|omega| dt`` (the error of the midpoint rule).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Sequence

import numpy as np

from relnav import mjcf
from relnav.dispersion import TrialDraws, draw
from relnav.quat import quat_from_rotvec, quat_mul, rotation_matrix
from relnav.scenario import Scenario
from relnav.thrusters import ThrusterGeometry, actuated_on, schedule_on

#: ``spawn_key`` of the air-draft random stream: the drafts of seed ``s`` come from
#: ``numpy.random.default_rng(SeedSequence(s, spawn_key=(DRAFT_STREAM,)))``, so other users
#: of the same seed (camera noise, ...) take a different key and stay independent.
DRAFT_STREAM = 0xD4AF7


@dataclass(frozen=True)
class TruthRun:
    """One MuJoCo truth trajectory. Arrays are read-only.

    ``N = steps + 1`` samples; per-step inputs have ``N - 1`` rows, row ``k`` held over
    ``[t[k], t[k+1])``.
    """

    #: (N,) time, s
    t: np.ndarray
    #: (N, 13) ``[r_m, v_m_s, q(w, x, y, z), omega_b_rad_s]``
    x: np.ndarray
    #: (N-1, 3) total force on the body, body axes (thrust + drafts at the midpoint attitude), N
    force_body_n: np.ndarray
    #: (N-1, 3) total torque about the centre of mass, body axes, N m
    torque_body_nm: np.ndarray
    #: (N-1, 3) thruster force, body axes (exact over the step), N
    thrust_force_body_n: np.ndarray
    #: (N-1, 3) thruster torque about the centre of mass, body axes (exact), N m
    thrust_torque_body_nm: np.ndarray
    #: (N-1, 3) air-draft force as written to ``xfrc_applied``, observer axes, N
    disturbance_force_obs_n: np.ndarray
    #: (N-1, 3) air-draft torque as written to ``xfrc_applied``, observer axes, N m
    disturbance_torque_obs_nm: np.ndarray
    #: (N-1, n_thrusters) what the valves did: the open fraction of each step (the
    #: commands, 0 or 1, unless ``[dispersion]`` gave the trial valve delays or minimum
    #: impulse bits)
    thruster_on: np.ndarray
    mass_kg: float
    #: (3, 3) the inertia tensor given to MuJoCo (matrix of eq. 10)
    inertia_kg_m2: np.ndarray
    dt_s: float
    seed: int
    scenario_name: str
    #: the trial's ``[dispersion]`` draws (item key -> array; empty: the nominal truth)
    dispersion: dict[str, np.ndarray] = field(default_factory=dict)
    #: (N-1, n_thrusters) the valve commands (0 closed, 1 open) over each step
    commanded_on: np.ndarray | None = None

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, np.ndarray):
                v.flags.writeable = False


def draft_rng(seed: int) -> np.random.Generator:
    """The air-draft generator of ``seed`` (see :data:`DRAFT_STREAM`)."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(DRAFT_STREAM,)))


def draft_wrench_obs(scenario: Scenario, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``(force_obs_n, torque_obs_nm)``, each ``(steps, 3)``: the drafts held over each step.

    White noise of intensity ``W`` held over ``dt`` has standard deviation ``sqrt(W / dt)``
    (so that its impulse over a step has the continuous process's variance ``W dt``), plus
    the steady draft.
    """
    d = scenario.disturbance
    steps, dt = scenario.timing.steps, scenario.timing.dt_s
    if not d.enabled:
        return np.zeros((steps, 3)), np.zeros((steps, 3))
    z = draft_rng(seed).standard_normal((steps, 6))
    force = d.steady_force_obs_n + z[:, :3] * np.sqrt(d.force_intensity_n2_s / dt)
    torque = d.steady_torque_obs_nm + z[:, 3:] * np.sqrt(d.torque_intensity_n2m2_s / dt)
    return force, torque


class _Plan:
    """Model, initial MuJoCo state and the open-loop controls of a scenario (seed-free part).

    ``model`` is the scenario's whole model (every thruster, the visuals); the rollout steps
    ``rollout_model``: the body with only the thrusters the schedule ever opens
    (``motors``), no visual geoms, sites or light, MuJoCo's constraint stage off
    (:func:`relnav.mjcf.mjcf_xml`). A closed valve's motor adds exactly 0 to the body's forces and the visuals
    nothing, so the states are those of the whole model bit for bit
    (``tests/test_truth_model.py``); a coasting run's step takes about half the time
    (``docs/montecarlo.md``)."""

    def __init__(self, scenario: Scenario) -> None:
        import mujoco

        self.scenario = scenario
        self.model = mjcf.build_model(scenario)
        m = self.model
        self.body_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, mjcf.BODY_NAME)
        steps, dt = scenario.timing.steps, scenario.timing.dt_s
        th = scenario.thrusters
        self.commanded = schedule_on(th.pulses, m.nu, steps, dt)
        self.on = actuated_on(self.commanded, dt, th.geometry.force_n, th.valve_delay_s, th.min_impulse_bit_n_s)
        a = mjcf.thruster_wrench_matrix(m)
        self.thrust_force_body = self.on @ a[:3].T
        self.thrust_torque_body = self.on @ a[3:].T
        self.motors = np.flatnonzero(np.any(self.on != 0, axis=0))
        r = self.rollout_model = mjcf.build_model(scenario, self.motors.tolist())
        data = mujoco.MjData(r)
        ini = scenario.initial
        data.qpos[:] = np.concatenate([ini.r_m, ini.q])
        data.qvel[:] = np.concatenate([ini.v_m_s, ini.omega_b_rad_s])
        self.state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.initial_state = np.empty(mujoco.mj_stateSize(r, self.state_spec))
        mujoco.mj_getState(r, data, self.initial_state, self.state_spec)
        self.qpos_at = mujoco.mj_stateSize(r, mujoco.mjtState.mjSTATE_TIME)
        self.qvel_at = self.qpos_at + r.nq
        self.control_spec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
        self.ncontrol = mujoco.mj_stateSize(r, self.control_spec)
        # xfrc_applied follows ctrl in the control vector, 6 numbers per body, world first
        self.xfrc_at = r.nu + 6 * mujoco.mj_name2id(r, mujoco.mjtObj.mjOBJ_BODY, mjcf.BODY_NAME)

    def controls(self, force_obs: np.ndarray, torque_obs: np.ndarray) -> np.ndarray:
        u = np.zeros((self.on.shape[0], self.ncontrol))
        u[:, : self.rollout_model.nu] = self.on[:, self.motors]
        u[:, self.xfrc_at : self.xfrc_at + 3] = force_obs
        u[:, self.xfrc_at + 3 : self.xfrc_at + 6] = torque_obs
        return u

    def states(self, rollout_state: np.ndarray) -> np.ndarray:
        """``(..., steps + 1, 13)`` relnav states from rollout output, initial state first."""
        first = np.broadcast_to(self.initial_state, rollout_state.shape[:-2] + (1, self.initial_state.size))
        s = np.concatenate([first, rollout_state], axis=-2)
        p, v = self.qpos_at, self.qvel_at
        return np.concatenate([s[..., p : p + 3], s[..., v : v + 3], s[..., p + 3 : p + 7], s[..., v + 3 : v + 6]], axis=-1)

    def run(self, x: np.ndarray, force_obs: np.ndarray, torque_obs: np.ndarray, seed: int,
            draws: dict[str, np.ndarray] | None = None) -> TruthRun:
        sc = self.scenario
        steps, dt = sc.timing.steps, sc.timing.dt_s
        q = x[:, 6:10]
        q_mid = q[:-1] + np.where(np.sum(q[:-1] * q[1:], axis=1, keepdims=True) < 0, -q[1:], q[1:])
        q_mid /= np.linalg.norm(q_mid, axis=1, keepdims=True)
        r_t = np.swapaxes(rotation_matrix(q_mid), -1, -2)  # observer -> body at mid-step
        f_dist_b = np.einsum("kij,kj->ki", r_t, force_obs)
        tau_dist_b = np.einsum("kij,kj->ki", r_t, torque_obs)
        return TruthRun(
            t=np.arange(steps + 1) * dt,
            x=x,
            force_body_n=self.thrust_force_body + f_dist_b,
            torque_body_nm=self.thrust_torque_body + tau_dist_b,
            thrust_force_body_n=self.thrust_force_body.copy(),
            thrust_torque_body_nm=self.thrust_torque_body.copy(),
            disturbance_force_obs_n=force_obs,
            disturbance_torque_obs_nm=torque_obs,
            thruster_on=self.on.copy(),
            mass_kg=float(sc.body.mass_kg),
            inertia_kg_m2=np.array(sc.body.inertia_kg_m2, dtype=float),
            dt_s=dt,
            seed=seed,
            scenario_name=sc.name,
            dispersion=dict(draws or {}),
            commanded_on=self.commanded.copy(),
        )


def _check_seed(seed: object) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed = {seed!r}: expected a non-negative integer")
    return int(seed)


def _rollout(plan: _Plan, controls: np.ndarray, nthread: int) -> np.ndarray:
    import mujoco
    from mujoco import rollout

    if nthread <= 0:
        state, _ = rollout.rollout(
            plan.rollout_model, mujoco.MjData(plan.rollout_model), plan.initial_state, controls,
            control_spec=plan.control_spec,
        )
        return state
    with rollout.Rollout(nthread=nthread) as pool:
        datas = [mujoco.MjData(plan.rollout_model) for _ in range(nthread)]
        state, _ = pool.rollout(plan.rollout_model, datas, plan.initial_state, controls, control_spec=plan.control_spec)
    return state


#: The plans of the last two scenarios simulated (``Scenario`` is frozen, so a plan built
#: for the same object stays valid): a Monte Carlo worker compiles the nominal model once,
#: not per trial (a dispersed trial compiles its own truth model).
_plans: list[tuple[Scenario, _Plan]] = []


def _plan_for(scenario: Scenario) -> _Plan:
    for sc, plan in _plans:
        if sc is scenario:
            return plan
    plan = _Plan(scenario)
    _plans.insert(0, (scenario, plan))
    del _plans[2:]
    return plan


def trial_scenario(scenario: Scenario, seed: int) -> tuple[Scenario, dict[str, np.ndarray]]:
    """The scenario MuJoCo simulates in trial ``seed`` and the draws that made it: the
    nominal ``scenario`` itself unless it has a ``[dispersion]`` (:mod:`relnav.dispersion`)."""
    d = scenario.dispersion
    if not d.active:
        return scenario, {}
    draws = draw(d, seed, scenario.thrusters.geometry.count)
    return dispersed_scenario(scenario, draws), draws.values


def dispersed_scenario(scenario: Scenario, draws: TrialDraws) -> Scenario:
    """The nominal ``scenario`` with ``draws`` applied: what MuJoCo simulates in the trial
    (:mod:`relnav.dispersion` says what each item means)."""

    v = draws.values
    if not v:
        return scenario
    ini = scenario.initial
    q = ini.q
    if "initial.attitude_rad" in v:
        q = quat_mul(q, quat_from_rotvec(v["initial.attitude_rad"]))
        q = q / np.linalg.norm(q)
    initial = replace(ini, r_m=ini.r_m + v.get("initial.r_m", 0.0), v_m_s=ini.v_m_s + v.get("initial.v_m_s", 0.0), q=q,
                      omega_b_rad_s=ini.omega_b_rad_s + v.get("initial.omega_b_rad_s", 0.0))
    body = scenario.body
    mass = body.mass_kg + float(v.get("body.mass_kg", np.zeros(1))[0])
    j = body.inertia_kg_m2
    if "body.principal_moments_kg_m2" in v or "body.principal_axes_rad" in v:
        eig, axes = np.linalg.eigh(0.5 * (j + j.T))
        eig = eig + v.get("body.principal_moments_kg_m2", 0.0)
        if "body.principal_axes_rad" in v:
            axes = rotation_matrix(quat_from_rotvec(v["body.principal_axes_rad"])) @ axes
        j = axes @ np.diag(eig) @ axes.T
        j = 0.5 * (j + j.T)
    body = replace(body, mass_kg=mass, inertia_kg_m2=j)
    th = scenario.thrusters
    geo = th.geometry
    force = geo.force_n.copy()
    dirs = geo.directions.copy()
    if "thrusters.force_scale" in v:
        force = force * (1.0 + v["thrusters.force_scale"][:, 0])
    if "thrusters.misalignment_rad" in v:
        tilt = v["thrusters.misalignment_rad"]
        for i in range(geo.count):
            e1, e2 = _perpendicular_axes(dirs[i])
            rv = tilt[i, 0] * e1 + tilt[i, 1] * e2
            dirs[i] = rotation_matrix(quat_from_rotvec(rv)) @ dirs[i]
            dirs[i] /= np.linalg.norm(dirs[i])
    geometry = ThrusterGeometry(geo.positions_m.copy(), dirs, force)
    delay = v["thrusters.valve_delay_s"][:, 0] if "thrusters.valve_delay_s" in v else None
    mib = v["thrusters.min_impulse_bit_n_s"][:, 0] if "thrusters.min_impulse_bit_n_s" in v else None
    thrusters = replace(th, geometry=geometry, valve_delay_s=delay, min_impulse_bit_n_s=mib)
    return replace(scenario, initial=initial, body=body, thrusters=thrusters)


def _perpendicular_axes(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to ``d`` and to each other (fixed by ``d`` alone)."""
    helper = np.eye(3)[int(np.argmin(np.abs(d)))]
    e1 = np.cross(d, helper)
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(d, e1)


def commanded_thrust(scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """``(force_body_n, torque_body_nm)``, each ``(steps, 3)``: the commanded valve schedule
    through the nominal geometry and forces (what the filters know with ``[filter]
    actuator_knowledge = "commanded"``); exactly the truth's thrust when nothing is
    dispersed."""
    plan = _plan_for(scenario)
    a = mjcf.thruster_wrench_matrix(plan.model)
    if plan.on is plan.commanded:
        return plan.thrust_force_body, plan.thrust_torque_body
    return plan.commanded @ a[:3].T, plan.commanded @ a[3:].T


def simulate_truth(scenario: Scenario, seed: int = 0) -> TruthRun:
    """Run MuJoCo over ``scenario`` (its thruster schedule, its drafts drawn with ``seed``;
    with a ``[dispersion]``, the truth of trial ``seed``: :func:`trial_scenario`)."""
    seed = _check_seed(seed)
    truth_sc, draws = trial_scenario(scenario, seed)
    # a trial's own model is not cached: the nominal plan stays (commanded_thrust)
    plan = _Plan(truth_sc) if draws else _plan_for(scenario)
    f_obs, tau_obs = draft_wrench_obs(scenario, seed)
    state = _rollout(plan, plan.controls(f_obs, tau_obs)[None], 0)
    return plan.run(plan.states(state[0]), f_obs, tau_obs, seed, draws)


def simulate_truth_batch(scenario: Scenario, seeds: Sequence[int], nthread: int = 0) -> list[TruthRun]:
    """:func:`simulate_truth` for each seed, in one ``mujoco.rollout`` call (``nthread``
    worker threads; 0 runs on the calling thread). Run ``i`` equals ``simulate_truth(scenario,
    seeds[i])`` exactly."""
    seeds = [_check_seed(s) for s in seeds]
    if not seeds:
        return []
    if scenario.dispersion.active:  # one model per trial: no shared rollout
        return [simulate_truth(scenario, s) for s in seeds]
    plan = _plan_for(scenario)
    drafts = [draft_wrench_obs(scenario, s) for s in seeds]
    controls = np.stack([plan.controls(f, tau) for f, tau in drafts])
    xs = plan.states(_rollout(plan, controls, nthread))
    return [plan.run(xs[i], f, tau, s) for i, ((f, tau), s) in enumerate(zip(drafts, seeds))]
