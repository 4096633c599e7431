"""The contact and bond laws of docs/physics.md, one ``@wp.func`` per equation.

All functions are generic over float32/float64 (``typing.Any`` arguments); vectors are
2D. Sign conventions: the pair is ordered (a, b) with a < b, the normal ``n`` points from
a to b, the tangent is ``t = perp(n)``, normal forces and overlaps are compression
positive, and the shear force ``F_s`` is the force on b along ``t``.
"""

from typing import Any

import warp as wp

from . import BREAK_COMPRESSION, BREAK_NONE, BREAK_ROLLING, BREAK_SHEAR, BREAK_TENSION


@wp.func
def perp(v: Any):
    """Vector rotated by +90 degrees."""
    return type(v)(-v[1], v[0])


@wp.func
def tangential_slip_rate(va: Any, vb: Any, wa: Any, wb: Any, lever_a: Any, lever_b: Any, t: Any):
    """Rate of tangential displacement of b relative to a at the contact point [m/s].

    Rotations included: the contact point sits at ``lever_a`` along +n from a and at
    ``lever_b`` along -n from b, so ``omega x r`` adds ``-lever_a wa - lever_b wb``.
    """
    return wp.dot(vb - va, t) - lever_a * wa - lever_b * wb


@wp.func
def coulomb_cap(shear_force: Any, friction: Any, normal_force: Any):
    """Eq. 3b: |F_s| <= mu F_n, keeping the sign of F_s."""
    limit = friction * normal_force
    if wp.abs(shear_force) > limit:
        return wp.sign(shear_force) * limit
    return shear_force


@wp.func
def linear_normal_force(stiffness: Any, overlap: Any):
    """Eq. 3a: F_n = K'_n u_n (caller ensures u_n > 0)."""
    return stiffness * overlap


@wp.func
def viscous_normal_force(damping_ratio: Any, stiffness: Any, reduced_mass: Any, normal_rate: Any):
    """Viscous normal damping 2 zeta sqrt(m* k) times the approach rate (compression +)."""
    return type(stiffness)(2.0) * damping_ratio * wp.sqrt(reduced_mass * stiffness) * (-normal_rate)


@wp.func
def local_damping(force: Any, velocity: Any, alpha: Any):
    """Cundall local damping of one degree of freedom: F - alpha |F| sgn(v)."""
    return force - alpha * wp.abs(force) * wp.sign(velocity)


@wp.func
def envelope_strength(normal_force: Any, tensile_strength: Any, compressive_strength: Any,
                      coefficient: Any, exponent: Any):
    """Eq. 5: coefficient (F_n + R_t) [(R_c - F_n)/(F_n + R_t)]^exponent.

    With ``coefficient = f_s L_s`` this is R_sb [N/m]; with ``f_r L_r ell`` it is R_rb
    [N m/m]. Zero outside -R_t < F_n < R_c.
    """
    zero = type(normal_force)(0.0)
    if normal_force <= -tensile_strength or normal_force >= compressive_strength:
        return zero
    s = normal_force + tensile_strength
    return coefficient * s * wp.pow((compressive_strength - normal_force) / s, exponent)


@wp.func
def bond_failure_mode(normal_force: Any, shear_force: Any, moment: Any,
                      tensile_strength: Any, compressive_strength: Any,
                      shear_strength: Any, rolling_strength: Any):
    """Brittle failure of an intact bond (Eq. 4 and the tension/compression limits).

    Returns BREAK_NONE, BREAK_TENSION, BREAK_COMPRESSION, or on the ellipse the larger
    of its two terms (BREAK_SHEAR or BREAK_ROLLING).
    """
    if normal_force <= -tensile_strength:
        return wp.static(BREAK_TENSION)
    if normal_force >= compressive_strength:
        return wp.static(BREAK_COMPRESSION)
    shear_term = (shear_force / shear_strength) * (shear_force / shear_strength)
    rolling_term = (moment / rolling_strength) * (moment / rolling_strength)
    if shear_term + rolling_term >= type(normal_force)(1.0):
        if shear_term >= rolling_term:
            return wp.static(BREAK_SHEAR)
        return wp.static(BREAK_ROLLING)
    return wp.static(BREAK_NONE)


@wp.func
def servo_velocity(measured_stress: Any, target_stress: Any, length: Any, contact_stiffness: Any,
                   relaxation: Any, dt: Any, max_speed: Any):
    """PFC-style servo: wall speed along its inward normal that closes a fraction
    ``relaxation`` of the stress error in one step, G = relaxation L / (k_contacts dt),
    limited to ``max_speed`` [m/s]."""
    v = relaxation * length * (target_stress - measured_stress) / (contact_stiffness * dt)
    return wp.clamp(v, -max_speed, max_speed)
