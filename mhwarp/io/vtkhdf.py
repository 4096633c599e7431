"""Single-file VTKHDF time series (ParaView 5.12 and later): PolyData frames appended to
one HDF5 file in the VTKHDF 2.x temporal layout.

A frame is appended in place: every dataset is chunked and resizable, grows by the
frame's rows, and ``Steps/NSteps`` is raised last, so that the cost of a frame does not
depend on the frames before it. The arrays are stored with the shuffle filter and
gzip (level 1). Unlike the .pvd series, an append is not atomic: a run killed during one
can leave the file unreadable (HDF5 keeps no journal); the frames are flushed to disk
after each append.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .vtp import as_strings

TOPOLOGIES = ("Vertices", "Lines", "Polygons", "Strips")
VERSION = (2, 2)
COMPRESSION = {"compression": "gzip", "compression_opts": 1, "shuffle": True}


def _frame_cells(mesh):
    """(connectivity, offsets) per topology for one frame of a mhwarp.io.vtp.PolyData."""
    cells = {t: (np.zeros(0, np.int64), np.zeros(1, np.int64)) for t in TOPOLOGIES}
    kind, connectivity, offsets = mesh.cells()
    cells["Lines" if kind == "lines" else "Vertices"] = (
        connectivity.astype(np.int64), np.concatenate([[0], offsets]).astype(np.int64))
    return cells


def _dataset(group, name, values, compress=True):
    """A resizable dataset: the per-step tables (``compress`` False) in chunks of 256
    rows, the arrays in chunks of about 256 kB, shuffled and compressed."""
    values = np.asarray(values)
    row = values.dtype.itemsize * int(np.prod(values.shape[1:], dtype=np.int64))
    rows = 64 if values.dtype.kind == "O" else max(1, (1 << 18) // max(1, row)) if compress else 256
    return group.create_dataset(name, data=values, maxshape=(None,) + values.shape[1:],
                                chunks=(rows,) + values.shape[1:],
                                **(COMPRESSION if compress and values.dtype.kind != "O" else {}))


def _append(dataset, values):
    """Grow ``dataset`` by the rows of ``values``; returns the first new row."""
    values = np.asarray(values, dtype=dataset.dtype)
    start = dataset.shape[0]
    if len(values):
        dataset.resize(start + len(values), axis=0)
        dataset[start:] = values
    return start


def _field_values(values):
    if as_strings(values):
        import h5py  # lazy: h5py takes 0.2 s to import
        return np.array(values, dtype=h5py.string_dtype("ascii")), (1, len(values))
    values = np.asarray(values)
    return values, (1 if values.ndim == 1 else values.shape[1], len(values))


def _create(f, mesh):
    import h5py  # lazy: h5py takes 0.2 s to import

    root = f.create_group("VTKHDF")
    root.attrs["Version"] = np.array(VERSION, dtype=np.int64)
    root.attrs.create("Type", np.bytes_("PolyData"), dtype=h5py.string_dtype("ascii", len("PolyData")))
    steps = root.create_group("Steps")
    steps.attrs["NSteps"] = np.int64(0)
    for name, shape, dtype in (("Values", (0,), np.float64), ("PartOffsets", (0,), np.int64),
                               ("NumberOfParts", (0,), np.int64), ("PointOffsets", (0,), np.int64),
                               ("CellOffsets", (0, 4), np.int64), ("ConnectivityIdOffsets", (0, 4), np.int64)):
        _dataset(steps, name, np.zeros(shape, dtype), compress=False)
    _dataset(root, "NumberOfPoints", np.zeros(0, np.int64), compress=False)
    _dataset(root, "Points", np.zeros((0, 3), mesh.points.dtype))
    for t in TOPOLOGIES:
        g = root.create_group(t)
        _dataset(g, "NumberOfCells", np.zeros(0, np.int64), compress=False)
        _dataset(g, "NumberOfConnectivityIds", np.zeros(0, np.int64), compress=False)
        _dataset(g, "Offsets", np.zeros(0, np.int64))
        _dataset(g, "Connectivity", np.zeros(0, np.int64))
    for kind, offsets in (("PointData", "PointDataOffsets"), ("CellData", "CellDataOffsets"),
                          ("FieldData", "FieldDataOffsets")):
        root.create_group(kind)
        steps.create_group(offsets)
    steps.create_group("FieldDataSizes")


def append_polydata_frame(path, mesh, time, step=None):
    """Append one frame (a mhwarp.io.vtp.PolyData at ``time`` [s]) to the VTKHDF file,
    creating it at the first frame. The arrays of the first frame fix the file's arrays:
    one missing from a later frame is refused."""
    import h5py  # lazy: h5py takes 0.2 s to import

    path = Path(path)
    with h5py.File(path, "a") as f:
        if "VTKHDF" not in f:
            _create(f, mesh)
        root = f["VTKHDF"]
        steps = root["Steps"]
        k = int(steps.attrs["NSteps"])
        _append(steps["Values"], [time])
        _append(steps["PartOffsets"], [k])
        _append(steps["NumberOfParts"], [1])
        _append(steps["PointOffsets"], [root["Points"].shape[0]])
        _append(root["NumberOfPoints"], [len(mesh.points)])
        _append(root["Points"], mesh.points)
        cells = _frame_cells(mesh)
        cell_offsets, id_offsets, total_cells = [], [], 0
        for t in TOPOLOGIES:
            g = root[t]
            connectivity, offsets = cells[t]
            # the offsets of the earlier steps hold (cells + 1) entries each
            cell_offsets.append(g["Offsets"].shape[0] - k)
            id_offsets.append(_append(g["Connectivity"], connectivity))
            _append(g["Offsets"], offsets)
            _append(g["NumberOfCells"], [len(offsets) - 1])
            _append(g["NumberOfConnectivityIds"], [len(connectivity)])
            total_cells += len(offsets) - 1
        _append(steps["CellOffsets"], [cell_offsets])
        _append(steps["ConnectivityIdOffsets"], [id_offsets])
        for kind, offsets_name, data in (("PointData", "PointDataOffsets", mesh.point_data),
                                         ("CellData", "CellDataOffsets", mesh.cell_data),
                                         ("FieldData", "FieldDataOffsets", mesh.field_data)):
            group, offsets = root[kind], steps[offsets_name]
            if k and set(group) - set(data):
                raise ValueError(f"{path}: frame {k} lacks the {kind} arrays {sorted(set(group) - set(data))}")
            for name, values in data.items():
                if kind == "FieldData":
                    values, size = _field_values(values)
                else:
                    values = np.asarray(values)
                if name not in group:
                    if k:
                        raise ValueError(f"{path}: frame {k} adds the {kind} array {name!r}")
                    _dataset(group, name, values[:0])
                    _dataset(offsets, name, np.zeros(0, np.int64), compress=False)
                    if kind == "FieldData":
                        _dataset(steps["FieldDataSizes"], name, np.zeros((0, 2), np.int64), compress=False)
                _append(offsets[name], [_append(group[name], values)])
                if kind == "FieldData":
                    _append(steps["FieldDataSizes"][name], [size])
        steps.attrs["NSteps"] = np.int64(k + 1)
        f.flush()


def read_frames(path):
    """The frames of a VTKHDF PolyData file written here, as dicts (for checks)."""
    import h5py  # lazy: h5py takes 0.2 s to import

    frames = []
    with h5py.File(path, "r") as f:
        root = f["VTKHDF"]
        steps = root["Steps"]
        for k in range(int(steps.attrs["NSteps"])):
            p0, npts = int(steps["PointOffsets"][k]), int(root["NumberOfPoints"][k])
            frame = {"time": float(steps["Values"][k]), "points": root["Points"][p0:p0 + npts], "cells": {},
                     "point_data": {}, "cell_data": {}, "field_data": {}}
            total_cells = 0
            for t_index, t in enumerate(TOPOLOGIES):
                c0 = int(steps["CellOffsets"][k, t_index]) + k
                i0 = int(steps["ConnectivityIdOffsets"][k, t_index])
                ncells, nids = int(root[t]["NumberOfCells"][k]), int(root[t]["NumberOfConnectivityIds"][k])
                frame["cells"][t] = (root[t]["Connectivity"][i0:i0 + nids], root[t]["Offsets"][c0:c0 + ncells + 1])
                total_cells += ncells
            for kind, key, offsets, size in (("PointData", "point_data", "PointDataOffsets", npts),
                                             ("CellData", "cell_data", "CellDataOffsets", total_cells)):
                for name in root[kind]:
                    d0 = int(steps[offsets][name][k])
                    frame[key][name] = root[kind][name][d0:d0 + size]
            for name in root["FieldData"]:
                d0 = int(steps["FieldDataOffsets"][name][k])
                frame["field_data"][name] = root["FieldData"][name][d0:d0 + int(steps["FieldDataSizes"][name][k, 1])]
            frames.append(frame)
    return frames
