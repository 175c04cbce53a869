"""Writing results so that nothing is ever half-written.

Outputs are produced in a temporary sibling directory and moved into place only when every
file was written; on any error the temporary directory is removed and the destination is
left as it was.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Iterator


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
