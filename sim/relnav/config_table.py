"""The strict reader of one TOML table (:class:`Table`) and its error (:class:`ConfigError`),
which ``relnav.scenario`` builds every section on: each accessor pops its key and checks its
type, unit, shape and range; :meth:`Table.finish` rejects the keys left over."""

from __future__ import annotations

import math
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
    def number(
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

    def integer(self, name: str, default: Any = None, *, min: int | None = None) -> int:
        value = self._take(name, _REQUIRED if default is None else default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(name, value, "an integer")
        if min is not None and value < min:
            raise self.fail(name, value, f"an integer >= {min}")
        return int(value)

    def boolean(self, name: str, default: Any = None) -> bool:
        value = self._take(name, _REQUIRED if default is None else default)
        if not isinstance(value, bool):
            raise self.fail(name, value, "true or false")
        return value

    def string(self, name: str, default: Any = None, *, choices: tuple[str, ...] | None = None) -> str:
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
