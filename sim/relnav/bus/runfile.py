"""``bus.npz``: what the estimator sent back in a ``python -m relnav.bus replay``
(``docs/data-format.md``, "`python -m relnav.bus replay` → `DIR/`").

One row per answered pose and filter, as :attr:`BusRun.tracks` holds them (``seq`` is the
pose's index in the stream, ``pose_row`` maps it to the log's row), with the bus's own
account: ``sent_ns`` and the status (counters, gaps, segments)."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from relnav.bus.data import BusRun
from relnav.track import FilterTrack

#: The file's name in a bus replay's output directory.
BUS_FILE = "bus.npz"


def save_bus_run(path: Path, run: BusRun, pose_row: np.ndarray) -> None:
    """Write ``run`` (``pose_row``: the log row of each pose of the stream) to ``path``,
    under a temporary name first (the bus replay writes it into a staging directory)."""
    arrays: dict[str, np.ndarray] = {"sent_ns": run.sent_ns, "pose_row": np.asarray(pose_row, dtype=np.int64)}
    for f, tr in run.tracks.items():
        for field in dataclasses.fields(FilterTrack):
            value = getattr(tr, field.name)
            if value is not None:
                arrays[f"{f}_{field.name}"] = value
    arrays["status_json"] = np.array(json.dumps(run.status))
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, allow_pickle=False, **arrays)
    os.replace(tmp, path)


def load_run_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read what ``python -m relnav.bus replay`` wrote (its output directory, or the
    ``bus.npz`` in it): ``{"status": ..., "sent_ns", "pose_row", "<filter>_<field>": array}``."""
    p = Path(path)
    if p.is_dir():
        p = p / BUS_FILE
    with np.load(p) as z:
        out: dict[str, Any] = {k: z[k] for k in z.files if k != "status_json"}
        out["status"] = json.loads(str(z["status_json"]))
    return out
