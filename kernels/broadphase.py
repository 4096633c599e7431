"""Broad phase: a hashed cell list and a Verlet neighbour list with skin, from plain
kernels only (no allocation, no library sort), so that a rebuild can be a conditional
node of a CUDA graph.

Cells have the side of the largest cutoff ``2 r_max + skin``; cell coordinates are
hashed modulo ``grid_dim`` in x and y (``grid_dim >= 4`` keeps the 3 x 3 neighbourhood
distinct). Each cell and each disk's neighbour row have a fixed capacity; exceeding one
sets the overflow flag, every later kernel of the step returns at once, and the host grows
the arrays and redoes the build: nothing is dropped. Neighbour rows are kept in ascending
index order, so the list (and the force gather that walks it) does not depend on the
order in which atomics filled the cells. The tangential history of a pair is held in both
rows and carried across rebuilds by looking the pair up in the previous (sorted) list.

A batch of independent specimens (mhwarp.batch) overlaps in space: each member's cell
coordinates are shifted by a whole number of cells of its own (``member_cell_offset``),
which keeps the members' cells apart without touching a position, and a pair of two
members (a hash collision) is never listed.

The kernels over disks or cells that may run over a CPU thread's range take ``offset``,
the range's first index (mhwarp.engine.threads). Binning fills the cells through
``atomic_add``, which Warp's CPU runs as a plain read-modify-write: it runs on one thread.
"""

import functools
from typing import Any

import warp as wp

from . import STATUS_CELL_MAX, STATUS_DEEP_OVERLAP, STATUS_MAX_COUNT, STATUS_OVERFLOW, STATUS_REBUILDS


@wp.func
def cell_coordinate(x: Any, cell_size: Any):
    # in the position dtype; clamped so that far-away or non-finite positions still hash
    # to some cell
    c = x / cell_size
    if not wp.isfinite(c):
        c = type(x)(0.0)
    return int(wp.floor(wp.clamp(c, type(x)(-1.0e9), type(x)(1.0e9))))


@wp.func
def cell_hash(cx: int, cy: int, grid_dim: int):
    hx = ((cx % grid_dim) + grid_dim) % grid_dim
    hy = ((cy % grid_dim) + grid_dim) % grid_dim
    return hy * grid_dim + hx


@functools.cache
def make_broadphase(dtype, has_bonds: bool, pdtype=None, history_slots: int = 1, batched: bool = False):
    """Kernels over ``dtype`` histories and ``pdtype`` positions (default: ``dtype``).

    Each listed pair carries ``history_slots`` values of contact history (the slots the
    contact law's sub-models declare, mhwarp.physics.laws), stored pair-major: slot ``s``
    of row entry ``i * capacity + k`` at ``(i * capacity + k) * history_slots + s``.
    ``batched``: disks carry a member index (``disk_member``) and their member's cell offset.
    """
    pdtype = dtype if pdtype is None else pdtype
    H = int(history_slots)
    vec = wp.types.vector(2, pdtype)

    @wp.func
    def member_offset(i: int, disk_member: wp.array(dtype=wp.int32), member_cell_offset: wp.array(dtype=wp.vec2i)):
        """The cell shift of disk i's member (none without a batch)."""
        if wp.static(batched):
            return member_cell_offset[disk_member[i]]
        return wp.vec2i(0, 0)

    @wp.kernel(module="unique")
    def begin_rebuild(status: wp.array(dtype=wp.int32), rebuild_flag: wp.array(dtype=wp.int32)):
        # An overflowed build stays flagged until the host has grown the arrays.
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        status[wp.static(STATUS_MAX_COUNT)] = 0
        status[wp.static(STATUS_CELL_MAX)] = 0
        status[wp.static(STATUS_REBUILDS)] = status[wp.static(STATUS_REBUILDS)] + 1
        rebuild_flag[0] = 0

    @wp.kernel(module="unique")
    def save_list(status: wp.array(dtype=wp.int32), capacity: int,
                  index: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
                  history: wp.array(dtype=dtype),
                  old_index: wp.array(dtype=wp.int32), old_count: wp.array(dtype=wp.int32),
                  old_history: wp.array(dtype=dtype), offset: int):
        i = wp.tid() + offset
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        n = count[i]
        old_count[i] = n
        for k in range(n):
            old_index[i * capacity + k] = index[i * capacity + k]
            for h in range(wp.static(H)):
                old_history[(i * capacity + k) * wp.static(H) + h] = history[(i * capacity + k) * wp.static(H) + h]

    @wp.kernel(module="unique")
    def clear_cells(status: wp.array(dtype=wp.int32), cell_count: wp.array(dtype=wp.int32), offset: int):
        c = wp.tid() + offset
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        cell_count[c] = 0

    @wp.kernel(module="unique")
    def bin_particles(status: wp.array(dtype=wp.int32), position: wp.array(dtype=vec),
                      cell_size: pdtype, grid_dim: int, cell_capacity: int,
                      cell_count: wp.array(dtype=wp.int32), cell_particles: wp.array(dtype=wp.int32),
                      disk_member: wp.array(dtype=wp.int32), member_cell_offset: wp.array(dtype=wp.vec2i)):
        i = wp.tid()
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        x = position[i]
        shift = member_offset(i, disk_member, member_cell_offset)
        c = cell_hash(cell_coordinate(x[0], cell_size) + shift[0], cell_coordinate(x[1], cell_size) + shift[1],
                      grid_dim)
        slot = wp.atomic_add(cell_count, c, 1)
        if slot < cell_capacity:
            cell_particles[c * cell_capacity + slot] = i
        else:
            wp.atomic_max(status, wp.static(STATUS_CELL_MAX), slot + 1)
            status[wp.static(STATUS_OVERFLOW)] = 1

    @wp.kernel(module="unique")
    def build_list(status: wp.array(dtype=wp.int32), capacity: int,
                   position: wp.array(dtype=vec), radius: wp.array(dtype=dtype), skin: dtype,
                   deep_overlap: dtype, cell_size: pdtype, grid_dim: int, cell_capacity: int,
                   cell_count: wp.array(dtype=wp.int32), cell_particles: wp.array(dtype=wp.int32),
                   old_index: wp.array(dtype=wp.int32), old_count: wp.array(dtype=wp.int32),
                   old_history: wp.array(dtype=dtype),
                   bond_offset: wp.array(dtype=wp.int32), bond_partner: wp.array(dtype=wp.int32),
                   bond_id: wp.array(dtype=wp.int32),
                   disk_member: wp.array(dtype=wp.int32), member_cell_offset: wp.array(dtype=wp.vec2i),
                   index: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
                   history: wp.array(dtype=dtype), slot_bond: wp.array(dtype=wp.int32),
                   position_at_build: wp.array(dtype=vec), offset: int):
        i = wp.tid() + offset
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        xi = position[i]
        shift = member_offset(i, disk_member, member_cell_offset)
        cx = cell_coordinate(xi[0], cell_size) + shift[0]
        cy = cell_coordinate(xi[1], cell_size) + shift[1]
        n = int(0)
        for dy in range(-1, 2):
            for dx in range(-1, 2):
                c = cell_hash(cx + dx, cy + dy, grid_dim)
                occupancy = wp.min(cell_count[c], cell_capacity)
                for s in range(occupancy):
                    j = cell_particles[c * cell_capacity + s]
                    other = int(0)
                    if wp.static(batched):
                        if disk_member[j] != disk_member[i]:
                            other = 1  # another specimen's disk in a shared (hashed) cell
                    if j != i and other == 0:
                        # the same operand order from both sides keeps the list symmetric
                        a = wp.min(i, j)
                        b = wp.max(i, j)
                        d = wp.length(position[b] - position[a])
                        reach = pdtype(radius[a]) + pdtype(radius[b])
                        # an overlap deeper than deep_overlap * the smaller radius (or
                        # coincident centres) is bad input when the host checks it
                        if reach - d > pdtype(deep_overlap) * pdtype(wp.min(radius[a], radius[b])):
                            wp.atomic_min(status, wp.static(STATUS_DEEP_OVERLAP), i)
                        if d < reach + pdtype(skin):
                            if n < capacity:
                                # insertion into the ascending row
                                k = n
                                while k > 0 and index[i * capacity + k - 1] > j:
                                    index[i * capacity + k] = index[i * capacity + k - 1]
                                    k -= 1
                                index[i * capacity + k] = j
                            n += 1
        wp.atomic_max(status, wp.static(STATUS_MAX_COUNT), n)
        if n > capacity:
            status[wp.static(STATUS_OVERFLOW)] = 1
            return
        count[i] = n
        # carry the contact history of pairs that were already listed (both rows sorted)
        old_n = old_count[i]
        m = int(0)
        for k in range(n):
            slot = i * capacity + k
            j = index[slot]
            while m < old_n and old_index[i * capacity + m] < j:
                m += 1
            found = int(0)
            if m < old_n:
                if old_index[i * capacity + m] == j:
                    found = 1
            for h in range(wp.static(H)):
                value = dtype(0.0)
                if found == 1:
                    value = old_history[(i * capacity + m) * wp.static(H) + h]
                history[slot * wp.static(H) + h] = value
            if wp.static(has_bonds):
                bond = int(-1)
                for e in range(bond_offset[i], bond_offset[i + 1]):
                    if bond_partner[e] == j:
                        bond = bond_id[e]
                slot_bond[slot] = bond
        position_at_build[i] = xi

    @wp.kernel(module="unique")
    def grow_rows(old_capacity: int, new_capacity: int,
                  index: wp.array(dtype=wp.int32), history: wp.array(dtype=dtype),
                  new_index: wp.array(dtype=wp.int32), new_history: wp.array(dtype=dtype)):
        i, k = wp.tid()
        new_index[i * new_capacity + k] = index[i * old_capacity + k]
        for h in range(wp.static(H)):
            new_history[(i * new_capacity + k) * wp.static(H) + h] = history[(i * old_capacity + k) * wp.static(H) + h]

    return begin_rebuild, save_list, clear_cells, bin_particles, build_list, grow_rows
