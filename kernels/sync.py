"""What several CPU threads need to replay one step together (mhwarp.engine.threads): a
barrier between the launches of a captured graph, and the private status arrays of the
kernels that record largest and smallest values with atomics (Warp's CPU runs
``atomic_max``/``atomic_min`` as plain read-modify-writes, so threads must not share one).

The barrier spins: each thread counts its arrivals in a slot of its own (one cache line
apart, written by that thread only, so no read-modify-write is shared), then waits until
every other slot has come as far. What makes the wait see the other threads' stores rests
on the compiler, not on the language: the store inside the wait (to the spin counter) may
alias the slots read, since Warp passes arrays without ``restrict``, so the compiler must
load them again on every pass (and the loop has a side effect); Warp's C++ has no volatile
or atomic load on the CPU to say it outright. ``tests/test_threads.py`` would hang if a
change of Warp's code generation broke this. On x86-64 (total store order) a thread that
sees another's count also sees every store that thread made before it; the threads
module spins only there.
"""

import warp as wp

from . import STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_CELL_MAX, STATUS_DEEP_OVERLAP, STATUS_MAX_COUNT, \
    STATUS_OVERFLOW, STATUS_SIZE

SLOT = 16  # int64 entries between two threads' slots: 128 bytes, one cache line or two


@wp.kernel
def spin_barrier(arrivals: wp.array(dtype=wp.int64), spins: wp.array(dtype=wp.int64), abort: wp.array(dtype=wp.int64),
                 me: int, count: int):
    """Thread ``me`` of ``count`` waits here until all have arrived, or until ``abort[0]``
    is set (a thread's replay failed: mhwarp.engine.threads)."""
    mine = arrivals[me * wp.static(SLOT)] + wp.int64(1)
    arrivals[me * wp.static(SLOT)] = mine
    for other in range(count):
        while arrivals[other * wp.static(SLOT)] < mine and abort[0] == wp.int64(0):
            spins[me * wp.static(SLOT)] = spins[me * wp.static(SLOT)] + wp.int64(1)


@wp.kernel
def copy_status(status: wp.array(dtype=wp.int32), copies: wp.array(dtype=wp.int32)):
    """A range's private status starts as the shared one."""
    k = wp.tid()
    copies[k] = status[k]


@wp.kernel
def merge_status(status: wp.array(dtype=wp.int32), copies: wp.array(dtype=wp.int32), ranges: int):
    """The shared status from the ranges' private ones, as one thread would have left it:
    the largest counts and the lowest bad step, disk and deep overlap over the ranges up to
    the first that overflowed (one thread stops at the first disk that overflows, and every
    later disk returns at once)."""
    last = int(ranges - 1)
    for r in range(ranges):
        if copies[r * wp.static(STATUS_SIZE) + wp.static(STATUS_OVERFLOW)] != 0:
            last = wp.min(last, r)
    for entry in range(3):
        raised = int(wp.static(STATUS_OVERFLOW))
        lowered = int(wp.static(STATUS_BAD_STEP))
        if entry == 1:
            raised = wp.static(STATUS_MAX_COUNT)
            lowered = wp.static(STATUS_BAD_INDEX)
        if entry == 2:
            raised = wp.static(STATUS_CELL_MAX)
            lowered = wp.static(STATUS_DEEP_OVERLAP)
        high = int(copies[raised])
        low = int(copies[lowered])
        for r in range(1, last + 1):
            high = wp.max(high, int(copies[r * wp.static(STATUS_SIZE) + raised]))
            low = wp.min(low, int(copies[r * wp.static(STATUS_SIZE) + lowered]))
        status[raised] = wp.int32(high)
        status[lowered] = wp.int32(low)
