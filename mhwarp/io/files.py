"""Files that are complete or absent: every output is written under a temporary name in
its folder and renamed into place (a rename within one file system is atomic), so a run
that fails or is killed never leaves a half-written file under its own name; a write that
fails, or is stopped by an exception or by SIGTERM through the CLI, removes its temporary
file too (only a hard kill can leave a hidden ``.name.partial``)."""

from __future__ import annotations

import contextlib
import errno
import os
import shutil
from pathlib import Path


def atomic_path(path: Path) -> Path:
    return path.with_name(f".{path.name}.partial")


def replace_atomically(tmp: Path, final: Path):
    os.replace(tmp, final)


def own_partials(folder):
    """The temporary files (``.*.partial``) of the run in ``folder``: at its top level, in
    checkpoints/ and in the VTK series' folders (vtk*/ and their series), never in a
    folder that is not the run's (another run's, holding its own lock, or anything else)."""
    folder = Path(folder)
    places = [folder, folder / "checkpoints"]
    for series in sorted(folder.glob("vtk*")):
        if series.is_dir() and not (series / LOCK_NAME).exists():
            places += [series] + [p for p in sorted(series.iterdir()) if p.is_dir()]
    for place in places:
        if place.is_dir():
            yield from place.glob(".*.partial")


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


LOCK_NAME = ".mhwarp.lock"
_held = {}  # folder (resolved) -> [file descriptor, depth]: this process's run folders


class FolderBusy(RuntimeError):
    """A run folder is held by another process (its lock file names the pid)."""


@contextlib.contextmanager
def hold_run_folder(folder):
    """The run folder ``folder`` belongs to this process while the block runs: a lock file
    ``.mhwarp.lock`` with the pid, locked with flock (the kernel lets go of it when the
    process dies, however it dies: SIGKILL, out of memory). A lock file whose process is
    gone (stale: its pid dead, no flock) is taken over; one held by a live process raises
    FolderBusy naming its pid. Re-entrant within a
    process. Taking the lock removes the ``.partial`` files a killed writer left (nobody
    else writes in the folder now). OSError where the folder cannot be written."""
    import fcntl  # lazy: Unix only (Warp also runs on Windows, which has no flock)

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = str(folder.resolve())
    if key in _held:
        _held[key][1] += 1
        try:
            yield
        finally:
            _held[key][1] -= 1
        return
    path = folder / LOCK_NAME
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        text = os.pread(fd, 64, 0).decode(errors="replace").strip()
        os.close(fd)
        who = f"pid {text}" if text.isdigit() else "a process"
        raise FolderBusy(f"{folder} is in use by another mhwarp process ({who}, lock file {LOCK_NAME}): wait for "
                         "it to end, or give another folder") from None
    except BaseException:
        os.close(fd)
        raise
    try:
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        _held[key] = [fd, 1]
        for partial in own_partials(folder):  # left by a writer of this run that was killed
            partial.unlink(missing_ok=True)
    except BaseException:
        os.close(fd)
        raise
    try:
        yield
    finally:
        # the file stays (removing it would let a process that opened it meanwhile lock a
        # file no longer in the folder); emptied, it names no one
        _held.pop(key, None)
        try:
            os.ftruncate(fd, 0)
        except OSError:
            pass
        os.close(fd)  # and the flock with it


class DiskFull(OSError):
    """Too little free space for the next output (checked before it is written: an HDF5
    write that meets a full disk fails deep inside the library, and can crash it)."""

    def __init__(self, message):
        super().__init__(errno.ENOSPC, message)

    def __str__(self):
        return self.strerror


def free_bytes(folder):
    """Bytes free to this user on the file system of ``folder`` (of its nearest existing
    parent while it does not exist yet)."""
    folder = Path(folder).absolute()
    while not folder.exists() and folder != folder.parent:
        folder = folder.parent
    return shutil.disk_usage(folder).free


def ensure_space(folder, needed, what):
    """Raise DiskFull unless the file system of ``folder`` has ``needed`` bytes free for
    ``what`` (named in the message)."""
    free = free_bytes(folder)
    if free < needed:
        raise DiskFull(f"the disk of {folder} is full for {what}: {free / 1e6:.3g} MB free, about "
                       f"{needed / 1e6:.3g} MB needed")
