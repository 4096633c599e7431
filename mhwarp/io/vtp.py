"""The VTK XML PolyData format, written here directly (no VTK needed): .vtp files and .pvd
collections (the series of mhwarp.io.vtk; VTKHDF files take the same PolyData).

Every file is written to a temporary name and renamed into place, so a run that fails or
is killed leaves each file either complete or absent, never half-written. The binary data
is appended, zlib-compressed (``compressor="vtkZLibDataCompressor"``, UInt64 headers).
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
import zlib
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from .files import atomic_file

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


def vec3(xy, dtype):
    """(n, 3) points of ``dtype`` from (n, 2) ones, z = 0."""
    out = np.zeros((len(xy), 3), dtype=dtype)
    out[:, :2] = xy
    return out


def as_strings(values):
    """Whether ``values`` is a list or tuple of str: written as a string array."""
    return isinstance(values, (list, tuple)) and all(isinstance(v, str) for v in values)


class PolyData:
    """Points, vertex or line cells and their data arrays, written as VTK XML PolyData
    (.vtp, appended binary, zlib-compressed, UInt64 headers) without needing VTK itself.
    ``points``: (n, 2) or (n, 3) in ``dtype``; ``lines``: (m, 2) point indices, or None
    for one vertex cell per point (so that ParaView shows the points directly)."""

    def __init__(self, points, lines=None, dtype=np.float64):
        points = np.asarray(points)
        self.points = vec3(points[:, :2], dtype) if len(points) else np.zeros((0, 3), dtype)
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
            if as_strings(values):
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


def write_pvd(path: Path, entries, comment=None):
    """A ParaView collection: entries of (time [s], relative file name); ``comment``: a
    line of text written after the XML declaration (what the time steps are)."""
    lines = ['<?xml version="1.0"?>', *([f"<!-- {comment} -->"] if comment else []),
             '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">', "  <Collection>"]
    lines += [f'    <DataSet timestep="{t:.12g}" group="" part="0" file="{name}"/>' for t, name in entries]
    lines += ["  </Collection>", "</VTKFile>", ""]
    with atomic_file(path) as tmp:
        tmp.write_text("\n".join(lines))


def read_pvd(path: Path):
    """Entries (time, file) of a .pvd collection."""
    return [(float(d.get("timestep")), d.get("file")) for d in ET.parse(path).getroot().iter("DataSet")]
