"""What the pairs that cross into a later range hand a disk, on several CPU threads
(mhwarp.engine.threads): the ``"handover"`` stage of the half-pair force gather
(kernels/forces.py), summed in the order one thread's accumulator sums it."""

import functools

import warp as wp


@functools.cache
def make_handover(dtype, has_bonds: bool, rolling: bool):
    """``handed_over`` over ``dtype`` forces: with bonds and rolling moments compiled in or out."""
    vec = wp.types.vector(2, dtype)

    @wp.func
    def slot_of(a: int, b: int, capacity: int, index: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32)):
        """The slot of disk b in disk a's row (rows are sorted, and the list is symmetric)."""
        low = int(0)
        high = count[a]
        while low < high:
            middle = (low + high) // 2
            if index[a * capacity + middle] < b:
                low = middle + 1
            else:
                high = middle
        return a * capacity + low

    @wp.func
    def handed_over(i: int, limit: int, capacity: int, ri: dtype, index: wp.array(dtype=wp.int32),
                    count: wp.array(dtype=wp.int32), bond_offset: wp.array(dtype=wp.int32),
                    bond_id: wp.array(dtype=wp.int32), bond_partner: wp.array(dtype=wp.int32),
                    bond_intact: wp.array(dtype=wp.int32), bond_shear_force: wp.array(dtype=dtype),
                    bond_moment: wp.array(dtype=dtype), pair_force: wp.array(dtype=vec),
                    pair_shear: wp.array(dtype=dtype), pair_moment: wp.array(dtype=dtype),
                    bond_force: wp.array(dtype=vec)):
        """What disk i's partners below ``limit`` hand it, summed as the one-pass kernel's
        accumulator sums it: partner by partner in index order, a partner's bond before its
        contact (the order in which that partner evaluates them)."""
        zero = dtype(0.0)
        f = vec(zero, zero)
        tq = zero
        e = int(0)
        e_stop = int(0)
        if wp.static(has_bonds):
            e = bond_offset[i]
            e_stop = bond_offset[i + 1]
        k = int(0)
        n = count[i]
        none = int(2147483647)
        while True:
            bond_j = none
            if e < e_stop:
                if bond_partner[e] < limit:
                    bond_j = bond_partner[e]
            contact_j = none
            if k < n:
                if index[i * capacity + k] < limit:
                    contact_j = index[i * capacity + k]
            if bond_j == none and contact_j == none:
                break
            if bond_j <= contact_j:
                if wp.static(has_bonds):
                    bond = bond_id[e]
                    if bond_intact[bond] != 0:
                        f = f + bond_force[bond]
                        tq = tq - ri * bond_shear_force[bond] - bond_moment[bond]
                e += 1
            else:
                slot = slot_of(contact_j, i, capacity, index, count)
                mb = zero
                if wp.static(rolling):
                    mb = pair_moment[slot]
                f = f + pair_force[slot]
                tq = tq - ri * pair_shear[slot] + mb
                k += 1
        return f, tq

    return handed_over
