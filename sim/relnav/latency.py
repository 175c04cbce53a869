"""Images delivered late and out of order (``camera.latency_s``, ``camera.latency_jitter_s``)
through the filters in-process: the measurements are handed to ``relnav.run_filter_late``
in the order of their delivery times ``t_pub_s`` (ties in image order), which inserts a
late image at its image time and filters the images after it again, within a history of
``history_len`` images (``docs/filters.md``, "Late measurements"). The estimate at each
image time is then that of processing in image-time order, bit for bit; what would be
published on each delivery is the estimate at the newest image time (``current_*``).

Over the bus (:func:`bus_run_late`) the poses are sent in the same delivery order to an
estimator configured with ``history_len``; its answers are the ``current_*`` estimates and
its revisions (docs/wire.md, "Late poses") the estimate at each image time.
"""

from __future__ import annotations

from typing import Any

import numpy as np

#: History of a late filter (images) when none is given.
DEFAULT_HISTORY_LEN = 64


def arrival_order(t_pub_s: np.ndarray) -> np.ndarray:
    """Row indices in delivery order (a stable sort: equal times keep image order)."""
    return np.argsort(np.asarray(t_pub_s, dtype=float), kind="stable")


def grid_publish_times(t_pub_s: np.ndarray, valid: np.ndarray, rows: np.ndarray, n: int) -> np.ndarray:
    """(n,) publish times on a grid of ``n`` rows of which the measurements ``valid`` sit at
    ``rows`` (``relnav.runs.image_steps``); NaN on the other rows."""
    out = np.full(n, np.nan)
    v = np.asarray(valid, dtype=bool)
    out[np.asarray(rows)[v]] = np.asarray(t_pub_s, dtype=float)[v]
    return out


def bus_run_late(bus: Any, target: str, stream: Any, setup: Any, t_pub_s: np.ndarray,
                 history_len: int = DEFAULT_HISTORY_LEN, **run_kw: Any) -> tuple[Any, Any, np.ndarray]:
    """``stream`` (a :class:`relnav.bus.PoseStream` in image order) sent in the order of its
    delivery times ``t_pub_s`` (one per pose) to the estimator on ``bus`` with a late-pose
    history of ``history_len``. Returns ``(as_sent, in_image_order, order)``: the
    :class:`relnav.bus.BusRun` in delivery order (its ``tracks`` are what was published on
    each delivery, :func:`run_late`'s ``current_*``), the same run in image order (each
    image time's last word, :meth:`~relnav.bus.BusRun.in_image_order`), and ``order``
    (``order[j]``: the image index of the ``j``-th pose sent)."""
    import dataclasses

    order = arrival_order(np.asarray(t_pub_s, dtype=float))
    sent = bus.run(target, stream.take(order), dataclasses.replace(setup, history_len=int(history_len)), **run_kw)
    return sent, sent.in_image_order(order), order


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
