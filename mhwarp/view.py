"""Looking at a run: a ParaView script with views that show the failure (disks as exact
circles, intact bonds, breaks by mode with a legend, walls, colour bars, the run's time
steps), opened in the ParaView GUI where there is a display, or drawn to a PNG by pvpython
(headless: on an Xvfb display of its own, else offscreen); without ParaView, a PNG drawn with
matplotlib."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

from .io.vtp import read_pvd
from .paraview import write_script
from .picture import picture
from .pvpython import find_pvpython, has_display, run_pvpython, vtkhdf_unreadable

SHOWS = ("failure", "rotation", "force_chains", "displacement")


def find_series(output):
    out = Path(output)
    for folder in (out / "vtk", out):
        if (folder / "particles.pvd").exists() or (folder / "particles.vtkhdf").exists():
            return folder
    raise SystemExit(f"no particles.pvd or particles.vtkhdf under {out} (or {out}/vtk): run mhwarp first")


def frame_count(folder):
    """The frames of the particles series in ``folder`` (.pvd or .vtkhdf)."""
    folder = Path(folder)
    if (folder / "particles.pvd").exists():
        return len(read_pvd(folder / "particles.pvd"))
    import h5py  # lazy: h5py takes 0.2 s to import
    with h5py.File(folder / "particles.vtkhdf", "r") as f:
        return int(f["VTKHDF/Steps"].attrs["NSteps"])


def check_frame(folder, frame):
    """Refuse a frame outside the run's, in one line naming --frame and the valid range."""
    count = frame_count(folder)
    if not -count <= frame < count:
        raise SystemExit(f"mhwarp view: --frame {frame}: the run in {folder} has {count} frames: give -{count} "
                         f"to {count - 1} (-1, the default, is the last)")

def check_screenshot(screenshot):
    """Refuse a picture into a folder that does not exist, in one line."""
    parent = Path(screenshot).expanduser().resolve().parent
    if not parent.is_dir():
        raise SystemExit(f"mhwarp view: --screenshot {screenshot}: the folder {parent} does not exist: create it "
                         f"(mkdir -p {parent}) or give a path in an existing folder")
    if not os.access(parent, os.W_OK):
        raise SystemExit(f"mhwarp view: --screenshot {screenshot}: the folder {parent} is not writable: give a "
                         f"path in a folder you can write")

def view(output, screenshot=None, frame=-1, show="failure", renderer="auto"):
    """Open a run in ParaView, or draw frame ``frame`` (default the last) to ``screenshot``.
    ``show``: 'failure' (disks by |rotation|, intact bonds, breaks by mode), 'force_chains'
    (contacts by normal force) or 'displacement'; ``renderer``: 'auto' (pvpython where
    installed, else matplotlib), 'paraview' or 'matplotlib'."""
    if show not in SHOWS:
        raise SystemExit(f"--show {show!r}: use one of {', '.join(SHOWS)}")
    folder = find_series(output)
    check_frame(folder, frame)
    if screenshot:
        check_screenshot(screenshot)
    script = write_script(folder)
    if screenshot:
        pvpython = find_pvpython() if renderer in ("auto", "paraview") else None
        why_not = vtkhdf_unreadable(folder, pvpython)
        if why_not and renderer == "paraview":
            print(f"mhwarp view: {why_not}", file=sys.stderr)
            return 1
        if why_not:
            print(f"mhwarp view: {why_not}; drawing with matplotlib instead", file=sys.stderr)
            pvpython = None
        if pvpython:
            ok, why = run_pvpython(pvpython, script, screenshot, frame, show)
            if ok:
                print(f"wrote {screenshot} with {Path(pvpython).name} ({show}; ParaView script {script})",
                      file=sys.stderr)
                return 0
            if renderer == "paraview":
                print(f"{Path(pvpython).name} could not draw {screenshot}: {why[:300]}", file=sys.stderr)
                return 1
            print(f"{Path(pvpython).name} could not draw ({why[:200]}); drawing with matplotlib instead",
                  file=sys.stderr)
        elif renderer == "paraview":
            print("pvpython is not on the PATH: install ParaView 5.11 or later", file=sys.stderr)
            return 1
        return picture(folder, screenshot, frame, show)
    paraview = shutil.which("paraview")
    if not has_display():
        pvpython = find_pvpython()
        hint = f" ({pvpython} draws it headless)" if pvpython else ""
        print(f"no display here ($DISPLAY and $WAYLAND_DISPLAY are unset): draw a picture with `mhwarp view "
              f"{output} --screenshot view.png`{hint}, or run `paraview --script={script}` where there is a screen",
              file=sys.stderr)
        return 0
    if paraview is None:
        print(f"ParaView is not on PATH here. On a machine with ParaView 5.11 or later:\n"
              f"  paraview --script={script}", file=sys.stderr)
        return 0
    why_not = vtkhdf_unreadable(folder, paraview)
    if why_not:
        print(f"mhwarp view: {why_not}", file=sys.stderr)
        return 1
    return subprocess.call([paraview, f"--script={script}"])
