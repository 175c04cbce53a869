"""Truth throughput: relnav.simulate_truth against raw mujoco.rollout, side by side.

For the paper's scenario (20 s at dt = 0.01: 2000 RK4 steps, default air drafts) it times,
interleaved round by round so that machine noise hits every variant alike:

- ``rollout raw``: ``mujoco.rollout`` alone on precomputed controls (the floor), of the
  model the truth steps (``_Plan.rollout_model``: only the motors the schedule opens, no
  visuals, no constraint stage) and of the whole model as ``relnav mjcf`` writes it;
- ``simulate_truth``: the whole truth run (model compile, schedule, drafts, rollout, state
  conversion, body-axes wrenches);
- ``mj_step loop``: the same run stepped from Python (what rollout saves);
- ``relnav.propagate``: the Rust RK4 on the same inputs (for scale);

for one run and for a batch of 64 runs (one rollout call; ``--threads`` worker threads).
Reports medians, steps per second (steps x runs / time) and the overhead ratio
simulate_truth / raw rollout.

    .venv/bin/python benchmarks/bench_truth.py [--rounds 7] [--batch 64] [--threads 0]
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Callable

import mujoco
import numpy as np
from mujoco import rollout

import relnav
from relnav.results import machine_description
from relnav.truth import _Plan, draft_wrench_obs, simulate_truth_batch

ROOT = Path(__file__).resolve().parents[1]


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "spin_x.toml"))
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--threads", type=int, default=0, help="rollout worker threads for the batch (0: calling thread)")
    args = ap.parse_args()

    sc = relnav.load_scenario(args.config)
    steps = sc.timing.steps
    plan = _Plan(sc)
    f_obs, tau_obs = draft_wrench_obs(sc, 0)
    controls_1 = plan.controls(f_obs, tau_obs)[None]
    seeds = list(range(args.batch))
    controls_b = np.stack([plan.controls(*draft_wrench_obs(sc, s)) for s in seeds])
    lean = plan.rollout_model
    data = mujoco.MjData(lean)
    pool = rollout.Rollout(nthread=args.threads) if args.threads > 0 else None
    datas = [mujoco.MjData(lean) for _ in range(max(1, args.threads))]
    # the whole model: every motor, the visuals, MuJoCo's default stages
    whole = plan.model
    whole_data = mujoco.MjData(whole)  # its state (time, qpos, qvel; motors have no activation) is the lean one's
    whole_controls = np.zeros((1, steps, mujoco.mj_stateSize(whole, plan.control_spec)))
    whole_controls[0, :, : whole.nu] = plan.on
    at = whole.nu + 6 * plan.body_id
    whole_controls[0, :, at : at + 3], whole_controls[0, :, at + 3 : at + 6] = f_obs, tau_obs

    def raw(controls: np.ndarray) -> None:
        # one run on the calling thread, as simulate_truth does; batches on the pool if any
        if pool is None or controls.shape[0] == 1:
            rollout.rollout(lean, data, plan.initial_state, controls, control_spec=plan.control_spec)
        else:
            pool.rollout(lean, datas, plan.initial_state, controls, control_spec=plan.control_spec)

    def raw_whole() -> None:
        rollout.rollout(whole, whole_data, plan.initial_state, whole_controls, control_spec=plan.control_spec)

    def loop() -> None:
        m, d = lean, mujoco.MjData(lean)
        mujoco.mj_setState(m, d, plan.initial_state, plan.state_spec)
        out = np.empty((steps, m.nq + m.nv))
        lean_on = plan.on[:, plan.motors]
        for k in range(steps):
            d.ctrl[:] = lean_on[k]
            d.xfrc_applied[plan.body_id, :3] = f_obs[k]
            d.xfrc_applied[plan.body_id, 3:] = tau_obs[k]
            mujoco.mj_step(m, d)
            out[k, : m.nq] = d.qpos
            out[k, m.nq :] = d.qvel

    run = relnav.simulate_truth(sc, 0)

    def propagate() -> None:
        relnav.propagate(sc.initial.x0, sc.timing.dt_s, steps, run.mass_kg, run.inertia_kg_m2,
                         force_body_n=run.thrust_force_body_n, torque_body_nm=run.thrust_torque_body_nm,
                         force_obs_n=run.disturbance_force_obs_n, torque_obs_nm=run.disturbance_torque_obs_nm)

    variants: dict[str, tuple[Callable[[], object], int]] = {
        "1 run: rollout raw": (lambda: raw(controls_1), 1),
        "1 run: rollout raw, whole model": (raw_whole, 1),
        "1 run: simulate_truth": (lambda: relnav.simulate_truth(sc, 0), 1),
        "1 run: mj_step loop (Python)": (loop, 1),
        "1 run: relnav.propagate (Rust)": (propagate, 1),
        f"{args.batch} runs: rollout raw": (lambda: raw(controls_b), args.batch),
        f"{args.batch} runs: simulate_truth_batch": (lambda: simulate_truth_batch(sc, seeds, nthread=args.threads), args.batch),
    }
    for fn, _ in variants.values():  # warm up (imports, caches, thread pool)
        fn()
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds):
        for name, (fn, _) in variants.items():
            times[name].append(timed(fn))
    if pool is not None:
        pool.close()

    print("machine: " + machine_description(f"MuJoCo {mujoco.__version__}"))
    print(f"scenario: {sc.name}, {steps} RK4 steps of {sc.timing.dt_s} s, drafts on; "
          f"median of {args.rounds} interleaved rounds; batch threads: {args.threads}")
    print(f"{'variant':<40} {'median':>11} {'steps/s':>12}")
    med = {k: statistics.median(v) for k, v in times.items()}
    for name, (_, runs) in variants.items():
        print(f"{name:<40} {med[name] * 1e3:>8.2f} ms {steps * runs / med[name]:>12.3e}")
    one = med["1 run: simulate_truth"] / med["1 run: rollout raw"]
    many = med[f"{args.batch} runs: simulate_truth_batch"] / med[f"{args.batch} runs: rollout raw"]
    loop_gain = med["1 run: mj_step loop (Python)"] / med["1 run: rollout raw"]
    print(f"overhead simulate_truth / raw rollout: 1 run {one:.2f}x, {args.batch} runs {many:.2f}x")
    print(f"raw rollout vs Python mj_step loop: {loop_gain:.2f}x faster")
    print(f"the truth's model vs the whole model (raw rollout, 1 run): "
          f"{med['1 run: rollout raw, whole model'] / med['1 run: rollout raw']:.2f}x faster")


if __name__ == "__main__":
    main()
