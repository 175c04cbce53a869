"""What the filters did over a run or a replay: counts, and warnings when it looks wrong.

Per filter: the measurement updates made, how many the χ² gate refused, the mean NIS of the
applied updates (a refused outlier says nothing about the filter's consistency) and the
largest NIS of an update that was applied. Three warnings (each one line,
naming the filter and the numbers):

* **NIS far outside its band**: the mean NIS of ``N`` applied updates of a consistent filter lies
  in the 95 % band of a χ²(6 N) / N variable; "far outside" is below half its lower edge or
  above twice its upper edge: the measurement or process noise settings do not fit the
  data (what ``relnav replay`` cannot see otherwise, having no truth);
* **the gate refused many updates**: a consistent filter on clean data refuses about
  ``1 - gate_probability`` of them; more than :data:`GATED_FACTOR` times that (and at least
  :data:`GATED_MIN_FRACTION`) is reported;
* **an outlier went in**: an update with NIS above the χ²(6) quantile ``1 -``
  :data:`OUTLIER_TAIL` was applied (no gate, or a gate that lets it through); a consistent
  filter sees one such update in 1e9. Not for the robust MEKF (``rmekf``): its update
  down-weights such a measurement by design (its NIS is taken against the nominal R), so the
  count is kept in the table and not warned about.

The counts accumulate chunk by chunk (:meth:`FilterHealth.add`), so a streamed replay
needs no whole-log arrays.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

#: NIS degrees of freedom of a pose update.
NIS_DOF = 6
GATED_FACTOR = 3.0
GATED_MIN_FRACTION = 0.02
OUTLIER_TAIL = 1e-9


def _chi2(p: float, dof: float) -> float:
    from relnav import _relnav

    return float(_relnav.chi2_quantile(p, dof))


def mean_nis_band(updates: int, confidence: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the mean of ``updates`` χ²(6) values."""
    a = (1.0 - confidence) / 2.0
    n = max(updates, 1)
    return _chi2(a, NIS_DOF * n) / n, _chi2(1.0 - a, NIS_DOF * n) / n


@dataclass
class FilterHealth:
    """Counts of one filter's updates (module doc)."""

    kind: str
    gate_probability: float | None = None
    updates: int = 0
    gated: int = 0
    nis_sum: float = 0.0
    nis_count: int = 0
    max_applied_nis: float = -math.inf
    max_applied_t_s: float = math.nan
    outliers_applied: int = 0

    def add(self, t_s: np.ndarray, nis: np.ndarray, accepted: np.ndarray, updated: np.ndarray) -> None:
        """Count the rows of one chunk (``relnav.run_filter``'s ``nis``, ``accepted``, ``updated``)."""
        updated = np.asarray(updated, dtype=bool)
        applied = updated & np.asarray(accepted, dtype=bool)
        self.updates += int(np.sum(updated))
        self.gated += int(np.sum(updated & ~applied))
        a = applied & np.isfinite(nis)
        self.nis_sum += float(np.sum(nis[a]))
        self.nis_count += int(np.sum(a))
        if np.any(a):
            i = int(np.argmax(np.where(a, nis, -np.inf)))
            if nis[i] > self.max_applied_nis:
                self.max_applied_nis, self.max_applied_t_s = float(nis[i]), float(t_s[i])
            self.outliers_applied += int(np.sum(nis[a] > outlier_threshold()))

    @property
    def mean_nis(self) -> float:
        return self.nis_sum / self.nis_count if self.nis_count else math.nan

    def row(self) -> dict[str, Any]:
        """The summary table row."""
        lo, hi = mean_nis_band(self.nis_count)
        return {
            "filter": self.kind,
            "updates": self.updates,
            "refused_by_gate": self.gated,
            "mean_nis": self.mean_nis,
            "mean_nis_band_low": lo,
            "mean_nis_band_high": hi,
            "largest_applied_nis": self.max_applied_nis if self.nis_count else math.nan,
            "applied_outliers": self.outliers_applied,
        }

    def warnings(self, *, expect_outliers: bool = False) -> list[str]:
        """The module doc's warnings that apply (``expect_outliers``: the scenario injects
        them on purpose, so applied ones are counted but not warned about)."""
        name = self.kind.upper()
        out = []
        if self.nis_count:
            lo, hi = mean_nis_band(self.nis_count)
            m = self.mean_nis
            if m > 2 * hi or m < lo / 2:
                out.append(f"{name}: mean NIS {m:.4g} over {self.nis_count} updates is far outside its 95 % band "
                           f"{lo:.3g}..{hi:.3g} (chi-square, 6 dof): the noise settings do not fit the measurements")
        if self.updates and self.gate_probability is not None:
            expected = 1.0 - self.gate_probability
            frac = self.gated / self.updates
            if frac > max(GATED_FACTOR * expected, GATED_MIN_FRACTION):
                out.append(f"{name}: the gate refused {self.gated} of {self.updates} updates ({frac * 100:.3g} %; a "
                           f"consistent filter on clean data refuses about {expected * 100:.3g} %)")
        if self.outliers_applied and not expect_outliers and self.kind != "rmekf":
            out.append(f"{name}: {self.outliers_applied} applied update(s) had NIS above {outlier_threshold():.3g} "
                       f"(largest {self.max_applied_nis:.3g} at t = {self.max_applied_t_s:.6g} s): outliers went in"
                       + ("; set filter.gate_probability to refuse them" if self.gate_probability is None else ""))
        return out

    def line(self) -> str:
        """One line for the console."""
        lo, hi = mean_nis_band(self.nis_count)
        out = (f"{self.kind.upper()}: {self.updates} updates, {self.gated} refused by the gate, mean NIS "
               f"{self.mean_nis:.4g} (95 % band {lo:.3g}..{hi:.3g})")
        if self.outliers_applied:
            out += f", {self.outliers_applied} applied with NIS above {outlier_threshold():.3g}"
        return out


def outlier_threshold() -> float:
    """The NIS above which an applied update is called an outlier (module doc)."""
    return _chi2(1.0 - OUTLIER_TAIL, NIS_DOF)


def health_of_tracks(tracks: dict[str, Any], gate_probability: float | None) -> list[FilterHealth]:
    """:class:`FilterHealth` of each :class:`relnav.track.FilterTrack` of a run."""
    out = []
    for kind, tr in tracks.items():
        h = FilterHealth(kind, gate_probability)
        h.add(tr.t_s, tr.nis, tr.accepted, tr.updated)
        out.append(h)
    return out
