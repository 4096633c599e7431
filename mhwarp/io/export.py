"""`mhwarp export`: a run's records as CSV, and its VTK series with the axial strain as the
series' time."""

from __future__ import annotations

import sys
from pathlib import Path

from .results import export_csv
from .vtk import SERIES
from .vtp import read_pvd, write_pvd


def results_file(folder):
    """results.h5 of a pipeline run, or run.h5 of a plain Simulation, in ``folder``."""
    folder = Path(folder)
    if folder.is_file():
        return folder
    for name in ("results.h5", "run.h5"):
        if (folder / name).exists():
            return folder / name
    raise SystemExit(f"mhwarp export: {folder}: no results.h5 or run.h5 there: give a run folder (mhwarp run "
                     f"--output DIR)")


def frame_strain(path):
    """The ``axial_strain`` field value of one .vtp frame, or None where it has none."""
    import pyvista as pv  # lazy: pyvista takes 0.8 s to import, for --time strain only

    fields = pv.read(path).field_data
    return float(fields["axial_strain"][0]) if "axial_strain" in fields else None


def strain_series(vtk_folder):
    """Write ``<series>_strain.pvd`` beside each .pvd series of ``vtk_folder``: the same
    frame files, with the axial strain of each frame (its field data) as the time step.
    Returns the paths written."""
    vtk_folder = Path(vtk_folder)
    if not (vtk_folder / "particles.pvd").exists():
        if (vtk_folder / "particles.vtkhdf").exists():
            raise SystemExit(f"mhwarp export: --time strain: {vtk_folder} holds VTKHDF series; strain as the time is "
                             f"written for .pvd series only (the default vtk_format)")
        raise SystemExit(f"mhwarp export: --time strain: no particles.pvd in {vtk_folder}")
    strain_of = {}
    for _, relative in read_pvd(vtk_folder / "particles.pvd"):
        strain = frame_strain(vtk_folder / relative)
        if strain is None:
            raise SystemExit(f"mhwarp export: --time strain: {vtk_folder / relative} has no axial_strain: only the "
                             f"shear stage's series (vtk/ of mhwarp run) have one")
        strain_of[Path(relative).name] = strain
    written = []
    for name in SERIES:
        pvd = vtk_folder / f"{name}.pvd"
        if not pvd.exists():
            continue
        entries = [(strain_of[Path(relative).name], relative) for _, relative in read_pvd(pvd)
                   if Path(relative).name in strain_of]
        path = vtk_folder / f"{name}_strain.pvd"
        write_pvd(path, entries, comment="timestep: the frame's axial strain (1), not its time")
        written.append(path)
    return written


def export(folder, csv=None, time="time"):
    """`mhwarp export FOLDER`: results.csv (the records) from results.h5; with ``time`` =
    'strain' also vtk/<series>_strain.pvd."""
    source = results_file(folder)
    path = export_csv(source, csv)
    print(f"wrote {path} (the records of {source.name})", file=sys.stderr)
    if time == "strain":
        run = source.parent
        for written in strain_series(run / "vtk" if (run / "vtk").is_dir() else run):
            print(f"wrote {written} (time steps: axial strain)", file=sys.stderr)
    return 0
