"""Process-noise intensities (PSDs): the one rule for how they may be given.

The filters take the force and torque noise intensities (``force_psd_n2_s``, the paper's
Wc1; ``torque_psd_n2m2_s``, Wc2) as (3, 3) matrices. Wherever one is passed in, it may be

* a number ``s``: the isotropic ``s I``;
* a (3,) array: the diagonal;
* a (3, 3) array: the matrix itself.

Anything else is refused with an error naming the argument and the shape. The Rust
bindings (``psd3`` in ``rust/relnav-py/src/filters.rs``) follow the same rule, so a value
the in-process filters accept is accepted on the bus and the other way round
(``tests/test_psd.py`` checks both with the same inputs). The values themselves (finite,
symmetric positive semi-definite) are checked once, by ``relnav-core``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: What :func:`psd3` accepts, in the words of its error messages.
ACCEPTED = "a number, a (3,) or a (3, 3) array"


def psd3(name: str, value: Any) -> np.ndarray:
    """``value`` as a (3, 3) float matrix (module doc); ``ValueError`` naming ``name`` if it
    is not a number, a (3,) or a (3, 3) array of numbers."""
    a = np.asarray(value)
    if a.dtype.kind not in "biuf":  # bool, int, unsigned, float: not str, None, complex, objects
        raise ValueError(f"{name} must be {ACCEPTED} of numbers, got {value!r}")
    a = a.astype(float)
    if a.shape == ():
        return float(a) * np.eye(3)
    if a.shape == (3,):
        return np.diag(a)
    if a.shape == (3, 3):
        return a
    raise ValueError(f"{name} must be {ACCEPTED}, got shape {a.shape}")
