"""Writing results so that nothing is ever half-written, lost or left stale.

An output directory (``--out``) is one of two kinds:

* **swapped** (``run``, ``replay``, ``propagate``): :func:`output_dir` stages every file in
  a temporary sibling (``.DIR.relnav-tmp-XXXXXXXX``) and, when all were written, puts the
  staged directory in place of ``DIR`` in one atomic exchange (``renameat2(2)``
  ``RENAME_EXCHANGE``; two renames where the filesystem lacks it). The previous run's files
  go as a whole, so nothing of it survives next to the new results (no stale figures), and
  a failure or Ctrl-C leaves ``DIR`` as it was.
* **resumable** (``montecarlo``): :func:`campaign_dir` works in ``DIR`` itself, because trial
  files accumulate across invocations; each file is written atomically (temporary name,
  then ``os.replace``).

Both refuse a directory relnav did not write: a directory relnav wrote holds the marker
:data:`MARKER` (JSON: what wrote it, the command, the files it wrote); any other non-empty
directory is left alone. ``--force`` replaces a previous run, but not files someone else put
there. Both take an exclusive lock (``flock`` on ``.DIR.relnav-lock`` beside ``DIR``) for the
whole command, so a second writer of the same directory fails at once with a clear message
instead of silently replacing the first one's results; and, holding it, both remove the
temporaries an interrupted writer left (staging directories, ``.trial_*.tmp.npz``).
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import fcntl
import json
import os
import platform
import re
import shutil
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np

#: The file that says "relnav wrote this directory" (JSON).
MARKER = ".relnav-output"
#: Infix of staging directories and other temporaries (stale ones are removed on start).
TMP_INFIX = ".relnav-tmp-"

#: Names earlier relnav versions (before the marker) wrote; a directory holding only these
#: counts as relnav's own.
_LEGACY_RUN = re.compile(r"(run\.parquet|summary\.json|scenario\.json|fiducials_body_m\.csv|report\.html|"
                         r"propagation\.csv|animation\.(gif|mp4)|(tracking|errors)_\w+\.png|mekf_minus_ukf\.png|nis\.png)")
_LEGACY_CAMPAIGN = re.compile(r"(trials|summary\.json|scenario\.json|campaign\.npz|report\.html|mc_\w+\.png)")


class OutputError(ValueError):
    """An output location cannot be used; the message says which and why (one line)."""


def relnav_version() -> str:
    from importlib import metadata

    try:
        return metadata.version("relnav")
    except metadata.PackageNotFoundError:
        return "unknown"


# ---------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------


def _missing_parents(p: Path) -> list[Path]:
    """The ancestors of ``p`` (nearest first) that do not exist yet."""
    out = []
    for a in p.parents:
        if a.exists():
            break
        out.append(a)
    return out


def check_writable_parent(path: Path, what: str) -> None:
    """``path`` can be created: its nearest existing ancestor is a writable directory."""
    for a in path.parents:
        if a.exists() or a.is_symlink():
            if not a.is_dir():
                raise OutputError(f"{what} {path}: {a} is a file, not a directory")
            if not os.access(a, os.W_OK | os.X_OK):
                raise OutputError(f"{what} {path}: cannot write in {a} (permission denied)")
            return


def _oserror(what: str, path: Path, e: OSError) -> OutputError:
    return OutputError(f"{what} {path}: cannot write: {e.strerror or e}")


def _marker(d: Path) -> dict[str, Any] | None:
    """The marker of ``d``, or None without one; a damaged marker reads as ``{}``."""
    p = d / MARKER
    if not p.exists():
        return None
    try:
        m = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    return m if isinstance(m, dict) else {}


def _entries(d: Path) -> list[str]:
    return sorted(e.name for e in os.scandir(d) if e.name != MARKER)


def _owner_kind(d: Path) -> tuple[str | None, dict[str, Any] | None]:
    """What wrote ``d`` (``"run"``, ``"campaign"``, ... or None: not relnav) and its marker."""
    m = _marker(d)
    if m is not None:
        return str(m.get("kind", "run")), m
    names = _entries(d)
    if "run.parquet" in names and all(_LEGACY_RUN.fullmatch(n) for n in names):
        return "run", None
    if "propagation.csv" in names and all(_LEGACY_RUN.fullmatch(n) for n in names):
        return "propagation", None
    if "trials" in names and "scenario.json" in names and all(_LEGACY_CAMPAIGN.fullmatch(n) for n in names):
        return "campaign", None
    return None, None


_KIND_WORDS = {"run": "a single run", "replay": "a replay", "propagation": "a propagation", "campaign": "a Monte Carlo campaign"}


def _refuse_foreign(dest: Path, kind: str, force: bool, label: str) -> None:
    """Raise unless ``dest`` may be (re)written as ``kind`` (module doc)."""
    if dest.is_symlink() and not dest.exists():
        raise OutputError(f"{label} {dest}: is a dangling symbolic link")
    if not dest.exists():
        return
    if not dest.is_dir():
        raise OutputError(f"{label} {dest}: is a file, not a directory")
    if not _entries(dest) and _marker(dest) is None:
        return
    owner, marker = _owner_kind(dest)
    if owner is None:
        raise OutputError(f"{label} {dest}: is not empty and was not written by relnav (no {MARKER} file); "
                          "choose a new or empty directory")
    swap_kinds = ("run", "replay", "propagation")
    if kind == "campaign":
        if owner != "campaign":
            raise OutputError(f"{label} {dest}: holds {_KIND_WORDS.get(owner, owner)}; choose another directory")
        return
    if owner == "campaign":
        raise OutputError(f"{label} {dest}: holds a Monte Carlo campaign; choose another directory")
    if owner not in swap_kinds:
        raise OutputError(f"{label} {dest}: holds {owner} output; choose another directory")
    if not force:
        raise OutputError(f"{label} {dest}: already holds results; choose another directory, or --force to replace them")
    listed = set(marker.get("files", [])) if marker else None
    foreign = [n for n in _entries(dest)
               if (n not in listed if listed is not None else not _LEGACY_RUN.fullmatch(n))]
    if foreign:
        shown = ", ".join(foreign[:5]) + (", ..." if len(foreign) > 5 else "")
        raise OutputError(f"{label} {dest}: --force would delete {len(foreign)} file(s) relnav did not write "
                          f"({shown}); move them out first")


# ---------------------------------------------------------------------------------------
# Lock and temporaries
# ---------------------------------------------------------------------------------------


def lock_path(dest: Path) -> Path:
    return dest.parent / f".{dest.name}.relnav-lock"


@contextlib.contextmanager
def _locked(dest: Path, label: str, command: str) -> Iterator[None]:
    """Hold the exclusive lock of ``dest`` (module doc); the lock file goes with it."""
    path = lock_path(dest)
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise _oserror(label, dest, e) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            try:
                holder = os.read(fd, 300).decode("utf-8", "replace").strip() or "unknown"
            finally:
                os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputError(f"{label} {dest}: another relnav is writing it ({holder}); "
                                  "wait for it to finish or choose another directory") from None
            raise _oserror(label, dest, e) from None
        # the file may have been unlinked by its previous holder between open and flock
        try:
            same = os.stat(path).st_ino == os.fstat(fd).st_ino
        except FileNotFoundError:
            same = False
        if same:
            break
        os.close(fd)
    try:
        os.ftruncate(fd, 0)
        os.write(fd, f"pid {os.getpid()}: {command}".encode()[:300])
        yield
    finally:
        with contextlib.suppress(OSError):
            os.unlink(path)
        os.close(fd)


def _stale_staging(dest: Path) -> list[Path]:
    """Staging and swap-out directories of ``dest`` left by an interrupted writer, and the
    hidden ``.DIR.XXXXXXXX`` directories earlier versions could leave."""
    parent, name = dest.parent, dest.name
    if not parent.is_dir():
        return []
    old_style = re.compile(re.escape(f".{name}.") + r"[a-z0-9_]{8}")
    out = []
    for e in os.scandir(parent):
        n = e.name
        ours = n.startswith(f".{name}{TMP_INFIX}") or n.startswith(f"..{name}{TMP_INFIX}")
        if (ours or old_style.fullmatch(n)) and e.is_dir(follow_symlinks=False):
            out.append(Path(e.path))
    return out


def _remove_tree(p: Path) -> None:
    shutil.rmtree(p, ignore_errors=True)


# ---------------------------------------------------------------------------------------
# Swapped output directories
# ---------------------------------------------------------------------------------------

_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Atomically swap two existing paths (Linux renameat2); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _write_marker(d: Path, kind: str, command: str, files: list[str]) -> None:
    data = {"written_by": f"relnav {relnav_version()}", "kind": kind, "command": command,
            "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "files": sorted(files)}
    tmp = d / f"{MARKER}{TMP_INFIX}{os.getpid()}"
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, d / MARKER)


def register_file(d: Path, name: str) -> None:
    """Add ``name`` (written into relnav's directory ``d`` later, e.g. ``report.html``) to its
    marker, so that ``--force`` knows it as relnav's."""
    m = _marker(d)
    if m is None:
        return
    files = set(m.get("files", []))
    if name not in files:
        _write_marker(d, str(m.get("kind", "run")), str(m.get("command", "")), [*files, name])


@dataclass
class Staged:
    """An output directory being written (:func:`output_dir`): write into :attr:`path`."""

    dest: Path
    path: Path
    kind: str
    command: str


@contextlib.contextmanager
def output_dir(dest: Path, kind: str, *, force: bool = False, command: str = "", label: str = "--out") -> Iterator[Staged]:
    """Check, lock and stage the swapped output directory ``dest`` (module doc).

    Everything that can be refused is refused here, before the caller computes anything:
    ``dest`` is a file, is not relnav's, already holds results without ``force``, is being
    written by another relnav, or cannot be written (the staging directory is created
    now). The body writes into ``staged.path``; on a normal exit that becomes ``dest``; on
    any exception (Ctrl-C included) it is removed and ``dest`` is untouched.
    """
    dest = Path(dest)
    real = Path(os.path.realpath(dest)) if dest.is_symlink() else dest
    _refuse_foreign(real, kind, force, label)
    check_writable_parent(real, label)
    created = _missing_parents(real)
    try:
        real.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _oserror(label, dest, e) from None
    try:
        with _locked(real, label, command):
            _recover(real)
            _refuse_foreign(real, kind, force, label)  # again, now that no one else writes it
            for stale in _stale_staging(real):
                _remove_tree(stale)
            try:
                tmp = Path(tempfile.mkdtemp(prefix=f".{real.name}{TMP_INFIX}", dir=real.parent))
                os.chmod(tmp, 0o777 & ~_umask())  # mkdtemp's 0700 is for the staging only
            except OSError as e:
                raise _oserror(label, dest, e) from None
            staged = Staged(dest, tmp, kind, command)
            try:
                yield staged
                _commit(staged, real, label)
            finally:
                _remove_tree(tmp)
    except BaseException:
        for p in created:
            with contextlib.suppress(OSError):
                p.rmdir()
        raise


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _commit(staged: Staged, real: Path, label: str) -> None:
    tmp = staged.path
    files = [e.name for e in os.scandir(tmp) if e.name != MARKER]
    try:
        _write_marker(tmp, staged.kind, staged.command, files)
        if not real.exists():
            os.rename(tmp, real)
        elif not _exchange(tmp, real):
            # no atomic exchange here: move the previous results aside first (a crash
            # between the two renames is undone by _recover on the next start)
            old = Path(tempfile.mkdtemp(prefix=f".{real.name}{TMP_INFIX}old-", dir=real.parent))
            os.rename(real, old)
            os.rename(tmp, real)
            _remove_tree(old)
    except OSError as e:
        raise _oserror(label, staged.dest, e) from None


def _recover(real: Path) -> None:
    """Put back previous results a writer moved aside and could not replace (``_commit``)."""
    if real.exists():
        return
    aside = sorted(p for p in _stale_staging(real) if p.name.startswith(f".{real.name}{TMP_INFIX}old-"))
    if aside:
        os.rename(aside[-1], real)


@contextlib.contextmanager
def atomic_output_dir(dest: Path) -> Iterator[Path]:
    """Yield a temporary directory; on success its files replace those of the same name in
    ``dest`` (``dest`` is normally a fresh staging directory of :func:`output_dir`)."""
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise OutputError(f"{dest}: is a file, not a directory")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}{TMP_INFIX}", dir=dest.parent))
    try:
        yield tmp
        dest.mkdir(exist_ok=True)
        for f in tmp.iterdir():
            os.replace(f, dest / f.name)
    finally:
        _remove_tree(tmp)


# ---------------------------------------------------------------------------------------
# Resumable (campaign) directories
# ---------------------------------------------------------------------------------------


def campaign_temporaries(d: Path) -> list[Path]:
    """Temporary files a campaign writer leaves when killed (its trial and aggregate files
    are written under these names first)."""
    out = [p for p in d.glob(".*.tmp*") if p.is_file()]
    trials = d / "trials"
    if trials.is_dir():
        out += [p for p in trials.glob(".trial_*.tmp.npz") if p.is_file()]
    return out


def _clean_campaign(d: Path) -> None:
    for p in campaign_temporaries(d):
        with contextlib.suppress(OSError):
            p.unlink()


@contextlib.contextmanager
def campaign_dir(dest: Path, *, command: str = "", label: str = "--out") -> Iterator[Path]:
    """Check, lock and open the resumable directory ``dest`` (module doc); yields it.

    Created with its marker if new; refused if it holds anything but a campaign. Stale
    temporaries are removed on entry and on exit, whatever the exit.
    """
    dest = Path(dest)
    _refuse_foreign(dest, "campaign", False, label)
    check_writable_parent(dest, label)
    created = ([] if dest.exists() else [dest]) + _missing_parents(dest)  # innermost first
    try:
        dest.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _oserror(label, dest, e) from None
    ok = wrote_marker = False
    try:
        with _locked(dest, label, command):
            _refuse_foreign(dest, "campaign", False, label)
            try:
                dest.mkdir(exist_ok=True)
                if _marker(dest) is None:
                    _write_marker(dest, "campaign", command, [])
                    wrote_marker = True
            except OSError as e:
                raise _oserror(label, dest, e) from None
            _clean_campaign(dest)
            try:
                yield dest
                ok = True
            finally:
                _clean_campaign(dest)
    finally:
        if not ok and not (dest / "trials").exists():
            # nothing was computed: leave no trace of this attempt
            if wrote_marker:
                with contextlib.suppress(OSError):
                    (dest / MARKER).unlink()
            for p in created:
                with contextlib.suppress(OSError):
                    p.rmdir()


# ---------------------------------------------------------------------------------------
# Small helpers
# ---------------------------------------------------------------------------------------


def json_default(o: Any) -> Any:
    """``json.dumps(default=...)`` for numpy values."""
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.bool_):
        return bool(o)
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    return str(o)


def machine_description(*extra: str) -> str:
    """The machine a number came from: cores, CPU model, OS, Python (and ``extra`` parts)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    parts = [f"{os.cpu_count()} cores", cpu, f"{platform.system()} {platform.release()}", f"Python {platform.python_version()}"]
    return ", ".join(parts + list(extra))
