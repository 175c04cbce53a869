"""The generated MJCF, the `relnav mjcf` command, the air-draft generator and the truth
run's container (relnav.mjcf, relnav.truth)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

import relnav
from relnav import cli, mjcf
from relnav.truth import draft_wrench_obs, simulate_truth_batch


def test_generated_model_options_and_body():
    sc = relnav.load_scenario("configs/thruster_manoeuvre.toml")
    m = mjcf.build_model(sc)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4
    assert np.all(m.opt.gravity == 0.0) and m.opt.timestep == sc.timing.dt_s
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    assert m.opt.density == 0.0 and m.opt.viscosity == 0.0
    assert m.nbody == 2 and m.njnt == 1 and m.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert m.nu == 12 and np.all(m.actuator_ctrlrange == [0.0, 1.0])
    assert np.all(m.body_ipos[1] == 0.0), "body origin must be the centre of mass"
    assert m.body_mass[1] == sc.body.mass_kg
    # no geom can touch anything or add mass
    assert np.all(m.geom_contype == 0) and np.all(m.geom_conaffinity == 0)
    key = m.key("initial")
    np.testing.assert_array_equal(key.qpos, np.r_[sc.initial.r_m, sc.initial.q])
    np.testing.assert_array_equal(key.qvel, np.r_[sc.initial.v_m_s, sc.initial.omega_b_rad_s])


def test_cli_mjcf_writes_a_file_mujoco_loads(tmp_path, capsys):
    out = tmp_path / "models" / "spheres.xml"
    assert cli.main(["mjcf", "configs/thruster_manoeuvre.toml", "--out", str(out), "--set", "thrusters.force_n=0.1"]) == 0
    printed = capsys.readouterr().out
    assert f"python -m mujoco.viewer --mjcf {out}" in printed
    m = mujoco.MjModel.from_xml_path(str(out))
    assert m.nu == 12 and np.all(m.actuator_gear[:, 2] == 0.1)
    # the file is the model simulate_truth uses, number for number
    sc = relnav.load_scenario("configs/thruster_manoeuvre.toml", {"thrusters.force_n": 0.1})
    ref = mjcf.build_model(sc)
    for name in ("body_inertia", "body_iquat", "site_pos", "site_quat", "actuator_gear"):
        assert np.array_equal(getattr(m, name), getattr(ref, name)), name
    assert sorted(p.name for p in out.parent.iterdir()) == ["spheres.xml"], "no temporary files may be left"


def test_cli_mjcf_unwritable_destination_is_one_line(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert cli.main(["mjcf", "configs/spin_x.toml", "--out", str(blocker / "spheres.xml")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("relnav: error: --out") and "\n" not in err, err


def test_val_draft_statistics_match_the_configured_intensity():
    """Held white noise: per-step standard deviation sqrt(W / dt). 6000 samples per wrench
    part; the sample variance is within 8% (over 4 standard errors of sqrt(2/6000))."""
    sc = relnav.load_scenario("configs/spin_x.toml", {
        "disturbance.force_intensity_n2_s": [1e-8, 4e-8, 1e-8],
        "disturbance.steady_force_obs_n": [2e-4, 0.0, 0.0]})
    f, tau = draft_wrench_obs(sc, seed=7)
    dt = sc.timing.dt_s
    z_f = (f - [2e-4, 0, 0]) / np.sqrt(np.array([1e-8, 4e-8, 1e-8]) / dt)
    z_t = tau / np.sqrt(1e-10 / dt)
    for name, z in (("force", z_f), ("torque", z_t)):
        var = float(np.var(z))
        assert abs(var - 1.0) < 0.08, f"{name}: normalised variance {var:.3f}, expected 1"
        assert np.max(np.abs(z.mean(axis=0))) < 4 / np.sqrt(2000), f"{name}: mean {z.mean(axis=0)}"
    # force and torque are independent (eq. 64)
    assert abs(np.corrcoef(z_f.ravel(), z_t.ravel())[0, 1]) < 4 / np.sqrt(6000)


def test_seed_reproduces_a_run_and_different_seeds_differ():
    sc = relnav.load_scenario("configs/spin_x.toml", {"scenario.duration_s": 2.0})
    a, b, c = relnav.simulate_truth(sc, seed=1), relnav.simulate_truth(sc, seed=1), relnav.simulate_truth(sc, seed=2)
    assert np.array_equal(a.x, b.x) and np.array_equal(a.disturbance_force_obs_n, b.disturbance_force_obs_n)
    assert not np.array_equal(a.disturbance_force_obs_n, c.disturbance_force_obs_n)
    # the drafts have their own stream: not the plain default_rng(seed) numbers other parts may use
    plain = np.random.default_rng(1).standard_normal((sc.timing.steps, 6))
    z = a.disturbance_force_obs_n / np.sqrt(1e-8 / sc.timing.dt_s)
    assert not np.allclose(z, plain[:, :3])
    with pytest.raises(ValueError, match="seed = -1"):
        relnav.simulate_truth(sc, seed=-1)


def test_batch_equals_single_runs():
    sc = relnav.load_scenario("configs/thruster_manoeuvre.toml", {"scenario.duration_s": 10.0})
    seeds = [0, 5, 9]
    for nthread in (0, 2):
        batch = simulate_truth_batch(sc, seeds, nthread=nthread)
        for run, seed in zip(batch, seeds):
            single = relnav.simulate_truth(sc, seed=seed)
            assert run.seed == seed
            assert np.array_equal(run.x, single.x), f"batch run {seed} (nthread {nthread}) differs"
            assert np.array_equal(run.force_body_n, single.force_body_n)
    assert simulate_truth_batch(sc, []) == []


def test_truth_run_is_frozen_and_documents_its_inputs(spheres):
    sc = relnav.load_scenario("configs/spin_x.toml", {"scenario.duration_s": 1.0})
    run = relnav.simulate_truth(sc)
    assert isinstance(run, relnav.TruthRun)
    with pytest.raises(ValueError):
        run.x[0, 0] = 1.0
    with pytest.raises(AttributeError):
        run.mass_kg = 1.0  # type: ignore[misc]
    n = sc.timing.steps
    for name in ("force_body_n", "torque_body_nm", "thrust_force_body_n", "thrust_torque_body_nm",
                 "disturbance_force_obs_n", "disturbance_torque_obs_nm"):
        assert getattr(run, name).shape == (n, 3), name
    assert run.inertia_kg_m2.shape == (3, 3) and run.mass_kg == spheres.mass_kg
    np.testing.assert_array_equal(run.t, np.arange(n + 1) * 0.01)
    np.testing.assert_allclose(np.linalg.norm(run.x[:, 6:10], axis=1), 1.0, atol=1e-15)


def _rollout_of_whole_model(sc, seed):
    """The truth's states stepped with the whole model as ``relnav mjcf`` writes it (every
    motor, MuJoCo's default stages), built here from the MJCF and MuJoCo's own API."""
    from mujoco import rollout

    from relnav.truth import _Plan, trial_scenario

    tsc, _ = trial_scenario(sc, seed)
    m = mujoco.MjModel.from_xml_string(mjcf.mjcf_xml(tsc))
    on = _Plan(tsc).on
    d = mujoco.MjData(m)
    d.qpos[:] = np.r_[tsc.initial.r_m, tsc.initial.q]
    d.qvel[:] = np.r_[tsc.initial.v_m_s, tsc.initial.omega_b_rad_s]
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    s0 = np.empty(mujoco.mj_stateSize(m, spec))
    mujoco.mj_getState(m, d, s0, spec)
    cs = mujoco.mjtState.mjSTATE_CTRL | mujoco.mjtState.mjSTATE_XFRC_APPLIED
    u = np.zeros((sc.timing.steps, mujoco.mj_stateSize(m, cs)))
    u[:, : m.nu] = on
    at = m.nu + 6 * mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, mjcf.BODY_NAME)
    u[:, at : at + 3], u[:, at + 3 : at + 6] = draft_wrench_obs(sc, seed)
    state, _ = rollout.rollout(m, mujoco.MjData(m), s0, u[None], control_spec=cs)
    s = state[0]
    q0, v0 = 1, 1 + m.nq  # after the time
    return np.concatenate([s[:, q0 : q0 + 3], s[:, v0 : v0 + 3], s[:, q0 + 3 : q0 + 7], s[:, v0 + 3 : v0 + 6]], axis=1), on


@pytest.mark.parametrize("config", ["configs/spin_x.toml", "configs/thruster_manoeuvre.toml",
                                    "configs/thruster_manoeuvre_dispersed.toml"])
def test_truth_steps_a_lean_model_with_the_same_states_bit_for_bit(config):
    """The rollout drops the motors of thrusters that never open and MuJoCo's constraint
    stage (relnav.truth._Plan): the states must be those of the whole model exactly."""
    from relnav.truth import _Plan

    sc = relnav.load_scenario(config)
    plan = _Plan(sc)
    assert plan.rollout_model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT
    assert not plan.model.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONSTRAINT, "the whole model stays as built"
    for seed in (0, 3):
        x_ref, on = _rollout_of_whole_model(sc, seed)
        used = np.flatnonzero(np.any(on != 0, axis=0))
        assert config.endswith("spin_x.toml") == (used.size == 0)
        tr = relnav.simulate_truth(sc, seed)
        assert np.array_equal(tr.x[1:], x_ref), f"{config} seed {seed}: max diff {np.abs(tr.x[1:] - x_ref).max()}"
        batch = simulate_truth_batch(sc, [seed])[0]
        assert np.array_equal(batch.x, tr.x)


@pytest.mark.parametrize("motors", [[12], [-1], [0, 99]])
def test_a_rollout_model_of_thrusters_the_scenario_lacks_is_refused(motors):
    sc = relnav.load_scenario("configs/spin_x.toml")
    with pytest.raises(ValueError, match=r"motors \[.*\]: the scenario has thrusters 0\.\.11"):
        mjcf.mjcf_xml(sc, motors)
