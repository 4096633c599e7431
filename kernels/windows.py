"""Where the split half-pair gather has work (kernels/forces.py, ``stage``): the disks of a
range whose partners lie in a later range (``"cross"``), and those whose partners lie in an
earlier one (``"handover"``), found from the neighbour rows and the bond rows, both sorted
by partner, so a disk's lowest and highest partners are the ends of its rows.

The windows are functions of the rows alone, whatever the ranges (one entry per possible
range boundary), so they hold for any thread count and any way a chunk is replayed:

- ``cross_from[b]``: the first disk below b with a partner at b or above (b if none): a
  range [a, b) has crossing pairs only from disks max(a, cross_from[b]) ... b - 1;
- ``handover_to[a]``: one past the last disk at a or above with a partner below a (a if
  none): in a range [a, b) only disks a ... min(b, handover_to[a]) - 1 are handed reactions
  from earlier ranges.

One task walks the disks once (after every build of the rows).
"""

import warp as wp

from . import STATUS_OVERFLOW


@wp.kernel
def pair_windows(status: wp.array(dtype=wp.int32), capacity: int, index: wp.array(dtype=wp.int32),
                 count: wp.array(dtype=wp.int32),
                 bond_offset: wp.array(dtype=wp.int32), bond_partner: wp.array(dtype=wp.int32),
                 cross_from: wp.array(dtype=wp.int32), handover_to: wp.array(dtype=wp.int32)):
    if status[wp.static(STATUS_OVERFLOW)] != 0:
        return  # (rows that overflowed are built again first)
    n = count.shape[0]
    bonded = bond_offset.shape[0] > n
    # upward: the first disk whose highest partner reaches b is the first with a partner >= b
    b = int(0)
    for i in range(n):
        top = i
        c = count[i]
        if c > 0:
            top = wp.max(top, index[i * capacity + c - 1])
        if bonded:
            if bond_offset[i + 1] > bond_offset[i]:
                top = wp.max(top, bond_partner[bond_offset[i + 1] - 1])
        while b <= top:
            cross_from[b] = wp.min(i, b)
            b += 1
    while b <= n:
        cross_from[b] = b
        b += 1
    # downward: the last disk whose lowest partner lies below a is the last with a partner < a
    a = n
    for k in range(n):
        j = n - 1 - k
        low = j
        c = count[j]
        if c > 0:
            low = wp.min(low, index[j * capacity])
        if bonded:
            if bond_offset[j + 1] > bond_offset[j]:
                low = wp.min(low, bond_partner[bond_offset[j]])
        while a > low:
            handover_to[a] = wp.max(a, j + 1)
            a -= 1
    while a >= 0:
        handover_to[a] = a
        a -= 1
