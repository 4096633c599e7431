"""A run's folder: what a run writes there (RUN_OUTPUTS), the checks that make a folder a
run's own before any work (writable, of its own, not another run's), the lock of one
process a folder, the pruning of VTK series before a resume, and the folder of a stage
checkpoint."""

from __future__ import annotations

import contextlib
import os
import re
import shutil
from pathlib import Path

from ..errors import SceneError
from ..io.checkpoint import CheckpointError
from ..io.files import FolderBusy, hold_run_folder
from ..io.vtp import read_pvd, write_pvd
from .config import short

# what a run writes into its folder (mhwarp.io, Pipeline.write_results, plot_run)
RUN_OUTPUTS = ("results.h5", "results.csv", "summary.json", "stress_strain.png", "broken_bonds.png", "checkpoints",
               "vtk", "vtk-stages")


# the longest path a run writes inside its folder (a stage frame's temporary file)
LONGEST_OUTPUT = "vtk-stages/contacts/.frame_000000000.vtp.partial"


def held_folder(folder, role):
    """hold_run_folder(folder) (mhwarp.io.files: one process per run folder), its refusals
    as one line: ``role`` '--output' for a new run, 'resume' for one resumed there."""
    @contextlib.contextmanager
    def held():
        try:
            lock = hold_run_folder(folder)
            lock.__enter__()
        except FolderBusy as error:
            if role == "--output":
                raise SceneError("--output", str(error), "give another folder, or wait for that run") from None
            raise CheckpointError(f"cannot resume: {error}") from None
        except OSError as error:
            if role == "--output":
                raise SceneError("--output", f"{short(str(folder))} cannot be written ({error.strerror or error})",
                                 "give a folder you can write to") from None
            raise CheckpointError(f"cannot resume into {short(str(folder))}: it cannot be written "
                                  f"({error.strerror or error}); resume writes next to its checkpoint: copy the run "
                                  "folder to a place you can write and resume the copy") from None
        with contextlib.ExitStack() as stack:
            stack.push(lock)
            yield
    return held()


def claim_output_folder(folder, overwrite=False):
    """Make ``folder`` this run's: refuse one with another run's outputs (they would mix:
    results overwritten, VTK series appended), or with ``overwrite`` remove those outputs."""
    folder = check_output_folder(folder)
    found = [name for name in RUN_OUTPUTS if (folder / name).exists()]
    if not found:
        return
    if not overwrite:
        raise SceneError("--output", f"{folder} holds the outputs of another run ({', '.join(found)})",
                         "give a new folder, resume that run with `mhwarp resume`, or pass --overwrite to replace it")
    for name in found:
        path = folder / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()


def check_output_folder(folder):
    """``folder`` (a Path) made and probed as a place the run can write (created if
    missing). The current folder and those above it are refused (removing their outputs
    would reach into what is not the run's), as is a path whose outputs would exceed the
    system's length limit."""
    folder = Path(folder)
    if str(folder) in ("", "."):
        raise SceneError("--output", f"{str(folder)!r} is not a folder of its own", "give a new folder name")
    try:
        here, there = Path.cwd().resolve(), folder.resolve()
    except OSError as error:
        raise SceneError("--output", f"{short(str(folder))} cannot be resolved ({error.strerror or error})",
                         "give a folder you can write to") from None
    if there == here or there in here.parents:
        raise SceneError("--output", f"{short(str(folder))} is the current folder or one above it, not a folder of "
                         "its own", "give a new folder name")
    try:
        limit = os.pathconf(next(p for p in (there, *there.parents) if p.exists()), "PC_PATH_MAX")
    except (OSError, ValueError, StopIteration):
        limit = 4096
    length = len(os.fsencode(there / LONGEST_OUTPUT))
    if length >= limit:
        raise SceneError("--output", f"a path of {len(os.fsencode(there)):,} bytes makes the run's outputs "
                         f"{length:,} bytes long, beyond the system's {limit:,}", "give a shorter folder path")
    try:  # a place that cannot be written (read-only, name too long) is found now, not after the stages
        if folder.exists() and not folder.is_dir():
            raise SceneError("--output", f"{folder} is a file", "give a folder name")
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".mhwarp-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise SceneError("--output", f"{short(str(folder))} cannot be written ({error.strerror or error})",
                         "give a folder you can write to") from None
    return folder


def prune_series(folder, keep):
    """Drop the frames of the .pvd series in ``folder`` whose step (frame_<step>.vtp) fails
    ``keep(step)``: their entries and files (a resumed run writes them again)."""
    for pvd in sorted(Path(folder).glob("*.pvd")):
        try:
            entries = read_pvd(pvd)
        except Exception:  # noqa: BLE001 (an unreadable collection is rewritten from what follows)
            entries = []
        kept, seen = [], set()
        for t, name in entries:
            match = re.search(r"frame_(\d+)\.vt", name or "")
            if match and keep(int(match.group(1))) and name not in seen:
                kept.append((t, name))
                seen.add(name)
            elif match and not keep(int(match.group(1))):
                (pvd.parent / name).unlink(missing_ok=True)
        if kept != entries:
            write_pvd(pvd, kept)



def run_folder(checkpoint_path):
    """The run folder of a stage checkpoint: <run>/checkpoints/<stage>.h5 gives <run>."""
    path = Path(checkpoint_path).resolve()
    return path.parent.parent if path.parent.name == "checkpoints" else path.parent

