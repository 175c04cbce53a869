"""The campaigns of issue 19: the robust MEKF (``rmekf``) against the MEKF (gated and
ungated) and the UKF, paired on the same truth and measurements, and against both bounds.

For each case (``student_t``: Student-t pose noise, ν = 3; ``robust``; ``spin_x``;
``white_noise``; and ``robust_white``, the ``robust`` outliers on the ``white`` camera, the
on/off run behind the reading of ``robust``) two ``relnav montecarlo`` campaigns with the
same seeds, so the same truth and measurements (both are seeded per trial):

* ``<case>``: ``[filter] kinds = ["mekf", "ukf", "rmekf"]`` with no gate;
* ``<case>_gated``: the MEKF alone with ``gate_probability = 0.999`` (the gate is one
  ``[filter]`` setting for all kinds).

Their trial files are then combined: per-state RMS of the four (``t >= from_s`` and the
whole run), the per-trial position and attitude RMS of the robust MEKF against the better
MEKF (the one of lower mean RMS, per group) as a paired difference with its 95 % interval,
the mean NEES of the trial average, and the RMS against both bounds of the campaign (the
linear-Gaussian PCRB for the nominal R, and the PCRB of the noise simulated where finite).
Each case's combined summary goes to ``docs/results/issue19/<case>.json``, the README-ready
tables to ``docs/results/issue19/tables.md``; the trial directories to ``runs/issue19/``.

``--mixture`` runs the robust MEKF with the outlier-mixture noise model instead
(``rmekf_noise = "mixture"``) matched to the case's Type I errors (``rmekf_outlier_rate`` =
``camera.type1_rate``, ``rmekf_outlier_factor`` = ``camera.type1_variance_factor``, R an
ordinary image's covariance): campaign ``<case>_mixture``, paired with the same
``<case>_gated`` MEKF campaign, combined into ``<case>_mixture.json``; ``--outlier RATE
FACTOR`` gives the mixture other numbers than the camera's (a mismatched model, campaign
``<case>_mixture_<RATE>x<FACTOR>``).

    .venv/bin/python benchmarks/campaigns_issue19.py [--trials 500] [--only CASE ...] [--mixture [--outlier R F]]
        [--reuse-gated] [--tables]
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "sim"))

from relnav.metrics import ERROR_NAMES, STATE_NAMES, chi2_band, mean_confidence, paired_difference  # noqa: E402
from relnav.montecarlo import load_trials  # noqa: E402
from relnav.results import json_default, machine_description  # noqa: E402
from relnav.scenario import load_scenario  # noqa: E402

RESULTS = ROOT / "docs" / "results" / "issue19"
RUNS = ROOT / "runs" / "issue19"
GATE = 0.999

#: case -> (base config, the camera model to put in its place, if any)
CASES: dict[str, tuple[str, str | None]] = {
    "student_t": ("configs/student_t.toml", None),
    "robust": ("configs/robust.toml", None),
    "spin_x": ("configs/spin_x.toml", None),
    "white_noise": ("configs/white_noise.toml", None),
    "robust_white": ("configs/robust.toml", "white"),
}
FILTERS = ("mekf", "mekf_gated", "ukf", "rmekf")
GROUPS = {"position": slice(0, 3), "velocity": slice(3, 6), "attitude": slice(6, 9), "rate": slice(9, 12)}


def mixture_settings(case: str, outlier: tuple[float, float] | None = None) -> str:
    """The ``[filter]`` lines of the outlier mixture matched to the case's Type I errors (or
    with ``outlier`` = (rate, factor))."""
    base, camera_model = CASES[case]
    overrides = {"camera.model": f'"{camera_model}"'} if camera_model else None
    cam = load_scenario(ROOT / base, overrides=overrides).camera
    rate, factor = outlier if outlier else (cam.type1_rate, cam.type1_variance_factor)
    return (f'rmekf_noise = "mixture"\nrmekf_outlier_rate = {rate!r}\n'
            f"rmekf_outlier_factor = {factor!r}\nrmekf_r_is_covariance = false\n")


def run_name(case: str, mixture: bool, outlier: tuple[float, float] | None = None) -> str:
    """The ungated campaign's name: ``<case>``, ``<case>_mixture`` or ``<case>_mixture_<r>x<f>``."""
    if not mixture:
        return case
    return f"{case}_mixture" + (f"_{outlier[0]:g}x{outlier[1]:g}" if outlier else "")


def derived_config(case: str, gated: bool, mixture: bool = False, outlier: tuple[float, float] | None = None) -> Path:
    """The case's scenario file with its [filter] kinds and gate set (text edits of the base
    file, so that everything else, comments included, stays as it is); with ``mixture`` the
    robust MEKF's noise model is the Type I-matched mixture (:func:`mixture_settings`)."""
    base, camera_model = CASES[case]
    text = (ROOT / base).read_text(encoding="utf-8")
    text = re.sub(r"(?m)^gate_probability\s*=.*\n", "", text)
    if camera_model:  # (the only `model` key of these files is the camera's)
        text = re.sub(r"(?m)^model\s*=.*$", f'model = "{camera_model}"', text)
    kinds = '["mekf"]' if gated else '["mekf", "ukf", "rmekf"]'
    text = re.sub(r"(?m)^kinds\s*=.*$", f"kinds = {kinds}", text)
    if gated:
        text = text.replace("[filter]\n", f"[filter]\ngate_probability = {GATE}\n", 1)
    elif mixture:
        text = re.sub(r"(?m)^rmekf_(dof|r_is_covariance)\s*=.*\n", "", text)
        text = text.replace("[filter]\n", "[filter]\n" + mixture_settings(case, outlier), 1)
    name = f"{case}_gated" if gated else run_name(case, mixture, outlier)
    text = re.sub(r'(?m)^name\s*=\s*".*"', f'name = "{name}"', text, count=1)
    out = RUNS / "configs" / f"{name}.toml"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text, encoding="utf-8")
    return out


def montecarlo(config: Path, out: Path, trials: int, workers: int) -> dict[str, Any]:
    cmd = [str(ROOT / ".venv" / "bin" / "relnav"), "montecarlo", str(config), "--trials", str(trials), "--out", str(out),
           "--workers", str(workers), "--quiet", "--no-figures"]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"{config.name}: relnav montecarlo failed ({p.returncode}):\n{p.stderr[-3000:]}")
    print(f"{config.stem}: {trials} trials in {time.perf_counter() - t0:.0f} s", flush=True)
    return json.loads((out / "summary.json").read_text())


def group_rms(z: dict[str, np.ndarray], key: str) -> dict[str, np.ndarray]:
    """Per-trial RMS of each error group (the root of the mean of its three axes' squares)."""
    r = z[key]
    return {g: np.sqrt(np.mean(r[:, sl] ** 2, axis=1)) for g, sl in GROUPS.items()}


def combine(case: str, trials: int, name: str) -> dict[str, Any]:
    """Combine the campaign ``name`` (the ungated one) with ``<case>_gated``."""
    seeds = list(range(trials))
    a_dir, g_dir = RUNS / name, RUNS / f"{case}_gated"
    za, zg = load_trials(a_dir, seeds), load_trials(g_dir, seeds)
    summary_a = json.loads((a_dir / "summary.json").read_text())
    src = {"mekf": (za, "mekf"), "mekf_gated": (zg, "mekf"), "ukf": (za, "ukf"), "rmekf": (za, "rmekf")}
    # the same truth and measurements: the trials' valid-image and outlier counts agree
    assert np.array_equal(za["valid_images"], zg["valid_images"]) and np.array_equal(za["outliers"], zg["outliers"])
    t = za["t_s"][0]
    from_s = float(summary_a["statistics_from_s"])
    out: dict[str, Any] = {
        "case": name, "rmekf_noise": "mixture" if name != case else "student_t",
        "trials": trials, "seeds": [0, trials - 1], "statistics_from_s": from_s,
        "camera_model": summary_a["camera_model"], "gate_probability_of_mekf_gated": GATE,
        "campaigns": [str(a_dir.relative_to(ROOT)), str(g_dir.relative_to(ROOT))],
        "configs": [str((RUNS / "configs" / f"{name}.toml").relative_to(ROOT)),
                    str((RUNS / "configs" / f"{case}_gated.toml").relative_to(ROOT))],
        "machine": machine_description(), "tables": {},
    }
    tables = out["tables"]
    for window, suffix in ((f"t >= {from_s:g} s", ""), ("whole run", "_all")):
        rows = []
        for i, s in enumerate(STATE_NAMES):
            row: dict[str, Any] = {"state": f"{i + 1} {s}"}
            for f, (z, k) in src.items():
                row[f"{f}_rms"] = float(np.mean(z[f"{k}_rms13{suffix}"][:, i]))
            rows.append(row)
        tables[f"RMS per state, {window}, mean over trials"] = rows
        groups = {f: group_rms(z, f"{k}_rms12{suffix}") for f, (z, k) in src.items()}
        rows = []
        for g in GROUPS:
            best = min(("mekf", "mekf_gated"), key=lambda f: float(np.mean(groups[f][g])))
            d = paired_difference(groups["rmekf"][g], groups[best][g])
            ref = float(np.mean(groups[best][g]))
            row = {"group": g, **{f"{f}_rms": float(np.mean(groups[f][g])) for f in FILTERS},
                   "better MEKF": best, "rmekf / better MEKF": float(np.mean(groups["rmekf"][g])) / ref,
                   "rmekf - better MEKF": float(d.mean), "95% CI low": float(d.low), "95% CI high": float(d.high),
                   "relative (%)": 100 * float(d.mean) / ref, "95% CI relative (%)": [100 * float(d.low) / ref,
                                                                                   100 * float(d.high) / ref]}
            ratio = groups["rmekf"][g] / groups[best][g]
            m, lo, hi = mean_confidence(ratio)
            row["mean per-trial ratio"] = [float(m), float(lo), float(hi)]
            rows.append(row)
        tables[f"RMS per error group, {window}: the robust MEKF against the better MEKF, paired"] = rows
        # per state, against the better MEKF of the state's group
        rows = []
        best_of = {r["group"]: r["better MEKF"] for r in tables[f"RMS per error group, {window}: the robust MEKF against the better MEKF, paired"]}
        for i, e in enumerate(ERROR_NAMES):
            g = next(g for g, sl in GROUPS.items() if sl.start <= i < sl.stop)
            zb, kb = src[best_of[g]]
            d = paired_difference(za[f"rmekf_rms12{suffix}"][:, i], zb[f"{kb}_rms12{suffix}"][:, i])
            ref = float(np.mean(zb[f"{kb}_rms12{suffix}"][:, i]))
            rows.append({"error state": e, "better MEKF": best_of[g], "rmekf - better MEKF": float(d.mean),
                         "95% CI low": float(d.low), "95% CI high": float(d.high), "relative (%)": 100 * float(d.mean) / ref,
                         "95% CI relative (%)": [100 * float(d.low) / ref, 100 * float(d.high) / ref]})
        tables[f"error-state paired differences, {window}: rmekf - better MEKF"] = rows
    # consistency: the NEES of the trial average
    band = chi2_band(12, trials)
    sel_steady = t >= from_s
    cons = []
    for f, (z, k) in src.items():
        with np.errstate(all="ignore"):
            avg = np.nanmean(z[f"{k}_nees"].astype(float), axis=0)
        row = {"filter": f}
        for window, sel in ((f"t >= {from_s:g} s", sel_steady), ("whole run", np.ones(t.shape, bool))):
            a = avg[sel]
            a = a[np.isfinite(a)]
            row[f"mean NEES, {window}"] = float(np.mean(a))
            row[f"steps in band (%), {window}"] = float(100 * np.mean((a >= band[0]) & (a <= band[1])))
        row["re-initialisations"] = int(np.sum(z[f"{k}_reinit"]))
        cons.append(row)
    tables[f"consistency: NEES of the trial average (band {band[0]:.2f}..{band[1]:.2f})"] = cons
    # RMS against the bounds (the bounds of campaign A; the same truth as the gated one)
    with np.load(a_dir / "campaign.npz") as c:
        bounds = {b: c[f"pcrb_sigma_{b}"] for b in ("nominal", "simulated") if f"pcrb_sigma_{b}" in c.files}
    rms_t = {f: np.sqrt(np.nanmean(np.square(z[f"{k}_err12"].astype(float)), axis=0)) for f, (z, k) in src.items()}
    names = {"nominal": "linear-Gaussian PCRB for the nominal R", "simulated": "PCRB of the noise simulated"}
    rows = []
    for b, sig in bounds.items():
        for g, sl in GROUPS.items():
            row = {"bound": names[b], "group": g}
            ok = sel_steady & np.all(np.isfinite(sig[:, sl]), axis=1)
            bound_g = np.sqrt(np.mean(sig[ok, sl] ** 2, axis=1))
            row["sqrt bound (median)"] = float(np.median(bound_g))
            for f in FILTERS:
                row[f"{f} RMS / sqrt bound"] = float(np.median(np.sqrt(np.mean(rms_t[f][ok, sl] ** 2, axis=1)) / bound_g))
            rows.append(row)
    tables[f"RMS against the bounds, t >= {from_s:g} s (medians over the window; bounds inv(mean J) over "
           f"{min(50, trials)} truth trajectories)"] = rows
    if "simulated" not in bounds:
        out["note"] = f"camera.model = {summary_a['camera_model']!r}: the simulated noise has no finite Fisher information"
    return out


def _fmt(x: float) -> str:
    return f"{x:.3g}"


def summary_table(results: dict[str, dict[str, Any]]) -> list[str]:
    """One row per case and group (position, attitude): the four RMS, the robust MEKF against
    the better MEKF, its RMS over both bounds, and the NEES."""
    lines = ["| case | group | MEKF | MEKF gated | UKF | rmekf | rmekf vs better MEKF (95 % CI) | rmekf / √bound: nominal, simulated | NEES: MEKF, gated, UKF, rmekf |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for case, r in results.items():
        w = f"t >= {r['statistics_from_s']:g} s"
        g = {row["group"]: row for row in r["tables"][f"RMS per error group, {w}: the robust MEKF against the better MEKF, paired"]}
        cons = {c["filter"]: c[f"mean NEES, {w}"] for c in next(v for k, v in r["tables"].items() if k.startswith("consistency"))}
        bt = next((v for k, v in r["tables"].items() if k.startswith("RMS against the bounds")), [])
        for grp in ("position", "attitude"):
            row = g[grp]
            lo, hi = row["95% CI relative (%)"]
            b = {x["bound"].split()[0]: x["rmekf RMS / sqrt bound"] for x in bt if x["group"] == grp}
            bounds = f"{b.get('linear-Gaussian', float('nan')):.2f}, " + (f"{b['PCRB']:.2f}" if "PCRB" in b else "not finite")
            nees = ", ".join(f"{cons[f]:.2f}" for f in FILTERS) if grp == "position" else ""
            lines.append(f"| {case if grp == 'position' else ''} | {grp} | {_fmt(row['mekf_rms'])} | {_fmt(row['mekf_gated_rms'])} | "
                         f"{_fmt(row['ukf_rms'])} | {_fmt(row['rmekf_rms'])} | {row['rmekf / better MEKF']:.3f}× "
                         f"{'gated' if row['better MEKF'] == 'mekf_gated' else 'ungated'} ({row['relative (%)']:+.1f} % "
                         f"[{lo:+.1f}, {hi:+.1f}]) | {bounds} | {nees} |")
    return lines


def markdown(results: dict[str, dict[str, Any]]) -> str:
    n = next(iter(results.values()))["trials"] if results else 0
    # the final settings: the noise model matched to each case (the Type I mixture where a run
    # with it exists, the Student-t of configs/student_t.toml for student_t)
    picked = [results.get(f"{c}_mixture", results.get(c)) for c in CASES]
    final = {r["case"]: r for r in picked if r is not None}
    lines: list[str] = []
    if any(c.endswith("_mixture") for c in results):
        lines += [f"## Final settings ({n} paired trials per case, t >= 5 s): the robust MEKF's noise model matched "
                  "to the case's noise (rows `*_mixture`: the Type I mixture, rate and factor the camera's; "
                  "`student_t`: Student-t, ν = 3, R the covariance)", "", *summary_table(final), ""]
    lines += [f"## Summary, all runs ({n} paired trials per case, t >= 5 s; RMS in m and rad, per-trial RMS of the "
              "group's three axes, mean over trials; rows without `_mixture`: the Student-t model, ν = 20 and R "
              "the scale except on student_t)", "", *summary_table(results), "", "## Per case", ""]
    for case, r in results.items():
        n = r["trials"]
        w = f"t >= {r['statistics_from_s']:g} s"
        g = r["tables"][f"RMS per error group, {w}: the robust MEKF against the better MEKF, paired"]
        lines += [f"### {case} ({r['camera_model']} camera, {n} paired trials, {w})", "",
                  "| group | MEKF | MEKF gated | UKF | rmekf | rmekf / better MEKF | rmekf − better MEKF (95 % CI) |",
                  "| --- | --- | --- | --- | --- | --- | --- |"]
        for row in g:
            lo, hi = row["95% CI relative (%)"]
            lines.append(f"| {row['group']} | {_fmt(row['mekf_rms'])} | {_fmt(row['mekf_gated_rms'])} | {_fmt(row['ukf_rms'])} | "
                         f"{_fmt(row['rmekf_rms'])} | {row['rmekf / better MEKF']:.3f} ({row['better MEKF']}) | "
                         f"{row['relative (%)']:+.1f} % [{lo:+.1f}, {hi:+.1f}] |")
        per_state = r["tables"][f"RMS per state, {w}, mean over trials"]
        diffs = {d["error state"]: d for d in r["tables"][f"error-state paired differences, {w}: rmekf - better MEKF"]}
        lines += ["", "| state | MEKF | MEKF gated | UKF | rmekf | error state: rmekf − better MEKF (95 % CI) |",
                  "| --- | --- | --- | --- | --- | --- |"]
        errs = list(diffs)
        for i, row in enumerate(per_state):
            # states 1–13 (the quaternion's four), error states 1–12 beside the matching ones
            e = errs[i if i < 6 else i - 1] if i != 6 else None
            d = diffs[e] if e is not None else None
            dtxt = ""
            if d is not None:
                lo, hi = d["95% CI relative (%)"]
                dtxt = f"{e}: {d['relative (%)']:+.1f} % [{lo:+.1f}, {hi:+.1f}]"
            lines.append(f"| {row['state']} | {_fmt(row['mekf_rms'])} | {_fmt(row['mekf_gated_rms'])} | {_fmt(row['ukf_rms'])} | "
                         f"{_fmt(row['rmekf_rms'])} | {dtxt} |")
        cons = next(v for k, v in r["tables"].items() if k.startswith("consistency"))
        band = next(k for k in r["tables"] if k.startswith("consistency")).split("(band ")[1].rstrip(")")
        lines += ["", f"Mean NEES ({w}; band {band}): " + ", ".join(
            f"{c['filter']} {c[f'mean NEES, {w}']:.2f}" for c in cons) + "."]
        bt = next((v for k, v in r["tables"].items() if k.startswith("RMS against the bounds")), [])
        if bt:
            lines += ["", "| bound | group | √bound | MEKF | MEKF gated | UKF | rmekf |", "| --- | --- | --- | --- | --- | --- | --- |"]
            for row in bt:
                if row["group"] not in ("position", "attitude"):
                    continue
                lines.append(f"| {row['bound']} | {row['group']} | {_fmt(row['sqrt bound (median)'])} | "
                             + " | ".join(f"{row[f'{f} RMS / sqrt bound']:.3f}" for f in FILTERS) + " |")
        if "note" in r:
            lines += ["", r["note"] + "."]
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--only", nargs="*", help="cases to run (default: all)")
    ap.add_argument("--tables", action="store_true", help="only rebuild the tables from the kept summaries")
    ap.add_argument("--combine", action="store_true", help="only combine the existing campaigns' trial files again")
    ap.add_argument("--mixture", action="store_true", help="the robust MEKF with the Type I-matched mixture noise model")
    ap.add_argument("--outlier", nargs=2, type=float, metavar=("RATE", "FACTOR"),
                    help="with --mixture: the mixture's rate and factor instead of the camera's")
    ap.add_argument("--reuse-gated", action="store_true", help="do not rerun an existing <case>_gated campaign")
    args = ap.parse_args()
    RESULTS.mkdir(parents=True, exist_ok=True)
    cases = [c for c in CASES if not args.only or c in args.only]
    outlier = tuple(args.outlier) if args.outlier else None
    if not args.tables:
        for case in cases:
            for gated in (False, True):
                cfg = derived_config(case, gated, args.mixture, outlier)
                reuse = gated and args.reuse_gated and (RUNS / cfg.stem / "summary.json").exists()
                if not args.combine and not reuse:
                    montecarlo(cfg, RUNS / cfg.stem, args.trials, args.workers)
            res = combine(case, args.trials, run_name(case, args.mixture, outlier))
            (RESULTS / f"{res['case']}.json").write_text(json.dumps(res, indent=1, default=json_default), encoding="utf-8")
    names = [n for c in CASES for n in (c, f"{c}_mixture", *sorted(p.stem for p in RESULTS.glob(f"{c}_mixture_*.json")))]
    results = {c: json.loads((RESULTS / f"{c}.json").read_text()) for c in names if (RESULTS / f"{c}.json").exists()}
    text = markdown(results)
    (RESULTS / "tables.md").write_text(text, encoding="utf-8")
    print(text)


if __name__ == "__main__":
    main()
