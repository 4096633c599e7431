"""The time-varying device data of a simulation (:class:`State`), structure-of-arrays
``wp.array``s on the Model's device; only what the scene has is allocated."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import warp as wp

from ..kernels import STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_DEEP_OVERLAP, STATUS_SIZE
from ..kernels.reduce import reduction_group
from .state_dict import StateDictError, device_arrays, load_arrays

if TYPE_CHECKING:
    from .model import Model

INT_MAX = int(np.iinfo(np.int32).max)


class State:
    """Time-varying data.

    Positions (``position``, ``position_at_build``, ``wall_position``,
    ``bond_break_position``) have the position dtype (float64 unless the precision is
    'float32'); everything else the state dtype.
    Disks: ``position`` (N,) vec2 [m], ``velocity`` [m/s], ``angle`` [rad],
    ``angular_velocity`` [rad/s], ``force`` [N/m] and ``torque`` [N m/m] (total, damping
    included), ``position_at_build`` [m].
    Neighbour list (rows of ``capacity``): ``neighbor_index``, ``neighbor_count``,
    ``neighbor_history`` (``history_slots`` values per entry: the tangential force [N/m],
    then the rolling moment [N m/m] when the law has one), ``neighbor_bond`` (bond id or
    -1), and the ``previous_*`` copies the next build carries history from.
    Walls: ``wall_position`` (n . x on the wall [m]), ``wall_velocity`` (along the normal
    [m/s]), ``wall_ramp`` (progress of the speed ramp, 1 at speed), ``wall_force`` (total
    normal force from the disks [N/m]), ``wall_contacts``, ``wall_shear`` (N * disk_walls *
    wall_history_slots histories, disk-major), ``wall_particle_force`` (disk_walls * N,
    wall-major: one contiguous column per wall a disk meets; empty with half pairs, whose
    force kernel sums the walls itself or lists them).
    Split half pairs (several CPU threads, kernels/forces.py ``stage``): ``pair_force``
    [N/m] (the force on the higher disk), ``pair_shear`` [N/m] and ``pair_moment`` [N m/m]
    (rolling laws only) per neighbour slot, ``bond_force`` [N/m] per bond; the wall contacts
    that a range [a, b) found, in disk order from entry disk_walls * a: their forces
    ``wall_entry_force`` [N/m], their walls ``wall_entry_wall``, their number
    ``wall_entry_count[a]``, and b in ``wall_range_next[a]``; empty otherwise.
    Bonds: ``bond_intact``, ``bond_normal_force`` [N/m], ``bond_shear_force`` [N/m],
    ``bond_moment`` [N m/m], ``bond_break_step`` (the time of a break is
    Control.time_at(step)), ``bond_break_position`` [m], ``bond_break_mode``: the bond's
    record, kept by its lower end; ``end_intact``, ``end_shear``, ``end_moment``: each end's
    working copy (2 bond_count, adjacency order), derived from the record.
    Cells: ``cell_count`` (grid_dim^2,), ``cell_particles`` (grid_dim^2 * cell_capacity,).
    ``status``: int32 flags and counters (layout in mhwarp.kernels); ``rebuild_flag`` (1,).
    ``state_dict()``: every array but the scratch ones (rebuilt before use) and the end
    copies (derived from the record), with ``capacity`` and ``cell_capacity``;
    ``load_state_dict`` restores them.
    """

    # rebuilt before use (cells; the split gather's hand-overs, made anew every evaluation)
    # or derived from the bond record (each end's copy): not in the state dict
    NOT_SAVED = frozenset({"cell_count", "cell_particles", "end_intact", "end_shear", "end_moment", "pair_force",
                           "pair_shear", "pair_moment", "bond_force", "wall_entry_force", "wall_entry_wall",
                           "wall_entry_count", "wall_range_next"})
    # their size depends on the device's layout (the CPU's half-pair reactions, the per-disk
    # wall forces a GPU keeps): another layout's are not loaded (remade at the next evaluation)
    DEVICE_SIZED = frozenset({"reaction_force", "reaction_torque", "wall_particle_force"})
    BOND_RECORD = ("bond_intact", "bond_normal_force", "bond_shear_force", "bond_moment", "bond_break_step",
                   "bond_break_position", "bond_break_mode")

    def __init__(self, model: Model, scene, capacity: int):
        self.model = model
        device, dtype, vec = model.device, model.dtype, model.vec
        pdtype, pvec = model.pdtype, model.pvec
        n, w, b = model.particle_count, model.wall_count, model.bond_count

        def array(values, dt=dtype):
            return wp.array(np.asarray(values), dtype=dt, device=device)

        self.position = array(scene.position, pvec)
        self.velocity = array(scene.velocity, vec)
        self.angle = array(scene.angle)
        self.angular_velocity = array(scene.angular_velocity)
        self.force = wp.zeros(n, dtype=vec, device=device)
        self.torque = wp.zeros(n, dtype=dtype, device=device)
        self.position_at_build = wp.zeros(n, dtype=pvec, device=device)
        # reactions handed from lower to higher disks by the CPU's half-pair force kernel
        half = model.half_pairs
        self.reaction_force = wp.zeros(n if half else 0, dtype=vec, device=device)
        self.reaction_torque = wp.zeros(n if half else 0, dtype=dtype, device=device)
        self.neighbor_count = wp.zeros(n, dtype=wp.int32, device=device)
        self.previous_count = wp.zeros(n, dtype=wp.int32, device=device)
        self.split_pairs = False  # (allocate_split_pairs)
        self.bond_force = wp.zeros(0, dtype=vec, device=device)
        self.wall_entry_force = wp.zeros(0, dtype=dtype, device=device)
        self.wall_entry_wall = wp.zeros(0, dtype=wp.int32, device=device)
        self.wall_entry_count = wp.zeros(0, dtype=wp.int32, device=device)
        self.wall_range_next = wp.zeros(0, dtype=wp.int32, device=device)
        self.allocate_neighbors(model, capacity)

        walls = scene.walls
        self.wall_position = array(np.zeros(0) if walls is None else walls.position, pdtype)
        self.wall_velocity = array(np.zeros(0) if walls is None else walls.velocity)
        # speed ramps of driven walls (Control.set_wall_velocity): progress 1 = at speed
        self.wall_ramp = array(np.ones(0) if walls is None else walls.ramp, wp.float64)
        self.wall_force = wp.zeros(w, dtype=dtype, device=device)
        self.wall_contacts = wp.zeros(w, dtype=wp.int32, device=device)
        dw = model.disk_walls
        self.wall_shear = wp.zeros(n * dw * model.wall_history_slots if model.has_wall_friction else 0, dtype=dtype,
                                   device=device)
        # per-disk wall forces and the partial sums of their reduction, one array per level
        # (mhwarp.kernels.reduce); the CPU's force kernel sums the wall forces itself
        self.wall_particle_force = wp.zeros(0 if half else n * dw, dtype=dtype, device=device)
        self.wall_levels = []
        self.reduction_group = reduction_group(device)
        length = n
        if model.batched and not half:
            # a batch's first level sums each member's disks alone (reduce.make_column_sum, segmented)
            length = int(max(-(-np.diff(model.member_start) // self.reduction_group)))
            if length > 1:
                self.wall_levels.append((wp.zeros(w * length, dtype=dtype, device=device),
                                         wp.zeros(w * length, dtype=wp.int32, device=device)))
        while w and length > 1 and not half:
            length = -(-length // self.reduction_group)
            if length == 1:
                break
            self.wall_levels.append((wp.zeros(w * length, dtype=dtype, device=device),
                                     wp.zeros(w * length, dtype=wp.int32, device=device)))

        self.bond_intact = array(np.ones(b, dtype=np.int32), wp.int32)
        bonds = scene.bonds
        self.bond_normal_force = array(bonds.initial_normal_force if b else np.zeros(0))
        self.bond_shear_force = array(bonds.initial_shear_force if b else np.zeros(0))
        self.bond_moment = wp.zeros(b, dtype=dtype, device=device)
        self.bond_break_step = array(-np.ones(b, dtype=np.int32), wp.int32)
        self.bond_break_position = array(np.full((b, 2), np.nan), pvec)
        self.bond_break_mode = wp.zeros(b, dtype=wp.int32, device=device)
        # each end's copy of the bond state, in adjacency order (kernels/bonds.py)
        self.end_intact = wp.zeros(2 * b, dtype=wp.int32, device=device)
        self.end_shear = wp.zeros(2 * b, dtype=dtype, device=device)
        self.end_moment = wp.zeros(2 * b, dtype=dtype, device=device)
        self.spread_bond_state(model)

        status = np.zeros(STATUS_SIZE, dtype=np.int32)
        status[STATUS_BAD_STEP] = INT_MAX
        status[STATUS_BAD_INDEX] = INT_MAX
        status[STATUS_DEEP_OVERLAP] = INT_MAX
        self.status = wp.array(status, dtype=wp.int32, device=device)
        self.rebuild_flag = wp.ones(1, dtype=wp.int32, device=device)

    def state_dict(self):
        """{name: numpy copy} of the arrays, and ``capacity`` (neighbour slots a disk),
        ``cell_capacity`` (slots a cell)."""
        arrays = {name: array.numpy() for name, array in device_arrays(self, self.NOT_SAVED).items()}
        return dict(arrays, capacity=self.capacity, cell_capacity=self.cell_capacity)

    def load_state_dict(self, state, strict=True):
        """Restore ``state`` (a State.state_dict; ``strict=False``: the entries it holds):
        neighbour rows and cells grown or shrunk to its capacities, its arrays assigned in
        this state's precision (rounded or widened), a pair's contact history copied into
        both rows where this device reads both (from the CPU's half pairs, which keep it in
        the lower row), each bond end's copy derived from the record. The device-sized
        arrays of another layout are left (remade at the next force evaluation)."""
        model, n = self.model, self.model.particle_count
        state = dict(state)
        capacity = state.pop("capacity", None)
        if capacity is None and "neighbor_index" in state:
            capacity = len(state["neighbor_index"]) // max(n, 1)
        if capacity is not None:
            if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 1:
                raise StateDictError("capacity", f"= {capacity!r} is not a count of neighbour slots >= 1")
            if int(capacity) != self.capacity:
                self.allocate_neighbors(model, int(capacity))
        cell_capacity = state.pop("cell_capacity", None)
        if cell_capacity is not None and int(cell_capacity) != self.cell_capacity:
            self.allocate_cells(model, self.grid_dim, int(cell_capacity))
        if not model.half_pairs and all(k in state for k in ("neighbor_history", "neighbor_index", "neighbor_count")):
            c = self.capacity
            state["neighbor_history"] = symmetrize_history(
                np.asarray(state["neighbor_index"]).reshape(-1, c), np.asarray(state["neighbor_count"]),
                np.asarray(state["neighbor_history"]).reshape(-1, c, model.history_slots)).ravel()
        load_arrays(device_arrays(self, self.NOT_SAVED), state, strict, sized=self.DEVICE_SIZED)
        if any(name in state for name in self.BOND_RECORD):
            self.spread_bond_state(model)

    def spread_bond_state(self, model: Model):
        """Every end's copy of its bond's intact flag, shear force and moment, from the
        bond record (after the record was set from the host: creation, checkpoint)."""
        if not model.bond_count:
            return
        ids = model.bond_id.numpy()
        for end, record in ((self.end_intact, self.bond_intact), (self.end_shear, self.bond_shear_force),
                            (self.end_moment, self.bond_moment)):
            end.assign(record.numpy()[ids])

    def allocate_cells(self, model: Model, grid_dim: int, cell_capacity: int):
        self.grid_dim = grid_dim
        self.cell_capacity = cell_capacity
        self.cell_count = wp.zeros(grid_dim * grid_dim, dtype=wp.int32, device=model.device)
        self.cell_particles = wp.zeros(grid_dim * grid_dim * cell_capacity, dtype=wp.int32, device=model.device)

    def allocate_split_pairs(self, model: Model):
        """The arrays of the half-pair gather in two launches (several CPU threads): the
        per-slot and per-bond hand-overs, and the lists of wall contacts it sums in disk order."""
        self.split_pairs = True
        n, device = model.particle_count, model.device
        self.bond_force = wp.zeros(model.bond_count, dtype=model.vec, device=device)
        walls = n * model.disk_walls if model.wall_count else 0
        self.wall_entry_force = wp.zeros(walls, dtype=model.dtype, device=device)
        self.wall_entry_wall = wp.zeros(walls, dtype=wp.int32, device=device)
        self.wall_entry_count = wp.zeros(n + 1, dtype=wp.int32, device=device)
        self.wall_range_next = wp.zeros(n + 1, dtype=wp.int32, device=device)
        self.allocate_neighbors(model, self.capacity)

    def allocate_neighbors(self, model: Model, capacity: int):
        device, dtype = model.device, model.dtype
        size = model.particle_count * capacity
        slots = size if self.split_pairs else 0
        self.pair_force = wp.zeros(slots, dtype=model.vec, device=device)
        self.pair_shear = wp.zeros(slots, dtype=dtype, device=device)
        self.pair_moment = wp.zeros(slots if model.history_slots > 1 else 0, dtype=dtype, device=device)
        self.capacity = capacity
        self.neighbor_index = wp.zeros(size, dtype=wp.int32, device=device)
        self.neighbor_history = wp.zeros(size * model.history_slots, dtype=dtype, device=device)
        self.neighbor_bond = wp.zeros(size if model.bond_count or model.generic else 0, dtype=wp.int32,
                                      device=device)
        self.previous_index = wp.zeros(size, dtype=wp.int32, device=device)
        self.previous_history = wp.zeros(size * model.history_slots, dtype=dtype, device=device)


def symmetrize_history(index, count, history):
    """Each pair's contact history (N, capacity[, slots]) copied from its lower disk's row
    into the higher disk's row (the CPU's half-pair kernel keeps it in the lower row only;
    GPUs read both)."""
    capacity = index.shape[1]
    n = len(count)
    rows = np.repeat(np.arange(n), count)
    cols = np.concatenate([np.arange(c) for c in count]) if n else np.zeros(0, int)
    j = index[rows, cols]
    lower = j > rows
    i_low, k_low, j_high = rows[lower], cols[lower], j[lower]
    # slot of i in row j: rows are sorted, so search each higher row for its partner
    key = j_high.astype(np.int64) * n + i_low
    flat_keys = rows.astype(np.int64) * n + j
    order = np.argsort(flat_keys)
    found = order[np.searchsorted(flat_keys[order], key)]
    history = history.copy()
    history[j_high, cols[found]] = history[i_low, k_low]
    assert capacity == history.shape[1]
    return history
