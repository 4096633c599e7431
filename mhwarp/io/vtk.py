"""Run outputs for ParaView: time series of VTK XML PolyData (vtp.py writes the format; the
per-disk fields come from measures.py), in float32 where the state is float32 (positions
stay float64 in 'mixed'); each file complete or absent (vtp.py).

Layout of ``output_dir`` (one ``<name>.pvd`` collection + ``<name>/frame_<step, 9
digits>.vtp`` per series):
- ``particles``: disks as points (vertex cells) with ``id``, ``radius``, ``mass``,
  ``velocity``, ``angular_velocity``, ``force``, ``torque``, ``displacement``,
  ``non_affine_displacement`` and ``rotation`` since the reference state (the start of the
  run, or of the shear stage), ``intact_bonds``, ``contacts``, ``coordination`` and the
  per-disk Love ``stress`` with its ``mean_stress`` and ``deviator_stress``;
- ``bonds``: the intact bonds only, as lines between the disk centres, with ``bond``
  (index), ``normal_force`` (compression +), ``shear_force``, ``moment``, ``force``;
- ``contacts``: one line per touching contact with ``normal_force``, ``shear_force``,
  ``force``, ``overlap``, ``contact_point`` (and ``rolling_moment`` with rolling
  resistance): the force chains;
- ``breaks``: the bonds broken so far, as lines between the current centres of their
  pair, with ``bond``, ``i``, ``j``, ``break_step``, ``break_axial_strain`` (pipeline runs;
  else ``break_time``), ``break_mode``;
- ``walls``: each wall {x: n.x = position} as a line segment across the specimen, with
  ``wall``, ``position``, ``force``, ``velocity``;
- ``breaks.vtp``: every broken bond at the place where it broke (a static crack map);
- with ``vtk_format="vtkhdf"``: ``<name>.vtkhdf`` (one file per series, ParaView 5.12 and
  later) instead of the .pvd series.
Each frame carries field data: ``step``, ``time``, ``TimeValue``, what the caller adds
(the pipeline: ``axial_strain``, ``q``, ``sigma1``, ``sigma3``, ...), ``units`` (one
"name [unit]" string per array) and ``break_mode_names`` (indexed by mode).
"""

from __future__ import annotations

import time as _time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..kernels import BREAK_MODE_NAMES
from .measures import (broken_in_order, coordination_per_disk, disk_stress, intact_bonds_per_disk,
                       interaction_forces, non_affine_displacement)
from .vtkhdf import append_polydata_frame
from .vtp import PolyData, read_pvd, vec3, write_pvd

SERIES = ("particles", "bonds", "contacts", "breaks", "walls")
UNITS = {"Points": "m", "radius": "m", "velocity": "m/s", "angular_velocity": "rad/s", "displacement": "m",
         "rotation": "rad", "intact_bonds": "1", "id": "1", "mass": "kg/m", "torque": "N m/m", "contacts": "1",
         "coordination": "1", "stress": "Pa", "mean_stress": "Pa", "deviator_stress": "Pa",
         "non_affine_displacement": "m", "overlap": "m", "contact_point": "m",
         "bond": "1", "i": "1", "j": "1", "normal_force": "N/m",
         "shear_force": "N/m", "moment": "N m/m", "rolling_moment": "N m/m", "break_step": "1", "break_time": "s",
         "break_axial_strain": "1", "break_mode": "1 (see break_mode_names)", "wall": "1", "position": "m",
         "force": "N/m", "step": "1", "time": "s", "TimeValue": "s", "axial_strain": "1", "lateral_strain": "1",
         "volumetric_strain": "1", "sigma1": "Pa", "sigma3": "Pa", "q": "Pa", "p": "Pa"}

def dtypes(precision):
    """(state dtype, position dtype) of a precision name ('mixed', 'float32', 'float64')."""
    state = np.float64 if precision == "float64" else np.float32
    return state, (np.float32 if precision == "float32" else np.float64)


def particle_polydata(state, radius, intact_bonds, reference=None, precision="mixed", mass=None, contacts=None,
                      bonds=None):
    """Disks as points. ``reference``: (position (N,2), angle (N,)) that ``displacement``,
    ``non_affine_displacement`` and ``rotation`` are measured from (None: no displacement,
    rotation = angle); ``mass`` [kg/m]; ``contacts``, ``bonds``: for the per-disk stress and
    coordination (None: not written)."""
    fdt, pdt = dtypes(precision)
    mesh = PolyData(state.position, dtype=pdt)
    d = mesh.point_data
    d["id"] = np.arange(len(radius), dtype=np.int32)
    d["radius"] = np.asarray(radius, dtype=fdt)
    if mass is not None:
        d["mass"] = np.asarray(mass, dtype=fdt)
    d["velocity"] = vec3(state.velocity, fdt)
    d["angular_velocity"] = np.asarray(state.angular_velocity, dtype=fdt)
    if getattr(state, "force", None) is not None:
        d["force"] = vec3(state.force, fdt)
        d["torque"] = np.asarray(state.torque, dtype=fdt)
    angle = np.asarray(getattr(state, "angle", np.zeros(len(radius))), dtype=np.float64)
    if reference is not None:
        position0, angle0 = reference
        displacement = np.asarray(state.position, dtype=np.float64) - position0
        d["displacement"] = vec3(displacement, fdt)
        d["non_affine_displacement"] = vec3(non_affine_displacement(position0, displacement), fdt)
        angle = angle - angle0
    d["rotation"] = angle.astype(fdt)
    d["intact_bonds"] = np.minimum(intact_bonds, 255).astype(np.uint8)
    if contacts is not None:
        touching, neighbours = coordination_per_disk(len(radius), contacts, bonds)
        d["contacts"] = np.minimum(touching, 255).astype(np.uint8)
        d["coordination"] = np.minimum(neighbours, 255).astype(np.uint8)
        stress = disk_stress(state.position, radius, contacts, bonds)
        tensor = np.zeros((len(radius), 9), dtype=fdt)  # xx xy xz yx yy yz zx zy zz
        tensor[:, [0, 1, 3, 4]] = stress.reshape(-1, 4)
        d["stress"] = tensor
        sxx, syy, sxy = stress[:, 0, 0], stress[:, 1, 1], 0.5 * (stress[:, 0, 1] + stress[:, 1, 0])
        d["mean_stress"] = (0.5 * (sxx + syy)).astype(fdt)
        d["deviator_stress"] = (2.0 * np.sqrt(0.25 * (sxx - syy) ** 2 + sxy**2)).astype(fdt)
    return mesh


def bond_polydata(state, bonds, precision="mixed"):
    """The intact bonds as lines between their disks' centres."""
    fdt = dtypes(precision)[0]
    keep = np.nonzero(bonds.intact)[0]
    # no intact bond: no points either (readers such as pyvista give cell-less points vertices)
    mesh = PolyData(state.position if len(keep) else np.zeros((0, 2)), lines=bonds.pairs[keep], dtype=fdt)
    mesh.cell_data["bond"] = keep.astype(np.int32)
    mesh.cell_data["normal_force"] = bonds.normal_force[keep].astype(fdt)
    mesh.cell_data["shear_force"] = bonds.shear_force[keep].astype(fdt)
    mesh.cell_data["moment"] = bonds.moment[keep].astype(fdt)
    mesh.cell_data["force"] = vec3(interaction_forces(state.position, np.ones(len(state.position)), None,
                                                       bonds)[5], fdt)
    return mesh


def contact_polydata(state, contacts, precision="mixed", radius=None):
    """Touching contacts as lines between their disks' centres (the force chains), with
    the force vector on j, and (given ``radius``) the overlap and the contact point."""
    fdt = dtypes(precision)[0]
    mesh = PolyData(state.position, lines=contacts.pairs, dtype=fdt)
    mesh.cell_data["normal_force"] = np.asarray(contacts.normal_force, dtype=fdt)
    mesh.cell_data["shear_force"] = np.asarray(contacts.shear_force, dtype=fdt)
    if radius is not None:
        a, b, lever_a, _, normal, force_on_b = interaction_forces(state.position, radius, contacts)
        mesh.cell_data["force"] = vec3(force_on_b, fdt)
        position = np.asarray(state.position, dtype=np.float64)
        distance = np.linalg.norm(position[b] - position[a], axis=1) if len(a) else np.zeros(0)
        mesh.cell_data["overlap"] = (np.asarray(radius)[a] + np.asarray(radius)[b] - distance).astype(fdt)
        mesh.cell_data["contact_point"] = vec3(position[a] + lever_a[:, None] * normal, fdt)
    if getattr(contacts, "rolling_moment", None) is not None:
        mesh.cell_data["rolling_moment"] = np.asarray(contacts.rolling_moment, dtype=fdt)
    return mesh


def breaks_polydata(bonds, state=None, break_strain=None, precision="mixed"):
    """The broken bonds in the order they broke: with ``state``, as lines between the
    current centres of their pair (two points a break, so that the frame holds only the
    broken bonds); without, as points where they broke (the crack map). ``break_strain``:
    the axial strain at each bond's break (B,), NaN where intact, written instead of the
    break time; None: the break time."""
    fdt = dtypes(precision)[0]
    order = broken_in_order(bonds)
    i, j = bonds.pairs[order, 0], bonds.pairs[order, 1]
    if state is None:
        mesh = PolyData(bonds.break_position[order], dtype=dtypes(precision)[1])
        d = mesh.point_data
    else:
        position = np.asarray(state.position)
        points = np.stack([position[i], position[j]], axis=1).reshape(-1, 2) if len(order) else np.zeros((0, 2))
        mesh = PolyData(points, lines=np.arange(2 * len(order)).reshape(-1, 2), dtype=fdt)
        d = mesh.cell_data
    d["bond"] = order.astype(np.int32)
    d["i"], d["j"] = i.astype(np.int32), j.astype(np.int32)
    step = bonds.break_step[order]
    d["break_step"] = step.astype(np.int32 if not len(step) or step.max() < 2**31 else np.int64)
    if break_strain is not None:
        d["break_axial_strain"] = np.asarray(break_strain)[order].astype(np.float32)
    else:
        d["break_time"] = bonds.break_time[order].astype(np.float64)
    d["break_mode"] = bonds.break_mode[order].astype(np.uint8)
    return mesh


def wall_segments(normal, position, points, radius):
    """End points (W, 2, 2) of each wall {x: n.x = position}, from its crossings with the
    nearest other walls on either side of the disks, else across the disks' extent."""
    normal = np.asarray(normal, dtype=np.float64).reshape(-1, 2)
    position = np.asarray(position, dtype=np.float64)
    centre = points.mean(axis=0) if len(points) else np.zeros(2)
    reach = float(np.max(np.linalg.norm(points - centre, axis=1) + radius)) if len(points) else 1.0
    ends = np.zeros((len(normal), 2, 2))
    for w, (n, c) in enumerate(zip(normal, position)):
        tangent = np.array([-n[1], n[0]])
        foot = n * c + tangent * np.dot(centre - n * c, tangent)  # the point of the wall nearest the centre
        low, high = -reach, reach
        lows, highs = [], []
        for v, (m, d) in enumerate(zip(normal, position)):
            denom = np.dot(m, tangent)
            if v == w or abs(denom) < 1e-9:
                continue
            s = (d - np.dot(m, foot)) / denom  # where wall v crosses this one, along the tangent
            (lows if s < 0 else highs).append(s)
        low = max(lows) if lows else low
        high = min(highs) if highs else high
        ends[w] = foot + np.outer([low, high], tangent)
    return ends


def wall_polydata(walls, state, radius, precision="mixed"):
    fdt = dtypes(precision)[0]
    ends = wall_segments(walls.normal, walls.position, state.position, radius)
    mesh = PolyData(ends.reshape(-1, 2), lines=np.arange(2 * len(ends)).reshape(-1, 2), dtype=np.float64)
    mesh.cell_data["wall"] = np.arange(len(ends), dtype=np.int32)
    mesh.cell_data["position"] = np.asarray(walls.position, dtype=np.float64)
    mesh.cell_data["force"] = np.asarray(walls.force, dtype=fdt)
    mesh.cell_data["velocity"] = np.asarray(walls.velocity, dtype=fdt)
    return mesh


def frame_fields(step, time, fields=None, units=None):
    """The field data of a frame: step, time, the caller's values, units, mode names."""
    data = {"step": np.array([step], dtype=np.int64), "time": np.array([time], dtype=np.float64),
            "TimeValue": np.array([time], dtype=np.float64)}
    for name, value in (fields or {}).items():
        data[name] = np.atleast_1d(np.asarray(value, dtype=np.float64))
    return data, dict(UNITS, **(units or {}))


def attach_fields(mesh, data, units):
    mesh.field_data.update(data)
    names = ["Points", *mesh.point_data, *mesh.cell_data, *data]
    mesh.field_data["units"] = [f"{n} [{units[n]}]" for n in names if n in units]
    mesh.field_data["break_mode_names"] = list(BREAK_MODE_NAMES)


def no_bonds():
    """An empty bond state (the arrays of Simulation.bond_state, of length 0)."""
    empty = np.zeros(0)
    return SimpleNamespace(pairs=np.zeros((0, 2), dtype=np.int64), intact=np.zeros(0, dtype=bool),
                           break_step=np.zeros(0, dtype=np.int64), break_time=empty, break_position=np.zeros((0, 2)),
                           break_mode=np.zeros(0, dtype=np.int32), normal_force=empty, shear_force=empty, moment=empty)


class VTKSeries:
    """Writes the frames of the five series (particles, bonds, contacts, breaks, walls)
    and keeps their .pvd collections (or VTKHDF files) current. ``precision``: of the
    simulation state (float32 arrays unless 'float64'); ``compress``: zlib."""

    def __init__(self, output_dir, vtk_format="pvd", resume=False, precision="mixed", compress=True,
                 every_series=False):
        if vtk_format not in ("pvd", "vtkhdf"):
            raise ValueError(f"vtk_format = {vtk_format!r}: use 'pvd' (ParaView 5.11+) or 'vtkhdf' (5.12+)")
        self.dir = Path(output_dir)
        self.format = vtk_format
        self.precision = precision
        self.compress = compress
        # every series gets every frame (empty bonds and breaks before there are bonds), so
        # that ParaView shows no series' frame at a time step it does not belong to
        self.every_series = every_series
        self.entries = {name: [] for name in SERIES}
        self.seconds = 0.0  # time spent writing the last frame [s]
        self.dir.mkdir(parents=True, exist_ok=True)
        if vtk_format == "pvd":
            for name in self.entries:
                (self.dir / name).mkdir(parents=True, exist_ok=True)
                if resume and (self.dir / f"{name}.pvd").exists():
                    self.entries[name] = read_pvd(self.dir / f"{name}.pvd")

    def meshes(self, step, time, state, radius, bonds, contacts=None, walls=None, reference=None, fields=None,
               units=None, break_strain=None, mass=None):
        p = self.precision
        if bonds is None and self.every_series:
            bonds = no_bonds()
        meshes = {"particles": particle_polydata(state, radius, intact_bonds_per_disk(len(radius), bonds),
                                                 reference, p, mass=mass, contacts=contacts, bonds=bonds)}
        if bonds is not None:
            meshes["bonds"] = bond_polydata(state, bonds, p)
            meshes["breaks"] = breaks_polydata(bonds, state, break_strain, p)
        if contacts is not None:
            meshes["contacts"] = contact_polydata(state, contacts, p, radius=radius)
        if walls is not None and len(walls.position):
            meshes["walls"] = wall_polydata(walls, state, radius, p)
        data, all_units = frame_fields(step, time, fields, units)
        for mesh in meshes.values():
            attach_fields(mesh, data, all_units)
        return meshes

    def write(self, step, time, state, radius, bonds, contacts=None, walls=None, reference=None, fields=None,
              units=None, break_strain=None, mass=None):
        """One frame of every series at ``step``, ``time`` [s]. ``bonds``, ``contacts``
        (pairs, normal_force, shear_force, rolling_moment or None), ``walls`` (normal,
        position, force, velocity): None leaves their series out; ``reference``: (position,
        angle) for displacement and rotation; ``fields``: values of the frame (field data)
        with their ``units``; ``break_strain``: axial strain at each bond's break; ``mass``
        [kg/m] of the disks."""
        started = _time.perf_counter()
        meshes = self.meshes(step, time, state, radius, bonds, contacts, walls, reference, fields, units,
                             break_strain, mass)
        if self.format == "pvd":
            for name, mesh in meshes.items():
                relative = f"{name}/frame_{step:09d}.vtp"
                mesh.save(self.dir / relative, self.compress)
                entries = self.entries[name]
                if entries and entries[-1][1] == relative:
                    entries[-1] = (time, relative)  # the same step again: the file was replaced
                else:
                    entries.append((time, relative))
                write_pvd(self.dir / f"{name}.pvd", entries)
        else:
            for name, mesh in meshes.items():
                append_polydata_frame(self.dir / f"{name}.vtkhdf", mesh, time, step=step)
        if bonds is not None:
            crack_map = breaks_polydata(bonds, None, break_strain, self.precision)
            attach_fields(crack_map, *frame_fields(step, time, fields, units))
            crack_map.save(self.dir / "breaks.vtp", self.compress)
        self.seconds = _time.perf_counter() - started
        return meshes

    def write_sim(self, sim, reference=None, fields=None, units=None, break_strain=None, step=None, time=None):
        """One frame of ``sim`` (a mhwarp.Simulation). ``reference``: (position, angle) of
        the displacement and rotation (default: the simulation's scene, its start).
        ``step``, ``time``: the frame's place in the series (default the simulation's)."""
        if reference is None:
            reference = (sim.scene.position, sim.scene.angle)
        bonds = sim.bond_state() if sim.model.bond_count else None
        contacts = sim.contact_state()
        if not sim.model.has_rolling:
            contacts.rolling_moment = None  # all zeros: not written
        walls = None
        if sim.model.wall_count:
            w = sim.wall_state()
            walls = SimpleNamespace(normal=np.asarray(sim.scene.walls.normal), position=w.position, force=w.force,
                                    velocity=w.velocity)
        return self.write(sim.step_count if step is None else step, sim.time if time is None else time, sim.state(),
                          sim.scene.radius, bonds, contacts, walls, reference, fields, units, break_strain,
                          sim.scene.mass)
