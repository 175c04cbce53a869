"""Helpers of the command-line tests: the real ``relnav`` as a subprocess, one-line error
checks, directory snapshots (the user's files intact) and an unwritable directory."""

from __future__ import annotations

import contextlib
import hashlib
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Iterator

import pytest

REPO = Path(__file__).resolve().parents[1]
SHORT = ["--set", "scenario.duration_s=2.0"]
#: Address space of a CLI child: a command that would try to hold tens of GB fails inside
#: the test (MemoryError) instead of taking the shared machine down.
CHILD_ADDRESS_SPACE = 4 << 30
#: The module run as ``python -m MODULE``: ``relnav`` (its ``__main__``); set
#: ``RELNAV_CLI_MODULE=relnav.cli`` to run these tests against a tree without one.
CLI_MODULE = os.environ.get("RELNAV_CLI_MODULE", "relnav")


def _limit_memory() -> None:
    resource.setrlimit(resource.RLIMIT_AS, (CHILD_ADDRESS_SPACE, CHILD_ADDRESS_SPACE))


def relnav(*args: str, cwd: Path = REPO, timeout: float = 300, module: str = CLI_MODULE) -> subprocess.CompletedProcess[str]:
    """``python -m relnav ARGS``; a child still running at ``timeout`` is killed (its whole
    process group) and the test fails with what it printed."""
    p = subprocess.Popen([sys.executable, "-m", module, *args], cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         text=True, start_new_session=True, preexec_fn=_limit_memory)
    try:
        out, err = p.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        kill_group(p)
        out, err = p.communicate()
        pytest.fail(f"relnav {' '.join(args)} still running after {timeout} s\nstdout: {out[-2000:]}\nstderr: {err[-2000:]}")
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


def start(*args: str, cwd: Path = REPO) -> subprocess.Popen[str]:
    """``python -m relnav ARGS`` in its own process group (the caller stops it: ``kill_group``)."""
    return subprocess.Popen([sys.executable, "-m", CLI_MODULE, *args], cwd=cwd, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True, preexec_fn=_limit_memory)


def kill_group(p: subprocess.Popen[str]) -> None:
    """Stop ``p`` and everything it started (its process group), by id."""
    with contextlib.suppress(ProcessLookupError):
        os.killpg(p.pid, signal.SIGKILL)
    with contextlib.suppress(subprocess.TimeoutExpired):
        p.wait(timeout=30)


def group_gone(pgid: int, within_s: float = 20.0) -> bool:
    """Every process of group ``pgid`` has exited (zombies left for init are not counted)."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        alive = []
        for d in Path("/proc").iterdir():
            if not d.name.isdigit():
                continue
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                alive.append(d.name)
        if not alive:
            return True
        time.sleep(0.2)
    return False


def assert_one_line_error(p: subprocess.CompletedProcess[str], *needles: str, status: int = 2) -> None:
    assert p.returncode == status, f"exit status should be {status}, got {p.returncode}\n{p.stderr}"
    err = p.stderr.strip()
    assert "Traceback" not in err, err
    assert len(err.splitlines()) == 1, f"expected a one-line error, got:\n{err}"
    assert err.startswith("relnav: error:"), err
    for n in needles:
        assert n in err, f"{n!r} not in {err!r}"


def snapshot(d: Path) -> dict[str, tuple[int, str]]:
    """Every file under ``d`` (hidden ones too): relative path -> (mtime_ns, sha256)."""
    out = {}
    if not d.exists():
        return out
    for p in sorted(d.rglob("*")):
        if p.is_file():
            out[str(p.relative_to(d))] = (p.stat().st_mtime_ns, hashlib.sha256(p.read_bytes()).hexdigest())
    return out


def siblings(d: Path) -> list[str]:
    """Names next to ``d`` that belong to it (staging directories, locks): what a command
    may leave behind."""
    return sorted(e.name for e in d.parent.iterdir() if e.name != d.name and d.name in e.name)


@contextlib.contextmanager
def unwritable(d: Path) -> Iterator[Path]:
    """``d`` made unwritable for this user: ``chattr +i`` for root (permissions do not stop
    root), mode 0555 otherwise; restored afterwards."""
    d.mkdir(parents=True, exist_ok=True)
    if os.geteuid() == 0:
        if shutil.which("chattr") is None or subprocess.run(["chattr", "+i", str(d)], capture_output=True).returncode:
            pytest.skip("cannot make a directory unwritable for root here (no chattr +i)")
        try:
            yield d
        finally:
            subprocess.run(["chattr", "-i", str(d)], check=True)
    else:
        mode = d.stat().st_mode
        d.chmod(0o555)
        try:
            yield d
        finally:
            d.chmod(mode)


def first_fast(cases: list[tuple]) -> list:
    """Parametrize cases where only the first runs in the fast loop (``-m "not slow"``)."""
    return [pytest.param(*cases[0]), *(pytest.param(*c, marks=pytest.mark.slow) for c in cases[1:])]
