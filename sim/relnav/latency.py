"""Images delivered late and out of order (``camera.latency_s``, ``camera.latency_jitter_s``)
through the filters in-process: the measurements are handed to ``relnav.run_filter_late``
in the order of their delivery times ``t_pub_s`` (ties in image order), which inserts a
late image at its image time and filters the images after it again, within a history of
``history_len`` images (``docs/filters.md``, "Late measurements"). The estimate at each
image time is then that of processing in image-time order, bit for bit; what would be
published on each delivery is the estimate at the newest image time (``current_*``).
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: History of a late filter (images) when none is given.
DEFAULT_HISTORY_LEN = 64


def arrival_order(t_pub_s: np.ndarray) -> np.ndarray:
    """Row indices in delivery order (a stable sort: equal times keep image order)."""
    return np.argsort(np.asarray(t_pub_s, dtype=float), kind="stable")


def run_late(kind: str, t_s: np.ndarray, r_m: np.ndarray, q: np.ndarray, cov: np.ndarray, t_pub_s: np.ndarray,
             valid: np.ndarray, *, history_len: int = DEFAULT_HISTORY_LEN, force_body_n: np.ndarray | None = None,
             torque_body_nm: np.ndarray | None = None, **filter_kwargs: Any) -> dict[str, Any]:
    """``relnav.run_filter_late`` over the valid rows, delivered in ``t_pub_s`` order; the
    per-row results placed back on all rows (NaN / False on the others)."""
    from relnav import _relnav

    n = len(t_s)
    rows = np.flatnonzero(valid)
    c = np.ascontiguousarray
    kw = dict(filter_kwargs)
    kw.pop("x0", None)
    kw.pop("t0_s", None)
    kw.pop("valid", None)
    z = np.zeros((n, 3))
    out = _relnav.run_filter_late(kind, c(t_s[rows]), c(r_m[rows]), c(q[rows]), c(cov[rows] if cov.ndim == 3 else cov),
                                  arrival=arrival_order(t_pub_s[rows]), history_len=history_len,
                                  force_body_n=c((z if force_body_n is None else force_body_n)[rows]),
                                  torque_body_nm=c((z if torque_body_nm is None else torque_body_nm)[rows]), **kw)
    placed: dict[str, Any] = {
        "states": np.full((n, 13), np.nan), "covariances": np.full((n, 12, 12), np.nan), "nis": np.full(n, np.nan),
        "accepted": np.zeros(n, dtype=bool), "updated": np.zeros(n, dtype=bool), "refused": np.zeros(n, dtype=bool),
    }
    for k in placed:
        placed[k][rows] = out[k]
    placed["current_t_s"] = out["current_t_s"]
    placed["current_states"] = out["current_states"]
    placed["refiltered"] = out["refiltered"]
    placed["refusals"] = [(int(rows[i]), why) for i, why in out["refusals"]]
    placed["arrival_rows"] = rows[arrival_order(t_pub_s[rows])]
    return placed
