"""Trial-to-trial dispersions of a Monte Carlo campaign (``[dispersion]``).

A scenario describes the *nominal* target. ``[dispersion]`` says how the truth of each
trial departs from it: initial state, mass properties and, per thruster, force scale,
misalignment, valve delay and minimum impulse bit. Only the truth (MuJoCo) sees the
dispersed values; the filters keep the nominal ones unless ``[filter]`` says otherwise
(``actuator_knowledge``, ``mass_kg``, ``inertia_kg_m2``), which is what makes actuator and
mass-property errors studiable.

Every item is one inline table, either ``{ sigma = S }`` (normal, mean ``mean``, default 0,
truncated at ±3 σ by redrawing) or ``{ range = [LO, HI] }`` (uniform); ``sigma`` may be one
number or one per component (3 for vectors, one per thruster for thruster items). Units and
meanings (``docs/configuration.md``):

==============================  =========  ===============================================
key                             unit       what is drawn (added to the nominal value)
==============================  =========  ===============================================
``initial.r_m``                 m          position offset, observer axes (3)
``initial.v_m_s``               m/s        velocity offset, observer axes (3)
``initial.attitude_rad``        rad        rotation vector δθ, ``q = q0 ⊗ exp(δθ)`` (3)
``initial.omega_b_rad_s``       rad/s      body-rate offset (3)
``body.mass_kg``                kg         mass offset (1)
``body.principal_moments_kg_m2`` kg m^2    offsets of the principal moments, smallest
                                           first (3)
``body.principal_axes_rad``     rad        rotation vector turning the principal axes (3)
``thrusters.force_scale``       1          relative force error: ``F = F0 (1 + d)`` (per
                                           thruster)
``thrusters.misalignment_rad``  rad        two tilts of the push direction about two axes
                                           perpendicular to it (per thruster, 2)
``thrusters.valve_delay_s``     s          opening and closing delay of each pulse (per
                                           thruster, >= 0)
``thrusters.min_impulse_bit_n_s`` N s      a pulse of smaller impulse ``F0 t`` does not
                                           fire at all (per thruster, >= 0)
==============================  =========  ===============================================

Reproducibility: trial ``seed``'s draws of item ``name`` come from
``default_rng(SeedSequence(seed, spawn_key=(DISPERSION_STREAM, crc32(name))))``. Every item
has its own stream, independent of the camera's and the drafts' streams of the same seed
and of which other items are on, so "one dispersion alone" and "all together" campaigns
with the same seeds see exactly the same draws of each item; and a trial's draws depend
only on its seed (campaign seed + trial index), so a campaign stays resumable.
"""

from __future__ import annotations

import zlib
from dataclasses import dataclass
from typing import Any

import numpy as np

from relnav.config_table import ConfigError, Table

#: spawn key of the dispersion streams (see the module doc)
DISPERSION_STREAM = 0xD15BE7
#: Gaussian draws are truncated at this many σ (redrawn beyond)
TRUNCATE_SIGMA = 3.0


@dataclass(frozen=True)
class ItemSpec:
    """What one dispersion item is: its key, unit and per-draw shape."""

    section: str
    name: str
    unit: str
    #: components of one draw; for thruster items, per thruster (``n x width``)
    width: int
    per_thruster: bool = False
    nonnegative: bool = False

    @property
    def key(self) -> str:
        return f"{self.section}.{self.name}"


ITEMS: tuple[ItemSpec, ...] = (
    ItemSpec("initial", "r_m", "m", 3),
    ItemSpec("initial", "v_m_s", "m/s", 3),
    ItemSpec("initial", "attitude_rad", "rad", 3),
    ItemSpec("initial", "omega_b_rad_s", "rad/s", 3),
    ItemSpec("body", "mass_kg", "kg", 1),
    ItemSpec("body", "principal_moments_kg_m2", "kg m^2", 3),
    ItemSpec("body", "principal_axes_rad", "rad", 3),
    ItemSpec("thrusters", "force_scale", "", 1, per_thruster=True),
    ItemSpec("thrusters", "misalignment_rad", "rad", 2, per_thruster=True),
    ItemSpec("thrusters", "valve_delay_s", "s", 1, per_thruster=True, nonnegative=True),
    ItemSpec("thrusters", "min_impulse_bit_n_s", "N s", 1, per_thruster=True, nonnegative=True),
)
ITEM_KEYS = tuple(s.key for s in ITEMS)


@dataclass(frozen=True)
class Spread:
    """One item's law: normal (``sigma``, truncated) or uniform (``low``, ``high``)."""

    spec: ItemSpec
    law: str  # "normal" or "uniform"
    mean: np.ndarray
    sigma: np.ndarray
    low: float
    high: float

    def shape(self, n_thrusters: int) -> tuple[int, ...]:
        return (n_thrusters, self.spec.width) if self.spec.per_thruster else (self.spec.width,)

    def lowest(self) -> np.ndarray:
        """The smallest value a draw can take, per component."""
        if self.law == "uniform":
            return np.asarray(self.low)
        return self.mean - TRUNCATE_SIGMA * self.sigma

    def extremes(self) -> tuple[np.ndarray, np.ndarray]:
        if self.law == "uniform":
            return np.asarray(self.low), np.asarray(self.high)
        return self.mean - TRUNCATE_SIGMA * self.sigma, self.mean + TRUNCATE_SIGMA * self.sigma

    def draw(self, seed: int, n_thrusters: int) -> np.ndarray:
        rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(DISPERSION_STREAM, stream_id(self.spec.key))))
        shape = self.shape(n_thrusters)
        if self.law == "uniform":
            return rng.uniform(self.low, self.high, size=shape)
        z = rng.standard_normal(shape)
        while True:
            out = np.abs(z) > TRUNCATE_SIGMA
            if not np.any(out):
                break
            z[out] = rng.standard_normal(int(np.sum(out)))
        return self.mean + self.sigma * z


def stream_id(key: str) -> int:
    """The stream of item ``key`` (stable across versions and platforms)."""
    return zlib.crc32(key.encode("utf-8"))


@dataclass(frozen=True)
class Dispersion:
    """The validated ``[dispersion]`` table: the items that are on."""

    spreads: dict[str, Spread]

    @property
    def active(self) -> bool:
        return bool(self.spreads)

    @staticmethod
    def none() -> "Dispersion":
        return Dispersion({})

    @staticmethod
    def read(t: Table, n_thrusters: int) -> "Dispersion":
        spreads: dict[str, Spread] = {}
        for section in ("initial", "body", "thrusters"):
            st = t.table(section)
            for spec in ITEMS:
                if spec.section != section or spec.name not in st._data:
                    continue
                spreads[spec.key] = _read_spread(st.table(spec.name), spec, n_thrusters)
            st.finish()
        t.finish()
        return Dispersion(spreads)


def _read_spread(it: Table, spec: ItemSpec, n_thrusters: int) -> Spread:
    unit = spec.unit or "(dimensionless)"
    has_sigma, has_range = "sigma" in it._data, "range" in it._data
    if has_sigma == has_range:
        raise ConfigError(f"{it.source}: {it.path}: expected exactly one of sigma = S or range = [LO, HI] "
                          f"(in {unit})")
    comps = n_thrusters if spec.per_thruster else spec.width
    if has_range:
        r = it.array("range", (2,), unit=unit)
        if not r[0] < r[1]:
            raise it.fail("range", r.tolist(), f"[LO, HI] with LO < HI, in {unit}")
        it.finish()
        if spec.nonnegative and r[0] < 0:
            raise it.fail("range", r.tolist(), f"a range of non-negative values (LO >= 0), in {unit}")
        return Spread(spec, "uniform", np.zeros(()), np.zeros(()), float(r[0]), float(r[1]))
    raw = it._data["sigma"]
    if isinstance(raw, list):
        sig = it.array("sigma", (comps,), unit=unit, nonnegative=True)
    else:
        sig = np.asarray(it.number("sigma", unit=unit, min=0.0))
    mean = np.asarray(it.number("mean", 0.0, unit=unit))
    it.finish()
    if not np.any(sig > 0):
        raise it.fail("sigma", raw, f"a positive standard deviation in {unit} (remove the item to switch it off)")
    if spec.per_thruster and sig.ndim == 1:
        sig = sig[:, None]  # one per thruster, the same for each component
    if spec.nonnegative and np.any(mean - TRUNCATE_SIGMA * sig < 0):
        raise it.fail("sigma", raw, f"draws that stay >= 0: mean - {TRUNCATE_SIGMA:g} sigma >= 0 (mean = {float(mean):g} "
                      f"{unit}; draws are truncated at {TRUNCATE_SIGMA:g} sigma); or use range = [LO, HI]")
    return Spread(spec, "normal", mean, sig, 0.0, 0.0)


def check_body(d: Dispersion, mass_kg: float, inertia_kg_m2: np.ndarray, source: str, min_mass_kg: float,
               min_inertia_kg_m2: float) -> None:
    """Refuse a dispersion that can draw an impossible body from the nominal ``mass_kg``
    and ``inertia_kg_m2`` (every draw must compile): mass below ``min_mass_kg``, a
    principal moment below ``min_inertia_kg_m2`` or one breaking ``I1 + I2 >= I3``."""

    if "body.mass_kg" in d.spreads:
        low = float(np.min(d.spreads["body.mass_kg"].lowest())) + mass_kg
        if low < min_mass_kg:
            raise ConfigError(f"{source}: dispersion.body.mass_kg: can draw a mass of {low:g} kg "
                              f"(nominal {mass_kg:g} kg): expected a spread that keeps the mass positive")
    if "body.principal_moments_kg_m2" in d.spreads:
        lo, hi = d.spreads["body.principal_moments_kg_m2"].extremes()
        eig = np.linalg.eigvalsh(0.5 * (inertia_kg_m2 + inertia_kg_m2.T))
        lo3, hi3 = np.broadcast_to(lo, (3,)), np.broadcast_to(hi, (3,))
        for corner in range(8):
            pick = [(corner >> i) & 1 for i in range(3)]
            m = np.sort(eig + np.where(pick, hi3, lo3))
            if m[0] < min_inertia_kg_m2 or m[0] + m[1] < m[2] * (1 - 1e-9):
                raise ConfigError(
                    f"{source}: dispersion.body.principal_moments_kg_m2: can draw principal moments "
                    f"{m.tolist()} kg m^2 (nominal {eig.tolist()}): expected a spread that keeps them positive and "
                    "I1 + I2 >= I3 (Gaussian draws reach 3 sigma)")


@dataclass(frozen=True)
class TrialDraws:
    """One trial's draws (item key → array of the item's shape): the trial's truth."""

    seed: int
    values: dict[str, np.ndarray]


def draw(d: Dispersion, seed: int, n_thrusters: int) -> TrialDraws:
    """The draws of trial ``seed`` (see the module doc for the streams)."""
    return TrialDraws(int(seed), {k: s.draw(seed, n_thrusters) for k, s in d.spreads.items()})


def zero_draws(n_thrusters: int) -> dict[str, np.ndarray]:
    """Every item's zero draw (what an undispersed trial records)."""
    return {s.key: np.zeros((n_thrusters, s.width) if s.per_thruster else (s.width,)) for s in ITEMS}


def describe(d: Dispersion) -> list[dict[str, Any]]:
    """One row per item that is on (for summaries and the dataset's attributes)."""
    rows = []
    for k, s in d.spreads.items():
        row: dict[str, Any] = {"item": k, "unit": s.spec.unit, "law": s.law}
        if s.law == "uniform":
            row["range"] = [s.low, s.high]
        else:
            row["sigma"] = s.sigma.tolist()
            row["mean"] = float(s.mean)
        rows.append(row)
    return rows
