"""Figures of a run and of a Monte Carlo campaign (matplotlib, written as PNG files).

Single run (the paper's figures 7–13): tracking per state group (truth, measurement, MEKF,
UKF), estimation errors with ±3σ bounds, MEKF − UKF differences, NIS against its χ² band.
Campaign (fig. 15 and beyond): RMS error per state 1–13 with confidence intervals, average
NEES and NIS with their χ² bands, RMS error against the posterior Cramér–Rao bound.

Every function takes plain arrays or the run table (``docs/data-format.md``) and returns
the path it wrote; nothing here computes an estimate.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.axes import Axes  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from scipy import stats  # noqa: E402

from relnav.metrics import ERROR_NAMES, STATE_NAMES  # noqa: E402

FILTERS = ("mekf", "ukf")
COLORS = {"truth": "k", "meas": "0.6", "mekf": "tab:red", "ukf": "tab:blue", "rmekf": "tab:green", "prop": "tab:green"}
#: the filters' line styles: the MEKF is never drawn exactly under the UKF
LINESTYLES = {"mekf": "-", "ukf": "--", "rmekf": "-."}
GROUPS = {
    "position": (("rx", "ry", "rz"), "position (m)"),
    "velocity": (("vx", "vy", "vz"), "velocity (m/s)"),
    "quaternion": (("qw", "qx", "qy", "qz"), "quaternion (-)"),
    "rate": (("wx", "wy", "wz"), "body rate (rad/s)"),
}
ERROR_GROUPS = {
    "position": (("rx", "ry", "rz"), "position error (m)"),
    "velocity": (("vx", "vy", "vz"), "velocity error (m/s)"),
    "attitude": (("thx", "thy", "thz"), "attitude error δθ (rad)"),
    "rate": (("wx", "wy", "wz"), "body-rate error (rad/s)"),
}


def _save(fig: Figure, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _save_stack(fig: Figure, axes: Sequence[Axes], title: str, path: Path, *, legend_cols: int) -> Path:
    """A group's panels stacked over one time axis: the legend on the top panel, the time
    label under the bottom one, ``title`` over them; saved to ``path`` (:func:`_save`)."""
    axes[0].legend(loc="best", fontsize=8, ncol=legend_cols)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    return _save(fig, path)


def tracking(table: Mapping[str, np.ndarray], out_dir: Path, *, has_truth: bool = True) -> list[Path]:
    """Figures 7–10: each state of a group against time."""
    t = np.asarray(table["t_s"])
    paths = []
    for group, (names, ylabel) in GROUPS.items():
        fig, axes = plt.subplots(len(names), 1, figsize=(8, 2.1 * len(names)), sharex=True)
        for ax, s in zip(axes, names):
            meas = np.asarray(table[f"meas_{s}"])
            ok = np.isfinite(meas)
            if np.any(ok):  # no measurement of velocity or rate: no (phantom) legend entry
                ax.plot(t[ok], meas[ok], ".", ms=2, color=COLORS["meas"], label="measurement")
            if has_truth:
                ax.plot(t, table[f"truth_{s}"], "-", lw=1.6, color=COLORS["truth"], label="truth")
            for f in FILTERS:
                ax.plot(t, table[f"{f}_{s}"], ls=LINESTYLES[f], lw=1.0, color=COLORS[f], label=f.upper())
            ax.set_ylabel(f"{s}\n{ylabel}")
            ax.grid(alpha=0.3)
        paths.append(_save_stack(fig, axes, f"{group}: tracking", out_dir / f"tracking_{group}.png", legend_cols=4))
    return paths


def errors(table: Mapping[str, np.ndarray], out_dir: Path) -> list[Path]:
    """Figures 11–13: estimation error per error state with the filter's ±3σ bound."""
    t = np.asarray(table["t_s"])
    paths = []
    for group, (names, ylabel) in ERROR_GROUPS.items():
        fig, axes = plt.subplots(3, 1, figsize=(8, 6.3), sharex=True)
        for ax, e in zip(axes, names):
            mark_events(ax, table)
            for f in FILTERS:
                err = np.asarray(table[f"{f}_err_{e}"])
                sig = np.asarray(table[f"{f}_sig_{e}"])
                ax.plot(t, err, ls=LINESTYLES[f], lw=1.0, color=COLORS[f], label=f"{f.upper()} error")
                ax.plot(t, 3 * sig, ":", lw=0.9, color=COLORS[f], label=f"{f.upper()} ±3σ")
                ax.plot(t, -3 * sig, ":", lw=0.9, color=COLORS[f])
            lim = _robust_limit([np.asarray(table[f"{f}_err_{e}"]) for f in FILTERS])
            ax.set_ylim(-lim, lim)
            ax.set_ylabel(f"{e}\n{ylabel}")
            ax.grid(alpha=0.3)
        paths.append(_save_stack(fig, axes, f"{group}: estimation error and ±3σ", out_dir / f"errors_{group}.png",
                                 legend_cols=2))
    return paths


def mark_events(ax: Axes, table: Mapping[str, np.ndarray]) -> None:
    """Shade the steps a thruster was open and tick the updates a gate refused (when the
    run table has those columns)."""
    t = np.asarray(table["t_s"])
    on_cols = [c for c in table if c.startswith("thruster_") and c.endswith("_on")]
    if on_cols:
        firing = np.nan_to_num(np.vstack([np.asarray(table[c]) for c in on_cols])).max(axis=0) > 0
        d = np.diff(np.r_[0, firing.astype(np.int8), 0])
        dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
        for i, (a, b) in enumerate(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1))):
            ax.axvspan(t[a], t[b - 1] + dt, color="tab:orange", alpha=0.15, lw=0, zorder=0,
                       label="thruster firing" if i == 0 else None)
    for f in FILTERS:
        acc = table.get(f"{f}_accepted")
        if acc is not None:
            refused = np.asarray(acc) == 0
            if np.any(refused):
                ax.plot(t[refused], np.zeros(int(np.sum(refused))), "|", ms=7, color=COLORS[f],
                        label=f"{f.upper()} update refused by the gate")


def _robust_limit(series: Sequence[np.ndarray]) -> float:
    """A y-limit that shows the converged behaviour rather than the first transient."""
    v = np.concatenate([np.abs(s[np.isfinite(s)]) for s in series])
    if v.size == 0:
        return 1.0
    lim = 3.0 * float(np.percentile(v, 99))
    return lim if lim > 0 else 1.0


def filter_difference(table: Mapping[str, np.ndarray], out_dir: Path) -> Path:
    """MEKF − UKF for each of the 13 states (the paper's hardware figures 28–31)."""
    t = np.asarray(table["t_s"])
    fig, axes = plt.subplots(5, 3, figsize=(11, 10), sharex=True)
    flat = axes.ravel()
    for ax, s in zip(flat, STATE_NAMES):
        d = np.asarray(table[f"mekf_{s}"]) - np.asarray(table[f"ukf_{s}"])
        ax.plot(t, d, lw=0.9, color="tab:purple")
        lim = _robust_limit([d])
        ax.set_ylim(-lim, lim)
        ax.set_title(f"{s}: MEKF − UKF", fontsize=9)
        ax.grid(alpha=0.3)
    for ax in flat[len(STATE_NAMES):]:
        ax.axis("off")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("MEKF − UKF (units of each state: m, m/s, -, rad/s)")
    return _save(fig, out_dir / "mekf_minus_ukf.png")


def nis_single(table: Mapping[str, np.ndarray], out_dir: Path, dof: int = 6) -> Path:
    """NIS per update with the per-update 95 % χ²(6) interval."""
    t = np.asarray(table["t_s"])
    fig, ax = plt.subplots(figsize=(8, 3.2))
    for f in FILTERS:
        nis = np.asarray(table[f"{f}_nis"])
        ok = np.isfinite(nis)
        ax.semilogy(t[ok], nis[ok], "." if f == "mekf" else "x", ms=2.5, color=COLORS[f], label=f"{f.upper()} NIS")
    lo, hi = float(stats.chi2.ppf(0.025, dof)), float(stats.chi2.ppf(0.975, dof))
    ax.axhline(lo, color="k", ls="--", lw=0.8)
    ax.axhline(hi, color="k", ls="--", lw=0.8, label=f"χ²({dof}) 95 %")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NIS (-)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, out_dir / "nis.png")


def nees_single(table: Mapping[str, np.ndarray], out_dir: Path, dof: int = 12) -> Path:
    """NEES per step against its per-step 95 % χ²(12) interval, firings shaded."""
    t = np.asarray(table["t_s"])
    fig, ax = plt.subplots(figsize=(8, 3.2))
    mark_events(ax, table)
    for f in FILTERS:
        nees = np.asarray(table[f"{f}_nees"])
        ok = np.isfinite(nees)
        ax.semilogy(t[ok], nees[ok], ls=LINESTYLES[f], lw=0.9, color=COLORS[f], label=f"{f.upper()} NEES")
    lo, hi = float(stats.chi2.ppf(0.025, dof)), float(stats.chi2.ppf(0.975, dof))
    ax.axhspan(lo, hi, color="0.85", zorder=0, label=f"χ²({dof}) 95 %")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("NEES (-)")
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, out_dir / "nees.png")


def run_figures(table: Mapping[str, np.ndarray], out_dir: Path, *, has_truth: bool = True) -> list[Path]:
    """Every single-run figure; with no truth (replay), only tracking, difference and NIS."""
    out_dir = Path(out_dir)
    paths = tracking(table, out_dir, has_truth=has_truth)
    if has_truth:
        paths += errors(table, out_dir)
        paths.append(nees_single(table, out_dir))
    paths.append(filter_difference(table, out_dir))
    paths.append(nis_single(table, out_dir))
    return paths


# ---------------------------------------------------------------------------------------
# Campaign figures
# ---------------------------------------------------------------------------------------


def mc_rms_per_state(
    rms_mean: Mapping[str, np.ndarray], rms_low: Mapping[str, np.ndarray], rms_high: Mapping[str, np.ndarray], out_dir: Path
) -> Path:
    """Fig. 15: RMS error per state 1–13 for both filters with 95 % intervals, one panel per
    unit (m, m/s, quaternion, rad/s): no axis mixes units."""
    fig, axes = plt.subplots(1, 4, figsize=(12, 3.8))
    for ax, (group, (names, ylabel)) in zip(axes, GROUPS.items()):
        idx = np.array([STATE_NAMES.index(n) for n in names])
        for k, f in enumerate(FILTERS):
            m = np.asarray(rms_mean[f])[idx]
            err = np.vstack([m - np.asarray(rms_low[f])[idx], np.asarray(rms_high[f])[idx] - m])
            ax.bar(np.arange(len(idx)) + (k - 0.5) * 0.38, m, width=0.38, color=COLORS[f], yerr=err, capsize=2,
                   label=f.upper(), hatch="" if f == "mekf" else "//")
        ax.set_xticks(np.arange(len(idx)), [f"{i + 1}\n{STATE_NAMES[i]}" for i in idx], fontsize=8)
        ax.set_ylabel(f"RMS {ylabel}")
        ax.set_title(group, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8)
    fig.suptitle("Monte Carlo RMS error per state (95 % CI of the mean)")
    return _save(fig, out_dir / "mc_rms_per_state.png")


def mc_consistency(
    t: np.ndarray,
    averages: Mapping[str, np.ndarray],
    band: tuple[float, float],
    out_dir: Path,
    *,
    name: str,
    dof: int,
) -> Path:
    """Average NEES or NIS over the campaign against its χ² band."""
    fig, ax = plt.subplots(figsize=(8, 3.5))
    for f in FILTERS:
        a = np.asarray(averages[f])
        ok = np.isfinite(a)
        ax.semilogy(t[ok], a[ok], lw=1.0, ls=LINESTYLES[f], color=COLORS[f], label=f"{f.upper()} average {name}")
    ax.axhspan(band[0], band[1], color="0.85", label=f"95 % band, χ²({dof}) average")
    ax.axhline(dof, color="k", lw=0.6)
    ax.set_xlabel("time (s)")
    ax.set_ylabel(f"average {name} (-)")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, out_dir / f"mc_{name.lower()}.png")


def mc_pcrb(t: np.ndarray, rms_err: Mapping[str, np.ndarray], pcrb_sigma: np.ndarray, out_dir: Path) -> Path:
    """RMS error per error-state group (norm over its axes) against √PCRB."""
    fig, axes = plt.subplots(2, 2, figsize=(10, 6), sharex=True)
    for ax, (group, (names, ylabel)) in zip(axes.ravel(), ERROR_GROUPS.items()):
        cols = [ERROR_NAMES.index(n) for n in names]
        for f in FILTERS:
            ax.semilogy(t, np.sqrt(np.sum(np.square(rms_err[f][:, cols]), axis=1)), lw=1.0, ls=LINESTYLES[f], color=COLORS[f],
                        label=f"{f.upper()} RMS")
        ax.semilogy(t, np.sqrt(np.sum(np.square(pcrb_sigma[:, cols]), axis=1)), "k--", lw=1.0, label="√PCRB (linear-Gaussian, nominal R)")
        ax.set_ylabel(ylabel)
        ax.set_title(group, fontsize=9)
        ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    fig.suptitle("RMS error against the posterior Cramér–Rao bound")
    return _save(fig, out_dir / "mc_pcrb.png")
