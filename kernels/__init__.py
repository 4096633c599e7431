"""Warp kernels of mhwarp (installed as ``mhwarp.kernels``).

Warp code only: one module per concern. Every equation of ``docs/physics.md`` lives in
exactly one ``@wp.func`` of :mod:`mhwarp.kernels.laws`; the other modules are kernel
factories, cached on a hashable options tuple, that specialise the kernels to a scene at
compile time through ``wp.static``.
"""

# Layout of the int32 status array shared by all kernels of a simulation. (The rebuild
# flag is a separate one-element array: it is the condition of a CUDA graph branch.)
STATUS_OVERFLOW = 0       # 1 once a cell or a neighbour row overflowed: every kernel stops
STATUS_MAX_COUNT = 1      # largest neighbour count seen at the last build
STATUS_BAD_STEP = 2       # first step at which a non-finite state was seen (INT_MAX if none)
STATUS_BAD_INDEX = 3      # at that step, the lowest disk whose own state is non-finite (its index),
                          # else the lowest whose force is (N + its index)
STATUS_REBUILDS = 4       # number of neighbour-list builds
STATUS_STEP = 5           # completed steps
STATUS_CELL_MAX = 6       # largest cell occupancy seen at the last build
STATUS_DEEP_OVERLAP = 7   # lowest disk overlapping a neighbour by more than the allowed fraction
STATUS_SIZE = 8

# Module options of the kernels that end a step (integrator, walls): no multiply-add
# contraction, so that the fused integrator kernel and the separate ones round alike on
# every device (CUDA contracts them differently otherwise).
EXACT = {"fuse_fp": False}

# Bond break modes, the one place their names are spelt: bond_state().break_mode is the
# index of the mode's name (0 while the bond is intact); every output, record and plot
# takes the names from here.
BREAK_MODE_NAMES = ("intact", "tension", "compression", "shear", "rolling")
BREAK_NONE, BREAK_TENSION, BREAK_COMPRESSION, BREAK_SHEAR, BREAK_ROLLING = range(len(BREAK_MODE_NAMES))
