"""Running ParaView: pvpython found on the PATH, drawn on the display, else on an Xvfb display
of its own, else offscreen; its version, and whether it reads VTKHDF series."""

from __future__ import annotations

import contextlib
import os
import re
import select
import shutil
import subprocess
import time
from pathlib import Path

ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")  # the colour escapes of ParaView's log lines


def has_display():
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))

def find_pvpython():
    """pvpython (or pvbatch) on the PATH, or None."""
    return shutil.which("pvpython") or shutil.which("pvbatch")

def pvpython_command(pvpython, script, screenshot, frame=-1, show="failure", offscreen=False):
    """The pvpython command that draws ``screenshot`` (``offscreen``: with offscreen
    rendering, for EGL or OSMesa builds of ParaView on a machine without a display)."""
    return [pvpython, *(["--force-offscreen-rendering"] if offscreen else []), str(script), "--screenshot",
            str(Path(screenshot).resolve()), "--frame", str(frame), "--show", show]

@contextlib.contextmanager
def virtual_display(timeout=20.0):
    """The DISPLAY of an Xvfb server started for the block and stopped after it, or None
    where Xvfb is not installed or does not start (Xvfb picks a free display number and
    tells it once ready, through -displayfd)."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        yield None
        return
    read, write = os.pipe()
    # -noreset: the server would otherwise restart when pvpython closes its probe connection,
    # and refuse the next one ("bad X server connection")
    command = [xvfb, "-displayfd", str(write), "-screen", "0", "1920x1200x24", "-nolisten", "tcp", "-noreset"]
    process = subprocess.Popen(command, pass_fds=(write,), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    os.close(write)
    number = b""
    try:
        deadline = time.monotonic() + timeout
        while not number.endswith(b"\n") and time.monotonic() < deadline:
            ready, _, _ = select.select([read], [], [], max(0.0, deadline - time.monotonic()))
            chunk = os.read(read, 16) if ready else b""
            if not chunk:
                break
            number += chunk
        yield f":{int(number)}" if number.strip().isdigit() else None
    finally:
        os.close(read)
        process.terminate()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def run_pvpython(pvpython, script, screenshot, frame, show):
    """(ok, why) of drawing ``screenshot`` with pvpython: on the display where there is
    one, else on an Xvfb display of its own, else with offscreen rendering."""
    def attempt(command, env=None):
        try:
            result = subprocess.run(command, capture_output=True, text=True, timeout=900, env=env)
        except (OSError, subprocess.TimeoutExpired) as error:
            return False, str(error)
        output = ANSI.sub("", result.stderr).splitlines()
        lines = [line for line in output if "ERR|" in line or "rror" in line] or output
        ok = result.returncode == 0 and Path(screenshot).exists()
        # a VTK log line ("(  1.2s) [paraview ] vtkReader.cxx:123 ERR| ...") without its prefix
        why = lines[-1].split("ERR|", 1)[-1].strip(" -") if lines else f"exit status {result.returncode}"
        return ok, why

    Path(screenshot).unlink(missing_ok=True)
    if has_display():
        return attempt(pvpython_command(pvpython, script, screenshot, frame, show))
    with virtual_display() as display:
        if display is not None:
            ok, why = attempt(pvpython_command(pvpython, script, screenshot, frame, show),
                              env=dict(os.environ, DISPLAY=display))
            if ok:
                return ok, why
    return attempt(pvpython_command(pvpython, script, screenshot, frame, show, offscreen=True))


def paraview_version(executable):
    """(major, minor) of a ParaView executable (pvpython, paraview), or None if it does not say."""
    try:
        result = subprocess.run([executable, "--version"], capture_output=True, text=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return None
    found = re.search(r"(\d+)\.(\d+)", ANSI.sub("", result.stdout + result.stderr))
    return (int(found.group(1)), int(found.group(2))) if found else None

def vtkhdf_unreadable(folder, executable):
    """Why ``executable`` cannot read the VTKHDF series in ``folder`` (ParaView before 5.12
    reads no VTKHDF PolyData: "Unknown data set type: PolyData"), or None."""
    if (Path(folder) / "particles.pvd").exists() or executable is None:
        return None
    version = paraview_version(executable)
    if version is None or version >= (5, 12):
        return None
    return (f"{folder} holds VTKHDF series (particles.vtkhdf), which ParaView reads from 5.12 on; "
            f"{Path(executable).name} is ParaView {version[0]}.{version[1]}: install ParaView 5.12 or later, or "
            f"write .pvd series (the default; standard_writers(vtk_format='pvd'))")
