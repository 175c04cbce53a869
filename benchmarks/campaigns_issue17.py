"""The dispersed campaigns of issue 17: what each ``[dispersion]`` costs each filter.

``configs/thruster_manoeuvre_dispersed.toml`` disperses the initial state, the mass
properties and, per thruster, the force scale, the misalignment, the valve delay and the
minimum impulse bit; the filters know none of it (``actuator_knowledge = "commanded"``:
the commanded pulses through the nominal geometry, the nominal mass and inertia). One
campaign per group switched on alone, one with all of them and one with none, all with the
same seeds: each item has its own random stream (``relnav.dispersion``), so a group alone
draws exactly what it draws in the "all" campaign, and the camera and drafts are the same
in every campaign. Per case and filter: the RMS over trials and ``t >= from_s`` of the
position, velocity, attitude-angle and rate error norms, its ratio to the undispersed
campaign, and the mean NEES (12 dof when consistent).

    .venv/bin/python benchmarks/campaigns_issue17.py [--trials 200] [--workers 2] [--only CASE ...]

Trial directories go to ``runs/issue17/<case>``, the table to
``docs/results/issue17/tables.md`` and ``docs/results/issue17/summary.json``.
"""

from __future__ import annotations

import argparse
import copy
import json
import sys
import time
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sim"))

from relnav.dataset import open_campaign  # noqa: E402
from relnav.montecarlo import run_campaign  # noqa: E402
from relnav.results import campaign_dir, machine_description  # noqa: E402
from relnav.scenario import scenario_from_dict  # noqa: E402

CONFIG = ROOT / "configs" / "thruster_manoeuvre_dispersed.toml"
RESULTS = ROOT / "docs" / "results" / "issue17"
RUNS = ROOT / "runs" / "issue17"
#: case -> the [dispersion] items kept (None: every item of the config)
CASES: dict[str, tuple[str, ...] | None] = {
    "none": (),
    "initial state": ("initial.r_m", "initial.v_m_s", "initial.attitude_rad", "initial.omega_b_rad_s"),
    "mass properties": ("body.mass_kg", "body.principal_moments_kg_m2", "body.principal_axes_rad"),
    "thrust scale": ("thrusters.force_scale",),
    "misalignment": ("thrusters.misalignment_rad",),
    "valve delay": ("thrusters.valve_delay_s",),
    "minimum impulse bit": ("thrusters.min_impulse_bit_n_s",),
    "all": None,
}
GROUPS = {"position": (slice(0, 3), "mm", 1e3), "velocity": (slice(3, 6), "mm/s", 1e3),
          "attitude": (slice(6, 9), "deg", 180 / np.pi), "rate": (slice(9, 12), "deg/s", 180 / np.pi)}


def case_raw(base: dict[str, Any], keep: tuple[str, ...] | None) -> dict[str, Any]:
    raw = copy.deepcopy(base)
    if keep is None:
        return raw
    disp = raw.get("dispersion", {})
    out: dict[str, Any] = {}
    for section, items in disp.items():
        kept = {k: v for k, v in items.items() if f"{section}.{k}" in keep}
        if kept:
            out[section] = kept
    raw["dispersion"] = out
    if not out:
        raw.pop("dispersion")
    return raw


def slug(case: str) -> str:
    return case.replace(" ", "_")


def case_stats(directory: Path) -> dict[str, Any]:
    ds = open_campaign(directory)
    from_s = float(ds.attrs["statistics_from_s"])
    steady = ds.time.values >= from_s
    out: dict[str, Any] = {}
    for f in ds["filter"].values:
        e = ds.error.sel(filter=f).values[:, steady, :].astype(float)
        row: dict[str, Any] = {}
        for g, (sl, unit, scale) in GROUPS.items():
            norm2 = np.sum(e[..., sl] ** 2, axis=-1)
            row[f"{g}_rms_{unit}"] = float(scale * np.sqrt(np.nanmean(norm2)))
        nees = ds.nees.sel(filter=f).values[:, steady].astype(float)
        row["mean_nees"] = float(np.nanmean(np.nanmean(nees, axis=0)))
        row["trials_diverged"] = int(ds.diverged.sel(filter=f).sum())
        out[str(f)] = row
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", nargs="*", default=None, help="cases (slugs) to run; the table uses every case on disk")
    args = ap.parse_args()
    base = tomllib.loads(CONFIG.read_text())
    RESULTS.mkdir(parents=True, exist_ok=True)
    RUNS.mkdir(parents=True, exist_ok=True)
    timings = {}
    for case, keep in CASES.items():
        if args.only is not None and slug(case) not in args.only:
            continue
        sc = scenario_from_dict(case_raw(base, keep), source=str(CONFIG.relative_to(ROOT)))
        t0 = time.perf_counter()
        with campaign_dir(RUNS / slug(case), command=f"campaigns_issue17.py {case}") as out:
            run_campaign(sc, out, args.trials, seed=args.seed, workers=args.workers, progress=True,
                         figures=case == "all", command=f"benchmarks/campaigns_issue17.py ({case})")
        timings[case] = time.perf_counter() - t0
        print(f"{case}: {args.trials} trials in {timings[case]:.1f} s", flush=True)
    stats = {case: case_stats(RUNS / slug(case)) for case in CASES if (RUNS / slug(case) / "campaign.nc").exists()}
    nominal = stats.get("none")
    lines = [f"Dispersed `thruster_manoeuvre` ({args.trials} trials per case, seeds {args.seed}..{args.seed + args.trials - 1}, "
             "the same in every case; the filters know none of the dispersions). RMS over trials and t >= 5 s of each "
             "error norm; in brackets: the ratio to the undispersed campaign. Mean NEES: 12 when consistent.", "",
             "| case | filter | position mm | velocity mm/s | attitude deg | rate deg/s | mean NEES |",
             "|---|---|---|---|---|---|---|"]
    for case, per_filter in stats.items():
        for f, row in per_filter.items():
            cells = []
            for g, (_, unit, _) in GROUPS.items():
                v = row[f"{g}_rms_{unit}"]
                ratio = "" if nominal is None or case == "none" else f" ({v / nominal[f][f'{g}_rms_{unit}']:.2f}x)"
                cells.append(f"{v:.3g}{ratio}")
            lines.append(f"| {case} | {f} | " + " | ".join(cells) + f" | {row['mean_nees']:.3g} |")
    text = "\n".join(lines) + "\n"
    (RESULTS / "tables.md").write_text(text, encoding="utf-8")
    (RESULTS / "summary.json").write_text(json.dumps({"trials": args.trials, "seed": args.seed, "cases": stats,
                                                       "seconds": timings, "machine": machine_description(),
                                                       "dispersion": base.get("dispersion")}, indent=1), encoding="utf-8")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
