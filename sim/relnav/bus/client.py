"""The simulator's side of the bus: :class:`Bus`, one Zenoh session that configures the
estimator for each target, sends the poses (flow-controlled or paced in real time),
collects the estimates and rides out an estimator, router or link outage as its policy says."""

from __future__ import annotations

import dataclasses
import os
import threading
import time
from typing import Any, Mapping, Sequence

import numpy as np

from relnav import _relnav as _wire
from relnav.bus.collector import Collector
from relnav.bus.common import PREFIX, BusError
from relnav.bus.data import BusRun, FilterSetup, PoseStream
from relnav.bus.session import zenoh_config


def sleep_until(t_wall: float) -> None:
    """Wait until ``time.perf_counter()`` reaches ``t_wall`` by sleeping, never spinning: a
    spinning thread would hold the GIL for the whole switch interval (5 ms) and delay
    Zenoh's callbacks, which need it to deliver the estimates. The kernel's timer slack
    (~50-100 us late) is the price; latencies are measured from the actual send times."""
    left = t_wall - time.perf_counter()
    if left > 0:
        time.sleep(left)


class _EstimatorLost(Exception):
    """Internal: the estimator's liveliness token went while the bus tolerates that."""


@dataclasses.dataclass
class _TargetRun:
    target: str
    run_id: int
    setup: FilterSetup
    payloads: list[bytes]
    stream: PoseStream
    extra: Mapping[int, Sequence[Any]]
    collector: Collector
    #: (n,) ``time.perf_counter_ns()`` just before each pose was put (0: never put)
    sent_ns: np.ndarray
    pose_pub: Any = None
    control_pub: Any = None
    subscriber: Any = None
    next_k: int = 0
    #: payloads put on the pose key in the current segment (what its end-of-run announces)
    sent: int = 0
    sent_total: int = 0
    #: the window counts only poses sent after this index (those before a gap are in doubt)
    base: int = 0
    configured: bool = False
    #: the setup the current segment was configured with
    seg_setup: FilterSetup | None = None
    segments: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    gaps: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    #: poses never put (due while the estimator was away)
    skipped: int = 0
    #: the estimator refused the shutdown this run's end asked for (no --allow-remote-shutdown)
    shutdown_refused: bool = False

    def outstanding(self, k: int | None = None) -> int:
        """Poses sent and not yet answered, counted from the window's base."""
        k = self.next_k if k is None else k
        return k - max(self.collector.settled, self.base)


#: What the bus does when the estimator's liveliness token goes mid-run.
LOSS_POLICIES = ("fail", "wait", "restart")


class Bus:
    """The simulator's side of the bus: one Zenoh session (peer with explicit endpoints by
    default, or a client of a router).

    ``on_estimator_loss``: what a run does when the estimator's liveliness token goes
    (the process died, or the router or a link went down): ``"fail"`` raises
    :class:`BusError` at once (the default); ``"wait"`` waits up to ``recovery_timeout_s``
    for it (or a replacement) to come back; ``"restart"`` calls ``restart()`` first (e.g.
    :meth:`EstimatorProcess.restart`), then waits. If the same estimator process comes back
    (a link or router outage) the run goes on where it was; a new process is configured
    again and re-initialises its filters from the next measurement. Either way the run
    finishes and reports the gap (:class:`BusRun` ``gaps``, ``status["unanswered"]``).
    """

    def __init__(
        self,
        *,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        mode: str = "peer",
        prefix: str = PREFIX,
        scouting: bool = False,
        config_file: str | os.PathLike[str] | None = None,
        express: bool = True,
        on_estimator_loss: str = "fail",
        recovery_timeout_s: float = 30.0,
        restart: Any = None,
        max_recoveries: int = 10,
    ) -> None:
        if on_estimator_loss not in LOSS_POLICIES:
            raise ValueError(f"on_estimator_loss must be one of {LOSS_POLICIES}, got {on_estimator_loss!r}")
        if on_estimator_loss == "restart" and restart is None:
            raise ValueError("on_estimator_loss='restart' needs restart=<callable that starts a new estimator>")
        if not recovery_timeout_s > 0:
            raise ValueError(f"recovery_timeout_s must be > 0, got {recovery_timeout_s}")
        self.prefix = prefix
        self.express = express
        self.on_estimator_loss = on_estimator_loss
        self.recovery_timeout_s = float(recovery_timeout_s)
        self.max_recoveries = int(max_recoveries)
        self._restart = restart
        self._config = zenoh_config(mode, listen=listen, connect=connect, scouting=scouting, config_file=config_file)
        self.session: Any = None
        self._gone = threading.Event()
        self._live = threading.Condition()
        self._instances: set[str] = set()  # estimator processes (session ids) whose tokens are visible
        self._instance: str | None = None  # the one the runs are served by
        self._live_sub: Any = None
        self._run_counter = int(time.time() * 1000) & 0xFFFFFFFF
        self._run_t0 = time.monotonic()

    # -- session -------------------------------------------------------------------------

    def open(self, timeout_s: float = 10.0) -> "Bus":
        """Open the session. A client cannot open until its router listens: retry that for
        up to ``timeout_s``."""
        import zenoh

        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.session = zenoh.open(self._config)
                return self
            except zenoh.ZError as e:
                if time.monotonic() > deadline:
                    raise BusError(f"cannot open the Zenoh session within {timeout_s} s: {e}") from e
                time.sleep(0.1)

    def close(self) -> None:
        if self._live_sub is not None:
            self._live_sub.undeclare()
            self._live_sub = None
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> "Bus":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- the estimator -------------------------------------------------------------------

    def estimators(self, timeout_s: float = 1.0) -> list[str]:
        """Ids of the estimators whose liveliness tokens are visible now."""
        replies = self.session.liveliness().get(f"{self.prefix}/estimator/*", timeout=timeout_s)
        ids = []
        for r in replies:
            if r.ok is not None:
                ids.append(str(r.ok.key_expr).rsplit("/", 1)[-1])
        return ids

    def wait_for_estimator(self, timeout_s: float = 20.0, estimator_id: str | None = None) -> str:
        """Block until an estimator (or the one named) is ready; returns its id. From then on
        the bus watches its liveliness (the process token ``<prefix>/estimator/<id>/<zid>``)
        and a run reacts as ``on_estimator_loss`` says if it disappears."""
        import zenoh

        deadline = time.monotonic() + timeout_s
        while True:
            ids = self.estimators(timeout_s=min(1.0, max(0.05, deadline - time.monotonic())))
            found = [i for i in ids if estimator_id is None or i == estimator_id]
            if found:
                break
            if time.monotonic() > deadline:
                raise BusError(f"no relnav estimator became ready within {timeout_s} s (liveliness {self.prefix}/estimator/*)")
            time.sleep(0.05)
        eid = found[0]

        def on_live(sample: Any) -> None:
            inst = str(sample.key_expr).rsplit("/", 1)[-1]
            with self._live:
                if sample.kind == zenoh.SampleKind.DELETE:
                    self._instances.discard(inst)
                    if inst == self._instance or not self._instances:
                        self._gone.set()
                else:
                    self._instances.add(inst)
                self._live.notify_all()

        if self._live_sub is not None:
            self._live_sub.undeclare()
        with self._live:
            self._instances.clear()
            self._instance = None
        self._gone.clear()
        self._live_sub = self.session.liveliness().declare_subscriber(f"{self.prefix}/estimator/{eid}/*", on_live, history=True)
        with self._live:
            while not self._instances:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise BusError(f"estimator {eid} is up but its process token {self.prefix}/estimator/{eid}/* did not show within {timeout_s} s")
                self._live.wait(min(left, 0.1))
            self._instance = sorted(self._instances)[0]
            self._gone.clear()
        return eid

    # -- runs ----------------------------------------------------------------------------

    def _new_run_id(self) -> int:
        self._run_counter = (self._run_counter + 1) & 0xFFFFFFFFFFFF
        return self._run_counter

    def _check(self, what: str) -> None:
        if self._gone.is_set():
            if self.on_estimator_loss == "fail":
                raise BusError(f"the estimator disappeared (liveliness token gone) while {what}")
            raise _EstimatorLost(what)

    def _wait(self, col: Collector, pred: Any, timeout_s: float, what: str) -> Any:
        deadline = time.monotonic() + timeout_s
        with col.cond:
            while True:
                if col.errors:
                    raise BusError(col.errors[0])
                v = pred()
                if v:
                    return v
                self._check(what)
                left = deadline - time.monotonic()
                if left <= 0:
                    raise BusError(f"timed out after {timeout_s} s {what} (target {col.target})")
                col.cond.wait(min(left, 0.1))

    def _prepare(self, target: str, stream: PoseStream, setup: FilterSetup, extra: Mapping[int, Sequence[Any]]) -> _TargetRun:
        import zenoh

        col = Collector(target, setup.filters, len(stream))
        tr = _TargetRun(target, self._new_run_id(), setup, stream.encode(target), stream, extra, col,
                        sent_ns=np.zeros(len(stream), dtype=np.int64))
        tr.seg_setup = setup
        tr.segments.append(self._segment_info(tr, 0, setup))
        base = f"{self.prefix}/{target}"
        tr.subscriber = self.session.declare_subscriber(f"{base}/estimate/*", col.on_sample)
        block = zenoh.CongestionControl.BLOCK
        tr.pose_pub = self.session.declare_publisher(f"{base}/camera/pose", congestion_control=block, express=self.express)
        tr.control_pub = self.session.declare_publisher(f"{base}/control", congestion_control=block, express=True)
        return tr

    @staticmethod
    def _segment_info(tr: _TargetRun, first: int, setup: FilterSetup) -> dict[str, Any]:
        return {
            "run_id": int(tr.run_id),
            "first_index": int(first),
            "init": setup.init,
            "omega0_b_rad_s": [float(v) for v in np.asarray(setup.x0, dtype=float)[10:13]],
            "status": None,
        }

    def _wait_matched(self, tr: _TargetRun, timeout_s: float) -> None:
        """A put before the estimator's subscribers are known here is lost: wait for them."""
        deadline = time.monotonic() + timeout_s
        while not (tr.pose_pub.matching_status.matching and tr.control_pub.matching_status.matching):
            self._check("waiting for the estimator's subscribers")
            if time.monotonic() > deadline:
                raise BusError(f"no estimator subscribes to {self.prefix}/{tr.target}/camera/pose within {timeout_s} s")
            time.sleep(0.01)

    def _start(self, tr: _TargetRun, timeout_s: float) -> None:
        # 1. matched: a put before the estimator's subscribers are known here is lost.
        self._wait_matched(tr, timeout_s)
        # 2. configured: repeat the (idempotent) Configure until its status comes back.
        setup = tr.seg_setup or tr.setup
        cfg = setup.encode(tr.target, tr.run_id)
        deadline = time.monotonic() + timeout_s
        while True:
            tr.control_pub.put(cfg)
            try:
                s = self._wait(tr.collector, lambda: tr.collector.status_for(tr.run_id, ("configured", "config_refused")), 0.5, "configuring")
            except BusError:
                if time.monotonic() > deadline or self._gone.is_set() or tr.collector.errors:
                    raise
                continue
            if s["phase"] == "config_refused":
                why = {"too_many_targets": "every target slot is taken"}.get(s.get("reason") or "", s.get("reason") or "see its log")
                raise BusError(f"the estimator refused the configuration of target {tr.target}: {why}")
            tr.configured = True
            return

    def _ensure_configured(self, trs: Sequence[_TargetRun], timeout_s: float) -> None:
        for tr in trs:
            if not tr.configured:
                self._start(tr, timeout_s)

    def _put_pose(self, tr: _TargetRun, k: int) -> None:
        tr.sent_ns[k] = time.perf_counter_ns()
        tr.pose_pub.put(tr.payloads[k])
        tr.sent += 1
        tr.sent_total += 1
        for item in tr.extra.get(k, ()):
            if isinstance(item, tuple) and item[0] == "control":
                tr.control_pub.put(item[1])
            else:
                tr.pose_pub.put(item)
                tr.sent += 1
                tr.sent_total += 1

    # -- faults --------------------------------------------------------------------------

    def _await_estimator(self, what: str) -> tuple[bool, float, float]:
        """After the token went: restart if so configured, then wait for an estimator
        process of the same id. Returns (replaced, t_lost, t_back) (monotonic seconds)."""
        t_lost = time.monotonic()
        before = self._instance
        if self.on_estimator_loss == "restart":
            try:
                self._restart()
            except Exception as e:  # noqa: BLE001 - whatever the hook raised, say so
                raise BusError(f"the estimator disappeared while {what} and restarting it failed: {e}") from e
        deadline = t_lost + self.recovery_timeout_s
        with self._live:
            while True:
                if before in self._instances:
                    inst: str | None = before
                else:
                    inst = sorted(self._instances)[0] if self._instances else None
                if inst is not None:
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    raise BusError(
                        f"the estimator disappeared while {what} and did not come back within {self.recovery_timeout_s} s"
                    )
                self._live.wait(min(left, 0.1))
            self._instance = inst
            self._gone.clear()
        return inst != before, t_lost, time.monotonic()

    def _new_segment(self, tr: _TargetRun, resume: int) -> None:
        """A new estimator serves the target from pose ``resume`` on: a fresh run id, the
        filters initialised from that pose (position and attitude; the rate of the last
        estimate), sequence numbers from 0 again."""
        tr.run_id = self._new_run_id()
        if resume > 0:
            x0 = np.array(tr.setup.x0, dtype=float)
            last = tr.collector.last_state_before(resume)
            if last is not None:
                x0[10:13] = last[10:13]
            setup = dataclasses.replace(tr.setup, init="first_measurement", x0=x0)
            tr.payloads[resume:] = tr.stream.slice(resume).encode(tr.target)
        else:
            setup = tr.setup  # nothing was sent yet: the run starts over as it was meant to
        tr.seg_setup = setup
        with tr.collector.cond:
            tr.collector.offset = resume
        tr.segments.append(self._segment_info(tr, resume, setup))
        tr.sent = 0
        tr.next_k = resume
        tr.base = resume
        tr.configured = False

    def _recover(self, trs: Sequence[_TargetRun], what: str, timeout_s: float, resume_at: Any) -> None:
        """Wait out an outage (see the class doc) and set every target up to go on;
        ``resume_at(tr, replaced)`` gives the pose index each target goes on from."""
        marks = {tr.target: (tr.next_k, tr.collector.settled) for tr in trs}
        replaced, t_lost, t_back = self._await_estimator(what)
        for tr in trs:
            k_loss, settled = marks[tr.target]
            resume = int(resume_at(tr, replaced))
            if replaced:
                self._new_segment(tr, resume)
            else:
                tr.next_k = resume
                tr.base = resume
            tr.gaps.append({
                "kind": "estimator_replaced" if replaced else "estimator_back",
                "while": what,
                "t_lost_s": round(t_lost - self._run_t0, 6),
                "t_back_s": round(t_back - self._run_t0, 6),
                "duration_s": round(t_back - t_lost, 6),
                "next_index_at_loss": int(k_loss),
                "answered_up_to_at_loss": int(settled),
                "resumed_at_index": resume,
                "run_id_after": int(tr.run_id),
            })
        for tr in trs:
            self._wait_matched(tr, timeout_s)

    def _guarded(self, trs: Sequence[_TargetRun], timeout_s: float, step: Any, resume_at: Any) -> Any:
        """Run ``step`` and, while the policy allows, recover from an estimator loss and run
        it again (every step is resumable: it goes on from the targets' state)."""
        lost: str | None = None
        for _ in range(self.max_recoveries + 1):
            try:
                if lost is not None:
                    self._recover(trs, lost, timeout_s, resume_at)  # may itself see a new loss
                    lost = None
                return step()
            except _EstimatorLost as e:
                lost = str(e)
        raise BusError(f"the estimator was lost more than {self.max_recoveries} times in one run (last while {lost})")

    # -- a run ---------------------------------------------------------------------------

    def _finish(self, trs: Sequence[_TargetRun], window: int, timeout_s: float, shutdown: bool) -> None:
        """Close every target's run: the last estimates, the end-of-run, the final status.
        Each of the two waits has one deadline for all targets (so that many targets whose
        last poses were lost in an outage cost ``timeout_s``, not ``timeout_s`` each)."""
        self._ensure_configured(trs, timeout_s)
        rest = [tr for tr in trs if tr.next_k < len(tr.payloads)]
        if rest:  # poses left after a replacement during the finish
            self._send_flow(rest, window, timeout_s)
        open_ = [tr for tr in trs if tr.segments[-1]["status"] is None]
        deadline = time.monotonic() + timeout_s
        for tr in open_:
            col = tr.collector
            last = tr.next_k  # 1 + the last pose put
            try:
                self._wait(col, lambda: col.settled >= last, max(0.0, deadline - time.monotonic()), "waiting for the last estimates")
            except BusError:
                # After an outage the last poses may have been lost with no later one to
                # show it: the end-of-run below makes the estimator count them as missing.
                if not tr.gaps or col.errors:
                    raise
        for i, tr in enumerate(open_):
            last_one = shutdown and i == len(open_) - 1
            tr.control_pub.put(_wire.wire_encode_end_of_run(tr.target, tr.run_id, tr.sent, last_one))
        deadline = time.monotonic() + timeout_s
        for tr in open_:
            col = tr.collector
            left = max(0.0, deadline - time.monotonic())
            tr.segments[-1]["status"] = self._wait(col, lambda: col.status_for(tr.run_id, ("finished",)), left, "waiting for the end-of-run status")
            # an estimator that does not allow remote shutdown answers the request with a
            # refusal, before the final status (the same key, in order)
            refused = col.status_for(tr.run_id, ("refused",))
            if refused is not None and refused.get("reason") == "shutdown_not_allowed":
                tr.shutdown_refused = True

    def _result(self, tr: _TargetRun) -> BusRun:
        col = tr.collector
        for seg in tr.segments[:-1]:
            if seg["status"] is None:  # an estimator that died left no final status
                seg["status"] = col.status_for(seg["run_id"], ("finished",))
        final = tr.segments[-1]["status"]
        status = dict(final)
        if len(tr.segments) > 1:
            for key in ("received", "rejected", "lost", "missing", "gated_mekf", "gated_ukf", "filter_errors",
                        "reinitialised_mekf", "reinitialised_ukf"):
                status[key] = int(sum(s["status"][key] for s in tr.segments if s["status"] is not None))
            by: dict[str, int] = {}
            for s in tr.segments:
                for r, c in (s["status"] or {}).get("rejected_by_reason", {}).items():
                    by[r] = by.get(r, 0) + int(c)
            status["rejected_by_reason"] = by
        tracks = {f: col.track(f) for f in tr.setup.filters}
        run = BusRun(
            target=tr.target,
            run_id=tr.run_id,
            tracks=tracks,
            revised={f: col.revised_track(f) for f in tr.setup.filters},
            status=status,
            sent_ns=tr.sent_ns,
            sent=tr.sent_total,
            n_poses=len(tr.payloads),
            gaps=tr.gaps,
            segments=tr.segments,
        )
        answered = run.answered()
        for g, nxt in zip(tr.gaps, tr.gaps[1:] + [None]):
            hi = nxt["answered_up_to_at_loss"] if nxt else len(answered)
            lo = g["answered_up_to_at_loss"]
            # poses after the loss and before the next outage that never got an answer
            g["unanswered"] = int(np.count_nonzero(~answered[lo:hi]))
        status["unanswered"] = int(np.count_nonzero(~answered))
        status["skipped"] = int(tr.skipped)
        if tr.shutdown_refused:
            status["shutdown_refused"] = True
        status["gaps"] = tr.gaps
        status["segments"] = [{k: v for k, v in s.items() if k != "status"} | {"finished": s["status"] is not None} for s in tr.segments]
        return run

    def _cleanup(self, tr: _TargetRun) -> None:
        for ent in (tr.subscriber, tr.pose_pub, tr.control_pub):
            if ent is not None:
                try:
                    ent.undeclare()
                except Exception:  # noqa: BLE001 - best effort on the way out
                    pass

    def run_many(
        self,
        runs: Mapping[str, tuple[PoseStream, FilterSetup]],
        *,
        pace: str = "flow",
        window: int = 16,
        speed: float = 1.0,
        rate_hz: float | None = None,
        extra: Mapping[str, Mapping[int, Sequence[Any]]] | None = None,
        timeout_s: float = 30.0,
        shutdown: bool = False,
        max_in_flight: int = 4096,
    ) -> dict[str, BusRun]:
        """Run several targets at once, interleaving their poses.

        ``pace="flow"``: at most ``window`` poses per target without both estimates back
        (as fast as the estimator keeps up; nothing is dropped). ``pace="realtime"``: pose
        ``k`` goes out at wall time ``(t_pub[k] - t_pub[0]) / speed`` after the first pose (or
        ``k / rate_hz`` if ``rate_hz`` is given), with no window. ``extra[target][k]``: payloads
        put right after pose ``k`` (bytes on the pose key, or ``("control", bytes)``), for
        bad-input tests. ``shutdown``: the last end-of-run asks the estimator to exit.
        ``max_in_flight``: in real-time pacing, a target with that many poses unanswered
        waits (the run then falls behind real time rather than queueing without bound).

        If the estimator goes away mid-run, ``on_estimator_loss`` decides (class doc). In
        real-time pacing the poses that fall due while it is away are not sent (they are
        counted as ``skipped`` and show as a sequence gap, i.e. ``lost``, at the estimator);
        in flow control a replacement estimator gets the poses from the first unanswered one.
        """
        if pace not in ("flow", "realtime"):
            raise ValueError(f"pace must be 'flow' or 'realtime', got {pace!r}")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if self.session is None:
            raise BusError("the bus is not open")
        trs: list[_TargetRun] = []
        self._run_t0 = time.monotonic()
        # Where each target goes on after an outage: from the first pose without an answer
        # if a new estimator takes over (nothing was lost with it that can be sent again),
        # else from the next pose (the same estimator counts what it missed).
        flow_resume = (lambda tr, replaced: tr.collector.settled if replaced else tr.next_k)
        try:
            for target, (stream, setup) in runs.items():
                trs.append(self._prepare(target, stream, setup, (extra or {}).get(target, {})))
            self._guarded(trs, timeout_s, lambda: self._ensure_configured(trs, timeout_s), flow_resume)
            if pace == "flow":
                self._guarded(trs, timeout_s, lambda: self._send_flow(trs, window, timeout_s), flow_resume)
            else:
                pacer = self._pacer(trs, speed, rate_hz)
                self._guarded(
                    trs, timeout_s, lambda: self._send_paced(trs, pacer, max_in_flight, timeout_s),
                    lambda tr, replaced: self._paced_resume(pacer, trs, tr),
                )
            self._guarded(trs, timeout_s, lambda: self._finish(trs, window, timeout_s, shutdown), flow_resume)
            return {tr.target: self._result(tr) for tr in trs}
        finally:
            for tr in trs:
                self._cleanup(tr)

    def run(self, target: str, stream: PoseStream, setup: FilterSetup, **kw: Any) -> BusRun:
        """One target's run (see :meth:`run_many`)."""
        return self.run_many({target: (stream, setup)}, **kw)[target]

    def _send_flow(self, trs: Sequence[_TargetRun], window: int, timeout_s: float) -> None:
        self._ensure_configured(trs, timeout_s)
        active = [tr for tr in trs if tr.next_k < len(tr.payloads)]
        while active:
            progressed = False
            for tr in active:
                n = len(tr.payloads)
                # Send as many as the window allows without waiting.
                while tr.next_k < n and tr.outstanding() < window:
                    self._check("publishing poses")
                    self._put_pose(tr, tr.next_k)
                    tr.next_k += 1
                    progressed = True
            active = [tr for tr in active if tr.next_k < len(tr.payloads)]
            if active and not progressed:
                # Every window is full: wait until the first target's has half drained (one
                # wake-up per window/2 answers rather than one per answer).
                tr = active[0]
                k = tr.next_k
                low = max(1, window // 2)
                self._wait(tr.collector, lambda: tr.outstanding() <= window - low, timeout_s, f"waiting for the estimate of pose {k - window}")

    @dataclasses.dataclass
    class _Pacer:
        events: list[tuple[float, int, int]]
        t0: float
        i: int = 0

    def _pacer(self, trs: Sequence[_TargetRun], speed: float, rate_hz: float | None) -> "Bus._Pacer":
        if not (speed > 0):
            raise ValueError(f"speed must be > 0, got {speed}")
        events: list[tuple[float, int, int]] = []
        for i, tr in enumerate(trs):
            n = len(tr.payloads)
            if n == 0:
                continue
            if rate_hz is not None:
                # Targets staggered evenly within a period, as unsynchronised cameras are.
                rel = (np.arange(n) + i / len(trs)) / float(rate_hz)
            else:
                t = tr.stream.t_pub_s if tr.stream.t_pub_s is not None else tr.stream.t_s
                t = np.asarray(t, dtype=float)
                rel = (t - t[0]) / speed
            events.extend((float(r), i, k) for k, r in enumerate(rel))
        events.sort()
        return Bus._Pacer(events, time.perf_counter())

    def _paced_resume(self, pacer: "Bus._Pacer", trs: Sequence[_TargetRun], tr: _TargetRun) -> int:
        """After an outage in real-time pacing: drop the events that fell due meanwhile (the
        camera does not wait for the estimator) and go on from the target's next due pose."""
        now = time.perf_counter() - pacer.t0
        ti = trs.index(tr)
        j = pacer.i
        while j < len(pacer.events) and pacer.events[j][0] < now:
            j += 1
        skipped = sum(1 for e in pacer.events[pacer.i : j] if e[1] == ti)
        tr.skipped += skipped
        pending = [e[2] for e in pacer.events[j:] if e[1] == ti]
        if tr is trs[-1]:
            pacer.i = j  # every target has had its say: move the schedule on
        return pending[0] if pending else len(tr.payloads)

    def _send_paced(self, trs: Sequence[_TargetRun], pacer: "Bus._Pacer", max_in_flight: int, timeout_s: float) -> None:
        self._ensure_configured(trs, timeout_s)
        ev = pacer.events
        while pacer.i < len(ev):
            rel, i, k = ev[pacer.i]
            sleep_until(pacer.t0 + rel)
            self._check("publishing poses")
            tr = trs[i]
            if tr.outstanding(k) >= max_in_flight:
                # The estimator is this far behind: stop adding to the queues (the run falls
                # behind real time instead of piling up payloads without bound).
                self._wait(tr.collector, lambda: tr.outstanding(k) < max_in_flight, timeout_s, f"waiting for the estimator to catch up at pose {k}")
            self._put_pose(tr, k)
            if pacer.i == 0:
                # The schedule starts with the first pose actually sent: a delay before it
                # (the GIL, a cold path) must not make the next poses go out early to catch up.
                pacer.t0 = float(tr.sent_ns[k]) * 1e-9 - rel
            tr.next_k = k + 1
            pacer.i += 1
