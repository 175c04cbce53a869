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


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that is free on ``host`` right now (for ``quic/`` endpoints)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def free_endpoint(protocol: str, host: str = "127.0.0.1") -> str:
    """``<protocol>/<host>:<free port>``: a UDP port for ``quic``, a TCP port otherwise."""
    port = free_udp_port(host) if protocol == "quic" else free_tcp_port(host)
    return f"{protocol}/{host}:{port}"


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
        #: how many times the process was started (``restart`` starts it again)
        self.starts = 0

    def start(self) -> "EstimatorProcess":
        if self.proc is not None:
            raise BusError("estimator already started")
        if self.log_path is not None:
            # A restarted estimator appends to the log of its earlier lives.
            self._log_file = open(self.log_path, "ab" if self.starts else "wb")
            out: Any = self._log_file
        else:
            out = subprocess.DEVNULL
        self.proc = subprocess.Popen(self.cmd, stdout=out, stderr=subprocess.STDOUT, env=self.env, start_new_session=True)
        self.starts += 1
        return self

    def restart(self, timeout_s: float = 5.0) -> "EstimatorProcess":
        """Stop the process (if it still runs; a dead one is reaped) and start a new one with
        the same command line: what ``Bus(on_estimator_loss="restart")`` calls."""
        self.stop(timeout_s)
        self.proc = None
        return self.start()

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


#: Reconnection schedule of sessions made without a config file (ms; doubling).
RECONNECT = {"period_init_ms": 250, "period_max_ms": 1000, "period_increase_factor": 2}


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
    if not config_file:
        # Reconnect soon after a router restart or a link drop (Zenoh's default waits up to
        # 4 s between attempts); a config file decides for itself.
        c.insert_json5("connect/retry", json.dumps(RECONNECT))
    return c


class Router:
    """A Zenoh session in router mode: the hub that simulator and estimator hosts connect to
    in a distributed run (``zenohd`` does the same job; see ``docs/distributed.md``)."""

    def __init__(self, listen: Sequence[str], *, scouting: bool = False, config_file: str | None = None) -> None:
        if not listen:
            raise ValueError("a router needs at least one listen endpoint, e.g. tcp/0.0.0.0:7447")
        self.listen = list(listen)
        self._args = dict(listen=list(listen), scouting=scouting, config_file=config_file)
        zenoh_config("router", **self._args)  # a bad config fails here, not at open
        self.session: Any = None

    def open(self) -> "Router":
        """Open (or, after :meth:`close`, open again: a router restart)."""
        import zenoh

        if self.session is not None:
            raise BusError("the router is already open")
        self.session = zenoh.open(zenoh_config("router", **self._args))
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

    def slice(self, start: int, stop: int | None = None) -> "PoseStream":
        """Rows ``start:stop`` (the poses a resumed run sends to a new estimator)."""
        cut = (lambda a: None if a is None else np.ascontiguousarray(np.asarray(a)[start:stop]))
        return PoseStream(cut(self.t_s), cut(self.r_m), cut(self.q), cut(self.cov), cut(self.force_body_n), cut(self.torque_body_nm), cut(self.t_pub_s))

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
    #: (n,) int, pose-key payloads the estimator had received in its run when it answered
    #: (a jump by more than one between answered poses: it received poses whose answers
    #: were lost on the way back)
    estimator_received: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(0, dtype=np.int64))


@dataclasses.dataclass
class BusRun:
    """Everything one target's bus run produced.

    After a fault (``Bus(on_estimator_loss="wait"|"restart")``) some poses may have no
    estimate: ``tracks`` then hold the answered poses only (``seq`` is the pose's index in
    the stream), ``gaps`` say what happened and ``segments`` list the estimator runs the
    stream was split into (a replaced estimator starts a new one)."""

    target: str
    run_id: int
    tracks: dict[str, FilterTrack]
    #: the estimator's final status (counters; see docs/wire.md), summed over the segments,
    #: plus the bus's own account: ``unanswered`` (poses of the stream without every
    #: filter's estimate), ``gaps`` and ``segments``
    status: dict[str, Any]
    #: (n,) ``time.perf_counter_ns()`` just before each pose was put (0: never put)
    sent_ns: np.ndarray
    #: payloads put on the pose key (good and extra), all segments
    sent: int
    #: poses in the stream
    n_poses: int = -1
    #: one dict per outage (see ``docs/distributed.md``)
    gaps: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    #: one dict per estimator run: ``run_id``, ``first_index``, ``init``, ``omega0_b_rad_s``,
    #: ``status`` (its final status, or None if that estimator died)
    segments: list[dict[str, Any]] = dataclasses.field(default_factory=list)

    def answered(self) -> np.ndarray:
        """(n,) bool: poses with an estimate from every filter."""
        n = self.n_poses if self.n_poses >= 0 else max((len(t.seq) for t in self.tracks.values()), default=0)
        ok = np.ones(n, dtype=bool)
        for tr in self.tracks.values():
            have = np.zeros(n, dtype=bool)
            have[tr.seq] = True
            ok &= have
        return ok

    def as_run_filter(self, filter: str) -> dict[str, np.ndarray]:
        """One filter's results keyed like ``relnav.run_filter``'s (``states``, ``covariances``,
        ``nis``, ``accepted``, ``updated``), one row per pose of the stream; the initialising
        row of a ``first_measurement`` run has NIS NaN and ``updated`` False, as in-process.
        Poses left unanswered by a fault hold NaN (``updated`` and ``accepted`` False)."""
        tr = self.tracks[filter]
        nis = tr.nis.copy()
        nis[tr.initialised] = np.nan
        out = {
            "t_s": tr.t_s,
            "states": tr.states,
            "covariances": tr.covariances,
            "nis": nis,
            "accepted": tr.accepted & ~tr.initialised,
            "updated": ~tr.initialised & ~tr.failed,
        }
        n = self.n_poses if self.n_poses >= 0 else len(tr.seq)
        if len(tr.seq) == n and np.array_equal(tr.seq, np.arange(n)):
            return out
        full: dict[str, np.ndarray] = {}
        for k, v in out.items():
            fill = False if v.dtype == bool else np.nan
            a = np.full((n,) + v.shape[1:], fill, dtype=v.dtype)
            a[tr.seq] = v
            full[k] = a
        return full

    def latency_s(self, filter: str = "ukf") -> np.ndarray:
        """Publish-to-estimate latency per pose (s) for ``filter`` (the UKF's estimate is
        published after the MEKF's, so its latency covers both)."""
        tr = self.tracks[filter]
        return (tr.received_ns - self.sent_ns[tr.seq]) * 1e-9


class _EstimatorLost(Exception):
    """Internal: the estimator's liveliness token went while the bus tolerates that."""


def _estimate_offset(field: str) -> int:
    """Byte offset of a field of the estimate message (docs/wire.md, from relnav-wire)."""
    for name, off, _ in _wire.wire_field_offsets("estimate"):
        if name == field:
            return int(off)
    raise KeyError(field)


class _Collector:
    """Collects estimates and statuses of one target (called on Zenoh's threads).

    Estimates are filed by the pose's index in the stream: the sequence number of the
    current segment plus ``offset`` (the index of that segment's first pose)."""

    def __init__(self, target: str, filters: Sequence[str], n: int) -> None:
        self.target = target
        self.filters = tuple(filters)
        self.n = n
        self.cond = threading.Condition()
        #: filter -> pose index -> (payload, arrival ns, sequence number on the wire)
        self.estimates: dict[str, dict[int, tuple[bytes, int, int]]] = {f: {} for f in self.filters}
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
        items = sorted(self.estimates[f].items())
        try:
            d = _wire.wire_decode_estimates([data for _, (data, _, _) in items])
        except ValueError as e:
            raise BusError(f"malformed {f} estimate of target {self.target}: {e}") from e
        wrong = [i for i, (t, k) in enumerate(zip(d["target"], d["filter"])) if t != self.target or k != f]
        if wrong or not np.array_equal(d["seq"], [s for _, (_, _, s) in items]):
            raise BusError(f"estimates on {self.target}/{f} carry another target, filter or sequence number")
        off = _estimate_offset("received")
        counts = np.array([int.from_bytes(data[off : off + 8], "little") for _, (data, _, _) in items], dtype=np.int64)
        return FilterTrack(
            estimator_received=counts,
            seq=np.array([g for g, _ in items], dtype=np.int64),
            t_s=d["t_s"],
            states=d["state"],
            covariances=d["covariance"],
            nis=d["nis"],
            accepted=d["accepted"],
            initialised=d["initialised"],
            failed=d["failed"],
            compute_ns=d["compute_ns"].astype(np.int64),
            received_ns=np.array([t for _, (_, t, _) in items], dtype=np.int64),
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
    #: payloads put on the pose key in the current segment (what its end-of-run announces)
    sent: int = 0
    sent_total: int = 0
    sent_ns: np.ndarray | None = None
    #: the window counts only poses sent after this index (those before a gap are in doubt)
    base: int = 0
    configured: bool = False
    #: the setup the current segment was configured with
    seg_setup: FilterSetup | None = None
    segments: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    gaps: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    #: poses never put (due while the estimator was away)
    skipped: int = 0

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
                raise BusError(f"the estimator refused the configuration of target {tr.target} (see its log; too many targets?)")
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

    def _result(self, tr: _TargetRun) -> BusRun:
        col = tr.collector
        for seg in tr.segments[:-1]:
            if seg["status"] is None:  # an estimator that died left no final status
                seg["status"] = col.status_for(seg["run_id"], ("finished",))
        final = tr.segments[-1]["status"]
        status = dict(final)
        if len(tr.segments) > 1:
            for key in ("received", "rejected", "lost", "missing", "gated_mekf", "gated_ukf", "filter_errors"):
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
            status=status,
            sent_ns=tr.sent_ns if tr.sent_ns is not None else np.zeros(0, dtype=np.int64),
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
        ``k`` goes out at wall time ``(t_pub[k] - t_pub[0]) / speed`` after the start (or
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
            _sleep_until(pacer.t0 + rel)
            self._check("publishing poses")
            tr = trs[i]
            if tr.outstanding(k) >= max_in_flight:
                # The estimator is this far behind: stop adding to the queues (the run falls
                # behind real time instead of piling up payloads without bound).
                self._wait(tr.collector, lambda: tr.outstanding(k) < max_in_flight, timeout_s, f"waiting for the estimator to catch up at pose {k}")
            self._put_pose(tr, k)
            tr.next_k = k + 1
            pacer.i += 1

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
    config_file: str | os.PathLike[str] | None = None,
    secure: str | os.PathLike[str] | None = None,
    secure_transport: str | None = None,
    on_estimator_loss: str = "fail",
    recovery_timeout_s: float = 30.0,
    estimator_args: Sequence[str] = (),
) -> Iterator[Bus]:
    """A bus with an estimator ready on it: with ``connect`` endpoints, find the estimator
    there (directly or through a router); without, start one on a free loopback port and
    stop it (by pid) on the way out, whatever happens.

    ``secure``: a lab directory (``python -m relnav.security lab DIR``): the bus connects
    as the ``camera`` identity over mutual TLS; without ``connect``, a TLS router with the
    access-control policy is started on loopback (in this process) and the estimator
    connects to it as ``estimator``; ``secure_transport``: ``"quic"`` or ``"tls"`` for that
    loopback router (default ``security.DEFAULT_TRANSPORT``). ``config_file``: a Zenoh config for the bus's session.
    ``on_estimator_loss="restart"`` restarts the estimator this started (see :class:`Bus`)."""
    import tempfile

    est = None
    router = None
    tmp = tempfile.TemporaryDirectory(prefix="relnav-bus-") if secure else None
    restart = None
    try:
        if secure:
            from relnav import security

            try:
                lab = security.Lab.load(secure)
                lab.credential(security.CAMERA)
                if not connect:
                    lab.credential(security.ESTIMATOR)
                    lab.credential(security.ROUTER)
            except (OSError, KeyError, ValueError) as e:
                raise BusError(f"secure lab {secure}: {str(e).strip(chr(34))}") from None
            if connect:
                if mode != "client":
                    raise BusError("a secure bus connects to a router: use mode='client'")
                config_file = security.write_config(Path(tmp.name) / "camera.json5", security.client_config(lab, security.CAMERA, list(connect)))
            else:
                ep = free_endpoint(secure_transport or security.DEFAULT_TRANSPORT)
                rcfg = security.write_config(Path(tmp.name) / "router.json5", security.router_config(lab, [ep], prefix=prefix))
                ecfg = security.write_config(Path(tmp.name) / "estimator.json5", security.client_config(lab, security.ESTIMATOR, [ep]))
                config_file = security.write_config(Path(tmp.name) / "camera.json5", security.client_config(lab, security.CAMERA, [ep]))
                router = Router([ep], config_file=str(rcfg)).open()
                est = EstimatorProcess(
                    mode="client", binary=binary, log_path=log_path, prefix=prefix,
                    extra_args=["--zenoh-config", str(ecfg), *estimator_args],
                ).start()
                connect, mode = [], "client"
        elif not connect:
            ep = tcp_endpoint("127.0.0.1")
            est = EstimatorProcess(listen=[ep], binary=binary, log_path=log_path, prefix=prefix, extra_args=estimator_args).start()
            connect, mode = [ep], "peer"
        if on_estimator_loss == "restart":
            if est is None:
                raise BusError("on_estimator_loss='restart' needs an estimator started here (no connect endpoints)")
            restart = est.restart
        with Bus(connect=connect, mode=mode, prefix=prefix, config_file=config_file,
                 on_estimator_loss=on_estimator_loss, recovery_timeout_s=recovery_timeout_s, restart=restart) as b:
            if est is not None and not est.alive():
                raise BusError(f"the estimator exited at start (code {est.proc.returncode if est.proc else None}); {est.log_text()[-500:]}")
            b.wait_for_estimator(timeout_s=timeout_s)
            yield b
    finally:
        if est is not None:
            est.stop()
        if router is not None:
            router.close()
        if tmp is not None:
            tmp.cleanup()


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
    with Bus(connect=args.connect, mode=args.mode, prefix=args.prefix, config_file=args.zenoh_config,
             on_estimator_loss=args.on_estimator_loss, recovery_timeout_s=args.recovery_timeout) as bus:
        bus.wait_for_estimator(timeout_s=args.timeout)
        run = bus.run(args.target, stream, setup, pace=args.pace, window=args.window, speed=args.speed, timeout_s=args.timeout, shutdown=args.shutdown)
    _save_run(Path(args.out), run)
    st = run.status
    print(f"{args.target}: {run.sent} poses sent, {st['received']} received, {st['rejected']} rejected, {st['lost']} lost, "
          f"{st['missing']} missing; {st['unanswered']} unanswered, {len(run.gaps)} gaps")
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
    q.add_argument("--on-estimator-loss", default="fail", choices=("fail", "wait"),
                   help="if the estimator's liveliness token goes mid-run: fail, or wait for it (or a replacement)")
    q.add_argument("--recovery-timeout", type=float, default=30.0, help="longest wait (s) for the estimator to come back")
    q.set_defaults(func=_cmd_replay)
    args = p.parse_args(argv)
    try:
        return int(args.func(args))
    except (BusError, ValueError, OSError) as e:
        print(f"relnav.bus: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
