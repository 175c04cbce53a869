"""The estimate collector: files one target's estimates and statuses as they arrive on
Zenoh's threads, and assembles them into :class:`~relnav.track.FilterTrack` at the end."""

from __future__ import annotations

import threading
import time
from typing import Any, Iterable, Sequence

import numpy as np

from relnav import _relnav as _wire
from relnav.bus.common import BusError
from relnav.track import FilterTrack


def _estimate_offset(field: str) -> int:
    """Byte offset of a field of the estimate message (docs/wire.md, from relnav-wire)."""
    for name, off, _ in _wire.wire_field_offsets("estimate"):
        if name == field:
            return int(off)
    raise KeyError(field)


_FLAGS = _estimate_offset("flags")
#: the estimate's flag bit 5: a revision (docs/wire.md)
_REVISION = 1 << 5


class Collector:
    """Collects estimates and statuses of one target (called on Zenoh's threads).

    Estimates are filed by the pose's index in the stream: the sequence number of the
    current segment plus ``offset`` (the index of that segment's first pose). A revision
    (docs/wire.md, "Late poses": the re-filtered estimate at an earlier pose's image time)
    is filed apart, the latest one per pose; it answers nothing (the window counts answers)."""

    def __init__(self, target: str, filters: Sequence[str], n: int) -> None:
        self.target = target
        self.filters = tuple(filters)
        self.n = n
        self.cond = threading.Condition()
        #: filter -> pose index -> (payload, arrival ns, sequence number on the wire)
        self.estimates: dict[str, dict[int, tuple[bytes, int, int]]] = {f: {} for f in self.filters}
        #: filter -> pose index -> the latest revision of that pose's image time (as above)
        self.revisions: dict[str, dict[int, tuple[bytes, int, int]]] = {f: {} for f in self.filters}
        self.statuses: list[dict[str, Any]] = []
        self.offset = 0
        self.done = 0  # poses with every filter's estimate in
        self.settled = 0  # 1 + the highest pose index with every filter's estimate in
        self.errors: list[str] = []

    def on_sample(self, sample: Any) -> None:
        # Kept cheap (this runs on Zenoh's thread, under the GIL): estimates are only
        # routed here by their header, filter and sequence number, and fully decoded and
        # validated by the one decoder when the run is assembled (``track``).
        now = time.perf_counter_ns()
        data = sample.payload.to_bytes()
        try:
            kind, filt, seq = _wire.wire_peek(data)
            status = _wire.wire_decode(data) if kind == "status" else None
        except ValueError as e:  # the estimator never sends these; report, don't crash Zenoh
            with self.cond:
                self.errors.append(f"undecodable message on {sample.key_expr}: {e}")
                self.cond.notify_all()
            return
        with self.cond:
            if status is not None:
                self.statuses.append(status)
            elif kind == "estimate" and filt in self.estimates and seq is not None:
                g = int(seq) + self.offset
                if not 0 <= g < self.n:
                    self.errors.append(f"estimate on {sample.key_expr} for pose {g}, but the stream has {self.n}")
                    self.cond.notify_all()
                    return
                if data[_FLAGS] & _REVISION:
                    self.revisions[filt][g] = (data, now, int(seq))
                    return
                was = all(g in self.estimates[f] for f in self.filters)
                self.estimates[filt][g] = (data, now, int(seq))
                if was or not all(g in self.estimates[f] for f in self.filters):
                    return  # nobody waits for half an answer: no wake-up
                self.done += 1
                self.settled = max(self.settled, g + 1)
            self.cond.notify_all()

    def status_for(self, run_id: int, phases: Iterable[str]) -> dict[str, Any] | None:
        ph = set(phases)
        for s in reversed(self.statuses):
            if s["run_id"] == run_id and s["phase"] in ph:
                return s
        return None

    def last_state_before(self, k: int) -> np.ndarray | None:
        """The newest estimated state (first filter) of a pose before index ``k``."""
        with self.cond:
            f = self.filters[0]
            idx = [g for g in self.estimates[f] if g < k]
            if not idx:
                return None
            data = self.estimates[f][max(idx)][0]
        return np.asarray(_wire.wire_decode(data)["state"], dtype=float)

    def track(self, f: str) -> FilterTrack:
        """Filter ``f``'s estimates so far, one row per answered pose in stream order (the
        answers: for a late pose, the estimate at the newest image time then). The
        estimator's flags become the rows' meaning of :mod:`relnav.track`: the initialising,
        restarting and failed rows have no update (NIS NaN, not accepted), and a lost row has
        no estimate (NaN, as in-process)."""
        return self._track(f, sorted(self.estimates[f].items()))

    def revised_track(self, f: str) -> FilterTrack:
        """As :meth:`track`, with each pose's row the last word on its image time: its
        latest revision if a late pose changed it (or it was late itself), else its answer."""
        rev = self.revisions[f]
        return self._track(f, [(g, rev.get(g, a)) for g, a in sorted(self.estimates[f].items())])

    def _track(self, f: str, items: list[tuple[int, tuple[bytes, int, int]]]) -> FilterTrack:
        try:
            d = _wire.wire_decode_estimates([data for _, (data, _, _) in items])
        except ValueError as e:
            raise BusError(f"malformed {f} estimate of target {self.target}: {e}") from e
        wrong = [i for i, (t, k) in enumerate(zip(d["target"], d["filter"])) if t != self.target or k != f]
        if wrong or not np.array_equal(d["seq"], [s for _, (_, _, s) in items]):
            raise BusError(f"estimates on {self.target}/{f} carry another target, filter or sequence number")
        off = _estimate_offset("received")
        counts = np.array([int.from_bytes(data[off : off + 8], "little") for _, (data, _, _) in items], dtype=np.int64)
        initialised = np.asarray(d["initialised"], dtype=bool)
        failed = np.asarray(d["failed"], dtype=bool)
        reinit = np.asarray(d["reinitialised"], dtype=bool)
        lost = np.asarray(d["filter_lost"], dtype=bool)
        updated = ~initialised & ~failed & ~reinit
        # a lost filter sends its last valid estimate, flagged: no estimate here, as in-process
        states = np.where(lost[:, None], np.nan, d["state"])
        covs = np.where(lost[:, None, None], np.nan, d["covariance"])
        return FilterTrack(
            t_s=d["t_s"],
            states=states,
            covariances=covs,
            nis=np.where(updated, d["nis"], np.nan),
            accepted=np.asarray(d["accepted"], dtype=bool) & updated,
            updated=updated,
            reinit=reinit,
            lost=lost,
            seq=np.array([g for g, _ in items], dtype=np.int64),
            initialised=initialised,
            failed=failed,
            compute_ns=d["compute_ns"].astype(np.int64),
            received_ns=np.array([t for _, (_, t, _) in items], dtype=np.int64),
            estimator_received=counts,
        )
