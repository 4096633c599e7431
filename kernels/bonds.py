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
def make_bond_law(dtype, pdtype=None):
    """The bond law over ``dtype`` forces and ``pdtype`` rest lengths (default ``dtype``):
    ``bond_law(e, d, slip, rolling_rate, shear, moment, dt, properties...) -> (F_n, F_s, M,
    mode)`` for bond ``e`` at centre distance ``d`` (the stretch d_0 - d taken in the
    position dtype), with the shear force and moment carried from the last step."""
    pdtype = dtype if pdtype is None else pdtype

    @wp.func
    def bond_law(e: int, d: pdtype, slip: dtype, rolling_rate: dtype, shear: dtype, moment: dtype, dt: dtype,
                 rest_length: wp.array(dtype=pdtype), normal_stiffness: wp.array(dtype=dtype),
                 shear_stiffness: wp.array(dtype=dtype), rolling_stiffness: wp.array(dtype=dtype),
                 tensile_strength: wp.array(dtype=dtype), compressive_strength: wp.array(dtype=dtype),
                 shear_coefficient: wp.array(dtype=dtype), shear_exponent: wp.array(dtype=dtype),
                 rolling_coefficient: wp.array(dtype=dtype), rolling_exponent: wp.array(dtype=dtype)):
        fn = normal_stiffness[e] * dtype(rest_length[e] - d)
        fs = shear - shear_stiffness[e] * slip * dt
        m = moment + rolling_stiffness[e] * rolling_rate * dt
        rt = tensile_strength[e]
        rc = compressive_strength[e]
        rsb = envelope_strength(fn, rt, rc, shear_coefficient[e], shear_exponent[e])
        if rolling_exponent[e] == shear_exponent[e]:
            # Eq. 5b is Eq. 5a scaled by f_r L_r ell / (f_s L_s) when n = m (MH: 0.38 both)
            rrb = rsb * (rolling_coefficient[e] / shear_coefficient[e])
        else:
            rrb = envelope_strength(fn, rt, rc, rolling_coefficient[e], rolling_exponent[e])
        return fn, fs, m, bond_failure_mode(fn, fs, m, rt, rc, rsb, rrb)

    return bond_law
