"""The figures of a campaign dataset (``campaign.nc``, :mod:`relnav.dataset`), as a GNC
engineer reads a Monte Carlo study:

* ``mc_spaghetti_<group>``: every trial's signed error, per axis and per filter (one
  column each, so neither hides the other), with the filter's mean ±3σ envelope, the
  transient shaded, thruster firings and gate refusals marked, the y axis scaled to the
  steady state (``t >= from_s``; the transient is clipped, not the steady state);
* ``mc_attitude_angle``: the attitude error as an angle ``|δθ|`` (deg) per trial, its
  RMS and the filters' 3σ of the angle;
* ``mc_mean_error``: the mean ± 1σ (across trials) of each error state, both filters
  (MEKF solid, UKF dashed): a bias shows as a mean away from 0;
* ``mc_rms_vs_sigma``: MC RMS against the filters' mean σ per state: a consistent filter's
  two curves coincide;
* ``mc_rms_groups``: the per-trial steady RMS per state, one panel per unit (no axis mixes
  m, m/s, rad and rad/s).

Every function takes the dataset and a directory and returns the paths it wrote.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from relnav.plots import COLORS, ERROR_GROUPS, LINESTYLES, _save  # noqa: E402

if TYPE_CHECKING:
    import xarray as xr

_UNIT_SCALE = {"m": (1e3, "mm"), "m/s": (1e3, "mm/s"), "rad": (180 / np.pi, "deg"), "rad/s": (180 / np.pi, "deg/s")}
MAX_SPAGHETTI = 60


def _spans(t: np.ndarray, flag: np.ndarray) -> list[tuple[float, float]]:
    """Time spans where ``flag`` holds (rows of ``t``)."""
    d = np.diff(np.r_[0, flag.astype(np.int8), 0])
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    return [(float(t[a]), float(t[b - 1]) + dt) for a, b in zip(starts, ends)]


def _mark_events(ax: Any, ds: "xr.Dataset", f: str | None, from_s: float, label: bool) -> None:
    t = ds.time.values
    ax.axvspan(t[0], from_s, color="0.92", zorder=0, label="transient (t < from_s)" if label else None)
    for i, (a, b) in enumerate(_spans(t, ds.firing.values.any(axis=0))):
        ax.axvspan(a, b, color="tab:orange", alpha=0.18, lw=0, zorder=0,
                   label="thruster firing (any trial)" if label and i == 0 else None)
    if f is not None:
        g = ds.gated.sel(filter=f).values.sum(axis=0)
        if np.any(g > 0):
            ax.plot(t[g > 0], np.zeros(int(np.sum(g > 0))), "|", color="k", ms=8,
                    label="NIS gate refused an update" if label else None)


def _steady_limit(values: list[np.ndarray], steady: np.ndarray) -> float:
    v = np.concatenate([np.abs(a[..., steady]).ravel() for a in values])
    v = v[np.isfinite(v)]
    lim = 1.15 * float(np.max(v)) if v.size else 1.0
    return lim if lim > 0 else 1.0


def spaghetti(ds: "xr.Dataset", out_dir: Path) -> list[Path]:
    t = ds.time.values
    from_s = float(ds.attrs["statistics_from_s"])
    steady = t >= from_s
    filters = [str(f) for f in ds["filter"].values]
    trials = ds.trial.values[:MAX_SPAGHETTI]
    paths = []
    for group, (names, _) in ERROR_GROUPS.items():
        unit = str(ds.state_unit.sel(state=names[0]).values)
        scale, shown = _UNIT_SCALE[unit]
        fig, axes = plt.subplots(3, len(filters), figsize=(5.2 * len(filters), 7.2), sharex=True, squeeze=False)
        for row, e in enumerate(names):
            curves = []
            for col, f in enumerate(filters):
                ax = axes[row, col]
                err = scale * ds.error.sel(filter=f, state=e, trial=trials).values.astype(float)
                sig3 = 3 * scale * np.nanmean(ds.sigma.sel(filter=f, state=e).values.astype(float), axis=0)
                curves += [err, sig3]
                _mark_events(ax, ds, f, from_s, label=(row == 0 and col == 0))
                ax.plot(t, err.T, lw=0.5, alpha=0.35, color=COLORS[f])
                ax.plot(t, sig3, "k", ls=LINESTYLES[f], lw=1.2, label="±3σ (filter, mean over trials)" if row == 0 else None)
                ax.plot(t, -sig3, "k", ls=LINESTYLES[f], lw=1.2)
                ax.set_title(f"{f.upper()}: {e}", fontsize=9)
                ax.grid(alpha=0.3)
                if col == 0:
                    ax.set_ylabel(f"{e} error ({shown})")
            lim = _steady_limit(curves, steady)
            for col in range(len(filters)):
                axes[row, col].set_ylim(-lim, lim)
        for ax in axes[-1]:
            ax.set_xlabel("time (s)")
        handles, labels = [], []
        for ax in axes[0]:
            h, lab = ax.get_legend_handles_labels()
            handles += h
            labels += lab
        fig.legend(handles, labels, loc="lower center", ncol=4, fontsize=8, frameon=False)
        fig.suptitle(f"{group} error of {len(trials)} trials (y scaled to t >= {from_s:g} s; transient clipped)")
        fig.tight_layout(rect=(0, 0.07, 1, 1))
        paths.append(_save(fig, out_dir / f"mc_spaghetti_{group}.png"))
    return paths


def attitude_angle(ds: "xr.Dataset", out_dir: Path) -> Path:
    t = ds.time.values
    from_s = float(ds.attrs["statistics_from_s"])
    steady = t >= from_s
    filters = [str(f) for f in ds["filter"].values]
    fig, axes = plt.subplots(1, len(filters), figsize=(5.2 * len(filters), 3.6), sharey=True, squeeze=False)
    deg = 180 / np.pi
    th = ["thx", "thy", "thz"]
    curves = []
    for col, f in enumerate(filters):
        ax = axes[0, col]
        e = ds.error.sel(filter=f, state=th).values.astype(float)
        angle = deg * np.linalg.norm(e, axis=-1)
        sig = ds.sigma.sel(filter=f, state=th).values.astype(float)
        sig3 = 3 * deg * np.sqrt(np.nanmean(np.sum(sig**2, axis=-1), axis=0))
        rms = deg * np.sqrt(np.nanmean(np.sum(e**2, axis=-1), axis=0))
        curves += [angle, sig3]
        _mark_events(ax, ds, f, from_s, label=col == 0)
        ax.plot(t, angle[:MAX_SPAGHETTI].T, lw=0.5, alpha=0.35, color=COLORS[f])
        ax.plot(t, rms, color="k", lw=1.4, ls=LINESTYLES[f], label="MC RMS of the angle")
        ax.plot(t, sig3, color="tab:purple", lw=1.2, ls=LINESTYLES[f], label="3 × filter σ of the angle (rss)")
        ax.set_title(f"{f.upper()}: attitude error angle |δθ|", fontsize=9)
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[0, 0].set_ylabel("|δθ| (deg)")
    axes[0, 0].set_ylim(0, _steady_limit(curves, steady))
    return _save(fig, out_dir / "mc_attitude_angle.png")


def mean_error(ds: "xr.Dataset", out_dir: Path) -> Path:
    t = ds.time.values
    from_s = float(ds.attrs["statistics_from_s"])
    steady = t >= from_s
    fig, axes = plt.subplots(4, 3, figsize=(12, 9.5), sharex=True)
    for ax, e in zip(axes.ravel(), ds.state.values):
        unit = str(ds.state_unit.sel(state=e).values)
        scale, shown = _UNIT_SCALE[unit]
        curves = []
        for f in ds["filter"].values:
            f = str(f)
            err = scale * ds.error.sel(filter=f, state=e).values.astype(float)
            m, s = np.nanmean(err, axis=0), np.nanstd(err, axis=0)
            curves += [m + s, m - s]
            ax.plot(t, m, color=COLORS[f], ls=LINESTYLES[f], lw=1.2, label=f"{f.upper()} mean")
            ax.fill_between(t, m - s, m + s, color=COLORS[f], alpha=0.15, lw=0, label=f"{f.upper()} mean ± 1σ (trials)")
        ax.axhline(0, color="k", lw=0.6)
        ax.axvspan(t[0], from_s, color="0.92", zorder=0)
        ax.set_ylim(-_steady_limit(curves, steady), _steady_limit(curves, steady))
        ax.set_title(f"{e} ({shown})", fontsize=9)
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    h, lab = axes[0, 0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle(f"mean error across {ds.sizes['trial']} trials ± 1σ of the trials (bias) — steady-state zoom")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _save(fig, out_dir / "mc_mean_error.png")


def rms_vs_sigma(ds: "xr.Dataset", out_dir: Path) -> Path:
    t = ds.time.values
    fig, axes = plt.subplots(4, 3, figsize=(12, 9.5), sharex=True)
    for ax, e in zip(axes.ravel(), ds.state.values):
        unit = str(ds.state_unit.sel(state=e).values)
        scale, shown = _UNIT_SCALE[unit]
        for f in ds["filter"].values:
            f = str(f)
            err = scale * ds.error.sel(filter=f, state=e).values.astype(float)
            sig = scale * ds.sigma.sel(filter=f, state=e).values.astype(float)
            ax.semilogy(t, np.sqrt(np.nanmean(err**2, axis=0)), color=COLORS[f], ls=LINESTYLES[f], lw=1.2,
                        label=f"{f.upper()} MC RMS")
            ax.semilogy(t, np.nanmean(sig, axis=0), color=COLORS[f], ls=LINESTYLES[f], lw=2.2, alpha=0.4,
                        label=f"{f.upper()} mean σ")
        ax.axvspan(t[0], float(ds.attrs["statistics_from_s"]), color="0.92", zorder=0)
        ax.set_title(f"{e} ({shown})", fontsize=9)
        ax.grid(alpha=0.3, which="both")
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    h, lab = axes[0, 0].get_legend_handles_labels()
    fig.legend(h, lab, loc="lower center", ncol=4, fontsize=8, frameon=False)
    fig.suptitle("MC RMS error (thin) against the filters' mean σ (thick): equal for a consistent filter")
    fig.tight_layout(rect=(0, 0.04, 1, 1))
    return _save(fig, out_dir / "mc_rms_vs_sigma.png")


def rms_groups(ds: "xr.Dataset", out_dir: Path) -> Path:
    """The per-trial steady RMS per state as box plots, one panel (one unit) per group."""
    fig, axes = plt.subplots(1, 4, figsize=(13, 3.6))
    filters = [str(f) for f in ds["filter"].values]
    for ax, (group, (names, _)) in zip(axes, ERROR_GROUPS.items()):
        unit = str(ds.state_unit.sel(state=names[0]).values)
        scale, shown = _UNIT_SCALE[unit]
        for k, f in enumerate(filters):
            data = [scale * ds.rms_steady.sel(filter=f, state=e).values for e in names]
            pos = np.arange(3) + (k - (len(filters) - 1) / 2) * 0.35
            bp = ax.boxplot(data, positions=pos, widths=0.3, patch_artist=True, showfliers=False)
            for b in bp["boxes"]:
                b.set_facecolor(COLORS[f])
                b.set_alpha(0.5)
            ax.plot([], [], "s", color=COLORS[f], alpha=0.5, label=f.upper())
        ax.set_xticks(np.arange(3), list(names))
        ax.set_ylabel(f"steady RMS ({shown})")
        ax.set_title(group, fontsize=9)
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"per-trial RMS error over t >= {float(ds.attrs['statistics_from_s']):g} s ({ds.sizes['trial']} trials)")
    return _save(fig, out_dir / "mc_rms_groups.png")


def campaign_figures(ds: "xr.Dataset", out_dir: Path) -> list[Path]:
    out_dir = Path(out_dir)
    paths = spaghetti(ds, out_dir)
    paths += [attitude_angle(ds, out_dir), mean_error(ds, out_dir), rms_vs_sigma(ds, out_dir), rms_groups(ds, out_dir)]
    return paths
