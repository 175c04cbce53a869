"""The campaigns behind the README's "Results against the paper" (issue 14).

Runs ``relnav montecarlo`` (the real CLI, with ``--set`` overrides) for

* the NEES decomposition: ``spin_x`` with each factor on and off — the camera covariance
  fix (``camera.covariance_frame``), Type I errors (``camera.type1_rate``), the start from
  the truth or a measurement (``filter.init``); the statistics window is in every table
  (``t >= from_s`` and the whole run) — ``--decomposition-trials`` each (200);
* the paired MEKF − UKF campaigns: ``spin_x``, ``paper_regime`` with ``rk4`` and with
  ``first_order`` (``--trials`` each, 500);
* on/off runs behind the explanations (200 each): ``paper_regime`` with the camera at
  10 Hz and 2 Hz, ``white_noise`` with and without Type I (both bounds finite), ``spin_x``
  with the oracle propagator and from the truth with a small P0, ``robust``,
  ``mistuned_x2``, ``thruster_manoeuvre``;

and keeps each campaign's ``summary.json`` (a few kB, no trial files) in
``docs/results/issue14/``. The trial directories go to ``runs/issue14/`` (ignored by git;
delete them to rerun from scratch, keep them to resume).

    .venv/bin/python benchmarks/campaigns_issue14.py [--only NAME ...] [--workers 2]
"""

from __future__ import annotations

import argparse
import itertools
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "docs" / "results" / "issue14"
RUNS = ROOT / "runs" / "issue14"


def decomposition() -> dict[str, tuple[str, list[str]]]:
    out = {}
    for frame, t1, init in itertools.product(("observer", "measured_body"), (0.05, 0.0), ("measurement", "truth")):
        name = f"decomp_{'fix' if frame == 'observer' else 'artefact'}_t1{'on' if t1 else 'off'}_{init}"
        out[name] = ("configs/spin_x.toml", [f"camera.covariance_frame={frame}", f"camera.type1_rate={t1}",
                                             f"filter.init={init}"])
    return out


def paired() -> dict[str, tuple[str, list[str]]]:
    return {
        "spin_x": ("configs/spin_x.toml", []),
        "paper_regime_rk4": ("configs/paper_regime.toml", ["filter.mekf_mean_propagation=rk4"]),
        "paper_regime_first_order": ("configs/paper_regime.toml", ["filter.mekf_mean_propagation=first_order"]),
    }


def extra() -> dict[str, tuple[str, list[str]]]:
    """On/off measurements behind the README's explanations (200 trials each)."""
    return {
        "paper_regime_rk4_10hz": ("configs/paper_regime.toml", ["camera.rate_hz=10"]),
        "paper_regime_rk4_2hz": ("configs/paper_regime.toml", ["camera.rate_hz=2"]),
        "white_noise": ("configs/white_noise.toml", []),
        "white_noise_type1": ("configs/white_noise.toml", ["camera.type1_rate=0.05"]),
        "spin_x_prop_oracle": ("configs/spin_x.toml", ["statistics.propagator_start=truth"]),
        "robust": ("configs/robust.toml", []),
        "decomp_fix_t1off_truth_smallp0": ("configs/spin_x.toml", [
            "camera.type1_rate=0.0", "filter.init=truth", "filter.p0_sigma_r_m=1e-4", "filter.p0_sigma_v_m_s=1e-4",
            "filter.p0_sigma_theta_rad=1e-3", "filter.p0_sigma_omega_rad_s=1e-3"]),
        "mistuned_x2": ("configs/mistuned_x2.toml", []),
        "thruster_manoeuvre": ("configs/thruster_manoeuvre.toml", []),
    }


def run(name: str, config: str, sets: list[str], trials: int, workers: int) -> dict:
    out = RUNS / name
    cmd = [str(ROOT / ".venv" / "bin" / "relnav"), "montecarlo", config, "--trials", str(trials), "--out", str(out),
           "--workers", str(workers), "--quiet", "--no-figures"]
    for s in sets:
        cmd += ["--set", s]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{name}: relnav montecarlo failed ({p.returncode}):\n{p.stderr[-3000:]}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(out / "summary.json", RESULTS / f"{name}.json")
    print(f"{name}: {trials} trials in {time.perf_counter() - t0:.0f} s", flush=True)
    return json.loads((out / "summary.json").read_text())


def _table(summary: dict, prefix: str) -> list[dict]:
    if "headings" in summary:
        # summary.json of relnav >= issue 17: stable keys and snake_case columns; the README
        # tables below read the kept summaries of docs/results/issue14 (prose keys)
        raise SystemExit("campaigns_issue14: this summary has the stable-key layout of issue 17; the tables of "
                         "this script read the kept issue-14 summaries only (not ported to the new layout yet)")
    return next(v for k, v in summary["tables"].items() if k.startswith(prefix))


def _load(name: str) -> dict | None:
    p = RESULTS / f"{name}.json"
    return json.loads(p.read_text()) if p.exists() else None


def markdown() -> str:
    """The README's tables from the kept summaries."""
    lines = ["NEES decomposition (spin_x, MEKF; UKF within 0.01), mean NEES of the trial average:", "",
             "| covariance | Type I | start | trials | t >= 5 s | whole run |", "| --- | --- | --- | --- | --- | --- |"]
    for name in decomposition():
        s = _load(name)
        if s is None:
            continue
        steady = _table(s, "consistency, t >=")[0]["mean NEES"]
        whole = _table(s, "consistency, whole run")[0]["mean NEES"]
        _, frame, t1, init = name.split("_", 3)
        lines.append(f"| {'observer (fix)' if frame == 'fix' else 'measured body (artefact)'} | {t1[2:]} | {init} | "
                     f"{s['trials']} | {steady:.2f} | {whole:.2f} |")
    for name in paired():
        s = _load(name)
        if s is None:
            continue
        for window in ("t >=", "whole run"):
            rows = _table(s, f"RMS error per state, {window}")
            lines += ["", f"{name}, {s['trials']} trials, {window if window == 'whole run' else 't >= 5 s'}: "
                      "MEKF − UKF paired difference of per-trial RMS (95 % CI)", "",
                      "| state | MEKF RMS | UKF RMS | MEKF − UKF | 95 % CI | relative | verdict |",
                      "| --- | --- | --- | --- | --- | --- | --- |"]
            for r in rows:
                lines.append(f"| {r['state']} | {r['mekf_rms']:.4g} | {r['ukf_rms']:.4g} | {r['mekf-ukf']:.3g} | "
                             f"[{r['95% CI low']:.3g}, {r['95% CI high']:.3g}] | {r['relative (%)']:.3g} % | {r['verdict']} |")
        for window in ("t >=", "whole run"):
            c = _table(s, f"consistency, {window}")
            lines.append(f"\n{name} {window}: NEES " + ", ".join(f"{r['filter']} {r['mean NEES']:.2f}" for r in c))
        for k, v in s["tables"].items():
            if k.startswith("RMS error against"):
                lines.append(f"{k}: " + "; ".join(
                    f"{r['error state']} " + "/".join(f"{r[c]:.3g}" for c in r if c.endswith("sqrt bound")) for r in v))
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--decomposition-trials", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", nargs="*", help="campaign names to run (default: all)")
    ap.add_argument("--tables", action="store_true", help="print the README's tables from the kept summaries and stop")
    args = ap.parse_args()
    if args.tables:
        print(markdown())
        return
    todo = {**{k: (*v, args.decomposition_trials) for k, v in decomposition().items()},
            **{k: (*v, args.trials) for k, v in paired().items()},
            **{k: (*v, args.decomposition_trials) for k, v in extra().items()}}
    for name, (config, sets, trials) in todo.items():
        if args.only and name not in args.only:
            continue
        run(name, config, sets, trials, args.workers)


if __name__ == "__main__":
    main()
