"""Files that are complete or absent: every output is written under a temporary name in
its folder and renamed into place (a rename within one file system is atomic), so a run
that fails or is killed never leaves a half-written file under its own name; a write that
fails, or is stopped by an exception or by SIGTERM through the CLI, removes its temporary
file too (only a hard kill can leave a hidden ``.name.partial``)."""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def atomic_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.partial")


def replace_atomically(tmp: Path, final: Path):
    os.replace(tmp, final)


@contextlib.contextmanager
def atomic_file(path: Path):
    """Yield the temporary path to write ``path`` through; renamed into place when the
    block ends, removed if it raises (SystemExit and KeyboardInterrupt included)."""
    path = Path(path)
    tmp = atomic_path(path)
    try:
        yield tmp
        replace_atomically(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
