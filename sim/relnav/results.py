"""Writing results so that nothing is ever half-written.

Outputs are produced in a temporary sibling directory and moved into place only when every
file was written; on any error the temporary directory is removed and the destination is
left as it was.
"""

from __future__ import annotations

import contextlib
import os
import platform
import shutil
import tempfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np


@contextlib.contextmanager
def atomic_output_dir(dest: Path) -> Iterator[Path]:
    """Yield a temporary directory; on success its files replace those of the same name in ``dest``."""
    dest = Path(dest)
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", dir=dest.parent))
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    dest.mkdir(exist_ok=True)
    for f in tmp.iterdir():
        os.replace(f, dest / f.name)
    tmp.rmdir()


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
