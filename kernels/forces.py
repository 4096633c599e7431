"""Per-disk force gather: the intact hydrate bonds (kernels/bonds.py), unbonded contacts
through the composed contact law (kernels/contact_laws.py) and walls through the same law
(kernels/wall_contact.py), in one launch.

One thread per disk walks its neighbour row; each pair is evaluated from both sides with
the same operands in the same (a < b) order, so the two rows hold bitwise-equal histories
and the forces are exactly opposite without atomics. On the CPU, where Warp runs a launch's
threads one after the other in index order, ``half_pairs`` evaluates each pair once, from
its lower disk, and hands the reaction to the higher one through an accumulator that the
higher disk reads (and clears) when its turn comes: half the pair work, still in a fixed
order. Then only the lower disk's row keeps the pair's tangential history, and the wall
forces are summed in disk order as they are found (no per-disk column, no reduction
launch). Terms a scene lacks (walls, wall
friction, bonds, damping, external loads) are compiled out.

Several CPU threads (``stage``, mhwarp.engine.threads) run the half-pair kernel over
contiguous index ranges, one a thread, with the bits of one thread. Inside a range the
reactions are handed over in index order as before; a pair whose higher disk lies in a
later range (a *crossing* pair, few when neighbours have near indices) is evaluated before,
by ``"cross"`` (from its lower disk, which stores what it would hand over: the force on the
higher disk, the shear force, the rolling moment, per neighbour slot and per bond), and
``"handover"`` puts into each disk's accumulator what its lower partners of earlier ranges
hand it, in the order one thread adds them (partner by partner, a bond before a contact):
these come before any partner of its own range. Both act only on the disks near a range's
ends that have such partners (``cross_from``, ``handover_to``: kernels/windows.py); the
others return at once (an accumulator left alone holds the zero the range kernel left).
``"range"`` is then the one-pass kernel over the range, reading the crossing pairs it owns
from the store. A crossing pair that does not act stores zeros, which add nothing: a running
sum that starts at +0 never becomes -0 (x + y is -0 only if both are), and x + 0 = x for
every other x. The launches take
``offset`` and ``stop``, their range. On several threads each range lists the wall contacts
it finds in disk order, and reduce.py (``make_listed_wall_sum``) sums the lists range after
range, with the bits of the one-pass kernel's running sums.

A batch of independent specimens (mhwarp.batch) reads a per-disk member index: a disk
meets the four box walls of its member and its bonds read its member's bond laws; the
broad phase never pairs disks of two members, so the gather needs no other test.
"""

import functools

import warp as wp

from . import BREAK_NONE, STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_OVERFLOW, STATUS_STEP
from .bonds import make_bond_law
from .contact_laws import compose
from .handover import make_handover
from .laws import local_damping, perp, tangential_slip_rate
from .wall_contact import make_wall_contact


@functools.cache
def make_particle_forces(dtype, law, has_walls: bool, wall_friction: bool, has_bonds: bool,
                         local: bool, external: bool, half_pairs: bool = False,
                         pdtype=None, bond_parallel: bool = True, box_walls: bool = False, batched: bool = False,
                         bond_exponents=None, stage: str = "all"):
    """The force gather over ``dtype`` forces and ``pdtype`` positions (default ``dtype``).

    ``law``: the contact law's layout, ((role, name, parameter count, history count), ...)
    (kernels.contact_laws.compose); its parameters come in one array for the pairs and one
    row a wall (``wall_parameters``), its histories in ``history_slots`` values per listed
    pair and per disk and wall. Lengths (centre distance, overlap, wall gap) are taken in
    the position dtype and only their small results rounded to ``dtype``.
    ``bond_parallel``: the contact of a bonded pair acts beside its intact bond (stress-free
    bonds); otherwise the bond takes the contact over while intact (the contact is skipped
    and its history cleared).
    ``box_walls``: the walls are the four of ``Walls.box`` (normals +-x, +-y), whose gaps
    are taken without a dot product. ``batched``: the scene is a batch of specimens, each
    with the four walls of ``Walls.box`` (member m owns walls 4m ... 4m + 3) and its own bond
    laws (18 values a member), found through ``disk_member``. ``bond_exponents``: the p of
    the bond law's power laws, compiled in (kernels/bonds.py). ``stage`` (half pairs only):
    ``"all"`` the one-pass kernel; ``"cross"``, ``"handover"`` and ``"range"`` its three
    launches over the ranges of several threads (module docstring).
    Walls go through the same sub-models as pairs, with their own parameter rows
    (kernels/wall_contact.py); ``wall_friction``: some wall has friction.
    """
    pdtype = dtype if pdtype is None else pdtype
    vec = wp.types.vector(2, dtype)
    pvec = wp.types.vector(2, pdtype)
    if stage not in ("all", "cross", "handover", "range") or (stage != "all" and not half_pairs):
        raise ValueError(f"stage = {stage!r}: 'all', or 'cross', 'handover' and 'range' with half pairs")
    cross_stage, handover_stage, range_stage = stage == "cross", stage == "handover", stage == "range"
    # the one-pass kernel on one thread sums the walls as it finds them; on ranges, lists
    walls_summed_here = half_pairs and stage == "all"
    parts, _, H = compose(law)
    normal_func, normal_base, _ = parts["normal"]
    tangential_func, tangential_base, tangential_slot = parts["tangential"]
    rolling = "rolling" in parts
    if rolling:
        rolling_func, rolling_base, rolling_slot = parts["rolling"]
    else:
        rolling_func, rolling_base, rolling_slot = tangential_func, 0, 0  # never compiled in
    wall_contact = make_wall_contact(dtype, pdtype, law, wall_friction, walls_summed_here, range_stage)
    handed_over = make_handover(dtype, has_bonds, rolling)

    if has_bonds and bond_exponents is None:
        raise ValueError("a bonded gather needs the bond law's exponents (Model.bond_exponents)")
    bond_law = make_bond_law(dtype, pdtype, tuple(bond_exponents or (0,) * 9))
    if batched and not box_walls:
        raise ValueError("a batch of specimens needs the four walls of Walls.box per member")
    LAWS = 18  # bond-law values per member (9 properties as (c, p))

    @wp.func
    def bond_end(i: int, j: int, bond_offset: wp.array(dtype=wp.int32), bond_partner: wp.array(dtype=wp.int32)):
        """Disk i's end of its bond with disk j (its row in the adjacency), -1 if none."""
        for e in range(bond_offset[i], bond_offset[i + 1]):
            if bond_partner[e] == j:
                return e
        return -1

    @wp.kernel(module="unique")
    def particle_forces(
        status: wp.array(dtype=wp.int32), capacity: int, dt: dtype,
        position: wp.array(dtype=pvec), velocity: wp.array(dtype=vec),
        angular_velocity: wp.array(dtype=dtype), radius: wp.array(dtype=dtype),
        mass: wp.array(dtype=dtype), inertia: wp.array(dtype=dtype),
        contact_parameters: wp.array(dtype=dtype), local_damping_alpha: dtype,
        index: wp.array(dtype=wp.int32), count: wp.array(dtype=wp.int32),
        history: wp.array(dtype=dtype), slot_bond: wp.array(dtype=wp.int32),
        wall_count: int, wall_normal: wp.array(dtype=vec), wall_position: wp.array(dtype=pdtype),
        wall_velocity: wp.array(dtype=dtype), wall_parameters: wp.array(dtype=dtype),
        wall_friction_coef: wp.array(dtype=dtype),
        wall_shear: wp.array(dtype=dtype), wall_particle_force: wp.array(dtype=dtype),
        wall_force: wp.array(dtype=dtype), wall_contacts: wp.array(dtype=wp.int32),
        bond_offset: wp.array(dtype=wp.int32), bond_id: wp.array(dtype=wp.int32),
        bond_partner: wp.array(dtype=wp.int32), rest_length: wp.array(dtype=pdtype),
        bond_power_laws: wp.array(dtype=dtype), disk_member: wp.array(dtype=wp.int32),
        end_intact: wp.array(dtype=wp.int32), end_shear: wp.array(dtype=dtype), end_moment: wp.array(dtype=dtype),
        bond_intact: wp.array(dtype=wp.int32), bond_normal_force: wp.array(dtype=dtype),
        bond_shear_force: wp.array(dtype=dtype), bond_moment: wp.array(dtype=dtype),
        bond_break_step: wp.array(dtype=wp.int32), bond_break_position: wp.array(dtype=pvec),
        bond_break_mode: wp.array(dtype=wp.int32),
        external_force: wp.array(dtype=vec), external_torque: wp.array(dtype=dtype),
        reaction_force: wp.array(dtype=vec), reaction_torque: wp.array(dtype=dtype),
        force: wp.array(dtype=vec), torque: wp.array(dtype=dtype),
        pair_force: wp.array(dtype=vec), pair_shear: wp.array(dtype=dtype), pair_moment: wp.array(dtype=dtype),
        bond_force: wp.array(dtype=vec), cross_from: wp.array(dtype=wp.int32),
        handover_to: wp.array(dtype=wp.int32), entry_force: wp.array(dtype=dtype),
        entry_wall: wp.array(dtype=wp.int32), entry_count: wp.array(dtype=wp.int32),
        range_next: wp.array(dtype=wp.int32), offset: int, stop: int,
    ):
        i = wp.tid() + offset
        # the two launches before the range's own act near its ends only (kernels/windows.py)
        if wp.static(cross_stage):
            if i < cross_from[stop]:
                return
        if wp.static(handover_stage):
            if i >= handover_to[offset]:
                return
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        zero = dtype(0.0)
        one = dtype(1.0)
        f = vec(zero, zero)
        tq = zero
        if wp.static(handover_stage):
            # the accumulator starts with what the partners of earlier ranges hand over
            f, tq = handed_over(i, offset, capacity, radius[i], index, count, bond_offset, bond_id, bond_partner,
                                bond_intact, bond_shear_force, bond_moment, pair_force, pair_shear, pair_moment,
                                bond_force)
            reaction_force[i] = f
            reaction_torque[i] = tq
            return
        if wp.static(half_pairs and not cross_stage):
            # everything the lower disks handed over; cleared for the next launch
            f = reaction_force[i]
            tq = reaction_torque[i]
            reaction_force[i] = vec(zero, zero)
            reaction_torque[i] = zero
        xi = position[i]
        vi = velocity[i]
        wi = angular_velocity[i]
        ri = radius[i]
        member = int(0)
        if wp.static(batched):
            member = disk_member[i]
        if wp.static(has_bonds):
            # the intact bonds first: this step's failures decide whether a contact acts
            # beside them (takeover formation)
            for e in range(bond_offset[i], bond_offset[i + 1]):
                if end_intact[e] == 0:
                    continue
                j = bond_partner[e]
                if wp.static(half_pairs):
                    if j < i:
                        continue  # the lower end has evaluated it
                if wp.static(cross_stage):
                    if j < stop:
                        continue  # in the range: its own launch evaluates it
                if wp.static(range_stage):
                    if j >= stop:
                        # crossing into a later range: evaluated and stored before
                        bond = bond_id[e]
                        f = f - bond_force[bond]
                        tq = tq - ri * bond_shear_force[bond] + bond_moment[bond]
                        continue
                a = wp.min(i, j)
                b = wp.max(i, j)
                bond = bond_id[e]
                xab = position[b] - position[a]
                d = wp.length(xab)
                n = vec(xab / d)
                t = perp(n)
                ra = radius[a]
                rb = radius[b]
                wa = angular_velocity[a]
                wb = angular_velocity[b]
                slip = tangential_slip_rate(velocity[a], velocity[b], wa, wb, ra, rb, t)
                fn, fs, m, mode = bond_law(bond, d, slip, wb - wa, end_shear[e], end_moment[e], dt, rest_length,
                                           bond_power_laws, member * wp.static(LAWS), dtype(2.0) * ra * rb / (ra + rb))
                end_shear[e] = fs
                end_moment[e] = m
                if i == a:
                    # the lower end keeps the bond's record
                    bond_normal_force[bond] = fn
                    bond_shear_force[bond] = fs
                    bond_moment[bond] = m
                if mode != wp.static(BREAK_NONE):
                    end_intact[e] = 0
                    if i == a:
                        bond_intact[bond] = 0
                        bond_break_step[bond] = status[wp.static(STATUS_STEP)] + 1
                        bond_break_position[bond] = position[a] + (xab / d) * (d * pdtype(ra) / pdtype(ra + rb))
                        bond_break_mode[bond] = mode
                    continue
                force_on_b = fn * n + fs * t
                if wp.static(cross_stage):
                    bond_force[bond] = force_on_b  # (its shear force and moment: the record)
                    continue
                if wp.static(half_pairs):
                    reaction_force[b] = reaction_force[b] + force_on_b
                    reaction_torque[b] = reaction_torque[b] - rb * fs - m
                if i == b:
                    f = f + force_on_b
                    tq = tq - rb * fs - m
                else:
                    f = f - force_on_b
                    tq = tq - ra * fs + m
        n_neighbors = count[i]
        for k in range(n_neighbors):
            slot = i * capacity + k
            j = index[slot]
            if wp.static(half_pairs):
                if j < i:
                    continue
            if wp.static(cross_stage):
                if j < stop:
                    continue
                # what a crossing pair that does not act hands over (its zeros add nothing)
                pair_force[slot] = vec(zero, zero)
                pair_shear[slot] = zero
                if wp.static(rolling):
                    pair_moment[slot] = zero
            if wp.static(range_stage):
                if j >= stop:
                    mb_stored = zero
                    if wp.static(rolling):
                        mb_stored = pair_moment[slot]
                    f = f - pair_force[slot]
                    tq = tq - ri * pair_shear[slot] - mb_stored
                    continue
            if wp.static(has_bonds and not bond_parallel):
                end = -1
                if slot_bond[slot] >= 0:
                    end = bond_end(i, j, bond_offset, bond_partner)
                if end >= 0:
                    if end_intact[end] != 0:
                        # the bond carries this pair; once it breaks, the contact starts
                        # with no history (docs/physics.md)
                        for h in range(wp.static(H)):
                            history[slot * wp.static(H) + h] = zero
                        continue
            a = wp.min(i, j)
            b = wp.max(i, j)
            xab = position[b] - position[a]
            d = wp.length(xab)
            ra = radius[a]
            rb = radius[b]
            overlap = dtype(pdtype(ra) + pdtype(rb) - d)
            if overlap <= zero:
                for h in range(wp.static(H)):
                    history[slot * wp.static(H) + h] = zero  # contact lost: no history
                continue
            n = vec(xab / d)
            t = perp(n)
            va = velocity[a]
            vb = velocity[b]
            reduced_mass = mass[a] * mass[b] / (mass[a] + mass[b])
            fn = normal_func(contact_parameters, wp.static(normal_base), overlap, wp.dot(vb - va, n),
                             reduced_mass)
            wa = angular_velocity[a]
            wb = angular_velocity[b]
            slip = tangential_slip_rate(va, vb, wa, wb, ra, rb, t)
            fs = tangential_func(contact_parameters, wp.static(tangential_base), history,
                                 slot * wp.static(H) + wp.static(tangential_slot), slip, fn, dt)
            mb = zero  # rolling moment on b (on a: -mb)
            if wp.static(rolling):
                rbar = ra * rb / (ra + rb)
                inertia_r = inertia[a] * inertia[b] / (inertia[a] + inertia[b])
                mb = rolling_func(contact_parameters, wp.static(rolling_base), history,
                                  slot * wp.static(H) + wp.static(rolling_slot), wb - wa, fn, rbar, inertia_r, dt)
            force_on_b = fn * n + fs * t
            if wp.static(cross_stage):
                pair_force[slot] = force_on_b
                pair_shear[slot] = fs
                if wp.static(rolling):
                    pair_moment[slot] = mb
                continue
            if wp.static(half_pairs):
                reaction_force[b] = reaction_force[b] + force_on_b
                reaction_torque[b] = reaction_torque[b] - rb * fs + mb
            if i == b:
                f = f + force_on_b
                tq = tq - rb * fs + mb
            else:
                f = f - force_on_b
                tq = tq - ra * fs - mb

        if wp.static(cross_stage):
            return
        if wp.static(has_walls):
            particle_count = position.shape[0]
            if wp.static(walls_summed_here):
                if i == 0:
                    # threads run in index order: disk 0 opens this evaluation's wall sums
                    for w in range(wall_count):
                        wall_force[w] = zero
                        wall_contacts[w] = 0
            if wp.static(range_stage):
                if i == offset:
                    # and the range's first disk its list of wall contacts
                    entry_count[offset] = 0
                    range_next[offset] = stop
            if wp.static(box_walls):
                # Walls.box: normals (1, 0), (-1, 0), (0, 1), (0, -1), so n . x is +-x or +-y
                # exactly (the bits of the dot product) and the four walls unroll
                base = member * 4
                mi = mass[i]
                f, tq = wall_contact(i, base, 0, vec(one, zero), xi[0] - wall_position[base], ri, mi, vi, wi, f, tq,
                                     4, particle_count, dt, inertia, wall_velocity, wall_parameters,
                                     wall_friction_coef, wall_shear, wall_particle_force, wall_force, wall_contacts,
                                     offset, entry_force, entry_wall, entry_count)
                f, tq = wall_contact(i, base + 1, 1, vec(-one, zero), -xi[0] - wall_position[base + 1], ri, mi, vi,
                                     wi, f, tq, 4, particle_count, dt, inertia, wall_velocity, wall_parameters,
                                     wall_friction_coef, wall_shear, wall_particle_force, wall_force, wall_contacts,
                                     offset, entry_force, entry_wall, entry_count)
                f, tq = wall_contact(i, base + 2, 2, vec(zero, one), xi[1] - wall_position[base + 2], ri, mi, vi, wi,
                                     f, tq, 4, particle_count, dt, inertia, wall_velocity, wall_parameters,
                                     wall_friction_coef, wall_shear, wall_particle_force, wall_force, wall_contacts,
                                     offset, entry_force, entry_wall, entry_count)
                f, tq = wall_contact(i, base + 3, 3, vec(zero, -one), -xi[1] - wall_position[base + 3], ri, mi, vi,
                                     wi, f, tq, 4, particle_count, dt, inertia, wall_velocity, wall_parameters,
                                     wall_friction_coef, wall_shear, wall_particle_force, wall_force, wall_contacts,
                                     offset, entry_force, entry_wall, entry_count)
            else:
                for w in range(wall_count):
                    nw = wall_normal[w]
                    f, tq = wall_contact(i, w, w, nw, wp.dot(pvec(nw), xi) - wall_position[w], ri, mass[i], vi, wi,
                                         f, tq, wall_count, particle_count, dt, inertia, wall_velocity,
                                         wall_parameters, wall_friction_coef, wall_shear, wall_particle_force,
                                         wall_force, wall_contacts, offset, entry_force, entry_wall, entry_count)

        if wp.static(external):
            f = f + external_force[i]
            tq = tq + external_torque[i]

        if wp.static(local):
            f = vec(local_damping(f[0], vi[0], local_damping_alpha),
                    local_damping(f[1], vi[1], local_damping_alpha))
            tq = local_damping(tq, wi, local_damping_alpha)
        force[i] = f
        torque[i] = tq
        # The first non-finite state of a run shows here first: a finite state gives finite
        # forces, and the kicks and the drift make nothing non-finite out of finite values
        # short of an overflow to infinity, which is seen here one step later (or by the kick
        # that ends a run of steps, in its last step). One test per group: a NaN or an
        # infinity anywhere makes the sum non-finite. Earlier steps win.
        # A disk whose own state is non-finite ranks before one with only a non-finite force
        # (which its neighbours hand it): the key is i, or N + i for a force.
        state_sum = dtype(xi[0] + xi[1]) + vi[0] + vi[1] + wi
        if not wp.isfinite(state_sum + f[0] + f[1] + tq):
            state_finite = wp.isfinite(state_sum)
            # inside a step the state is that of the step under way; dt = 0 evaluates the
            # present state (after it was set from the host) and names the completed step
            step = status[wp.static(STATUS_STEP)]
            if dt > zero:
                step += 1
            key = i
            if state_finite:
                key = position.shape[0] + i
            if status[wp.static(STATUS_BAD_STEP)] >= step:
                wp.atomic_min(status, wp.static(STATUS_BAD_STEP), step)
                wp.atomic_min(status, wp.static(STATUS_BAD_INDEX), key)

    return particle_forces
