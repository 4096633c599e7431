"""Looking at a run: a ParaView script with views that show the failure (disks as exact
circles, intact bonds, breaks by mode with a legend, walls, colour bars, the run's time
steps), opened in the ParaView GUI where there is a display, or drawn to a PNG by pvpython
(headless: on an Xvfb display of its own, else offscreen); without ParaView, a PNG drawn with
matplotlib."""

from __future__ import annotations

import contextlib
import os
import re
import select
import shutil
import subprocess
import sys
import time
from pathlib import Path

# The one palette of the views and plots (broken_bonds.png too). Break modes, index =
# break_mode: intact, tension, compression, shear, rolling.
MODE_COLOURS = ["#3a6ea5", "#d62728", "#7b3fb5", "#ff9f1c", "#2ca02c"]
MODE_LABELS = ["intact", "tension", "compression", "shear", "rolling"]
DIVERGING = ["#3b4cc0", "#d4d4d4", "#b40426"]  # signed values: negative, zero, positive (ParaView's Cool to Warm)
SEQUENTIAL = ["#f2e6b1", "#3b0f70"]           # magnitudes: zero (not white: it shows on the background), top
BEYOND = ["#0b1245", "#4a0010"]               # beyond the clipped range: below, above
COMPRESSION = ["#fdd49e", "#b30000"]          # contact compression: zero, top
TENSION = ["#c6dbef", "#08519c"]              # bond tension: zero, top
PLAIN_DISK = "#dedad0"                        # the disks under the force chains
CLIP_PERCENTILE = 98                          # colour ranges end at this percentile of |value|
SHOWS = ("failure", "rotation", "force_chains", "displacement")

PARAVIEW_SCRIPT = r'''# Written by `mhwarp view`: a ParaView (5.11 or later) view of the mhwarp run in FOLDER.
#   GUI:         paraview --script=THIS_FILE
#   picture:     pvpython THIS_FILE --screenshot out.png [--frame -1]
#                [--show failure|rotation|force_chains|displacement]
#                (headless: `mhwarp view --screenshot` starts Xvfb for it; by hand: xvfb-run -a pvpython ...,
#                or pvpython --force-offscreen-rendering ... with an EGL or OSMesa build of ParaView)
# Disks are Point Gaussian "Plain circle" splats of their radius (exact circles), coloured by
# their signed rotation (failure), non-affine displacement, or displacement; broken bonds are
# lines between the centres of their pair, coloured by mode; force chains are bands of width
# by force (contacts in compression, bonds in tension).
import argparse
import os
import sys

from paraview.simple import *  # noqa: F403

paraview.simple._DisableFirstRenderCameraReset()  # the camera set below stays

FOLDER = @FOLDER@
MODE_COLOURS = @MODE_COLOURS@
MODE_LABELS = @MODE_LABELS@
DIVERGING = @DIVERGING@
SEQUENTIAL = @SEQUENTIAL@
BEYOND = @BEYOND@
COMPRESSION = @COMPRESSION@
TENSION = @TENSION@
PLAIN_DISK = @PLAIN_DISK@
CLIP_PERCENTILE = @CLIP_PERCENTILE@

parser = argparse.ArgumentParser()
parser.add_argument("--screenshot")
parser.add_argument("--frame", type=int, default=-1)
parser.add_argument("--show", default="failure", choices=["failure", "rotation", "force_chains", "displacement"])
parser.add_argument("--width", type=int, default=0)
args, _ = parser.parse_known_args(sys.argv[1:])


def rgb(colour):
    return [int(colour[k:k + 2], 16) / 255.0 for k in (1, 3, 5)]


def series(name):
    for ext, reader in ((".pvd", "PVDReader"), (".vtkhdf", "VTKHDFReader")):
        path = os.path.join(FOLDER, name + ext)
        if os.path.exists(path):
            source = globals()[reader](FileName=path)
            RenameSource(name, source)
            return source
    return None


def setattrs(obj, **values):
    for key, value in values.items():  # properties that other ParaView versions lack are skipped
        try:
            setattr(obj, key, value)
        except (AttributeError, ValueError):
            pass


particles, bonds, contacts, breaks, walls = (series(n) for n in ("particles", "bonds", "contacts", "breaks", "walls"))
steps = particles.TimestepValues
times = [float(t) for t in steps] if hasattr(steps, "__len__") else [float(steps or 0.0)]
times = times or [0.0]
if not -len(times) <= args.frame < len(times):
    sys.exit("mhwarp_view.py: --frame %d: this run has %d frames: give -%d to %d (-1, the default, is the last)"
             % (args.frame, len(times), len(times), len(times) - 1))
time = times[args.frame]
scene = GetAnimationScene()
scene.UpdateAnimationUsingDataTimeSteps()
scene.AnimationTime = time

view = GetActiveViewOrCreate("RenderView")
view.ViewTime = time
setattrs(view, OrientationAxesVisibility=0, UseColorPaletteForBackground=0, Background=[1.0, 1.0, 1.0],
         InteractionMode="2D", CameraParallelProjection=1)

# the disks: exact circles of their radius
import numpy as np  # noqa: E402
from vtkmodules.util.numpy_support import vtk_to_numpy  # noqa: E402

particles.UpdatePipeline(time)
data = servermanager.Fetch(particles)
point_arrays = data.GetPointData()


def point_values(name):
    array = point_arrays.GetArray(name)
    return None if array is None else vtk_to_numpy(array).astype(float)


show = args.show
if show == "failure" and point_values("non_affine_displacement") is None:
    show = "rotation"  # a run written before the non-affine displacement
if show == "rotation" and point_values("rotation") is None:
    show = "displacement"
disk_source, signed = particles, False
if show == "failure":  # the band: what a homogeneous strain of the specimen does not explain
    colour_by, title = "non_affine_displacement", "non-affine displacement since the start [m]"
elif show == "rotation":
    colour_by, signed = "rotation", True
    title = "rotation since the start [rad]"
elif show in ("displacement", "force_chains"):
    colour_by, title = "displacement", "displacement since the start [m]"
values = point_values(colour_by)
if values is None:
    colour_by, values = "radius", point_values("radius")
magnitude = np.linalg.norm(values, axis=1) if values.ndim > 1 else np.abs(values)
top = float(np.percentile(magnitude, CLIP_PERCENTILE)) if len(magnitude) else 1.0
top = top if top > 0 else 1.0
clipped = int(np.count_nonzero(magnitude > top))
disks = Show(disk_source, view)
disks.SetRepresentationType("Point Gaussian")
setattrs(disks, ShaderPreset="Plain circle", ScaleByArray=1, SetScaleArray=["POINTS", "radius"], UseScaleFunction=0,
         GaussianRadius=1.0)
ColorBy(disks, ("POINTS", colour_by, "Magnitude"))
disk_lut = GetColorTransferFunction(colour_by)
if show == "force_chains":
    disk_lut.RGBPoints = [0.0] + rgb(PLAIN_DISK) + [top] + rgb(PLAIN_DISK)  # plain disks under the chains
elif signed:  # diverging: clockwise blue, counter-clockwise red, still disks grey
    low, mid, high = DIVERGING
    disk_lut.RGBPoints = [-top] + rgb(low) + [0.0] + rgb(mid) + [top] + rgb(high)
else:
    disk_lut.RGBPoints = [0.0] + rgb(SEQUENTIAL[0]) + [top] + rgb(SEQUENTIAL[1])
disk_lut.VectorMode = "Magnitude"
setattrs(disk_lut, ColorSpace="Diverging" if signed else "Lab")  # a sequential map not through white
disk_lut.RescaleOnVisibilityChange = 0
setattrs(disk_lut, AutomaticRescaleRangeMode="Never")
disk_lut.RescaleTransferFunction(-top if signed else 0.0, top)
if show != "force_chains":  # the colours beyond the range are marked, and named on the bar
    setattrs(disk_lut, UseAboveRangeColor=1, AboveRangeColor=rgb(BEYOND[1]))
    if signed:
        setattrs(disk_lut, UseBelowRangeColor=1, BelowRangeColor=rgb(BEYOND[0]))
bars = []
if show != "force_chains":
    disks.SetScalarBarVisibility(view, True)
    bar_title = "%s\nclipped at %s%.3g (the %dth percentile\nof the magnitude): %d disks beyond, darker" % (
        title, "+-" if signed else "", top, CLIP_PERCENTILE, clipped)
    bars.append((GetScalarBar(disk_lut, view), bar_title))
    setattrs(bars[-1][0], DrawAboveRangeSwatch=1, AboveRangeAnnotation="beyond",
             DrawBelowRangeSwatch=1 if signed else 0, BelowRangeAnnotation="beyond")

bounds = data.GetBounds()
radius_max = float(data.GetPointData().GetArray("radius").GetRange()[1])
radius_mean = float(np.mean(vtk_to_numpy(data.GetPointData().GetArray("radius"))))
x0, x1, y0, y1 = bounds[0] - radius_max, bounds[1] + radius_max, bounds[2] - radius_max, bounds[3] + radius_max
lift = 0.01 * max(x1 - x0, y1 - y0)  # lines and points drawn in front of the disks

BAND_SCRIPT = """
import numpy as np
from vtkmodules.util.numpy_support import vtk_to_numpy, numpy_to_vtk
from vtkmodules.vtkCommonCore import vtkPoints
from vtkmodules.vtkCommonDataModel import vtkCellArray
source, out = self.GetPolyDataInput(), self.GetPolyDataOutput()
points, lines = np.zeros((0, 2)), np.zeros((0, 2), int)
if source.GetNumberOfPoints():
    points = vtk_to_numpy(source.GetPoints().GetData())[:, :2].astype(float)
if source.GetNumberOfLines():
    lines = vtk_to_numpy(source.GetLines().GetConnectivityArray()).reshape(-1, 2)
force = vtk_to_numpy(source.GetCellData().GetArray('normal_force')).astype(float) if len(lines) else np.zeros(0)
keep = force * %(sign)r > 0
lines, force = lines[keep], force[keep]
a, b = points[lines[:, 0]], points[lines[:, 1]]
along = b - a
length = np.maximum(np.linalg.norm(along, axis=1), 1e-300)
side = np.stack([-along[:, 1], along[:, 0]], axis=1) / length[:, None]
half = 0.5 * %(width)r * np.minimum(np.abs(force) / %(top)r, 1.0)[:, None] * side
corners = np.stack([a - half, b - half, b + half, a + half], axis=1).reshape(-1, 2)
out.Initialize()  # the filter's output starts as a copy of its input: its lines would index these points
vtk_points = vtkPoints()
for x, y in corners:
    vtk_points.InsertNextPoint(float(x), float(y), 0.0)
cells = vtkCellArray()
for k in range(len(lines)):
    cells.InsertNextCell(4, [4 * k, 4 * k + 1, 4 * k + 2, 4 * k + 3])
out.SetPoints(vtk_points)
out.SetPolys(cells)
array = numpy_to_vtk(np.ascontiguousarray(force), deep=1)
array.SetName('normal_force')
out.GetCellData().AddArray(array)
"""


def force_band(source, name, sign, top):
    """The lines of ``source`` whose normal force has ``sign`` (+1 compression, -1
    tension) as bands of width 0.8 mean disk radii at ``top`` (and above), thinner in
    proportion below."""
    band = ProgrammableFilter(registrationName=name, Input=source)
    band.OutputDataSetType = "vtkPolyData"
    band.Script = BAND_SCRIPT % {"sign": float(sign), "width": 0.8 * radius_mean, "top": float(top)}
    return band


def cell_values(source, name):
    source.UpdatePipeline(time)
    array = servermanager.Fetch(source).GetCellData().GetArray(name)
    return np.zeros(0) if array is None else vtk_to_numpy(array).astype(float)


if show == "force_chains":
    force_lut = GetColorTransferFunction("normal_force")
    compression = cell_values(contacts, "normal_force") if contacts is not None else np.zeros(0)
    tension = -cell_values(bonds, "normal_force") if bonds is not None else np.zeros(0)
    tension = tension[tension > 0]
    force_top = float(np.percentile(compression, CLIP_PERCENTILE)) if len(compression) else 1.0
    tension_top = float(np.percentile(tension, CLIP_PERCENTILE)) if len(tension) else 1.0
    force_top, tension_top = force_top or 1.0, tension_top or 1.0
    points = [-tension_top] + rgb(TENSION[1]) + [-1e-9 * tension_top] + rgb(TENSION[0])
    points += [0.0] + rgb(COMPRESSION[0]) + [force_top] + rgb(COMPRESSION[1])
    setattrs(force_lut, AutomaticRescaleRangeMode="Never", UseAboveRangeColor=1, AboveRangeColor=rgb(BEYOND[1]),
             UseBelowRangeColor=1, BelowRangeColor=rgb(BEYOND[0]))
    for source, sign, top_value, name, depth in ((contacts, 1, force_top, "compression_bands", 1),
                                                 (bonds, -1, tension_top, "tension_bands", 2)):
        if source is None:
            continue
        band_display = Show(force_band(source, name, sign, top_value), view)
        ColorBy(band_display, ("CELLS", "normal_force"))
        setattrs(band_display, Position=[0.0, 0.0, depth * lift])
    force_lut.RGBPoints = points  # after ColorBy, which fits the map to the data
    setattrs(force_lut, ColorSpace="Lab")
    band_display.SetScalarBarVisibility(view, True)
    bars.append((GetScalarBar(force_lut, view),
                 "normal force [N/m]: contacts in compression (+),\nbonds in tension (-); width by force,\n"
                 "clipped at %d%%: +%.3g, -%.3g" % (CLIP_PERCENTILE, force_top, tension_top)))

# a ProgrammableFilter's run imports numpy_interface.algorithms (max, min, abs, ...) over this
# script's builtins: take them back
import builtins  # noqa: E402

max, min, abs, sum, all, any, round = (builtins.max, builtins.min, builtins.abs, builtins.sum, builtins.all,
                                       builtins.any, builtins.round)

if breaks is not None and show in ("failure", "rotation"):
    breaks.UpdatePipeline(time)
    as_lines = servermanager.Fetch(breaks).GetCellData().GetArray("break_mode") is not None
    break_display = Show(breaks, view)
    if as_lines:  # each break a thin line between the centres of its two disks
        ColorBy(break_display, ("CELLS", "break_mode"))
        setattrs(break_display, LineWidth=1.5)
    else:  # an older run: breaks as points at the midpoint of their pair
        break_display.SetRepresentationType("Point Gaussian")
        setattrs(break_display, ShaderPreset="Plain circle", ScaleByArray=0, GaussianRadius=0.3 * radius_mean)
        ColorBy(break_display, ("POINTS", "break_mode"))
    mode_lut = GetColorTransferFunction("break_mode")
    mode_lut.InterpretValuesAsCategories = 1
    mode_lut.Annotations = [str(v) for k in range(1, len(MODE_LABELS)) for v in (k, MODE_LABELS[k])]
    mode_lut.IndexedColors = [c for colour in MODE_COLOURS[1:] for c in rgb(colour)]
    setattrs(break_display, Position=[0.0, 0.0, 2 * lift])
    break_display.SetScalarBarVisibility(view, True)
    bars.append((GetScalarBar(mode_lut, view), "broken bonds by mode"))

if walls is not None:
    wall_display = Show(walls, view)
    wall_display.ColorArrayName = ["POINTS", ""]
    wall_display.AmbientColor = wall_display.DiffuseColor = [0.0, 0.0, 0.0]
    setattrs(wall_display, LineWidth=3.0, Position=[0.0, 0.0, 3 * lift])

# step, strain and stresses of the frame
fields = data.GetFieldData()
parts = ["'step %d' % inputs[0].FieldData['step'][0]"] if fields.GetArray("step") else []
parts.append("'t = %.4g s' % inputs[0].FieldData['time'][0]" if fields.GetArray("time") else "'t = %.4g s' % t_value")
if fields.GetArray("axial_strain"):
    parts.append("'axial strain %.2f %%' % (100 * inputs[0].FieldData['axial_strain'][0])")
for name in ("q", "sigma3"):
    if fields.GetArray(name):
        parts.append("'%s = %%.3f MPa' %% (inputs[0].FieldData['%s'][0] / 1e6)" % (name, name))
annotation = PythonAnnotation(registrationName="frame_values", Input=particles)
annotation.ArrayAssociation = "Field Data"
annotation.Expression = " + '   ' + ".join(parts)
text = Show(annotation, view)
setattrs(text, FontSize=14, Color=[0.0, 0.0, 0.0], WindowLocation="Upper Center")

for bar, bar_title in bars:
    setattrs(bar, Title=bar_title, ComponentTitle="", TitleColor=[0.0, 0.0, 0.0], LabelColor=[0.0, 0.0, 0.0],
             TitleFontSize=14, LabelFontSize=13, WindowLocation="Any Location", ScalarBarLength=0.28,
             Orientation="Vertical", HorizontalTitle=1, DrawTickMarks=1, AddRangeLabels=1)
for k, (bar, _) in enumerate(bars):
    setattrs(bar, Position=[0.78, 0.62 - 0.33 * k])

# the camera: the specimen on the left, the colour bars and legend in a margin on the right
height_px = 1100
width_px = args.width or int(height_px * (x1 - x0) / (y1 - y0) * 1.02 + 380)
scale = 0.5 * (y1 - y0) * 1.06
visible_width = 2 * scale * width_px / height_px
cx = 0.5 * (x0 + x1) + 0.5 * 380 * visible_width / width_px
cy = 0.5 * (y0 + y1)
if not args.screenshot:  # the GUI: the whole specimen in the window, whatever its shape
    cx, scale = 0.5 * (x0 + x1), 0.5 * max(y1 - y0, x1 - x0) * 1.06
view.CameraFocalPoint = [cx, cy, 0.0]
view.CameraPosition = [cx, cy, 10.0 * max(x1 - x0, y1 - y0)]
view.CameraViewUp = [0.0, 1.0, 0.0]
view.CameraParallelScale = scale
if args.screenshot:
    view.ViewSize = [width_px, height_px]
Render(view)
if args.screenshot:
    SaveScreenshot(args.screenshot, view, ImageResolution=[width_px, height_px], TransparentBackground=0)
    print("wrote %s (frame %d of %d, t = %.6g s)" % (args.screenshot, args.frame % len(times) + 1, len(times), time))
'''


def find_series(output):
    out = Path(output)
    for folder in (out / "vtk", out):
        if (folder / "particles.pvd").exists() or (folder / "particles.vtkhdf").exists():
            return folder
    raise SystemExit(f"no particles.pvd or particles.vtkhdf under {out} (or {out}/vtk): run mhwarp first")


def has_display():
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def find_pvpython():
    """pvpython (or pvbatch) on the PATH, or None."""
    return shutil.which("pvpython") or shutil.which("pvbatch")


def write_script(folder):
    folder = Path(folder).resolve()
    script = folder / "mhwarp_view.py"
    text = PARAVIEW_SCRIPT.replace("@FOLDER@", repr(str(folder)))
    for name in ("MODE_COLOURS", "MODE_LABELS", "DIVERGING", "SEQUENTIAL", "BEYOND", "COMPRESSION", "TENSION",
                 "PLAIN_DISK", "CLIP_PERCENTILE"):
        text = text.replace(f"@{name}@", repr(globals()[name]))
    try:
        script.write_text(text)
    except OSError:  # a read-only run: the script goes to a folder of its own
        import tempfile
        script = Path(tempfile.mkdtemp(prefix="mhwarp-view-")) / "mhwarp_view.py"
        script.write_text(text)
    return script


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


def _run_pvpython(pvpython, script, screenshot, frame, show):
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


ANSI = re.compile(r"\x1b\[[0-9;]*[A-Za-z]")


def frame_count(folder):
    """The frames of the particles series in ``folder`` (.pvd or .vtkhdf)."""
    folder = Path(folder)
    if (folder / "particles.pvd").exists():
        from .io.vtk import read_pvd
        return len(read_pvd(folder / "particles.pvd"))
    import h5py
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
            ok, why = _run_pvpython(pvpython, script, screenshot, frame, show)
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


def _read_frame(folder, name, frame):
    """(time, points (n, 2), point data, cell data, lines (m, 2) or None, field data) of
    frame ``frame`` of one series (.pvd or .vtkhdf), or None when it is absent."""
    import numpy as np

    if (folder / f"{name}.pvd").exists():
        import pyvista as pv

        from .io.vtk import read_pvd
        entries = read_pvd(folder / f"{name}.pvd")
        time, relative = entries[frame]
        mesh = pv.read(folder / relative)
        lines = mesh.lines.reshape(-1, 3)[:, 1:] if mesh.n_lines else None
        return (time, np.asarray(mesh.points)[:, :2], mesh.point_data, mesh.cell_data, lines, mesh.field_data)
    if (folder / f"{name}.vtkhdf").exists():
        from .io.vtkhdf import read_frames
        fr = read_frames(folder / f"{name}.vtkhdf")[frame]
        connectivity = fr["cells"]["Lines"][0]
        lines = connectivity.reshape(-1, 2) if len(connectivity) else None
        return (fr["time"], fr["points"][:, :2], fr["point_data"], fr["cell_data"], lines, fr["field_data"])
    return None


def disk_colouring(point_data, show):
    """(values, label, signed) the disks are coloured by in view ``show``: |non-affine
    displacement| (failure), the signed rotation (rotation), |displacement|; None where
    absent."""
    import numpy as np

    def norm(name):
        return np.linalg.norm(np.asarray(point_data[name], dtype=float), axis=1)

    if show == "failure" and "non_affine_displacement" in point_data:
        return norm("non_affine_displacement"), "non-affine displacement since the start [m]", False
    if show in ("failure", "rotation") and "rotation" in point_data:
        return np.asarray(point_data["rotation"], dtype=float), "rotation since the start [rad]", True
    if "displacement" in point_data:
        return norm("displacement"), "displacement since the start [m]", False
    return None, "", False


def clip_range(values, signed):
    """(low, high, beyond) of a colour range: to the CLIP_PERCENTILE of |values| (symmetric
    when ``signed``), and how many values lie beyond it."""
    import numpy as np

    magnitude = np.abs(values)
    top = float(np.percentile(magnitude, CLIP_PERCENTILE)) if len(magnitude) else 1.0
    top = top if top > 0 else 1.0
    return (-top if signed else 0.0), top, int(np.count_nonzero(magnitude > top))


def picture(folder, path, frame=-1, show="failure"):
    """Draw one frame (default the last) with matplotlib, as the ParaView script does:
    disks as circles of their radius coloured by |non-affine displacement| (failure), by
    signed rotation on a diverging map (rotation) or by |displacement|, the colour range
    clipped at the CLIP_PERCENTILE and the clip marked on the colour bar; broken bonds as
    lines by mode; or force chains as lines of width by force (contacts in compression,
    bonds in tension)."""
    import numpy as np
    from matplotlib.collections import EllipseCollection, LineCollection
    from matplotlib.colors import LinearSegmentedColormap
    from matplotlib.lines import Line2D

    from .biaxial.analysis import _pyplot

    folder = Path(folder)
    time, xy, point_data, _, _, fields = _read_frame(folder, "particles", frame)
    radius = np.asarray(point_data["radius"], dtype=float)
    plt = _pyplot()
    span = np.ptp(xy, axis=0) + 2 * radius.max()
    fig, ax = plt.subplots(figsize=(7.5, float(np.clip(6 * span[1] / span[0], 3, 12)) + 0.8))
    values, label, signed = disk_colouring(point_data, show)
    disks = EllipseCollection(2 * radius, 2 * radius, np.zeros_like(radius), units="xy", offsets=xy,
                              offset_transform=ax.transData, linewidths=0)
    if show == "force_chains" or values is None:
        disks.set_facecolor(PLAIN_DISK)
    else:
        colours = DIVERGING if signed else SEQUENTIAL
        cmap = LinearSegmentedColormap.from_list("disks", colours).with_extremes(
            over=BEYOND[1], under=BEYOND[0] if signed else colours[0])
        low, high, beyond = clip_range(values, signed)
        disks.set_array(values)
        disks.set_cmap(cmap)
        disks.set_norm(plt.Normalize(low, high))
        bar = fig.colorbar(disks, ax=ax, fraction=0.05, pad=0.02, extend="both" if signed else "max")
        bar.set_label(f"{label}\nclipped at {'+-' if signed else ''}{high:.3g} ({CLIP_PERCENTILE}th percentile "
                      f"of |value|): {beyond} disks beyond, darker", fontsize=8)
    ax.add_collection(disks)
    if show == "force_chains":
        width_points = 72 * fig.get_size_inches()[1] * 0.5 * np.mean(radius) / max(span[1], 1e-30)
        handles = []
        for name, sign, colours, what in (("contacts", 1, COMPRESSION, "contacts in compression"),
                                          ("bonds", -1, TENSION, "bonds in tension")):
            lines = _read_frame(folder, name, frame)
            if lines is None or lines[4] is None:
                continue
            force = sign * np.asarray(lines[3]["normal_force"], dtype=float)
            keep = force > 0
            if not keep.any():
                continue
            top = float(np.percentile(force[keep], CLIP_PERCENTILE)) or 1.0
            cmap = LinearSegmentedColormap.from_list(name, colours).with_extremes(over=BEYOND[1 if sign > 0 else 0])
            chains = LineCollection(lines[1][lines[4][keep]], array=force[keep], cmap=cmap, zorder=2 + (sign < 0),
                                    linewidths=width_points * np.minimum(force[keep] / top, 1.0) + 0.2,
                                    norm=plt.Normalize(0.0, top))
            ax.add_collection(chains)
            bar = fig.colorbar(chains, ax=ax, fraction=0.04, pad=0.02 if sign > 0 else 0.06, extend="max",
                               location="right" if sign > 0 else "bottom", shrink=0.8)
            bar.set_label(f"{what}: normal force [N/m]; width by force, clipped at {top:.3g}", fontsize=8)
            bar.ax.tick_params(labelsize=7)
            handles.append(Line2D([], [], color=colours[1], lw=2, label=what))
    elif show in ("failure", "rotation"):
        breaks = _read_frame(folder, "breaks", frame)
        if breaks is not None:
            if breaks[4] is not None:  # each break a line between its two disks' centres
                modes = np.asarray(breaks[3]["break_mode"], dtype=int)
                segments = breaks[1][breaks[4]]
                ax.add_collection(LineCollection(segments, colors=[MODE_COLOURS[m] for m in modes], linewidths=0.6,
                                                 zorder=3))
            else:  # an older run: breaks as points at the midpoint of their pair
                modes = np.asarray(breaks[2]["break_mode"], dtype=int) if len(breaks[1]) else np.zeros(0, int)
                size = np.full(len(modes), 0.6 * radius.mean())
                ax.add_collection(EllipseCollection(size, size, np.zeros(len(modes)), units="xy", offsets=breaks[1],
                                                    offset_transform=ax.transData, linewidths=0, zorder=3,
                                                    facecolors=[MODE_COLOURS[m] for m in modes]))
            handles = [Line2D([], [], color=MODE_COLOURS[m], lw=2,
                              label=f"{MODE_LABELS[m]} ({np.count_nonzero(modes == m)})") for m in range(1, 5)]
            ax.legend(handles=handles, title="broken bonds by mode", loc="upper center", fontsize=8, ncol=4,
                      bbox_to_anchor=(0.5, -0.07), title_fontsize=8)
    walls = _read_frame(folder, "walls", frame)
    if walls is not None and walls[4] is not None:
        ax.add_collection(LineCollection(walls[1][walls[4]], colors="black", linewidths=2, zorder=4))
    ax.set_aspect("equal")
    ax.autoscale_view()
    title = f"t = {time:.4g} s"
    if "axial_strain" in fields:
        title += f", axial strain {100 * float(np.asarray(fields['axial_strain'])[0]):.2f} %"
    if "q" in fields:
        title += f", q = {float(np.asarray(fields['q'])[0]) / 1e6:.3f} MPa"
    ax.set_title(title, fontsize=10)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    fig.tight_layout()
    fig.savefig(path, dpi=150)
    plt.close(fig)
    print(f"wrote {path} (matplotlib)", file=sys.stderr)
    return 0
