"""Deterministic sums: fixed-order tree reductions with no atomics, so a reduced value
(a wall force, a contact count) is bitwise reproducible run to run.

Each level sums groups of ``group`` consecutive entries of every column; a column of
length n becomes ceil(n / group) partial sums, and a few levels bring it to one value.
Small groups keep a GPU busy; on the CPU, where threads run one after the other, large
groups save the per-thread cost.
"""

import functools

import warp as wp

from . import STATUS_OVERFLOW

def reduction_group(device):
    """Entries summed by one thread of a level."""
    return 64 if device.is_cuda else 4096


@wp.func
def wall_column(column: int, column_stride: int, row_stride: int, length: int,
                member_start: wp.array(dtype=wp.int32), segmented: int):
    """(first entry, entries) of wall ``column``'s per-disk values; in a batch (``segmented``)
    wall w = 4 m + l reads column l over member m's disks only."""
    if segmented != 0:
        m = column // 4
        return wp.vec2i((column - 4 * m) * column_stride + member_start[m] * row_stride,
                        member_start[m + 1] - member_start[m])
    return wp.vec2i(column * column_stride, length)


@functools.cache
def make_listed_wall_sum(dtype):
    """Every wall's force and contacts from the lists of wall contacts that the ranges of the
    split half-pair gather wrote (kernels/forces.py, ``stage``; mhwarp.engine.model.State):
    one task walks the ranges from disk 0, each list in disk order, and adds each contact to
    its wall, so every wall's sum runs in disk order as the CPU's one-pass half-pair kernel
    sums it as it finds the contacts, with its bits, at a cost of the contacts alone (a
    batch's 4M walls included)."""

    @wp.kernel(module="unique")
    def listed_wall_sum(status: wp.array(dtype=wp.int32), particle_count: int, disk_walls: int,
                        entry_force: wp.array(dtype=dtype), entry_wall: wp.array(dtype=wp.int32),
                        entry_count: wp.array(dtype=wp.int32), range_next: wp.array(dtype=wp.int32),
                        wall_force: wp.array(dtype=dtype), wall_contacts: wp.array(dtype=wp.int32)):
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        for w in range(wall_force.shape[0]):
            wall_force[w] = dtype(0.0)
            wall_contacts[w] = 0
        first = int(0)
        while first < particle_count:
            base = disk_walls * first
            for k in range(entry_count[first]):
                w = entry_wall[base + k]
                value = entry_force[base + k]
                wall_force[w] = wall_force[w] + value
                if value > dtype(0.0):
                    wall_contacts[w] = wall_contacts[w] + 1
            if range_next[first] <= first:
                break  # (no range kernel has run since the arrays were made)
            first = range_next[first]

    return listed_wall_sum


@functools.cache
def make_column_sum(dtype, segmented=False):
    """The column sum of one level. ``segmented``: the first level of a batch's wall sums
    (mhwarp.batch): wall w = 4 m + l of member m sums column l (one per local wall) over the
    disks of member m only (``member_start``), in groups from the member's first disk, so
    each member's partial sums are those of the specimen alone; groups past a member's end
    are zero (exact in the later, plain levels)."""

    @wp.kernel(module="unique")
    def column_sum(status: wp.array(dtype=wp.int32), group: int, length: int, row_stride: int, column_stride: int,
                   count_positive: int, values: wp.array(dtype=dtype), counts: wp.array(dtype=wp.int32),
                   member_start: wp.array(dtype=wp.int32), out_length: int, out_values: wp.array(dtype=dtype),
                   out_counts: wp.array(dtype=wp.int32)):
        """out[c * out_length + g] = sum of values[c * column_stride + k * row_stride] over the
        group g; counts are summed alongside, or (count_positive) counted from values > 0."""
        column, g = wp.tid()
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        segment = wall_column(column, column_stride, row_stride, length, member_start, wp.static(int(segmented)))
        first = segment[0]
        n = segment[1]
        total = dtype(0.0)
        number = int(0)
        start = g * group
        stop = wp.min(start + group, n)
        for k in range(start, stop):
            value = values[first + k * row_stride]
            total += value
            if count_positive != 0:
                if value > dtype(0.0):
                    number += 1
            else:
                number += counts[first + k * row_stride]
        out_values[column * out_length + g] = total
        out_counts[column * out_length + g] = number

    return column_sum
