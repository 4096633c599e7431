"""The growth of the neighbour list and the cell grid on overflow, the carrying of contacts
from another solver, and the refusal of deep initial overlaps: the part of the Solver
(mhwarp.engine.solver) that changes the list's shape rather than stepping it."""

from __future__ import annotations

import numpy as np
import warp as wp

from ..errors import SceneError
from ..kernels import STATUS_CELL_MAX, STATUS_DEEP_OVERLAP, STATUS_MAX_COUNT, STATUS_OVERFLOW
from .state import INT_MAX


class ListGrowth:
    """Mixed into Solver: it uses the Solver's model, state, status(), build_list(),
    rebuild_from_previous(), invalidate(), _launch() and _k_grow."""

    def grow(self, status):
        """Grow the cells and/or neighbour rows that overflowed, keeping the list saved
        before the build, and clear the overflow."""
        m, s = self.model, self.state
        if status[STATUS_CELL_MAX] > s.cell_capacity:
            needed = int(status[STATUS_CELL_MAX])
            s.allocate_cells(m, s.grid_dim, needed + max(4, needed // 4))
        elif status[STATUS_MAX_COUNT] > s.capacity:
            needed = int(status[STATUS_MAX_COUNT])
            old_capacity, old_index, old_history = s.capacity, s.previous_index, s.previous_history
            s.allocate_neighbors(m, needed + max(4, needed // 4))
            self._launch(self._k_grow, (m.particle_count, old_capacity),
                         [old_capacity, s.capacity, old_index, old_history, s.previous_index, s.previous_history])
        status[STATUS_OVERFLOW] = 0
        status[STATUS_MAX_COUNT] = 0
        status[STATUS_CELL_MAX] = 0
        s.status.assign(status)
        self.invalidate()

    def build_until_fits(self):
        """Redo the build from the saved list, growing arrays until everything fits."""
        while True:
            status = self.status()
            if not status[STATUS_OVERFLOW]:
                return
            self.grow(status)
            self.build_list()

    def check_initial_overlaps(self, position, radius):
        bad = int(self.status()[STATUS_DEEP_OVERLAP])
        if bad != INT_MAX:
            x, r = position, radius
            d = np.linalg.norm(x - x[bad], axis=1)
            d[bad] = np.inf
            j = int(np.argmin(d - r - r[bad]))
            raise SceneError(
                "position", f"disks {min(bad, j)} and {max(bad, j)} overlap by {r[bad] + r[j] - d[j]:.4g} m, more "
                f"than {self.max_initial_overlap} of the smaller radius ({min(r[bad], r[j]):.4g} m)",
                "separate the disks (check units: metres) or pass max_initial_overlap=None to accept it")
        # from here on deep overlaps (impacts) are the physics', not the input's
        self.max_initial_overlap = None

    def carry_contacts_from(self, other):
        """Take over the neighbour list and contact histories of ``other`` (a Solver of the
        same disks and history layout), then rebuild."""
        s, o = self.state, other.state
        if other.model.history_slots != self.model.history_slots:
            raise ValueError("the contact laws keep different history slots: contacts cannot be carried over")
        if other.model.half_pairs != self.model.half_pairs:
            raise ValueError("half pairs keep a pair's history in one row only: contacts cannot be carried over "
                             "between half_pairs and both-sided simulations")
        if o.capacity > s.capacity:
            s.allocate_neighbors(self.model, o.capacity)
        self._launch(self._k_grow, (self.model.particle_count, o.capacity),
                     [o.capacity, s.capacity, o.neighbor_index, o.neighbor_history, s.previous_index,
                      s.previous_history])
        wp.copy(s.previous_count, o.neighbor_count)
        self.rebuild_from_previous()
        wp.copy(s.force, o.force)
        wp.copy(s.torque, o.torque)
        if s.wall_shear.shape == o.wall_shear.shape and s.wall_shear.shape[0]:
            wp.copy(s.wall_shear, o.wall_shear)  # the disk-wall histories (friction, rolling)
        self.invalidate()
