"""`mhwarp view` without ParaView: one frame of a run drawn with matplotlib as the ParaView
script draws it (the palette of mhwarp.plotting), read from its .pvd or .vtkhdf series."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .kernels import BREAK_MODE_NAMES
from .io.vtkhdf import read_frames
from .io.vtp import read_pvd
from .plotting import (BEYOND, CLIP_PERCENTILE, COMPRESSION, DIVERGING, MODE_COLOURS, PLAIN_DISK, SEQUENTIAL, TENSION,
                       pyplot)


def read_frame(folder, name, frame):
    """(time, points (n, 2), point data, cell data, lines (m, 2) or None, field data) of
    frame ``frame`` of one series (.pvd or .vtkhdf), or None when it is absent."""
    if (folder / f"{name}.pvd").exists():
        import pyvista as pv  # lazy: pyvista takes 0.8 s to import, for .pvd series only
        entries = read_pvd(folder / f"{name}.pvd")
        time, relative = entries[frame]
        mesh = pv.read(folder / relative)
        lines = mesh.lines.reshape(-1, 3)[:, 1:] if mesh.n_lines else None
        return (time, np.asarray(mesh.points)[:, :2], mesh.point_data, mesh.cell_data, lines, mesh.field_data)
    if (folder / f"{name}.vtkhdf").exists():
        fr = read_frames(folder / f"{name}.vtkhdf")[frame]
        connectivity = fr["cells"]["Lines"][0]
        lines = connectivity.reshape(-1, 2) if len(connectivity) else None
        return (fr["time"], fr["points"][:, :2], fr["point_data"], fr["cell_data"], lines, fr["field_data"])
    return None


def disk_colouring(point_data, show):
    """(values, label, signed) the disks are coloured by in view ``show``: |non-affine
    displacement| (failure), the signed rotation (rotation), |displacement|; None where
    absent."""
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
    from matplotlib.collections import EllipseCollection, LineCollection  # lazy: matplotlib takes 1 s to import
    from matplotlib.colors import LinearSegmentedColormap  # lazy: as above
    from matplotlib.lines import Line2D  # lazy: as above

    folder = Path(folder)
    time, xy, point_data, _, _, fields = read_frame(folder, "particles", frame)
    radius = np.asarray(point_data["radius"], dtype=float)
    plt = pyplot()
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
            lines = read_frame(folder, name, frame)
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
        breaks = read_frame(folder, "breaks", frame)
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
                              label=f"{BREAK_MODE_NAMES[m]} ({np.count_nonzero(modes == m)})")
                       for m in range(1, len(BREAK_MODE_NAMES))]
            ax.legend(handles=handles, title="broken bonds by mode", loc="upper center", fontsize=8, ncol=4,
                      bbox_to_anchor=(0.5, -0.07), title_fontsize=8)
    walls = read_frame(folder, "walls", frame)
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
