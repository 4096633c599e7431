"""The ParaView script of `mhwarp view`: its text (run by the ParaView GUI or by pvpython)
and its writing, with the palette of mhwarp.plotting and the break modes' names filled in."""

from __future__ import annotations

import tempfile
from pathlib import Path

from .kernels import BREAK_MODE_NAMES
from .plotting import BEYOND, CLIP_PERCENTILE, COMPRESSION, DIVERGING, MODE_COLOURS, PLAIN_DISK, SEQUENTIAL, TENSION

# what the script's @NAME@ placeholders are replaced by
PALETTE = {"MODE_COLOURS": MODE_COLOURS, "MODE_LABELS": list(BREAK_MODE_NAMES), "DIVERGING": DIVERGING,
           "SEQUENTIAL": SEQUENTIAL, "BEYOND": BEYOND, "COMPRESSION": COMPRESSION, "TENSION": TENSION,
           "PLAIN_DISK": PLAIN_DISK, "CLIP_PERCENTILE": CLIP_PERCENTILE}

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


def write_script(folder):
    """The ParaView script of the run in ``folder``, written there as mhwarp_view.py (in a
    folder of its own where ``folder`` cannot be written); returns its path."""
    folder = Path(folder).resolve()
    script = folder / "mhwarp_view.py"
    text = PARAVIEW_SCRIPT.replace("@FOLDER@", repr(str(folder)))
    for name, value in PALETTE.items():
        text = text.replace(f"@{name}@", repr(value))
    try:
        script.write_text(text)
    except OSError:  # a read-only run: the script goes to a folder of its own
        script = Path(tempfile.mkdtemp(prefix="mhwarp-view-")) / "mhwarp_view.py"
        script.write_text(text)
    return script
