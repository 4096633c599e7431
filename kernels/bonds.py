"""Intact methane-hydrate bonds: incremental forces from the moment of bonding, and
brittle failure against the strength envelope (Eqs. 4, 5 with the fixes of docs/physics.md).

A bond is evaluated inside the force gather (kernels/forces.py), from its ends' rows of the
bond adjacency: no kernel of its own. The pair is ordered (a < b); the normal force is
``K_n (d_0 - d)`` (the exact sum of the increments ``K_n du_n`` since bonding), the shear
force and the moment are integrated from ``du_s`` and ``(omega_b - omega_a) dt``.

Every end keeps its own copy of the bond's shear force, moment and intact flag
(``end_shear``, ``end_moment``, ``end_intact``, in adjacency order). On a GPU both ends
evaluate the bond from the same operands in the same order, so the two copies stay
bitwise equal and the forces exactly opposite, without atomics or a second launch; on the
CPU (``half_pairs``) the lower end evaluates it alone and hands the reaction over. The
lower end also writes the bond's own record (intact, forces, and on failure the step,
place and mode), which observers and checkpoints read; the end copies are rebuilt from
it (``spread_bond_state``). From its failure on, the pair is an unbonded contact with no
tangential history.
"""

import functools

import warp as wp

from .laws import bond_failure_mode, envelope_strength


@functools.cache
def make_bond_law(dtype, pdtype, exponents):
    """The bond law over ``dtype`` forces and ``pdtype`` rest lengths (default ``dtype``):
    ``bond_law(e, d, slip, rolling_rate, shear, moment, dt, rest_length, laws, base, rbar) ->
    (F_n, F_s, M, mode)`` for bond ``e`` at centre distance ``d`` (the stretch d_0 - d taken
    in the position dtype), with the shear force and moment carried from the last step.

    The bond's stiffnesses, strengths and envelope terms are ``c Rbar^p`` of its common
    radius ``rbar`` (one beta, hydrate state and thickness per scene): ``laws`` holds the
    (c, p) of each, in the order of mhwarp.physics.bonds.KERNEL_PROPERTIES, so a bond costs
    its rest length alone in memory. ``base``: where the scene's laws start in ``laws`` (a
    batch of specimens keeps one set of 18 values a member, mhwarp.batch; else 0).
    ``exponents``: the nine p, compiled in (the scene's, Bonds.power_laws: they follow from
    the thickness choice, not from the bond), so a property costs its
    c and p multiplications; the p stored in ``laws`` are the same (the Model checks)."""
    pdtype = dtype if pdtype is None else pdtype
    P = tuple(int(p) for p in exponents)

    @wp.func
    def scaled(laws: wp.array(dtype=dtype), base: int, k: int, rbar: dtype, p: int):
        """Property k: c Rbar^p (p a compile-time constant at every call)."""
        value = laws[base + 2 * k]
        for _ in range(p):
            value = value * rbar
        return value

    @wp.func
    def bond_law(e: int, d: pdtype, slip: dtype, rolling_rate: dtype, shear: dtype, moment: dtype, dt: dtype,
                 rest_length: wp.array(dtype=pdtype), laws: wp.array(dtype=dtype), base: int, rbar: dtype):
        fn = scaled(laws, base, 0, rbar, wp.static(P[0])) * dtype(rest_length[e] - d)
        fs = shear - scaled(laws, base, 1, rbar, wp.static(P[1])) * slip * dt
        m = moment + scaled(laws, base, 2, rbar, wp.static(P[2])) * rolling_rate * dt
        rt = scaled(laws, base, 3, rbar, wp.static(P[3]))
        rc = scaled(laws, base, 4, rbar, wp.static(P[4]))
        shear_coefficient = scaled(laws, base, 5, rbar, wp.static(P[5]))
        shear_exponent = scaled(laws, base, 6, rbar, wp.static(P[6]))  # p = 0
        rolling_coefficient = scaled(laws, base, 7, rbar, wp.static(P[7]))
        rolling_exponent = scaled(laws, base, 8, rbar, wp.static(P[8]))  # p = 0
        rsb = envelope_strength(fn, rt, rc, shear_coefficient, shear_exponent)
        if rolling_exponent == shear_exponent:
            # Eq. 5b is Eq. 5a scaled by f_r L_r ell / (f_s L_s) when n = m (MH: 0.38 both)
            rrb = rsb * (rolling_coefficient / shear_coefficient)
        else:
            rrb = envelope_strength(fn, rt, rc, rolling_coefficient, rolling_exponent)
        return fn, fs, m, bond_failure_mode(fn, fs, m, rt, rc, rsb, rrb)

    return bond_law
