"""What a frame shows beyond the state, computed on the host from positions, radii, contacts
and bonds (numpy): per disk its intact bonds, contacts and coordination, its non-affine
displacement and its Love-Weber stress; the contact forces of each interacting pair; the
broken bonds in the order they broke. Read by the VTK series (vtk.py), the results file
(results.py) and the stages' records."""

from __future__ import annotations

import numpy as np


def intact_bonds_per_disk(count, bonds):
    """The intact bonds of each of ``count`` disks (``bonds``: a bond state, or None)."""
    per_disk = np.zeros(count, dtype=np.int64)
    if bonds is not None and len(bonds.pairs):
        np.add.at(per_disk, bonds.pairs[bonds.intact].ravel(), 1)
    return per_disk


def non_affine_displacement(position0, displacement):
    """The displacement (N, 2) minus its best affine fit over the disks, u ~ c + G (X - X0)
    by least squares (X the reference positions, X0 their mean): what a homogeneous strain
    of the whole specimen does not explain, the shear band's slip."""
    position0 = np.asarray(position0, dtype=np.float64)
    displacement = np.asarray(displacement, dtype=np.float64)
    if len(position0) < 3:
        return displacement - displacement.mean(axis=0) if len(position0) else displacement
    x = position0 - position0.mean(axis=0)
    design = np.column_stack([np.ones(len(x)), x])
    coefficients = np.linalg.lstsq(design, displacement, rcond=None)[0]
    return displacement - design @ coefficients


def interaction_forces(position, radius, contacts=None, bonds=None):
    """The disk-disk interactions of a frame, each pair once: (a, b, lever_a, lever_b,
    normal, force_on_b) with ``lever`` the distance [m] from the disk's centre to the
    contact point along ``normal`` (unit, a to b), ``force_on_b`` [N/m] = F_n n + F_s
    perp(n) (``force_on_a`` its opposite): the touching contacts and the intact bonds."""
    position = np.asarray(position, dtype=np.float64)
    radius = np.asarray(radius, dtype=np.float64)
    parts = []
    if contacts is not None and len(contacts.pairs):
        parts.append((np.asarray(contacts.pairs), np.asarray(contacts.normal_force, dtype=np.float64),
                      np.asarray(contacts.shear_force, dtype=np.float64)))
    if bonds is not None and len(bonds.pairs) and np.any(bonds.intact):
        keep = np.asarray(bonds.intact, dtype=bool)
        parts.append((np.asarray(bonds.pairs)[keep], np.asarray(bonds.normal_force, dtype=np.float64)[keep],
                      np.asarray(bonds.shear_force, dtype=np.float64)[keep]))
    if not parts:
        empty = np.zeros(0)
        return np.zeros(0, int), np.zeros(0, int), empty, empty, np.zeros((0, 2)), np.zeros((0, 2))
    pairs = np.concatenate([p[0] for p in parts]).reshape(-1, 2).astype(np.int64)
    normal_force = np.concatenate([p[1] for p in parts])
    shear_force = np.concatenate([p[2] for p in parts])
    a, b = pairs[:, 0], pairs[:, 1]
    branch = position[b] - position[a]
    distance = np.linalg.norm(branch, axis=1)
    normal = branch / np.maximum(distance, 1e-300)[:, None]
    tangent = np.stack([-normal[:, 1], normal[:, 0]], axis=1)
    # the contact point divides the centre distance in the ratio of the radii (where
    # a bond's break is placed, and the middle of the overlap for equal disks)
    lever_a = distance * radius[a] / (radius[a] + radius[b])
    force_on_b = normal_force[:, None] * normal + shear_force[:, None] * tangent
    return a, b, lever_a, distance - lever_a, normal, force_on_b


def disk_stress(position, radius, contacts=None, bonds=None):
    """Love-Weber stress of every disk [Pa] (N, 2, 2), 2D, per unit thickness, compression
    positive: sigma = -(1 / (pi R^2)) sum_c l_c (x) f_c over the disk's contacts and intact
    bonds, l_c the vector from the centre to the contact point and f_c the force on the
    disk there (wall contacts are not included). sum_p sigma_p pi R_p^2 over the disks, over
    the specimen's area, is the specimen's static average stress."""
    count = len(radius)
    stress = np.zeros((count, 2, 2))
    a, b, lever_a, lever_b, normal, force_on_b = interaction_forces(position, radius, contacts, bonds)
    if len(a):
        # on a: lever +l_a n, force -f; on b: lever -l_b n, force +f; both give +l n (x) f
        dyad = normal[:, :, None] * force_on_b[:, None, :]
        np.add.at(stress, a, lever_a[:, None, None] * dyad)
        np.add.at(stress, b, lever_b[:, None, None] * dyad)
    return stress / (np.pi * np.asarray(radius, dtype=np.float64) ** 2)[:, None, None]


def neighbour_pairs(count, contacts=None, bonds=None):
    """The distinct pairs (P, 2), i < j, that touch (``contacts``) or are joined by an
    intact bond (``bonds``): a bonded pair that also touches is one pair."""
    keys = []
    if contacts is not None and len(contacts.pairs):
        keys.append(np.sort(np.asarray(contacts.pairs, dtype=np.int64).reshape(-1, 2), axis=1))
    if bonds is not None and len(bonds.pairs):
        keys.append(np.sort(np.asarray(bonds.pairs, dtype=np.int64).reshape(-1, 2)[np.asarray(bonds.intact, bool)],
                            axis=1))
    if not keys:
        return np.zeros((0, 2), dtype=np.int64)
    pairs = np.concatenate(keys)
    unique = np.unique(pairs[:, 0] * count + pairs[:, 1])
    return np.stack([unique // count, unique % count], axis=1)


def coordination_per_disk(count, contacts=None, bonds=None):
    """(contacts, coordination) of every disk: its touching disk-disk contacts, and its
    neighbours that it touches or is bonded to (each neighbour once: a bonded pair that also
    touches counts once)."""
    touching = np.zeros(count, dtype=np.int64)
    if contacts is not None and len(contacts.pairs):
        np.add.at(touching, np.asarray(contacts.pairs, dtype=np.int64).ravel(), 1)
    neighbours = np.zeros(count, dtype=np.int64)
    np.add.at(neighbours, neighbour_pairs(count, contacts, bonds).ravel(), 1)
    return touching, neighbours


def broken_in_order(bonds):
    """The indices of the broken bonds in the order they broke (break step, then index)."""
    broken = np.nonzero(~np.asarray(bonds.intact, dtype=bool))[0]
    return broken[np.lexsort((broken, bonds.break_step[broken]))]
