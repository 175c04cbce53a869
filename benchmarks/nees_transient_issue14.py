"""Issue 14: is the early NEES excess of spin_x (euler law, observer-frame covariance,
Type I off, filters started from the truth) from the noise's non-Gaussian shape or from
its anisotropy? Replaces the euler attitude noise by a Gaussian with the same
observer-frame covariance (same truth, same positions) and compares the MEKF's
trial-averaged NEES against time. Writes docs/results/issue14/nees_transient.json.

    .venv/bin/python benchmarks/nees_transient_issue14.py [TRIALS]   (default 200)
"""
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from multiprocessing import Pool
import relnav
from relnav import _relnav
from relnav.filter_settings import filter_kwargs
from relnav.runs import filter_inputs, image_steps
from relnav.quat import quat_mul, quat_from_rotvec

def one(args):
    seed, gauss = args
    sc = relnav.load_scenario('configs/spin_x.toml', {'camera.type1_rate': 0.0, 'filter.init': 'truth'})
    truth = relnav.simulate_truth(sc, seed=seed)
    meas = relnav.simulate_measurements(sc, truth, seed=seed)
    steps = image_steps(truth, meas)
    q = meas.q.copy()
    if gauss:
        rng = np.random.default_rng(1000 + seed)
        v = meas.valid
        L = np.linalg.cholesky(meas.cov[v][:, 3:, 3:])
        n = np.einsum('sij,sj->si', L, rng.standard_normal((v.sum(), 3)))
        # q_true = exp(n) ⊗ q_meas  =>  q_meas = exp(-n) ⊗ q_true
        q[v] = quat_mul(quat_from_rotvec(-n), truth.x[steps[v], 6:10])
        meas = dataclasses.replace(meas, q=q)
    fi = filter_inputs(sc, truth, meas, steps)
    kw = filter_kwargs(sc)
    out = _relnav.run_filter('mekf', fi.t_s, fi.r_m, fi.q, fi.cov, x0=sc.initial.x0, t0_s=0.0, valid=fi.valid,
                             force_body_n=fi.force_body_n, torque_body_nm=fi.torque_body_nm, **kw)
    return _relnav.nees(out['states'], out['covariances'], np.ascontiguousarray(truth.x))

WINDOWS = ((0, 0.5), (0.5, 1), (1, 2), (2, 5), (5, 9), (9, 11), (11, 15), (15, 20.01))

if __name__ == '__main__':
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 200
    out = {"trials": n, "scenario": "spin_x, camera.type1_rate = 0, filter.init = truth", "windows_s": WINDOWS}
    with Pool(2) as p:
        for gauss in (False, True):
            a = np.array(p.map(one, [(s, gauss) for s in range(n)])).mean(0)
            t = np.arange(a.size) * 0.01
            means = [float(a[(t >= lo) & (t < hi)].mean()) for lo, hi in WINDOWS]
            name = 'gaussian_same_covariance' if gauss else 'euler_law'
            out[name] = means
            print(name, ' '.join(f'[{lo},{hi}): {m:.2f}' for (lo, hi), m in zip(WINDOWS, means)), flush=True)
    path = Path(__file__).resolve().parents[1] / "docs" / "results" / "issue14" / "nees_transient.json"
    path.write_text(json.dumps(out, indent=1))
