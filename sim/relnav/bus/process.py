"""Finding, starting and stopping the ``relnav-estimator`` process, and free loopback
endpoints for it (a test's or a local run's estimator listens on one of those)."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
from pathlib import Path
from typing import Any, Mapping, Sequence

from relnav.bus.common import PREFIX, BusError

#: Environment variable naming the estimator binary.
ESTIMATOR_ENV = "RELNAV_ESTIMATOR"


def repo_root() -> Path:
    """The checkout this package lives in (``sim/relnav/bus/process.py`` → three levels up)."""
    return Path(__file__).resolve().parents[3]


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
