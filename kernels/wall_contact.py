"""A disk against a rigid wall through the composed contact law (kernels/contact_laws.py),
the same sub-model functions as between two disks, reading the wall's own parameter row.

The walls' parameters are one row per wall laid out like the pairs' array (the host's
``ContactLaw.wall_parameter_values``: the normal law with the wall's stiffness and no
dashpot, the tangential law with the wall's friction, the rolling law as between disks).
A wall is infinitely heavy and does not turn: the reduced mass is the disk's, the slip and
the rolling rate are the disk's own, and Rbar is the disk's radius. The wall moves along its
normal only; its speed enters the normal rate. A frictionless wall turns no disk.
Histories: per disk and wall, ``history_slots`` values, as a listed pair keeps them.
"""

import functools

import warp as wp

from .contact_laws import compose
from .laws import perp


@functools.cache
def make_wall_contact(dtype, pdtype, law, wall_friction: bool, walls_summed_here: bool, range_stage: bool):
    """``wall_contact`` over ``dtype`` forces and ``pdtype`` gaps for the composition
    ``law`` (kernels.contact_laws.compose). ``wall_friction``: some wall has friction (else
    the tangential and rolling laws are compiled out at walls); ``walls_summed_here``: the
    one-pass kernel on one thread sums the wall forces as it finds them; ``range_stage``: a
    range of several threads lists them (else one column per wall, summed by reduce.py)."""
    vec = wp.types.vector(2, dtype)
    parts, P, H = compose(law)
    normal_func, normal_base, _ = parts["normal"]
    tangential_func, tangential_base, tangential_slot = parts["tangential"]
    rolling = "rolling" in parts
    if rolling:
        rolling_func, rolling_base, rolling_slot = parts["rolling"]
    else:
        rolling_func, rolling_base, rolling_slot = tangential_func, 0, 0  # never compiled in

    @wp.func
    def wall_contact(i: int, w: int, local: int, nw: vec, gap: pdtype, ri: dtype, mi: dtype, vi: vec, wi: dtype,
                     f: vec, tq: dtype, disk_walls: int, particle_count: int, dt: dtype,
                     inertia: wp.array(dtype=dtype), wall_velocity: wp.array(dtype=dtype),
                     wall_parameters: wp.array(dtype=dtype), wall_friction_coef: wp.array(dtype=dtype),
                     wall_shear: wp.array(dtype=dtype), wall_particle_force: wp.array(dtype=dtype),
                     wall_force: wp.array(dtype=dtype), wall_contacts: wp.array(dtype=wp.int32), offset: int,
                     entry_force: wp.array(dtype=dtype), entry_wall: wp.array(dtype=wp.int32),
                     entry_count: wp.array(dtype=wp.int32)):
        """Disk i (radius ri, mass mi) against wall w, the disk's wall ``local`` of its
        ``disk_walls`` (inward normal nw, gap n . x - wall position): the force and torque
        ``f``, ``tq`` plus the wall's, its history and its force record (one column per
        local wall; on the ranges of several threads, an entry of the list of range
        ``offset``)."""
        zero = dtype(0.0)
        overlap = dtype(pdtype(ri) - gap)
        wslot = i * disk_walls + local      # history, per disk
        row = w * wp.static(P)              # the wall's parameter row
        if overlap > zero:
            gap_rate = wp.dot(vi, nw) - wall_velocity[w]
            fn = normal_func(wall_parameters, row + wp.static(normal_base), overlap, gap_rate, mi)
            f = f + fn * nw
            if wp.static(wall_friction):
                tw = perp(nw)
                # The wall moves along its normal only: slip is the disk's own.
                slip = wp.dot(vi, tw) - ri * wi
                fs = tangential_func(wall_parameters, row + wp.static(tangential_base), wall_shear,
                                     wslot * wp.static(H) + wp.static(tangential_slot), slip, fn, dt)
                f = f + fs * tw
                tq = tq - ri * fs
                if wp.static(rolling):
                    # the disk as b on a wall that does not turn: rolling rate wi, Rbar = ri; a
                    # frictionless wall turns no disk, whatever the other walls' friction
                    if wall_friction_coef[w] > zero:
                        tq = tq + rolling_func(wall_parameters, row + wp.static(rolling_base), wall_shear,
                                               wslot * wp.static(H) + wp.static(rolling_slot), wi, fn, ri,
                                               inertia[i], dt)
            if wp.static(walls_summed_here):
                # summed in disk order (up to 4,096 disks the bits of reduce.py's one-level
                # sum on the CPU); a contact counts where its force does, as there
                wall_force[w] = wall_force[w] + fn
                if fn > zero:
                    wall_contacts[w] = wall_contacts[w] + 1
            elif wp.static(range_stage):
                # the range's list of wall contacts, in disk order (reduce.py, make_listed_wall_sum)
                k = entry_count[offset]
                entry_force[disk_walls * offset + k] = fn
                entry_wall[disk_walls * offset + k] = w
                entry_count[offset] = k + 1
            else:
                # one contiguous column per wall, summed by reduce.py
                wall_particle_force[local * particle_count + i] = fn
        else:
            if wp.static(not walls_summed_here and not range_stage):
                wall_particle_force[local * particle_count + i] = zero
            if wp.static(wall_friction):
                for h in range(wp.static(H)):
                    wall_shear[wslot * wp.static(H) + h] = zero
        return f, tq

    return wall_contact
