"""Scenario files: TOML in, typed and validated objects out.

A scenario file has one table per subsystem (``[scenario]``, ``[body]``, ``[initial]``, ...).
Every key, its unit and its default is documented in ``docs/configuration.md``. Loading is
strict: an unknown key, a value of the wrong type, unit or shape, or a physically impossible
value raises :class:`ConfigError` with one message naming the file, the dotted key, the
value found and what was expected. Nothing is written while loading.

Overrides (``relnav run --set camera.rate_hz=30``) are applied to the raw tables before
validation, so they are checked exactly like values from the file.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np


class ConfigError(ValueError):
    """A scenario file or override is invalid. The message names the key and the value."""


class Table:
    """Read one TOML table with key-path error messages; :meth:`finish` rejects leftovers.

    Each accessor pops its key, so that after all accessors ran, whatever is left in the
    table is unknown and an error.
    """

    def __init__(self, data: Mapping[str, Any], path: str, source: str) -> None:
        if not isinstance(data, Mapping):
            raise ConfigError(f"{source}: [{path}] must be a table, got {data!r}")
        self._data = dict(data)
        self.path = path
        self.source = source

    # -- error helpers -------------------------------------------------------------------
    def key(self, name: str) -> str:
        return f"{self.path}.{name}" if self.path else name

    def fail(self, name: str, value: Any, expected: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.key(name)} = {value!r}: expected {expected}")

    def _take(self, name: str, default: Any) -> Any:
        if name in self._data:
            return self._data.pop(name)
        if default is _REQUIRED:
            raise ConfigError(f"{self.source}: missing required key {self.key(name)}")
        return default

    # -- accessors -----------------------------------------------------------------------
    def float(
        self,
        name: str,
        default: Any = None,
        *,
        unit: str = "",
        min: float | None = None,
        max: float | None = None,
        positive: bool = False,
    ) -> float:
        value = self._take(name, _REQUIRED if default is None else default)
        what = f"a number{' in ' + unit if unit else ''}"
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.fail(name, value, what)
        v = float(value)
        if not math.isfinite(v):
            raise self.fail(name, value, f"a finite number{' in ' + unit if unit else ''}")
        if positive and v <= 0.0:
            raise self.fail(name, value, f"a positive number{' in ' + unit if unit else ''}")
        if min is not None and v < min:
            raise self.fail(name, value, f"a number >= {min}{' ' + unit if unit else ''}")
        if max is not None and v > max:
            raise self.fail(name, value, f"a number <= {max}{' ' + unit if unit else ''}")
        return v

    def int(self, name: str, default: Any = None, *, min: int | None = None) -> int:
        value = self._take(name, _REQUIRED if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(name, value, "an integer")
        if min is not None and value < min:
            raise self.fail(name, value, f"an integer >= {min}")
        return int(value)

    def bool(self, name: str, default: Any = None) -> bool:
        value = self._take(name, _REQUIRED if default is None else default)
        if not isinstance(value, bool):
            raise self.fail(name, value, "true or false")
        return value

    def str(self, name: str, default: Any = None, *, choices: tuple[str, ...] | None = None) -> str:
        value = self._take(name, _REQUIRED if default is None else default)
        if not isinstance(value, str):
            raise self.fail(name, value, "a string")
        if choices is not None and value not in choices:
            raise self.fail(name, value, "one of " + ", ".join(repr(c) for c in choices))
        return value

    def array(
        self,
        name: str,
        shape: tuple[int, ...],
        default: Any = None,
        *,
        unit: str = "",
        nonnegative: bool = False,
    ) -> np.ndarray:
        """A numeric array of exactly ``shape`` (``-1`` in a dimension: any length)."""
        value = self._take(name, _REQUIRED if default is None else default)
        dims = " x ".join("N" if d < 0 else str(d) for d in shape)
        dims = f"{dims}-element" if len(shape) == 1 else dims
        what = f"a {dims} array of numbers{' in ' + unit if unit else ''}"
        try:
            if _has_non_numbers(value):
                raise TypeError
            arr = np.asarray(value, dtype=float)
        except (TypeError, ValueError):
            raise self.fail(name, value, what) from None
        if arr.ndim != len(shape) or any(d >= 0 and d != n for d, n in zip(shape, arr.shape)):
            raise self.fail(name, value, what)
        if not np.all(np.isfinite(arr)):
            raise self.fail(name, value, what.replace("numbers", "finite numbers"))
        if nonnegative and np.any(arr < 0):
            raise self.fail(name, value, what.replace("numbers", "non-negative numbers"))
        return arr

    def table(self, name: str, *, required: bool = False) -> "Table":
        value = self._take(name, _REQUIRED if required else {})
        return Table(value, self.key(name), self.source)

    def tables(self, name: str) -> list["Table"]:
        """An array of tables (``[[name]]``); empty when absent."""
        value = self._take(name, [])
        if not isinstance(value, list):
            raise self.fail(name, value, "an array of tables ([[...]])")
        return [Table(v, f"{self.key(name)}[{i}]", self.source) for i, v in enumerate(value)]

    def finish(self) -> None:
        if self._data:
            extra = ", ".join(self.key(k) for k in sorted(self._data))
            raise ConfigError(f"{self.source}: unknown key(s) {extra}")


_REQUIRED = object()


def _has_non_numbers(value: Any) -> bool:
    if isinstance(value, bool) or isinstance(value, str):
        return True
    if isinstance(value, (list, tuple)):
        return any(_has_non_numbers(v) for v in value)
    return not isinstance(value, (int, float))


# ---------------------------------------------------------------------------------------
# Sections
# ---------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Body:
    """Mass properties of the target (about its centre of mass, body axes)."""

    mass_kg: float
    #: The inertia tensor as a matrix (the paper's eq. 10): off-diagonals are *minus* the
    #: products of inertia. Symmetric positive definite, triangle inequality holds.
    inertia_kg_m2: np.ndarray

    @staticmethod
    def read(t: Table) -> "Body":
        mass = t.float("mass_kg", 4.616, unit="kg", positive=True)
        inertia = t.array(
            "inertia_kg_m2",
            (3, 3),
            [[0.0230, 0.0, 0.0], [0.0, 0.0242, 0.0], [0.0, 0.0, 0.0214]],
            unit="kg m^2",
        )
        t.finish()
        check_inertia(inertia, t, "inertia_kg_m2")
        return Body(mass, inertia)


def check_inertia(j: np.ndarray, t: Table, name: str) -> None:
    """Symmetric, positive definite and physically realisable (I1 + I2 >= I3)."""
    scale = float(np.max(np.abs(j)))
    if float(np.max(np.abs(j - j.T))) > 1e-9 * scale:
        raise t.fail(name, j.tolist(), "a symmetric matrix")
    eig = np.sort(np.linalg.eigvalsh(0.5 * (j + j.T)))
    if eig[0] <= 0:
        raise t.fail(name, j.tolist(), f"a positive definite matrix (eigenvalues {eig.tolist()})")
    if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        raise t.fail(
            name,
            j.tolist(),
            f"principal moments satisfying I1 + I2 >= I3 (got {eig.tolist()} kg m^2)",
        )


@dataclass(frozen=True)
class Initial:
    """Initial state of the target relative to the observer."""

    r_m: np.ndarray
    v_m_s: np.ndarray
    #: scalar-first ``[w, x, y, z]``, normalised on load
    q: np.ndarray
    omega_b_rad_s: np.ndarray

    @property
    def x0(self) -> np.ndarray:
        """The 13-element state ``[r, v, q, omega]``."""
        return np.concatenate([self.r_m, self.v_m_s, self.q, self.omega_b_rad_s])

    @staticmethod
    def read(t: Table) -> "Initial":
        r = t.array("r_m", (3,), [1.0, 0.0, 0.0], unit="m")
        v = t.array("v_m_s", (3,), [-0.1, 0.0, 0.0], unit="m/s")
        q = t.array("q", (4,), [0.0, 0.0, 0.0, 1.0])
        w = t.array("omega_b_rad_s", (3,), [0.1, -0.02, -0.0001], unit="rad/s")
        t.finish()
        n = float(np.linalg.norm(q))
        if abs(n - 1.0) > 1e-6:
            raise t.fail("q", q.tolist(), f"a unit quaternion [w, x, y, z] (norm is {n:.6g})")
        return Initial(r, v, q / n, w)


@dataclass(frozen=True)
class Timing:
    """Duration and truth step of a run."""

    duration_s: float
    dt_s: float

    @property
    def steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))

    @staticmethod
    def read(t: Table) -> "Timing":
        duration = t.float("duration_s", 20.0, unit="s", positive=True)
        dt = t.float("dt_s", 0.01, unit="s", positive=True)
        n = duration / dt
        if abs(n - round(n)) > 1e-6 * max(1.0, n):
            raise t.fail("duration_s", duration, f"a whole number of steps of dt_s = {dt} s")
        return Timing(duration, dt)


@dataclass(frozen=True)
class Scenario:
    """A validated scenario. Built by :func:`load_scenario`."""

    name: str
    description: str
    source: str
    timing: Timing
    body: Body
    initial: Initial
    #: the raw tables after overrides, for provenance (written next to results)
    raw: dict[str, Any] = field(repr=False, compare=False)


def apply_overrides(raw: dict[str, Any], overrides: Mapping[str, Any] | None, source: str) -> dict[str, Any]:
    """Set dotted keys (``"camera.rate_hz"``) in a copy of the raw tables.

    String values are parsed as TOML values first (so ``"30"`` is an integer and
    ``"[1, 0, 0]"`` an array), which is what ``--set key=value`` gives.
    """
    out = _deep_copy(raw)
    for dotted, value in (overrides or {}).items():
        parts = dotted.split(".")
        if not all(parts):
            raise ConfigError(f"{source}: override key {dotted!r} is not a dotted key like 'camera.rate_hz'")
        if isinstance(value, str):
            value = parse_toml_value(value, dotted, source)
        node = out
        for p in parts[:-1]:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):
                raise ConfigError(f"{source}: override {dotted!r}: {p!r} is not a table")
            node = nxt
        node[parts[-1]] = value
    return out


def parse_toml_value(text: str, key: str, source: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        # a bare word is taken as a string: --set camera.model=white
        if text and all(c.isalnum() or c in "_-" for c in text):
            return text
        raise ConfigError(f"{source}: override {key}={text!r} is not a TOML value") from None


def _deep_copy(d: Any) -> Any:
    if isinstance(d, dict):
        return {k: _deep_copy(v) for k, v in d.items()}
    if isinstance(d, list):
        return [_deep_copy(v) for v in d]
    return d


def load_scenario(path: str | Path, overrides: Mapping[str, Any] | None = None) -> Scenario:
    """Load and validate a scenario file; ``overrides`` maps dotted keys to values."""
    p = Path(path)
    source = str(p)
    try:
        text = p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{source}: no such scenario file") from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{source}: cannot read: {e}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from None
    return scenario_from_dict(raw, source=source, overrides=overrides)


def scenario_from_dict(
    raw: Mapping[str, Any], *, source: str = "<dict>", overrides: Mapping[str, Any] | None = None
) -> Scenario:
    data = apply_overrides(dict(raw), overrides, source)
    top = Table(data, "", source)
    head = top.table("scenario")
    name = head.str("name", Path(source).stem)
    description = head.str("description", "")
    timing = Timing.read(head)
    head.finish()
    body = Body.read(top.table("body"))
    initial = Initial.read(top.table("initial"))
    top.finish()
    return Scenario(
        name=name,
        description=description,
        source=source,
        timing=timing,
        body=body,
        initial=initial,
        raw=data,
    )
