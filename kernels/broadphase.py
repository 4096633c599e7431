"""Broad phase: Warp HashGrid in the plane z = 0, and a Verlet neighbour list with skin.

Each disk owns a row of ``capacity`` slots holding its neighbours in ascending index
order, so that forces are gathered without atomics and in a fixed order. The tangential
history of a pair is held in both rows and carried across rebuilds by looking the pair
up in the previous list.
"""

import functools

import warp as wp

from . import STATUS_MAX_COUNT, STATUS_REBUILD, STATUS_REBUILDS


@functools.cache
def make_broadphase(dtype, has_bonds: bool):
    vec = wp.types.vector(2, dtype)

    @wp.kernel(module="unique")
    def positions_to_points(position: wp.array(dtype=vec), points: wp.array(dtype=wp.vec3)):
        i = wp.tid()
        p = position[i]
        points[i] = wp.vec3(wp.float32(p[0]), wp.float32(p[1]), wp.float32(0.0))

    @wp.kernel(module="unique")
    def begin_rebuild(status: wp.array(dtype=wp.int32), capacity: int):
        # An overflowed build stays flagged until the host has grown the list.
        if status[wp.static(STATUS_MAX_COUNT)] > capacity:
            return
        status[wp.static(STATUS_MAX_COUNT)] = 0
        status[wp.static(STATUS_REBUILD)] = 0
        status[wp.static(STATUS_REBUILDS)] = status[wp.static(STATUS_REBUILDS)] + 1

    @wp.kernel(module="unique")
    def save_list(status: wp.array(dtype=wp.int32), capacity: int,
                  index: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
                  shear: wp.array(dtype=dtype),
                  old_index: wp.array(dtype=wp.int32), old_count: wp.array(dtype=wp.int32),
                  old_shear: wp.array(dtype=dtype)):
        i = wp.tid()
        if status[wp.static(STATUS_MAX_COUNT)] > capacity:
            return
        n = wp.min(count[i], capacity)
        old_count[i] = n
        for k in range(n):
            old_index[i * capacity + k] = index[i * capacity + k]
            old_shear[i * capacity + k] = shear[i * capacity + k]

    @wp.kernel(module="unique")
    def build_list(grid: wp.uint64, status: wp.array(dtype=wp.int32), capacity: int,
                   points: wp.array(dtype=wp.vec3), position: wp.array(dtype=vec),
                   radius: wp.array(dtype=dtype), skin: dtype, query_radius: float,
                   old_index: wp.array(dtype=wp.int32), old_count: wp.array(dtype=wp.int32),
                   old_shear: wp.array(dtype=dtype),
                   bond_offset: wp.array(dtype=wp.int32), bond_partner: wp.array(dtype=wp.int32),
                   bond_id: wp.array(dtype=wp.int32),
                   index: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
                   shear: wp.array(dtype=dtype), slot_bond: wp.array(dtype=wp.int32),
                   position_at_build: wp.array(dtype=vec)):
        i = wp.tid()
        if status[wp.static(STATUS_MAX_COUNT)] > capacity:
            return
        xi = position[i]
        ri = radius[i]
        n = int(0)
        query = wp.hash_grid_query(grid, points[i], query_radius)
        j = int(0)
        while wp.hash_grid_query_next(query, j):
            if j != i:
                # Same operand order from both sides keeps the list symmetric.
                a = wp.min(i, j)
                b = wp.max(i, j)
                d = wp.length(position[b] - position[a])
                if d < radius[a] + radius[b] + skin:
                    if n < capacity:
                        # insertion into the ascending row
                        k = n
                        while k > 0 and index[i * capacity + k - 1] > j:
                            index[i * capacity + k] = index[i * capacity + k - 1]
                            k -= 1
                        index[i * capacity + k] = j
                    n += 1
        count[i] = n
        wp.atomic_max(status, wp.static(STATUS_MAX_COUNT), n)
        if n > capacity:
            return
        # carry the tangential history of pairs that were already listed (both rows sorted)
        old_n = old_count[i]
        m = int(0)
        for k in range(n):
            slot = i * capacity + k
            j = index[slot]
            while m < old_n and old_index[i * capacity + m] < j:
                m += 1
            history = dtype(0.0)
            if m < old_n:
                if old_index[i * capacity + m] == j:
                    history = old_shear[i * capacity + m]
            shear[slot] = history
            if wp.static(has_bonds):
                bond = int(-1)
                for e in range(bond_offset[i], bond_offset[i + 1]):
                    if bond_partner[e] == j:
                        bond = bond_id[e]
                slot_bond[slot] = bond
        position_at_build[i] = xi

    @wp.kernel(module="unique")
    def grow_rows(old_capacity: int, new_capacity: int,
                  index: wp.array(dtype=wp.int32), shear: wp.array(dtype=dtype),
                  new_index: wp.array(dtype=wp.int32), new_shear: wp.array(dtype=dtype)):
        i, k = wp.tid()
        new_index[i * new_capacity + k] = index[i * old_capacity + k]
        new_shear[i * new_capacity + k] = shear[i * old_capacity + k]

    return positions_to_points, begin_rebuild, save_list, build_list, grow_rows
