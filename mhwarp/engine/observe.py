"""Read-only observers of a running simulation: disk, wall, contact and bond state and the
energies, as numpy (float64) copies on the host. Nothing here changes the state (the
wall forces are summed from the last force evaluation when no servo needs them every step).
"""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np


class Observer:
    """Observers of ``solver`` (its model, state and control) for disks of ``radius`` [m],
    ``mass`` [kg/m] and ``inertia`` [kg m^2/m]."""

    def __init__(self, solver, radius, mass, inertia, bond_formation=None):
        self.solver = solver
        self.model, self.state_data, self.control = solver.model, solver.state, solver.control
        self.radius = np.asarray(radius, dtype=np.float64)
        self.mass = np.asarray(mass, dtype=np.float64)
        self.inertia = np.asarray(inertia, dtype=np.float64)
        self.bond_formation = bond_formation

    def disks(self):
        """position (N,2) [m], velocity (N,2) [m/s], angle (N,) [rad], angular_velocity (N,)
        [rad/s], force (N,2) [N/m], torque (N,) [N m/m]."""
        s = self.state_data
        return SimpleNamespace(position=s.position.numpy().astype(np.float64),
                               velocity=s.velocity.numpy().astype(np.float64),
                               angle=s.angle.numpy().astype(np.float64),
                               angular_velocity=s.angular_velocity.numpy().astype(np.float64),
                               force=s.force.numpy().astype(np.float64),
                               torque=s.torque.numpy().astype(np.float64))

    def kinetic_energy(self):
        """Translational plus rotational kinetic energy [J/m]."""
        return kinetic_energy(self.disks(), self.mass, self.inertia)

    def neighbor_rows(self):
        """(index (N, capacity), count (N,), history (N, capacity, slots)) of the list."""
        s, slots = self.state_data, self.model.history_slots
        return (s.neighbor_index.numpy().reshape(-1, s.capacity), s.neighbor_count.numpy(),
                s.neighbor_history.numpy().reshape(-1, s.capacity, slots).astype(np.float64))

    def neighbor_pairs(self):
        """Set of pairs (i < j) in the current neighbour list."""
        index, count, _ = self.neighbor_rows()
        pairs = set()
        for i in range(len(count)):
            for j in index[i, :count[i]]:
                pairs.add((min(i, int(j)), max(i, int(j))))
        return pairs

    def contacts(self):
        """Touching pairs' contacts (beside their intact bonds if those are 'parallel', not
        while a 'takeover' bond is intact): pairs (P,2) i<j, normal_force (P,) [N/m] (the
        spring, without the dashpot), shear_force (P,) [N/m] (on j along perp(n), n from i
        to j), rolling_moment (P,) [N m/m] (the rolling spring's moment on j, without its
        dashpot; zeros without rolling resistance)."""
        return self._contacts()[0]

    def _contacts(self):
        """(contacts(), the overlaps [m] of its pairs)."""
        index, count, history = self.neighbor_rows()
        x = self.disks().position
        r = self.radius
        rows = np.repeat(np.arange(len(count)), count)
        cols = np.concatenate([np.arange(c) for c in count]) if len(count) else np.zeros(0, int)
        i, j = rows, index[rows, cols].astype(np.int64)
        h = history[rows, cols]
        keep = j > i
        i, j, h = i[keep], j[keep], h[keep]
        overlap = r[i] + r[j] - np.linalg.norm(x[j] - x[i], axis=1)
        touching = overlap > 0
        if self.model.bond_count and self.bond_formation == "takeover":
            bonded = self.bonds()
            intact = bonded.pairs[bonded.intact]
            key = i * len(r) + j
            touching &= ~np.isin(key, intact[:, 0] * len(r) + intact[:, 1])
        h = h[touching]
        law = self.control.contact
        shear = law.history_slot("tangential")
        rolling = law.history_slot("rolling") if law.rolling is not None else None
        return SimpleNamespace(pairs=np.stack([i[touching], j[touching]], axis=1).reshape(-1, 2),
                               normal_force=law.normal.force(overlap[touching]),
                               shear_force=h[:, shear] if len(h) else np.zeros(0),
                               rolling_moment=h[:, rolling] if rolling is not None and len(h) else np.zeros(len(h))
                               ), overlap[touching]

    def potential_energy(self):
        """Elastic energy [J/m] in unbonded contacts and walls: each sub-model's own (the
        normal spring at its overlap, 1/2 F_s^2 / K'_s, 1/2 M_r^2 / k_r), a disk on a wall
        under the law at that wall. Bonds: bond_energy()."""
        law = self.control.contact
        contacts, overlap = self._contacts()
        energy = np.sum(law.normal.energy(overlap)) + np.sum(law.tangential.energy(contacts.shear_force))
        if law.rolling is not None and len(contacts.pairs):
            r = self.radius
            rbar = r[contacts.pairs[:, 0]] * r[contacts.pairs[:, 1]] / (r[contacts.pairs[:, 0]]
                                                                         + r[contacts.pairs[:, 1]])
            energy += np.sum(law.rolling.energy(contacts.rolling_moment, rbar, law))
        if self.model.wall_count:
            walls = self.walls()
            x = self.disks().position
            normal = self.model.wall_normal.numpy().astype(np.float64)
            stiffness = self.control.scene.walls.stiffness
            friction = self.control.scene.walls.friction
            met = np.arange(self.model.wall_count)[None, :].repeat(len(x), axis=0)
            if self.model.batched:  # a disk meets its member's four walls
                met = 4 * self.model.disk_member.numpy()[:, None] + np.arange(4)[None, :]
            gap = np.einsum("nk,nwk->nw", x, normal[met]) - walls.position[met]
            wall_overlap = np.maximum(self.radius[:, None] - gap, 0.0)
            history = self.state_data.wall_shear.numpy().astype(np.float64)
            if len(history):  # wall friction (and rolling): histories per disk and wall
                history = history.reshape(len(self.radius), self.model.disk_walls, self.model.wall_history_slots)
            for w in range(self.model.wall_count):
                at_wall = law.at_wall(float(stiffness[w]), float(friction[w]))
                disk, local = np.nonzero(met == w)
                energy += np.sum(at_wall.normal.energy(wall_overlap[disk, local]))
                if len(history):
                    energy += np.sum(at_wall.tangential.energy(history[disk, local, law.history_slot("tangential")]))
                    if law.rolling is not None:
                        moment = history[disk, local, law.history_slot("rolling")]
                        energy += np.sum(at_wall.rolling.energy(moment, self.radius[disk], at_wall))
        return float(energy)

    def bonds(self):
        """pairs, intact (bool), break_step (-1 if intact), break_time [s] (from the
        accumulated time, NaN if intact), break_position (B,2) [m], break_mode (0 none,
        1 tension, 2 compression, 3 shear, 4 rolling), normal_force [N/m], shear_force
        [N/m], moment [N m/m]."""
        s = self.state_data
        step = s.bond_break_step.numpy()
        return SimpleNamespace(
            pairs=self.model.bond_pairs.copy(), intact=s.bond_intact.numpy().astype(bool),
            break_step=step, break_time=self.control.times_at(step),
            break_position=s.bond_break_position.numpy().astype(np.float64),
            break_mode=s.bond_break_mode.numpy(),
            normal_force=s.bond_normal_force.numpy().astype(np.float64),
            shear_force=s.bond_shear_force.numpy().astype(np.float64),
            moment=s.bond_moment.numpy().astype(np.float64))

    def bond_energy(self):
        """Elastic energy [J/m] of the intact bonds: 1/2 (F_n^2/K_n + F_s^2/K_s + M^2/K_m)."""
        if not self.model.bond_count:
            return 0.0
        b, p = self.bonds(), self.model.bond_properties
        e = (b.normal_force**2 / p.normal_stiffness + b.shear_force**2 / p.shear_stiffness
             + b.moment**2 / p.rolling_stiffness)
        return float(0.5 * np.sum(e[b.intact]))

    def walls(self):
        """position (n . x [m]), velocity [m/s], force (normal force from the disks [N/m])
        and contacts (count) at the last force evaluation."""
        if self.model.wall_count and not self.solver.wall_force_current:
            self.solver.sum_wall_forces()  # from the disk forces of the last evaluation
        s = self.state_data
        return SimpleNamespace(position=s.wall_position.numpy().astype(np.float64),
                               velocity=s.wall_velocity.numpy().astype(np.float64),
                               force=s.wall_force.numpy().astype(np.float64),
                               contacts=s.wall_contacts.numpy())

    def unbalanced_force_ratio(self, contacts=None):
        """Mean resultant force on the disks over the mean contact normal force (the usual
        quasi-static criterion), the local damping taken out of the stored force."""
        contacts = self.contacts() if contacts is None else contacts
        return force_ratio(self.disks(), self.control.local_damping, contacts,
                           self.bonds() if self.model.bond_count else None)


def kinetic_energy(disks, mass, inertia):
    """Translational plus rotational kinetic energy [J/m] of ``disks`` (velocity,
    angular_velocity) of masses [kg/m] and inertias [kg m]."""
    return float(0.5 * np.sum(mass * np.sum(disks.velocity**2, axis=1))
                 + 0.5 * np.sum(inertia * disks.angular_velocity**2))


def force_ratio(disks, alpha, contacts, bonds=None):
    """The unbalanced force ratio of ``disks`` (force, velocity) under local damping
    ``alpha``: mean |F| with the damping taken out, over the mean normal force of the
    contacts and the intact bonds (``bonds``: intact, normal_force; or None)."""
    force = disks.force
    if alpha > 0.0:
        factor = 1.0 - alpha * np.sign(force) * np.sign(disks.velocity)
        force = force / factor
    forces = [contacts.normal_force]
    if bonds is not None:
        forces.append(np.abs(bonds.normal_force[bonds.intact]))
    mean_contact = np.mean(np.concatenate(forces)) if sum(len(f) for f in forces) else 0.0
    if mean_contact == 0.0:
        return float("inf")
    return float(np.mean(np.linalg.norm(force, axis=1)) / mean_contact)
