"""Camera throughput: measurements per second of relnav.simulate_measurements, side by side.

Two truths (Rust propagator, 100 Hz images), every variant timed interleaved round by
round so that machine noise hits all alike:

- ``paper``: the paper's scenario (configs/spin_x.toml), first 7 s: one face (4 markers)
  towards the camera in every image;
- ``tumble``: a tumbling target at 1 m seen from a corner, 10 s: one to three faces
  (4, 8 or 12 markers) per image.

Variants: the ``fiducial`` model with relnav's batched refinement (the default) and with
OpenCV's ``solvePnPRefineLM`` per image (``refine = "opencv"``), and the ``euler`` and
``white`` models for scale. Reports medians over the rounds, measurements per second
(images / time) and the ratio opencv / default.

``--noise-table`` also prints the noise-shape table of docs/camera.md (kurtosis of the
attitude error about the camera axes and the NEES of the first-order covariance for a
still face-on target, against range and pixel noise).

    .venv/bin/python benchmarks/bench_camera.py [--rounds 7] [--noise-table]
"""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy import stats
from scipy.spatial.transform import Rotation

import relnav
from relnav.results import machine_description
from relnav.scenario import load_scenario, scenario_from_dict

ROOT = Path(__file__).resolve().parents[1]


@dataclass
class Truth:
    t: np.ndarray
    x: np.ndarray


def propagated(sc) -> Truth:
    x = relnav.propagate(sc.initial.x0, sc.timing.dt_s, sc.timing.steps, sc.body.mass_kg, sc.body.inertia_kg_m2)
    return Truth(np.arange(sc.timing.steps + 1) * sc.timing.dt_s, x)


def tumble_raw(camera: dict) -> dict:
    q = (Rotation.from_rotvec([0, 0, np.pi + 0.7]) * Rotation.from_rotvec([0, 0.5, 0])).as_quat()[[3, 0, 1, 2]]
    return {
        "scenario": {"name": "tumble", "duration_s": 10.0, "dt_s": 0.01},
        "initial": {"r_m": [1.0, 0.05, -0.03], "v_m_s": [0.0, 0.0, 0.0], "q": q.tolist(), "omega_b_rad_s": [0.3, -0.5, 0.4]},
        "camera": camera,
    }


def timed(fn: Callable[[], object]) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def noise_table(frames: int) -> None:
    print(f"\nnoise shape, still face-on target, {frames} images each, no Type I/II "
          "(excess kurtosis: 0 Gaussian, pi/2 - 3 = -1.43 the paper's sqrt law)")
    print(f"{'model':<9} {'range':>6} {'sigma':>6} {'tilt sd':>9} {'roll sd':>9} "
          f"{'k tilt x':>9} {'k tilt y':>9} {'k roll':>7} {'NEES':>6}")
    for model in ("fiducial", "euler"):
        for rng, sig in ((0.5, 0.1), (1.0, 0.1), (1.0, 0.3), (1.5, 0.1), (2.0, 0.1)):
            raw = {"scenario": {"duration_s": (frames - 1) * 0.01, "dt_s": 0.01},
                   "initial": {"r_m": [rng, 0, 0], "v_m_s": [0, 0, 0], "q": [0, 0, 0, 1], "omega_b_rad_s": [0, 0, 0]},
                   "camera": {"model": model, "pixel_sigma_px": sig, "type1_rate": 0.0, "type2_rate": 0.0}}
            sc = scenario_from_dict(raw)
            x = np.repeat(sc.initial.x0[None], frames, axis=0)
            m = relnav.simulate_measurements(sc, Truth(np.arange(frames) * 0.01, x), seed=5)
            rm = Rotation.from_quat(m.q[:, [1, 2, 3, 0]])
            rt = Rotation.from_quat(x[:, [7, 8, 9, 6]])
            dth = (rm.inv() * rt).as_rotvec()
            e_cam = np.einsum("ij,njk,nk->ni", sc.camera.rot_obs_from_cam.T, rm.as_matrix(), dth)
            e = np.concatenate([x[:, 0:3] - m.r_m, dth], axis=1)
            nees = float(np.mean(np.einsum("ni,nij,nj->n", e, np.linalg.inv(m.cov), e)))
            k = stats.kurtosis(e_cam, axis=0)
            sd = e_cam.std(axis=0)
            print(f"{model:<9} {rng:>5.1f}m {sig:>5.2f}px {0.5 * (sd[0] + sd[1]):>9.4f} {sd[2]:>9.5f} "
                  f"{k[0]:>9.2f} {k[1]:>9.2f} {k[2]:>7.2f} {nees:>6.2f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--noise-table", action="store_true", help="also print the noise-shape table of docs/camera.md")
    ap.add_argument("--frames", type=int, default=4000, help="images per noise-table row")
    args = ap.parse_args()

    cases: dict[str, tuple[Callable[[dict], object], Truth]] = {}
    paper = load_scenario(ROOT / "configs" / "spin_x.toml", {"scenario.duration_s": 7.0})
    cases["paper"] = (lambda cam: load_scenario(ROOT / "configs" / "spin_x.toml",
                                                {"scenario.duration_s": 7.0, **{f"camera.{k}": v for k, v in cam.items()}}),
                      propagated(paper))
    tumble = scenario_from_dict(tumble_raw({}))
    cases["tumble"] = (lambda cam: scenario_from_dict(tumble_raw(cam)), propagated(tumble))
    models = {
        "fiducial (default refine)": {},
        "fiducial, refine = opencv": {"refine": "opencv"},
        "euler": {"model": "euler"},
        "white": {"model": "white"},
    }
    variants: dict[str, tuple[Callable[[], object], tuple[int, int]]] = {}
    for case, (make, truth) in cases.items():
        for label, cam in models.items():
            sc = make(cam)
            m = relnav.simulate_measurements(sc, truth, seed=1)
            variants[f"{case}: {label}"] = ((lambda sc=sc, truth=truth: relnav.simulate_measurements(sc, truth, seed=1)),
                                            (len(m), int(m.valid.sum())))
    for fn, _ in variants.values():  # warm up
        fn()
    times: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(args.rounds):
        for name, (fn, _) in variants.items():
            times[name].append(timed(fn))

    print(f"machine: {machine_description()}")
    print(f"median of {args.rounds} interleaved rounds; paper: 701 images (7 s, one face); "
          f"tumble: 1001 images (10 s, 4-12 markers)")
    print("default camera: 5 % Type I, 5 % Type II (dropped images cost almost nothing); "
          "measurements/s counts valid measurements, images/s every image")
    print(f"{'variant':<40} {'median':>10} {'measurements/s':>15} {'images/s':>10}")
    med = {k: statistics.median(v) for k, v in times.items()}
    for name, (_, (images, valid)) in variants.items():
        print(f"{name:<40} {med[name] * 1e3:>7.1f} ms {valid / med[name]:>15.0f} {images / med[name]:>10.0f}")
    for case in cases:
        ratio = med[f"{case}: fiducial, refine = opencv"] / med[f"{case}: fiducial (default refine)"]
        print(f"{case}: refine = opencv takes {ratio:.2f}x the time of the default")
    if args.noise_table:
        noise_table(args.frames)


if __name__ == "__main__":
    main()
