"""The solver: which kernels a scene compiles, their launches, the captured graphs, and the
growth of the neighbour list.

A step is a flat run of small launches, each compiled only for the terms the scene has,
captured once as a graph (a CUDA graph on GPUs, Warp's CPU capture on the CPU; neighbour-
list rebuilds are a conditional branch decided on the device), and checked by the host
once per chunk of steps for list overflow and non-finite state. On several CPU threads
(mhwarp.engine.threads) the launches are split over index ranges and a run of steps is
recorded and replayed from a pool of threads instead, with the same bits.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from ..kernels import (STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_OVERFLOW, STATUS_STEP)
from ..kernels.broadphase import make_broadphase
from ..kernels.forces import make_particle_forces
from ..kernels.integrate import make_fused_step, make_integrator
from ..kernels.reduce import make_column_sum, make_listed_wall_sum
from ..kernels.windows import pair_windows
from ..kernels.walls import make_wall_kernels
from .growth import ListGrowth
from .state import INT_MAX
from .state_dict import StateDictError
from .threads import Threads, resolve_threads


def resolve_device(device):
    """The Warp device named ``device``, or a ValueError that lists the available ones."""
    try:
        return wp.get_device(device)
    except (ValueError, RuntimeError):
        available = ", ".join(str(d) for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available here (available: {available}); "
                         f"use one of those, e.g. --device cpu") from None


class Solver(ListGrowth):
    """Launches the kernels of ``model``/``state`` under ``control``.

    skin [m]: neighbour-list skin; rebuild: 'skin' (when a disk moved more than skin/2) or
    'always'; use_graph: capture chunks of steps; max_initial_overlap: refuse disks that
    overlap by more than this fraction of the smaller radius at the first build; threads:
    CPU threads (mhwarp.engine.threads.resolve_threads: None one, 0 the cores this process
    may use; 1 the captured graph of one thread; ignored on a GPU).
    """

    def __init__(self, model, state, control, scene, skin, rebuild="skin", use_graph=True, cell_capacity=8,
                 max_initial_overlap=0.5, threads=None):
        self.model, self.state, self.control = model, state, control
        self.device = model.device
        self.threads = resolve_threads(threads, self.device)
        self._pool = Threads(self.device, self.threads, state.status) if self.threads > 1 else None
        # half pairs on several threads: the gather in two launches (kernels/forces.py, stage)
        self.split_pairs = model.half_pairs and self._pool is not None
        if self.split_pairs:
            state.allocate_split_pairs(model)
        # where the split gather's launches before each range's own have work: derived from
        # the rows at every build (kernels/windows.py); "everywhere" until the first
        windows = model.particle_count + 1 if self.split_pairs else 1
        self._cross_from = wp.zeros(windows, dtype=wp.int32, device=self.device)
        self._handover_to = wp.full(windows, windows, dtype=wp.int32, device=self.device)
        if rebuild not in ("skin", "always"):
            raise ValueError(f"rebuild = {rebuild!r}: use 'skin' or 'always'")
        self.rebuild_policy = rebuild
        self.skin = float(skin)
        if not self.skin > 0.0:
            raise ValueError(f"skin = {self.skin} m must be positive")
        self.bond_parallel = scene.bonds is None or scene.bonds.formation == "parallel"
        m = model
        dtype, pdtype = m.dtype, m.pdtype
        self._dtype = dtype
        self._gravity = m.vec(*scene.gravity)
        self.has_gravity = bool(np.any(scene.gravity != 0.0))
        (self._k_begin, self._k_save, self._k_clear_cells, self._k_bin, self._k_build,
         self._k_grow) = make_broadphase(dtype, m.bond_count > 0 or m.generic, pdtype, m.history_slots, m.batched)
        self._k_kick_drift, self._k_kick = make_integrator(dtype, self.has_gravity, pdtype)
        self._k_fused = make_fused_step(dtype, self.has_gravity, pdtype)
        self._k_end_step = make_wall_kernels(dtype, pdtype)[0]
        self._k_column_sum = make_column_sum(dtype)
        self._k_member_sum = make_column_sum(dtype, segmented=True)
        self._k_listed_wall_sum = make_listed_wall_sum(dtype)
        n = m.particle_count
        # about two disks per hashed cell on average; the cell side is the largest cutoff
        grid_dim = int(min(8192, max(16, 2 ** math.ceil(math.log2(math.sqrt(n / 2) + 1)))))
        # (a hair over the largest cutoff, so rounded cell coordinates never miss a pair)
        self._cell = pdtype(float(2.0 * np.max(scene.radius) + self.skin) * (1.0 + 1e-4))
        offsets, needed = self.member_cell_offsets(scene.position, float(self._cell))
        if needed:
            # room for the members' boxes side by side, up to twice the side the disk count
            # asks for (members that still share hashed cells are never paired: only the
            # cells hold more)
            grid_dim = int(min(8192, 2 * grid_dim, max(grid_dim, 2 ** math.ceil(math.log2(needed)))))
        self.member_cell_offset = wp.array(offsets, dtype=wp.vec2i, device=self.device)
        state.allocate_cells(m, grid_dim, int(cell_capacity))
        self.use_graph = bool(use_graph)
        self._graphs = {}
        self.wall_force_current = False  # wall_force holds the sums of the last evaluation
        self.max_initial_overlap = max_initial_overlap
        self.select_kernels()

    def member_cell_offsets(self, position, cell):
        """Cell shifts that keep the members of a batch in cells of their own: member m's
        box (its disks' extent, with room for them to move by half of it) starts at column
        (m % k) stride, row (m // k) stride of a k-wide layout. Returns ((M, 2) int32, the
        grid side the layout needs); ((0, 2), 0) without a batch."""
        m = self.model
        if not m.batched:
            return np.zeros((0, 2), dtype=np.int32), 0
        starts = m.member_start
        # (in cells, clamped as the kernels clamp cell coordinates)
        low = np.array([np.floor(position[a:b].min(axis=0) / cell) for a, b in zip(starts[:-1], starts[1:])])
        high = np.array([np.ceil(position[a:b].max(axis=0) / cell) for a, b in zip(starts[:-1], starts[1:])])
        low, high = np.clip(low, -1e9, 1e9), np.clip(high, -1e9, 1e9)
        extent = float(np.max(high - low))
        stride = int(math.ceil(1.5 * extent)) + 4
        columns = int(math.ceil(math.sqrt(m.member_count)))
        index = np.arange(m.member_count)
        corner = np.stack([index % columns, index // columns], axis=1) * stride
        # the box sits in the middle of its stride, a quarter of its extent of room each side
        offsets = corner + int(math.ceil(0.25 * extent)) + 2 - low
        return offsets.astype(np.int32), columns * stride

    # -- kernel choice -----------------------------------------------------------------------
    def select_kernels(self):
        """Compile (or fetch) the force kernel for the law, damping and loads in force."""
        m, c = self.model, self.control
        g = m.generic

        def forces_kernel(stage):
            return make_particle_forces(
                m.dtype, c.contact.kernel_layout, m.wall_count > 0, m.has_wall_friction, m.bond_count > 0 or g,
                c.local_damping > 0.0 or g, c.has_external_load, half_pairs=m.half_pairs, pdtype=m.pdtype,
                bond_parallel=self.bond_parallel, box_walls=m.box_walls, batched=m.batched,
                bond_exponents=m.bond_exponents, stage=stage)

        # on several threads the half pairs take three launches: the pairs that cross into a
        # later range, their hand-over, then the one-pass kernel over each range
        self._k_cross = forces_kernel("cross") if self.split_pairs else None
        self._k_handover = forces_kernel("handover") if self.split_pairs else None
        self._k_forces = forces_kernel("range" if self.split_pairs else "all")
        self._servo_walls = bool(m.wall_count and c.has_servo_walls)
        self.features = {"precision": "float64" if m.dtype == wp.float64 else
                         ("mixed" if m.pdtype == wp.float64 else "float32"),
                         "contact_law": dict(c.contact.kernel_kinds), "walls": m.wall_count > 0,
                         "wall_friction": m.has_wall_friction, "bonds": m.bond_count > 0 or g,
                         "bond_formation": ("parallel" if self.bond_parallel else "takeover") if m.bond_count
                         else None, "local_damping": c.local_damping > 0.0 or g, "gravity": self.has_gravity,
                         "external_load": c.has_external_load}
        self._graphs = {}
        c.kernels_changed = False

    def state_dict(self):
        """What the solver holds beyond the State's arrays: whether the State's wall sums
        are those of the last force evaluation, made so first (so that a saved State
        carries current wall sums in every layout)."""
        if self.model.wall_count:
            self.sum_wall_forces()
        return {"wall_force_current": self.wall_force_current}

    def load_state_dict(self, state, strict=True):
        """After the State and Control were loaded (the Control asks for the kernels to be
        chosen again): the wall sums stand as ``state`` says (the per-disk wall forces may
        be another layout's), the captured graphs and the split gather's windows are made
        anew."""
        if "wall_force_current" in state:
            self.wall_force_current = bool(state["wall_force_current"])
        elif strict:
            raise StateDictError("wall_force_current", "is missing")
        self.invalidate()

    def invalidate(self):
        """Drop the captured graphs (arrays were reallocated, or the rows set from the host)."""
        self._graphs = {}
        self._find_windows()

    def _find_windows(self):
        """The split gather's windows from the rows as they are now (kernels/windows.py)."""
        if self.split_pairs:
            m, s = self.model, self.state
            self._launch(pair_windows, 1, [s.status, s.capacity, s.neighbor_index, s.neighbor_count, m.bond_offset,
                                           m.bond_partner, self._cross_from, self._handover_to])

    # -- launches ---------------------------------------------------------------------------
    def _launch(self, kernel, dim, inputs, ranged=False, reports=False, bounded=False):
        """``ranged``: the kernel takes the first index of its launch as its last input and
        may run over ranges on several threads (``bounded``: the first and the end, as its
        last two); ``reports``: it records largest/smallest values in the status (its first
        input) with atomics (engine/threads.py)."""
        if self._pool is not None:
            self._pool.launch(kernel, dim, inputs, ranged, reports, bounded)
        elif bounded:
            wp.launch(kernel, dim=dim, inputs=list(inputs) + [0, dim], device=self.device)
        else:
            wp.launch(kernel, dim=dim, inputs=list(inputs) + [0] if ranged else inputs, device=self.device)

    def _branch(self, flag, body):
        """``body``'s launches when flag[0] != 0: a conditional node of the graph, or the
        host's test on several threads."""
        if self._pool is not None:
            self._pool.branch(flag, body)
        else:
            wp.capture_if(flag, on_true=body)

    def rebuild(self):
        m, s = self.model, self.state
        self._launch(self._k_begin, 1, [s.status, s.rebuild_flag])
        self._launch(self._k_save, m.particle_count, [
            s.status, s.capacity, s.neighbor_index, s.neighbor_count, s.neighbor_history,
            s.previous_index, s.previous_count, s.previous_history], ranged=True)
        self.build_list()

    def build_list(self):
        """Bin the disks and build the rows from the saved previous list."""
        m, s = self.model, self.state
        self._launch(self._k_clear_cells, s.grid_dim * s.grid_dim, [s.status, s.cell_count], ranged=True)
        self._launch(self._k_bin, m.particle_count, [
            s.status, s.position, self._cell, s.grid_dim, s.cell_capacity, s.cell_count, s.cell_particles,
            m.disk_member, self.member_cell_offset])
        self._launch(self._k_build, m.particle_count, [
            s.status, s.capacity, s.position, m.radius, self._dtype(self.skin),
            self._dtype(1e30 if self.max_initial_overlap is None else self.max_initial_overlap),
            self._cell, s.grid_dim,
            s.cell_capacity, s.cell_count, s.cell_particles, s.previous_index, s.previous_count,
            s.previous_history, m.bond_offset, m.bond_partner, m.bond_id, m.disk_member, self.member_cell_offset,
            s.neighbor_index,
            s.neighbor_count, s.neighbor_history, s.neighbor_bond, s.position_at_build], ranged=True, reports=True)
        self._find_windows()

    def forces(self, dt):
        m, s, c = self.model, self.state, self.control
        dtype = self._dtype
        inputs = [
            s.status, s.capacity, dtype(dt), s.position, s.velocity, s.angular_velocity, m.radius, m.mass,
            m.inertia, c.contact_parameters, dtype(c.local_damping), s.neighbor_index, s.neighbor_count,
            s.neighbor_history, s.neighbor_bond, m.wall_count, m.wall_normal, s.wall_position, s.wall_velocity,
            c.wall_contact_parameters, m.wall_friction, s.wall_shear, s.wall_particle_force, s.wall_force,
            s.wall_contacts, m.bond_offset, m.bond_id, m.bond_partner, m.bond_rest_length, m.bond_power_laws,
            m.disk_member, s.end_intact, s.end_shear, s.end_moment, s.bond_intact, s.bond_normal_force,
            s.bond_shear_force, s.bond_moment, s.bond_break_step, s.bond_break_position, s.bond_break_mode,
            c.external_force, c.external_torque, s.reaction_force, s.reaction_torque, s.force, s.torque,
            s.pair_force, s.pair_shear, s.pair_moment, s.bond_force, self._cross_from, self._handover_to,
            s.wall_entry_force, s.wall_entry_wall,
            s.wall_entry_count, s.wall_range_next]
        if self.split_pairs:
            self._launch(self._k_cross, m.particle_count, inputs, bounded=True)
            self._launch(self._k_handover, m.particle_count, inputs, bounded=True)
        self._launch(self._k_forces, m.particle_count, inputs, bounded=True, reports=True)
        if self.split_pairs and m.wall_count:
            self._sum_walls_in_disk_order()
        self.wall_force_current = self.model.half_pairs
        if self._servo_walls:
            # a servo needs its wall force every step; otherwise it is summed when asked for
            self.sum_wall_forces()

    def sum_wall_forces(self):
        """wall_force[w] and wall_contacts[w] from the per-disk wall forces, level by level
        (with half pairs the force kernel has summed them already)."""
        m, s = self.model, self.state
        self.wall_force_current = True
        if m.half_pairs:
            return
        w = m.wall_count
        values, counts, length = s.wall_particle_force, s.wall_contacts, m.particle_count
        row_stride, column_stride, first = 1, m.particle_count, 1
        outputs = s.wall_levels + [(s.wall_force, s.wall_contacts)]
        for level, (out_values, out_counts) in enumerate(outputs):
            out_length = out_values.shape[0] // w
            # a batch's first level sums each member's disks alone, the later ones are plain
            kernel = self._k_member_sum if m.batched and level == 0 else self._k_column_sum
            self._launch(kernel, (w, out_length), [
                s.status, s.reduction_group, length, row_stride, column_stride, first, values, counts,
                m.member_start_device, out_length, out_values, out_counts])
            values, counts, length = out_values, out_counts, out_length
            row_stride, column_stride, first = 1, out_length, 0

    def _sum_walls_in_disk_order(self):
        """The wall sums of the split half-pair gather: each wall's contacts from the ranges'
        lists, in disk order, as the one-pass kernel sums them."""
        m, s = self.model, self.state
        n = m.particle_count
        self._launch(self._k_listed_wall_sum, 1, [
            s.status, n, m.disk_walls, s.wall_entry_force, s.wall_entry_wall, s.wall_entry_count,
            s.wall_range_next, s.wall_force, s.wall_contacts])

    def _wall_inputs(self):
        m, s, c = self.model, self.state, self.control
        dtype = self._dtype
        return [m.wall_count, c.wall_mode, c.wall_target_stress, m.wall_length_walls, m.wall_fixed_length,
                m.wall_stiffness, dtype(m.servo_relaxation), m.wall_servo_max_speed, s.wall_force,
                s.wall_contacts, s.wall_position, s.wall_velocity, c.wall_target_velocity, s.wall_ramp,
                c.wall_ramp_rate]

    def _kick_drift_inputs(self):
        m, s = self.model, self.state
        dtype = self._dtype
        half_skin = -1.0 if self.rebuild_policy == "always" else 0.5 * self.skin
        return [s.status, s.rebuild_flag, dtype(self.control.dt), self._gravity, dtype(half_skin), m.inverse_mass,
                m.inverse_inertia, s.force, s.torque, s.position, s.velocity, s.angle, s.angular_velocity,
                s.position_at_build]

    def finish_step(self):
        m, s = self.model, self.state
        dt = self.control.dt
        self.forces(dt)
        self._launch(self._k_kick, m.particle_count, [
            s.status, self._dtype(dt), self._gravity, m.inverse_mass, m.inverse_inertia,
            s.force, s.torque, s.position, s.velocity, s.angular_velocity], ranged=True, reports=True)
        self._launch(self._k_end_step, 1, [s.status, self._dtype(dt)] + self._wall_inputs())

    def step(self):
        self._launch(self._k_kick_drift, self.model.particle_count, self._kick_drift_inputs(), ranged=True)
        self._branch(self.state.rebuild_flag, self.rebuild)
        self.finish_step()

    def steps(self, count):
        """``count`` steps as one sequence of launches (to capture): between two force
        evaluations one fused kernel ends a step and starts the next."""
        n = self.model.particle_count
        self._launch(self._k_kick_drift, n, self._kick_drift_inputs(), ranged=True)
        for k in range(count):
            self._branch(self.state.rebuild_flag, self.rebuild)
            if k == count - 1:
                self.finish_step()
            else:
                self.forces(self.control.dt)
                self._launch(self._k_fused, n, self._kick_drift_inputs() + self._wall_inputs(), ranged=True)

    # -- host checks and growth --------------------------------------------------------------
    def status(self):
        return self.state.status.numpy()

    def prime(self):
        """Build the list and evaluate forces at the current state (no history increment)."""
        self.rebuild()
        self.build_until_fits()
        self.forces(0.0)

    def rebuild_from_previous(self):
        """Build the list now from the rows and histories put in the saved (previous) list."""
        self._launch(self._k_begin, 1, [self.state.status, self.state.rebuild_flag])
        self.build_list()
        self.build_until_fits()

    def _replay(self, chunk):
        """Run ``chunk`` steps as one captured graph (captured once per chunk length)."""
        graph = self._graphs.get(chunk)
        if self._pool is not None:
            if graph is None:
                graph = self._graphs[chunk] = self._pool.record(lambda: self.steps(chunk))
            self._pool.replay(graph)
            return
        if graph is None:
            with wp.ScopedCapture(device=self.device, force_module_load=True) as capture:
                self.steps(chunk)
            graph = self._graphs[chunk] = capture.graph
        wp.capture_launch(graph)

    def advance(self, chunk):
        """Run ``chunk`` steps; returns the status after them (the host's one sync). A
        list overflow is grown and the step finished; a non-finite state is reported in
        the status (STATUS_BAD_STEP != INT_MAX) for the caller to raise."""
        if self.control.kernels_changed:
            self.select_kernels()
        # the steps refresh the per-disk wall forces; their sums are made when asked (or by a
        # servo every step, or by the kernel itself with half pairs)
        self.wall_force_current = self._servo_walls or self.model.half_pairs
        if self.use_graph and chunk > 1:
            self._replay(chunk)
        else:
            self.step()
        status = self.status()
        if status[STATUS_OVERFLOW]:
            # the step that overflowed was stopped after its drift: finish it
            self.build_until_fits()
            self.finish_step()
            status = self.status()
        return status

    @staticmethod
    def step_of(status):
        return int(status[STATUS_STEP])

    def clear_non_finite(self):
        """Forget a recorded non-finite state (the host has just replaced the state)."""
        status = self.status()
        status[STATUS_BAD_STEP] = INT_MAX
        status[STATUS_BAD_INDEX] = INT_MAX
        self.state.status.assign(status)

    def bad_step(self, status):
        """(step, disk, what) of the first non-finite state, or None; what: 'state' (the
        disk's own position or velocity) or 'force' (its force, from a contact or bond)."""
        if status[STATUS_BAD_STEP] == INT_MAX:
            return None
        key, n = int(status[STATUS_BAD_INDEX]), self.model.particle_count
        return int(status[STATUS_BAD_STEP]), key % n, "state" if key < n else "force"
