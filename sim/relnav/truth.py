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

from dataclasses import dataclass, fields
from typing import Sequence

import numpy as np

from relnav import mjcf
from relnav.quat import rotation_matrix
from relnav.scenario import Scenario
from relnav.thrusters import schedule_on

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
    #: (N-1, n_thrusters) valve commands (0 closed, 1 open) over each step
    thruster_on: np.ndarray
    mass_kg: float
    #: (3, 3) the inertia tensor given to MuJoCo (matrix of eq. 10)
    inertia_kg_m2: np.ndarray
    dt_s: float
    seed: int
    scenario_name: str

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
    """Model, initial MuJoCo state and the open-loop controls of a scenario (seed-free part)."""

    def __init__(self, scenario: Scenario) -> None:
        import mujoco

        self.scenario = scenario
        self.model = mjcf.build_model(scenario)
        m = self.model
        self.body_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, mjcf.BODY_NAME)
        steps, dt = scenario.timing.steps, scenario.timing.dt_s
        self.on = schedule_on(scenario.thrusters.pulses, m.nu, steps, dt)
        a = mjcf.thruster_wrench_matrix(m)
        self.thrust_force_body = self.on @ a[:3].T
        self.thrust_torque_body = self.on @ a[3:].T
        data = mujoco.MjData(m)
        ini = scenario.initial
        data.qpos[:] = np.concatenate([ini.r_m, ini.q])
        data.qvel[:] = np.concatenate([ini.v_m_s, ini.omega_b_rad_s])
        self.state_spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.initial_state = np.empty(mujoco.mj_stateSize(m, self.state_spec))
        mujoco.mj_getState(m, data, self.initial_state, self.state_spec)
        self.qpos_at = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_TIME)
        self.qvel_at = self.qpos_at + m.nq
        self.control_spec = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
        self.ncontrol = mujoco.mj_stateSize(m, self.control_spec)
        # xfrc_applied follows ctrl in the control vector, 6 numbers per body, world first
        self.xfrc_at = m.nu + 6 * self.body_id

    def controls(self, force_obs: np.ndarray, torque_obs: np.ndarray) -> np.ndarray:
        u = np.zeros((self.on.shape[0], self.ncontrol))
        u[:, : self.model.nu] = self.on
        u[:, self.xfrc_at : self.xfrc_at + 3] = force_obs
        u[:, self.xfrc_at + 3 : self.xfrc_at + 6] = torque_obs
        return u

    def states(self, rollout_state: np.ndarray) -> np.ndarray:
        """``(..., steps + 1, 13)`` relnav states from rollout output, initial state first."""
        first = np.broadcast_to(self.initial_state, rollout_state.shape[:-2] + (1, self.initial_state.size))
        s = np.concatenate([first, rollout_state], axis=-2)
        p, v = self.qpos_at, self.qvel_at
        return np.concatenate([s[..., p : p + 3], s[..., v : v + 3], s[..., p + 3 : p + 7], s[..., v + 3 : v + 6]], axis=-1)

    def run(self, x: np.ndarray, force_obs: np.ndarray, torque_obs: np.ndarray, seed: int) -> TruthRun:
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
            plan.model, mujoco.MjData(plan.model), plan.initial_state, controls, control_spec=plan.control_spec
        )
        return state
    with rollout.Rollout(nthread=nthread) as pool:
        datas = [mujoco.MjData(plan.model) for _ in range(nthread)]
        state, _ = pool.rollout(plan.model, datas, plan.initial_state, controls, control_spec=plan.control_spec)
    return state


#: The plan of the last scenario simulated (``Scenario`` is frozen, so a plan built for the
#: same object stays valid): a Monte Carlo worker compiles the model once, not per trial.
_last_plan: tuple[Scenario, _Plan] | None = None


def _plan_for(scenario: Scenario) -> _Plan:
    global _last_plan
    if _last_plan is None or _last_plan[0] is not scenario:
        _last_plan = (scenario, _Plan(scenario))
    return _last_plan[1]


def simulate_truth(scenario: Scenario, seed: int = 0) -> TruthRun:
    """Run MuJoCo over ``scenario`` (its thruster schedule, its drafts drawn with ``seed``)."""
    seed = _check_seed(seed)
    plan = _plan_for(scenario)
    f_obs, tau_obs = draft_wrench_obs(scenario, seed)
    state = _rollout(plan, plan.controls(f_obs, tau_obs)[None], 0)
    return plan.run(plan.states(state[0]), f_obs, tau_obs, seed)


def simulate_truth_batch(scenario: Scenario, seeds: Sequence[int], nthread: int = 0) -> list[TruthRun]:
    """:func:`simulate_truth` for each seed, in one ``mujoco.rollout`` call (``nthread``
    worker threads; 0 runs on the calling thread). Run ``i`` equals ``simulate_truth(scenario,
    seeds[i])`` exactly."""
    seeds = [_check_seed(s) for s in seeds]
    if not seeds:
        return []
    plan = _plan_for(scenario)
    drafts = [draft_wrench_obs(scenario, s) for s in seeds]
    controls = np.stack([plan.controls(f, tau) for f, tau in drafts])
    xs = plan.states(_rollout(plan, controls, nthread))
    return [plan.run(xs[i], f, tau, s) for i, ((f, tau), s) in enumerate(zip(drafts, seeds))]
