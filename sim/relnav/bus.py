"""The Zenoh bus between the simulator and the ``relnav-estimator`` process.

The simulator publishes camera poses on ``<prefix>/<target>/camera/pose``; the estimator
(a separate Rust process, possibly on another host) runs the MEKF and the UKF of
``relnav-core`` and publishes ``<prefix>/<target>/estimate/{mekf,ukf,status}``. Every
payload is encoded and decoded by the one implementation in ``relnav-wire`` (through
``relnav._relnav.wire_*``); the byte layout is in ``docs/wire.md``.

A run of one target goes:

1. the estimator is ready: its liveliness token ``<prefix>/estimator/<id>`` is visible and
   our pose and control publishers are matched by its subscribers (a put before that is
   lost);
2. ``Configure`` (the filter configuration, a fresh run id) on ``<prefix>/<target>/control``,
   repeated until the estimator's ``configured`` status for that run id arrives;
3. the poses, sequence numbers 0, 1, 2, ... either flow-controlled (at most ``window``
   poses without both estimates back: as fast as the estimator keeps up, and nothing can be
   dropped) or paced in simulated real time;
4. ``EndOfRun`` saying how many payloads went out on the pose key; the estimator answers
   with the final ``finished`` status once it has received all of them (counters: received,
   rejected per reason, lost from sequence gaps, missing, gated, filter errors).

In code (what ``relnav run --bus`` needs)::

    with bus.estimator_bus() as b:            # starts relnav-estimator on loopback (or connect=[...])
        run = b.run("target0", bus.PoseStream.from_measurements(meas, force, torque), setup)
    mekf = run.as_run_filter("mekf")          # the arrays relnav.run_filter returns

``EstimatorProcess`` starts and stops the binary (by pid, always, also when a test fails);
``Router`` is a Zenoh session in router mode, the hub of a distributed run
(``docs/distributed.md``); ``python -m relnav.bus router|replay`` runs either from a shell.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping, Sequence

import numpy as np

from relnav import _relnav as _wire

#: Environment variable naming the estimator binary.
ESTIMATOR_ENV = "RELNAV_ESTIMATOR"
#: Default key prefix.
PREFIX = "relnav"
FILTERS = ("mekf", "ukf")


def _sleep_until(t_wall: float) -> None:
    """Wait until ``time.perf_counter()`` reaches ``t_wall`` by sleeping, never spinning: a
    spinning thread would hold the GIL for the whole switch interval (5 ms) and delay
    Zenoh's callbacks, which need it to deliver the estimates. The kernel's timer slack
    (~50-100 us late) is the price; latencies are measured from the actual send times."""
    left = t_wall - time.perf_counter()
    if left > 0:
        time.sleep(left)


class BusError(RuntimeError):
    """The bus run could not be completed (estimator absent, gone, refused the run, timed out)."""


# ---------------------------------------------------------------------------------------
# Finding and starting the estimator
# ---------------------------------------------------------------------------------------


def repo_root() -> Path:
    """The checkout this package lives in (``sim/relnav/bus.py`` → two levels up)."""
    return Path(__file__).resolve().parents[2]


def find_estimator(explicit: str | os.PathLike[str] | None = None) -> Path:
    """The ``relnav-estimator`` binary: ``explicit``, else ``$RELNAV_ESTIMATOR``, else
    ``target/release/relnav-estimator`` in this checkout, else on ``PATH``."""
    candidates: list[tuple[str, Path]] = []
    if explicit is not None:
        candidates.append(("argument", Path(explicit)))
    elif os.environ.get(ESTIMATOR_ENV):
        candidates.append((f"${ESTIMATOR_ENV}", Path(os.environ[ESTIMATOR_ENV])))
    else:
        candidates.append(("checkout", repo_root() / "target" / "release" / "relnav-estimator"))
        on_path = shutil.which("relnav-estimator")
        if on_path:
            candidates.append(("PATH", Path(on_path)))
    for _, p in candidates:
        if p.is_file() and os.access(p, os.X_OK):
            return p
    tried = ", ".join(f"{where}: {p}" for where, p in candidates)
    raise BusError(
        f"relnav-estimator not found ({tried}); build it with "
        f"`cargo build --release -p relnav-estimator` (scripts/setup.sh does) or set ${ESTIMATOR_ENV}"
    )


def free_tcp_port(host: str = "127.0.0.1") -> int:
    """A TCP port that is free on ``host`` right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def tcp_endpoint(host: str = "127.0.0.1", port: int | None = None) -> str:
    """``tcp/<host>:<port>``, with a free port if none is given."""
    return f"tcp/{host}:{port if port is not None else free_tcp_port(host)}"


class EstimatorProcess:
    """A ``relnav-estimator`` child process.

    Started with explicit endpoints (peer mode by default); stopped by pid with SIGTERM,
    then SIGKILL if it does not exit in time. Use as a context manager so that it is
    stopped whatever happens. ``netns`` runs it inside that network namespace
    (``ip netns exec``, which execs in place, so the pid is the estimator's).
    """

    def __init__(
        self,
        *,
        listen: Sequence[str] = (),
        connect: Sequence[str] = (),
        mode: str = "peer",
        binary: str | os.PathLike[str] | None = None,
        prefix: str = PREFIX,
        estimator_id: str = "0",
        targets: Sequence[str] = (),
        log_path: str | os.PathLike[str] | None = None,
        netns: str | None = None,
        extra_args: Sequence[str] = (),
        env: Mapping[str, str] | None = None,
    ) -> None:
        self.binary = find_estimator(binary)
        self.listen = list(listen)
        self.connect = list(connect)
        self.mode = mode
        self.prefix = prefix
        self.estimator_id = estimator_id
        self.log_path = Path(log_path) if log_path else None
        cmd = [str(self.binary), "--mode", mode, "--prefix", prefix, "--id", estimator_id]
        for e in self.listen:
            cmd += ["--listen", e]
        for e in self.connect:
            cmd += ["--connect", e]
        for t in targets:
            cmd += ["--target", t]
        cmd += list(extra_args)
        if netns:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        self.cmd = cmd
        self.env = dict(os.environ, **(env or {}))
        self.proc: subprocess.Popen[bytes] | None = None
        self._log_file: Any = None

    def start(self) -> "EstimatorProcess":
        if self.proc is not None:
            raise BusError("estimator already started")
        if self.log_path is not None:
            self._log_file = open(self.log_path, "wb")
            out: Any = self._log_file
        else:
            out = subprocess.DEVNULL
        self.proc = subprocess.Popen(self.cmd, stdout=out, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        return self

    @property
    def pid(self) -> int:
        if self.proc is None:
            raise BusError("estimator not started")
        return self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def wait(self, timeout_s: float) -> int:
        """Wait for the process to exit by itself; its exit code."""
        if self.proc is None:
            raise BusError("estimator not started")
        return self.proc.wait(timeout=timeout_s)

    def stop(self, timeout_s: float = 5.0) -> int | None:
        """SIGTERM, wait up to ``timeout_s``, then SIGKILL. Returns the exit code."""
        if self.proc is None:
            return None
        try:
            if self.proc.poll() is None:
                os.kill(self.proc.pid, signal.SIGTERM)
                try:
                    self.proc.wait(timeout=timeout_s)
                except subprocess.TimeoutExpired:
                    os.kill(self.proc.pid, signal.SIGKILL)
                    self.proc.wait(timeout=timeout_s)
        except ProcessLookupError:
            pass
        finally:
            if self._log_file is not None:
                self._log_file.close()
                self._log_file = None
        return self.proc.returncode

    def log_text(self) -> str:
        """What the estimator logged so far (if it logs to a file)."""
        if self.log_path is None or not self.log_path.exists():
            return ""
        return self.log_path.read_text(errors="replace")

    def __enter__(self) -> "EstimatorProcess":
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


# ---------------------------------------------------------------------------------------
# Zenoh sessions
# ---------------------------------------------------------------------------------------


def zenoh_config(
    mode: str = "peer",
    listen: Sequence[str] = (),
    connect: Sequence[str] = (),
    scouting: bool = False,
    config_file: str | os.PathLike[str] | None = None,
) -> Any:
    """A Zenoh configuration with explicit endpoints; multicast and gossip scouting off
    unless ``scouting``. ``listen`` empty means listen on nothing (not every interface)."""
    import zenoh

    if mode not in ("peer", "client", "router"):
        raise ValueError(f"mode must be 'peer', 'client' or 'router', got {mode!r}")
    c = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    c.insert_json5("mode", json.dumps(mode))
    if listen or not config_file:
        c.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        c.insert_json5("connect/endpoints", json.dumps(list(connect)))
    c.insert_json5("scouting/multicast/enabled", json.dumps(scouting))
    c.insert_json5("scouting/gossip/enabled", json.dumps(scouting))
    return c


class Router:
    """A Zenoh session in router mode: the hub that simulator and estimator hosts connect to
    in a distributed run (``zenohd`` does the same job; see ``docs/distributed.md``)."""

    def __init__(self, listen: Sequence[str], *, scouting: bool = False, config_file: str | None = None) -> None:
        if not listen:
            raise ValueError("a router needs at least one listen endpoint, e.g. tcp/0.0.0.0:7447")
        self.listen = list(listen)
        self._config = zenoh_config("router", listen=listen, scouting=scouting, config_file=config_file)
        self.session: Any = None

    def open(self) -> "Router":
        import zenoh

        self.session = zenoh.open(self._config)
        return self

    def close(self) -> None:
        if self.session is not None:
            self.session.close()
            self.session = None

    def __enter__(self) -> "Router":
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()


# ---------------------------------------------------------------------------------------
# Inputs and outputs of a bus run
# ---------------------------------------------------------------------------------------


def _psd3(name: str, v: Any) -> np.ndarray:
    a = np.asarray(v, dtype=float)
    if a.ndim == 0:
        return float(a) * np.eye(3)
    if a.shape != (3, 3):
        raise ValueError(f"{name} must be a scalar or (3, 3), got shape {a.shape}")
    return a


@dataclasses.dataclass(frozen=True)
class FilterSetup:
    """The filter configuration of one target, as the estimator's ``Configure`` carries it
    (the same numbers the in-process filters take)."""

    mass_kg: float
    inertia_kg_m2: np.ndarray
    force_psd_n2_s: Any
    torque_psd_n2m2_s: Any
    x0: np.ndarray
    p0: np.ndarray
    #: time of ``x0`` (s), for ``init="given"``
    t0_s: float = 0.0
    #: ``"given"`` (start from ``x0`` at ``t0_s``) or ``"first_measurement"`` (position and
    #: attitude from the first pose, zero velocity, rate ``x0[10:13]``)
    init: str = "given"
    gate_probability: float | None = None
    max_substep_s: float = 0.01
    filters: tuple[str, ...] = FILTERS

    def encode(self, target: str, run_id: int) -> bytes:
        return _wire.wire_encode_configure(
            target,
            run_id,
            float(self.mass_kg),
            np.asarray(self.inertia_kg_m2, dtype=float),
            _psd3("force_psd_n2_s", self.force_psd_n2_s),
            _psd3("torque_psd_n2m2_s", self.torque_psd_n2m2_s),
            np.asarray(self.x0, dtype=float),
            np.asarray(self.p0, dtype=float),
            t0_s=float(self.t0_s),
            init=self.init,
            filters=list(self.filters),
            gate_probability=self.gate_probability,
            max_substep_s=float(self.max_substep_s),
        )


@dataclasses.dataclass
class PoseStream:
    """The poses of one target's run, one row per message (missed frames left out)."""

    t_s: np.ndarray  #: (n,) image times (s)
    r_m: np.ndarray  #: (n, 3) observer axes (m)
    q: np.ndarray  #: (n, 4) ``q_obs_from_body``, scalar first
    cov: np.ndarray  #: (n, 6, 6) on ``[r (m), dtheta (rad)]``
    force_body_n: np.ndarray | None = None  #: (n, 3) thrust held over the interval ending at each image
    torque_body_nm: np.ndarray | None = None  #: (n, 3)
    t_pub_s: np.ndarray | None = None  #: (n,) simulated publish times (s), for real-time pacing

    def __len__(self) -> int:
        return int(np.asarray(self.t_s).shape[0])

    @classmethod
    def from_measurements(
        cls, meas: Any, force_body_n: np.ndarray | None = None, torque_body_nm: np.ndarray | None = None
    ) -> "PoseStream":
        """The valid rows of a :class:`relnav.Measurements` (inputs given per image, or None)."""
        v = np.asarray(meas.valid, dtype=bool)
        pick = (lambda a: None if a is None else np.ascontiguousarray(np.asarray(a, dtype=float)[v]))
        return cls(
            t_s=pick(meas.t_s),
            r_m=pick(meas.r_m),
            q=pick(meas.q),
            cov=pick(meas.cov),
            force_body_n=pick(force_body_n),
            torque_body_nm=pick(torque_body_nm),
            t_pub_s=pick(getattr(meas, "t_pub_s", None)),
        )

    def encode(self, target: str) -> list[bytes]:
        f = lambda a: None if a is None else np.ascontiguousarray(a, dtype=float)  # noqa: E731
        return _wire.wire_encode_camera_poses(
            target, f(self.t_s), f(self.r_m), f(self.q), f(self.cov), f(self.force_body_n), f(self.torque_body_nm)
        )


@dataclasses.dataclass
class FilterTrack:
    """One filter's estimates of a run, ordered by sequence number."""

    seq: np.ndarray  #: (n,) int
    t_s: np.ndarray  #: (n,)
    states: np.ndarray  #: (n, 13)
    covariances: np.ndarray  #: (n, 12, 12)
    nis: np.ndarray  #: (n,)
    accepted: np.ndarray  #: (n,) bool
    initialised: np.ndarray  #: (n,) bool
    failed: np.ndarray  #: (n,) bool
    compute_ns: np.ndarray  #: (n,) int, the estimator's time in predict + update
    received_ns: np.ndarray  #: (n,) int, ``time.perf_counter_ns()`` when it arrived here


@dataclasses.dataclass
class BusRun:
    """Everything one target's bus run produced."""

    target: str
    run_id: int
    tracks: dict[str, FilterTrack]
    #: the estimator's final status (counters; see docs/wire.md)
    status: dict[str, Any]
    #: (n,) ``time.perf_counter_ns()`` just before each pose was put
    sent_ns: np.ndarray
    #: payloads put on the pose key (good and extra)
    sent: int

    def as_run_filter(self, filter: str) -> dict[str, np.ndarray]:
        """One filter's results keyed like ``relnav.run_filter``'s (``states``, ``covariances``,
        ``nis``, ``accepted``, ``updated``), one row per pose sent; the initialising row of a
        ``first_measurement`` run has NIS NaN and ``updated`` False, as in-process."""
        tr = self.tracks[filter]
        nis = tr.nis.copy()
        nis[tr.initialised] = np.nan
        return {
            "t_s": tr.t_s,
            "states": tr.states,
            "covariances": tr.covariances,
            "nis": nis,
            "accepted": tr.accepted & ~tr.initialised,
            "updated": ~tr.initialised & ~tr.failed,
        }

    def latency_s(self, filter: str = "ukf") -> np.ndarray:
        """Publish-to-estimate latency per pose (s) for ``filter`` (the UKF's estimate is
        published after the MEKF's, so its latency covers both)."""
        tr = self.tracks[filter]
        return (tr.received_ns - self.sent_ns[tr.seq]) * 1e-9


class _Collector:
    """Collects estimates and statuses of one target (called on Zenoh's threads)."""

    def __init__(self, target: str, filters: Sequence[str], n: int) -> None:
        self.target = target
        self.filters = tuple(filters)
        self.n = n
        self.cond = threading.Condition()
        self.estimates: dict[str, dict[int, tuple[bytes, int]]] = {f: {} for f in self.filters}
        self.statuses: list[dict[str, Any]] = []
        self.done = 0  # poses with every filter's estimate in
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
                self.estimates[filt][seq] = (data, now)
                if not all(seq in self.estimates[f] for f in self.filters):
                    return  # nobody waits for half an answer: no wake-up
                self.done += 1
            self.cond.notify_all()

    def status_for(self, run_id: int, phases: Iterable[str]) -> dict[str, Any] | None:
        ph = set(phases)
        for s in reversed(self.statuses):
            if s["run_id"] == run_id and s["phase"] in ph:
                return s
        return None

    def track(self, f: str) -> FilterTrack:
        items = sorted(self.estimates[f].items())
        try:
            d = _wire.wire_decode_estimates([data for _, (data, _) in items])
        except ValueError as e:
            raise BusError(f"malformed {f} estimate of target {self.target}: {e}") from e
        wrong = [i for i, (t, k) in enumerate(zip(d["target"], d["filter"])) if t != self.target or k != f]
        if wrong or not np.array_equal(d["seq"], [s for s, _ in items]):
            raise BusError(f"estimates on {self.target}/{f} carry another target, filter or sequence number")
        return FilterTrack(
            seq=d["seq"].astype(np.int64),
            t_s=d["t_s"],
            states=d["state"],
            covariances=d["covariance"],
            nis=d["nis"],
            accepted=d["accepted"],
            initialised=d["initialised"],
            failed=d["failed"],
            compute_ns=d["compute_ns"].astype(np.int64),
            received_ns=np.array([t for _, (_, t) in items], dtype=np.int64),
        )


@dataclasses.dataclass
class _TargetRun:
    target: str
    run_id: int
    setup: FilterSetup
    payloads: list[bytes]
    stream: PoseStream
    extra: Mapping[int, Sequence[Any]]
    collector: _Collector
    pose_pub: Any = None
    control_pub: Any = None
    subscriber: Any = None
    next_k: int = 0
    sent: int = 0
    sent_ns: np.ndarray | None = None


class Bus:
    """The simulator's side of the bus: one Zenoh session (peer with explicit endpoints by
    default, or a client of a router)."""

    def __init__(
        self,
        *,
        connect: Sequence[str] = (),
        listen: Sequence[str] = (),
        mode: str = "peer",
        prefix: str = PREFIX,
        scouting: bool = False,
        config_file: str | None = None,
        express: bool = True,
    ) -> None:
        self.prefix = prefix
        self.express = express
        self._config = zenoh_config(mode, listen=listen, connect=connect, scouting=scouting, config_file=config_file)
        self.session: Any = None
        self._gone = threading.Event()
        self._live_sub: Any = None
        self._run_counter = int(time.time() * 1000) & 0xFFFFFFFF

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
        the bus watches its token and a run fails fast if it disappears."""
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
        self._gone.clear()
        import zenoh

        def on_live(sample: Any) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                self._gone.set()

        if self._live_sub is not None:
            self._live_sub.undeclare()
        self._live_sub = self.session.liveliness().declare_subscriber(f"{self.prefix}/estimator/{eid}", on_live)
        return eid

    # -- runs ----------------------------------------------------------------------------

    def _new_run_id(self) -> int:
        self._run_counter = (self._run_counter + 1) & 0xFFFFFFFFFFFF
        return self._run_counter

    def _check(self, what: str) -> None:
        if self._gone.is_set():
            raise BusError(f"the estimator disappeared (liveliness token gone) while {what}")

    def _wait(self, col: _Collector, pred: Any, timeout_s: float, what: str) -> Any:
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

        col = _Collector(target, setup.filters, len(stream))
        tr = _TargetRun(target, self._new_run_id(), setup, stream.encode(target), stream, extra, col)
        tr.sent_ns = np.zeros(len(stream), dtype=np.int64)
        base = f"{self.prefix}/{target}"
        tr.subscriber = self.session.declare_subscriber(f"{base}/estimate/*", col.on_sample)
        block = zenoh.CongestionControl.BLOCK
        tr.pose_pub = self.session.declare_publisher(f"{base}/camera/pose", congestion_control=block, express=self.express)
        tr.control_pub = self.session.declare_publisher(f"{base}/control", congestion_control=block, express=True)
        return tr

    def _start(self, tr: _TargetRun, timeout_s: float) -> None:
        # 1. matched: a put before the estimator's subscribers are known here is lost.
        deadline = time.monotonic() + timeout_s
        while not (tr.pose_pub.matching_status.matching and tr.control_pub.matching_status.matching):
            self._check("waiting for the estimator's subscribers")
            if time.monotonic() > deadline:
                raise BusError(f"no estimator subscribes to {self.prefix}/{tr.target}/camera/pose within {timeout_s} s")
            time.sleep(0.01)
        # 2. configured: repeat the (idempotent) Configure until its status comes back.
        cfg = tr.setup.encode(tr.target, tr.run_id)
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
                raise BusError(f"the estimator refused the configuration of target {tr.target} (see its log)")
            return

    def _put_pose(self, tr: _TargetRun, k: int) -> None:
        tr.sent_ns[k] = time.perf_counter_ns()
        tr.pose_pub.put(tr.payloads[k])
        tr.sent += 1
        for item in tr.extra.get(k, ()):
            if isinstance(item, tuple) and item[0] == "control":
                tr.control_pub.put(item[1])
            else:
                tr.pose_pub.put(item)
                tr.sent += 1

    def _finish(self, tr: _TargetRun, timeout_s: float, shutdown: bool) -> BusRun:
        n = len(tr.payloads)
        self._wait(tr.collector, lambda: tr.collector.done >= n, timeout_s, "waiting for the last estimates")
        tr.control_pub.put(_wire.wire_encode_end_of_run(tr.target, tr.run_id, tr.sent, shutdown))
        status = self._wait(tr.collector, lambda: tr.collector.status_for(tr.run_id, ("finished",)), timeout_s, "waiting for the end-of-run status")
        return BusRun(
            target=tr.target,
            run_id=tr.run_id,
            tracks={f: tr.collector.track(f) for f in tr.setup.filters},
            status=status,
            sent_ns=tr.sent_ns if tr.sent_ns is not None else np.zeros(0, dtype=np.int64),
            sent=tr.sent,
        )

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
        ``k`` goes out at wall time ``(t_pub[k] - t_pub[0]) / speed`` after the start (or
        ``k / rate_hz`` if ``rate_hz`` is given), with no window. ``extra[target][k]``: payloads
        put right after pose ``k`` (bytes on the pose key, or ``("control", bytes)``), for
        bad-input tests. ``shutdown``: the last end-of-run asks the estimator to exit.
        ``max_in_flight``: in real-time pacing, a target with that many poses unanswered
        waits (the run then falls behind real time rather than queueing without bound).
        """
        if pace not in ("flow", "realtime"):
            raise ValueError(f"pace must be 'flow' or 'realtime', got {pace!r}")
        if window < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        if self.session is None:
            raise BusError("the bus is not open")
        trs: list[_TargetRun] = []
        try:
            for target, (stream, setup) in runs.items():
                trs.append(self._prepare(target, stream, setup, (extra or {}).get(target, {})))
            for tr in trs:
                self._start(tr, timeout_s)
            if pace == "flow":
                self._send_flow(trs, window, timeout_s)
            else:
                self._send_paced(trs, speed, rate_hz, max_in_flight, timeout_s)
            out = {}
            for i, tr in enumerate(trs):
                out[tr.target] = self._finish(tr, timeout_s, shutdown and i == len(trs) - 1)
            return out
        finally:
            for tr in trs:
                self._cleanup(tr)

    def run(self, target: str, stream: PoseStream, setup: FilterSetup, **kw: Any) -> BusRun:
        """One target's run (see :meth:`run_many`)."""
        return self.run_many({target: (stream, setup)}, **kw)[target]

    def _send_flow(self, trs: list[_TargetRun], window: int, timeout_s: float) -> None:
        active = [tr for tr in trs if tr.payloads]
        while active:
            progressed = False
            for tr in active:
                n = len(tr.payloads)
                col = tr.collector
                # Send as many as the window allows without waiting.
                while tr.next_k < n and tr.next_k - col.done < window:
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
                self._wait(tr.collector, lambda: tr.next_k - tr.collector.done <= window - low, timeout_s, f"waiting for the estimate of pose {k - window}")

    def _send_paced(self, trs: list[_TargetRun], speed: float, rate_hz: float | None, max_in_flight: int, timeout_s: float) -> None:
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
        t0 = time.perf_counter()
        for rel, i, k in events:
            _sleep_until(t0 + rel)
            if k % 256 == 0:
                self._check("publishing poses")
            tr = trs[i]
            if k - tr.collector.done >= max_in_flight:
                # The estimator is this far behind: stop adding to the queues (the run falls
                # behind real time instead of piling up payloads without bound).
                self._wait(tr.collector, lambda: k - tr.collector.done < max_in_flight, timeout_s, f"waiting for the estimator to catch up at pose {k}")
            self._put_pose(tr, k)

    def shutdown_estimator(self, target: str = "shutdown", timeout_s: float = 10.0) -> None:
        """Ask the estimator to exit (an end-of-run with ``shutdown`` for a target with no run)."""
        import zenoh

        pub = self.session.declare_publisher(f"{self.prefix}/{target}/control", congestion_control=zenoh.CongestionControl.BLOCK)
        try:
            deadline = time.monotonic() + timeout_s
            while not pub.matching_status.matching:
                if time.monotonic() > deadline:
                    raise BusError("no estimator subscribes to the control key")
                time.sleep(0.01)
            pub.put(_wire.wire_encode_end_of_run(target, 0, 0, True))
        finally:
            pub.undeclare()


@contextlib.contextmanager
def estimator_bus(
    connect: Sequence[str] = (),
    *,
    mode: str = "peer",
    binary: str | os.PathLike[str] | None = None,
    log_path: str | os.PathLike[str] | None = None,
    timeout_s: float = 20.0,
    prefix: str = PREFIX,
) -> Iterator[Bus]:
    """A bus with an estimator ready on it: with ``connect`` endpoints, find the estimator
    there (directly or through a router); without, start one on a free loopback port and
    stop it (by pid) on the way out, whatever happens."""
    est = None
    if not connect:
        ep = tcp_endpoint("127.0.0.1")
        est = EstimatorProcess(listen=[ep], binary=binary, log_path=log_path, prefix=prefix).start()
        connect, mode = [ep], "peer"
    try:
        with Bus(connect=connect, mode=mode, prefix=prefix) as b:
            if est is not None and not est.alive():
                raise BusError(f"the estimator exited at start (code {est.proc.returncode if est.proc else None}); {est.log_text()[-500:]}")
            b.wait_for_estimator(timeout_s=timeout_s)
            yield b
    finally:
        if est is not None:
            est.stop()


# ---------------------------------------------------------------------------------------
# Command line: python -m relnav.bus router | replay
# ---------------------------------------------------------------------------------------


def _save_run(path: Path, run: BusRun) -> None:
    arrays: dict[str, np.ndarray] = {"sent_ns": run.sent_ns}
    for f, tr in run.tracks.items():
        for field in dataclasses.fields(FilterTrack):
            arrays[f"{f}_{field.name}"] = getattr(tr, field.name)
    arrays["status_json"] = np.array(json.dumps(run.status))
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def load_run_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """Read a file written by ``python -m relnav.bus replay``: ``{"status": ..., "<filter>_<field>": array}``."""
    with np.load(path) as z:
        out: dict[str, Any] = {k: z[k] for k in z.files if k != "status_json"}
        out["status"] = json.loads(str(z["status_json"]))
    return out


def _cmd_router(args: argparse.Namespace) -> int:
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    with Router(args.listen, scouting=args.scouting, config_file=args.zenoh_config):
        print(f"relnav router listening on {', '.join(args.listen)}", flush=True)
        stop.wait()
    return 0


def _cmd_replay(args: argparse.Namespace) -> int:
    """Publish poses from an .npz file (t_s, r_m, q, cov, optional force_body_n,
    torque_body_nm) with the configuration in a JSON file; write the estimates."""
    with np.load(args.poses) as z:
        get = lambda k: z[k] if k in z.files else None  # noqa: E731
        stream = PoseStream(z["t_s"], z["r_m"], z["q"], z["cov"], get("force_body_n"), get("torque_body_nm"), get("t_pub_s"))
    cfg = json.loads(Path(args.setup).read_text())
    for k in ("inertia_kg_m2", "force_psd_n2_s", "torque_psd_n2m2_s", "x0", "p0"):
        cfg[k] = np.asarray(cfg[k], dtype=float)
    if "filters" in cfg:
        cfg["filters"] = tuple(cfg["filters"])
    setup = FilterSetup(**cfg)
    with Bus(connect=args.connect, mode=args.mode, prefix=args.prefix, config_file=args.zenoh_config) as bus:
        bus.wait_for_estimator(timeout_s=args.timeout)
        run = bus.run(args.target, stream, setup, pace=args.pace, window=args.window, speed=args.speed, timeout_s=args.timeout, shutdown=args.shutdown)
    _save_run(Path(args.out), run)
    st = run.status
    print(f"{args.target}: {run.sent} poses sent, {st['received']} received, {st['rejected']} rejected, {st['lost']} lost, {st['missing']} missing")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m relnav.bus", description="relnav Zenoh bus helpers")
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("router", help="run a Zenoh router (the hub of a distributed run) until SIGINT/SIGTERM")
    r.add_argument("--listen", action="append", required=True, metavar="ENDPOINT", help="e.g. tcp/0.0.0.0:7447")
    r.add_argument("--scouting", action="store_true", help="turn on multicast/gossip scouting")
    r.add_argument("--zenoh-config", help="Zenoh JSON5 config file to start from")
    r.set_defaults(func=_cmd_router)
    q = sub.add_parser("replay", help="publish a run's poses to an estimator and save its estimates")
    q.add_argument("--connect", action="append", required=True, metavar="ENDPOINT")
    q.add_argument("--mode", default="client", choices=("peer", "client"))
    q.add_argument("--prefix", default=PREFIX)
    q.add_argument("--zenoh-config")
    q.add_argument("--target", default="target0")
    q.add_argument("--poses", required=True, help=".npz with t_s, r_m, q, cov[, force_body_n, torque_body_nm, t_pub_s]")
    q.add_argument("--setup", required=True, help="JSON with the FilterSetup fields")
    q.add_argument("--out", required=True, help=".npz to write the estimates to")
    q.add_argument("--pace", default="flow", choices=("flow", "realtime"))
    q.add_argument("--window", type=int, default=16)
    q.add_argument("--speed", type=float, default=1.0)
    q.add_argument("--timeout", type=float, default=30.0)
    q.add_argument("--shutdown", action="store_true", help="ask the estimator to exit at the end")
    q.set_defaults(func=_cmd_replay)
    args = p.parse_args(argv)
    try:
        return int(args.func(args))
    except (BusError, ValueError, OSError) as e:
        print(f"relnav.bus: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
