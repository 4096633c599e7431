"""Run outputs for ParaView: VTK XML PolyData time series, written here directly (no VTK
needed to write them).

Every file is written to a temporary name and renamed into place, so a run that fails or
is killed leaves each file either complete or absent, never half-written. The binary data
is appended, zlib-compressed (``compressor="vtkZLibDataCompressor"``, UInt64 headers), in
float32 where the state is float32 (positions stay float64 in 'mixed').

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

import os
import time as _time
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from ..physics.bonds import BREAK_MODE_NAMES
from .files import atomic_file

SERIES = ("particles", "bonds", "contacts", "breaks", "walls")
MODE_NAMES = [BREAK_MODE_NAMES[k] for k in sorted(BREAK_MODE_NAMES)]  # index = break_mode
UNITS = {"Points": "m", "radius": "m", "velocity": "m/s", "angular_velocity": "rad/s", "displacement": "m",
         "rotation": "rad", "intact_bonds": "1", "id": "1", "mass": "kg/m", "torque": "N m/m", "contacts": "1",
         "coordination": "1", "stress": "Pa", "mean_stress": "Pa", "deviator_stress": "Pa",
         "non_affine_displacement": "m", "overlap": "m", "contact_point": "m",
         "bond": "1", "i": "1", "j": "1", "normal_force": "N/m",
         "shear_force": "N/m", "moment": "N m/m", "rolling_moment": "N m/m", "break_step": "1", "break_time": "s",
         "break_axial_strain": "1", "break_mode": "1 (see break_mode_names)", "wall": "1", "position": "m",
         "force": "N/m", "step": "1", "time": "s", "TimeValue": "s", "axial_strain": "1", "lateral_strain": "1",
         "volumetric_strain": "1", "sigma1": "Pa", "sigma3": "Pa", "q": "Pa", "p": "Pa"}

_VTK_TYPES = {np.dtype(np.float32): "Float32", np.dtype(np.float64): "Float64", np.dtype(np.int8): "Int8",
              np.dtype(np.uint8): "UInt8", np.dtype(np.int16): "Int16", np.dtype(np.int32): "Int32",
              np.dtype(np.uint32): "UInt32", np.dtype(np.int64): "Int64"}
BLOCK = 1 << 16  # uncompressed bytes per zlib block
LEVEL = 1        # zlib level: 1 compresses these arrays within 10 % of 6, several times faster
_pool = None


def _compress_blocks(raw):
    """zlib blocks of ``raw``: at LEVEL, or stored (level 0, a plain copy) when the first
    block shrinks by less than 10 % (float mantissas), which saves most of the time."""
    global _pool
    view = memoryview(raw)
    chunks = [view[k:k + BLOCK] for k in range(0, len(raw), BLOCK)]
    if not chunks:
        return []
    first = zlib.compress(chunks[0], LEVEL)
    level = LEVEL if len(first) < 0.9 * len(chunks[0]) else 0
    if level == 0:
        first = zlib.compress(chunks[0], 0)
    if len(chunks) < 16:
        return [first] + [zlib.compress(c, level) for c in chunks[1:]]
    if _pool is None:  # zlib lets go of the GIL: blocks are compressed on every core
        _pool = ThreadPoolExecutor(max(1, min(8, os.cpu_count() or 1)))
    return [first] + list(_pool.map(lambda c: zlib.compress(c, level), chunks[1:]))


def encode_block(raw: bytes, compress=True) -> bytes:
    """One appended data block: [size] raw, or [#blocks, block size, last block size,
    compressed sizes...] and the zlib blocks (UInt64 header words)."""
    if not compress:
        return np.uint64(len(raw)).tobytes() + raw
    blocks = _compress_blocks(raw)
    header = np.array([len(blocks), BLOCK, len(raw) % BLOCK] + [len(b) for b in blocks], dtype=np.uint64)
    return header.tobytes() + b"".join(blocks)


def _vec3(xy, dtype):
    out = np.zeros((len(xy), 3), dtype=dtype)
    out[:, :2] = xy
    return out


def _as_strings(values):
    return isinstance(values, (list, tuple)) and all(isinstance(v, str) for v in values)


class PolyData:
    """Points, vertex or line cells and their data arrays, written as VTK XML PolyData
    (.vtp, appended binary, zlib-compressed, UInt64 headers) without needing VTK itself.
    ``points``: (n, 2) or (n, 3) in ``dtype``; ``lines``: (m, 2) point indices, or None
    for one vertex cell per point (so that ParaView shows the points directly)."""

    def __init__(self, points, lines=None, dtype=np.float64):
        points = np.asarray(points)
        self.points = _vec3(points[:, :2], dtype) if len(points) else np.zeros((0, 3), dtype)
        self.lines = None if lines is None else np.ascontiguousarray(lines, dtype=np.int32).reshape(-1, 2)
        self.point_data = {}
        self.cell_data = {}
        self.field_data = {}

    def cells(self):
        """(kind, connectivity, offsets) of the cells: 'lines' or 'verts'."""
        if self.lines is not None:
            return "lines", self.lines.ravel(), 2 * np.arange(1, len(self.lines) + 1, dtype=np.int32)
        n = len(self.points)
        return "verts", np.arange(n, dtype=np.int32), np.arange(1, n + 1, dtype=np.int32)

    def save(self, path: Path, compress=True):
        blocks, offset = [], 0

        def array(name, values, field=False):
            nonlocal offset
            if _as_strings(values):
                raw = b"".join(v.encode() + b"\0" for v in values)
                vtk_type, components, tuples = "String", 1, len(values)
            else:
                values = np.ascontiguousarray(values)
                if values.dtype == np.bool_:
                    values = values.astype(np.uint8)
                if values.dtype not in _VTK_TYPES:
                    values = values.astype(np.float64)
                raw = values.tobytes()
                vtk_type, components = _VTK_TYPES[values.dtype], 1 if values.ndim == 1 else values.shape[1]
                tuples = len(values)
            block = encode_block(raw, compress)
            blocks.append(block)
            extra = f' NumberOfTuples="{tuples}"' if field else ""
            tag = (f'<DataArray type="{vtk_type}" Name="{name}" NumberOfComponents="{components}"{extra} '
                   f'format="appended" offset="{offset}"/>')
            offset += len(block)
            return tag

        kind, connectivity, offsets = self.cells()
        n_points, n_cells = len(self.points), len(offsets)
        parts = []
        if self.field_data:
            parts.append("<FieldData>" + "".join(array(k, v, field=True) for k, v in self.field_data.items())
                         + "</FieldData>")
        parts.append(f'<Piece NumberOfPoints="{n_points}" NumberOfVerts="{n_cells if kind == "verts" else 0}" '
                     f'NumberOfLines="{n_cells if kind == "lines" else 0}" NumberOfStrips="0" NumberOfPolys="0">')
        parts.append("<PointData>" + "".join(array(k, v) for k, v in self.point_data.items()) + "</PointData>")
        parts.append("<CellData>" + "".join(array(k, v) for k, v in self.cell_data.items()) + "</CellData>")
        parts.append("<Points>" + array("Points", self.points) + "</Points>")
        tag = "Lines" if kind == "lines" else "Verts"
        parts.append(f"<{tag}>" + array("connectivity", connectivity) + array("offsets", offsets) + f"</{tag}>")
        parts.append("</Piece>")
        compressor = ' compressor="vtkZLibDataCompressor"' if compress else ""
        head = ('<?xml version="1.0"?>\n<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" '
                f'header_type="UInt64"{compressor}><PolyData>' + "".join(parts)
                + '</PolyData><AppendedData encoding="raw">_')
        with atomic_file(path) as tmp:
            with open(tmp, "wb") as f:
                f.write(head.encode())
                for block in blocks:
                    f.write(block)
                f.write(b"</AppendedData></VTKFile>\n")


def dtypes(precision):
    """(state dtype, position dtype) of a precision name ('mixed', 'float32', 'float64')."""
    state = np.float64 if precision == "float64" else np.float32
    return state, (np.float32 if precision == "float32" else np.float64)


def intact_bonds_per_disk(count, bonds):
    per_disk = np.zeros(count, dtype=np.int64)
    if bonds is not None and len(bonds.pairs):
        np.add.at(per_disk, bonds.pairs[bonds.intact].ravel(), 1)
    return per_disk


def non_affine_displacement(position0, displacement):
    """The displacement (N, 2) minus its best affine fit over the disks, u ~ c + G (X - X0)
    by least squares (X the reference positions, X0 their mean): what a homogeneous strain
    of the whole specimen does not explain, the shear band's slip."""
    position0 = np.asarray(position0, dtype=np.float64)
    displacement = np.asarray(displacement, dtype=np.float64)
    if len(position0) < 3:
        return displacement - displacement.mean(axis=0) if len(position0) else displacement
    x = position0 - position0.mean(axis=0)
    design = np.column_stack([np.ones(len(x)), x])
    coefficients = np.linalg.lstsq(design, displacement, rcond=None)[0]
    return displacement - design @ coefficients


def interaction_forces(position, radius, contacts=None, bonds=None):
    """The disk-disk interactions of a frame, each pair once: (a, b, lever_a, lever_b,
    normal, force_on_b) with ``lever`` the distance [m] from the disk's centre to the
    contact point along ``normal`` (unit, a to b), ``force_on_b`` [N/m] = F_n n + F_s
    perp(n) (``force_on_a`` its opposite): the touching contacts and the intact bonds."""
    position = np.asarray(position, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    parts = []
    if contacts is not None and len(contacts.pairs):
        parts.append((np.asarray(contacts.pairs), np.asarray(contacts.normal_force, dtype=np.float64),
                      np.asarray(contacts.shear_force, dtype=np.float64)))
    if bonds is not None and len(bonds.pairs) and np.any(bonds.intact):
        keep = np.asarray(bonds.intact, dtype=bool)
        parts.append((np.asarray(bonds.pairs)[keep], np.asarray(bonds.normal_force, dtype=np.float64)[keep],
                      np.asarray(bonds.shear_force, dtype=np.float64)[keep]))
    if not parts:
        empty = np.zeros(0)
        return np.zeros(0, int), np.zeros(0, int), empty, empty, np.zeros((0, 2)), np.zeros((0, 2))
    pairs = np.concatenate([p[0] for p in parts]).reshape(-1, 2).astype(np.int64)
    normal_force = np.concatenate([p[1] for p in parts])
    shear_force = np.concatenate([p[2] for p in parts])
    a, b = pairs[:, 0], pairs[:, 1]
    branch = position[b] - position[a]
    distance = np.linalg.norm(branch, axis=1)
    normal = branch / np.maximum(distance, 1e-300)[:, None]
    tangent = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
    # the contact point divides the centre distance in the ratio of the radii (where
    # a bond's break is placed, and the middle of the overlap for equal disks)
    lever_a = distance * radius[a] / (radius[a] + radius[b])
    force_on_b = normal_force[:, None] * normal + shear_force[:, None] * tangent
    return a, b, lever_a, distance - lever_a, normal, force_on_b


def disk_stress(position, radius, contacts=None, bonds=None):
    """Love-Weber stress of every disk [Pa] (N, 2, 2), 2D, per unit thickness, compression
    positive: sigma = -(1 / (pi R^2)) sum_c l_c (x) f_c over the disk's contacts and intact
    bonds, l_c the vector from the centre to the contact point and f_c the force on the
    disk there (wall contacts are not included). sum_p sigma_p pi R_p^2 over the disks, over
    the specimen's area, is the specimen's static average stress."""
    count = len(radius)
    stress = np.zeros((count, 2, 2))
    a, b, lever_a, lever_b, normal, force_on_b = interaction_forces(position, radius, contacts, bonds)
    if len(a):
        # on a: lever +l_a n, force -f; on b: lever -l_b n, force +f; both give +l n (x) f
        dyad = normal[:, :, None] * force_on_b[:, None, :]
        np.add.at(stress, a, lever_a[:, None, None] * dyad)
        np.add.at(stress, b, lever_b[:, None, None] * dyad)
    return stress / (np.pi * np.asarray(radius, dtype=np.float64) ** 2)[:, None, None]


def neighbour_pairs(count, contacts=None, bonds=None):
    """The distinct pairs (P, 2), i < j, that touch (``contacts``) or are joined by an
    intact bond (``bonds``): a bonded pair that also touches is one pair."""
    keys = []
    if contacts is not None and len(contacts.pairs):
        keys.append(np.sort(np.asarray(contacts.pairs, dtype=np.int64).reshape(-1, 2), axis=1))
    if bonds is not None and len(bonds.pairs):
        keys.append(np.sort(np.asarray(bonds.pairs, dtype=np.int64).reshape(-1, 2)[np.asarray(bonds.intact, bool)],
                            axis=1))
    if not keys:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.concatenate(keys)
    unique = np.unique(pairs[:, 0] * count + pairs[:, 1])
    return np.stack([unique // count, unique % count], axis=1)


def coordination_per_disk(count, contacts=None, bonds=None):
    """(contacts, coordination) of every disk: its touching disk-disk contacts, and its
    neighbours that it touches or is bonded to (each neighbour once: a bonded pair that also
    touches counts once)."""
    touching = np.zeros(count, dtype=np.int64)
    if contacts is not None and len(contacts.pairs):
        np.add.at(touching, np.asarray(contacts.pairs, dtype=np.int64).ravel(), 1)
    neighbours = np.zeros(count, dtype=np.int64)
    np.add.at(neighbours, neighbour_pairs(count, contacts, bonds).ravel(), 1)
    return touching, neighbours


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
    d["velocity"] = _vec3(state.velocity, fdt)
    d["angular_velocity"] = np.asarray(state.angular_velocity, dtype=fdt)
    if getattr(state, "force", None) is not None:
        d["force"] = _vec3(state.force, fdt)
        d["torque"] = np.asarray(state.torque, dtype=fdt)
    angle = np.asarray(getattr(state, "angle", np.zeros(len(radius))), dtype=np.float64)
    if reference is not None:
        position0, angle0 = reference
        displacement = np.asarray(state.position, dtype=np.float64) - position0
        d["displacement"] = _vec3(displacement, fdt)
        d["non_affine_displacement"] = _vec3(non_affine_displacement(position0, displacement), fdt)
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
    mesh.cell_data["force"] = _vec3(interaction_forces(state.position, np.ones(len(state.position)), None,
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
        mesh.cell_data["force"] = _vec3(force_on_b, fdt)
        position = np.asarray(state.position, dtype=np.float64)
        distance = np.linalg.norm(position[b] - position[a], axis=1) if len(a) else np.zeros(0)
        mesh.cell_data["overlap"] = (np.asarray(radius)[a] + np.asarray(radius)[b] - distance).astype(fdt)
        mesh.cell_data["contact_point"] = _vec3(position[a] + lever_a[:, None] * normal, fdt)
    if getattr(contacts, "rolling_moment", None) is not None:
        mesh.cell_data["rolling_moment"] = np.asarray(contacts.rolling_moment, dtype=fdt)
    return mesh


def _broken_in_order(bonds):
    broken = np.nonzero(~bonds.intact)[0]
    return broken[np.lexsort((broken, bonds.break_step[broken]))]


def breaks_polydata(bonds, state=None, break_strain=None, precision="mixed"):
    """The broken bonds in the order they broke: with ``state``, as lines between the
    current centres of their pair (two points a break, so that the frame holds only the
    broken bonds); without, as points where they broke (the crack map). ``break_strain``:
    the axial strain at each bond's break (B,), NaN where intact, written instead of the
    break time; None: the break time."""
    fdt = dtypes(precision)[0]
    order = _broken_in_order(bonds)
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
    mesh.field_data["break_mode_names"] = list(MODE_NAMES)


def save_mesh(mesh, path: Path):
    mesh.save(path)


def write_pvd(path: Path, entries):
    """A ParaView collection: entries of (time [s], relative file name)."""
    lines = ['<?xml version="1.0"?>',
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    lines += [f'    <DataSet timestep="{t:.12g}" group="" part="0" file="{name}"/>' for t, name in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    with atomic_file(path) as tmp:
        tmp.write_text("\n".join(lines))


def read_pvd(path: Path):
    """Entries (time, file) of a .pvd collection."""
    import xml.etree.ElementTree as ET

    return [(float(d.get("timestep")), d.get("file")) for d in ET.parse(path).getroot().iter("DataSet")]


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
            from .vtkhdf import append_polydata_frame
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
