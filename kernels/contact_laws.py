"""Kernel functions of the unbonded contact law's sub-models, composed into the force gather
(``kernels.forces.make_particle_forces``) for disk pairs and walls alike, after LAMMPS's
granular pair style. Each sub-model is declared on the host (mhwarp.physics.laws: its
parameters, their order, its history values); here is its ``@wp.func`` by name, with the
role's signature:

- normal:     ``f(p, base, overlap, normal_rate, reduced_mass) -> F_n`` [N/m], >= 0
  (normal_rate: d/dt of the centre distance, or of the gap to a wall)
- tangential: ``f(p, base, history, h, slip_rate, F_n, dt) -> F_s`` [N/m]; updates history[h]
- rolling:    ``f(p, base, history, h, rolling_rate, F_n, rolling_radius, rolling_inertia, dt) -> M``
  [N m/m], the moment on the higher disk b (on a: -M); updates history[h]

``p`` is a parameter array (the pairs' one row, or the walls' rows laid out alike),
``base`` the sub-model's first parameter in it, ``h`` its first history value. Adding a
variant is one ``@wp.func`` and its ``FUNCS`` entry here, and one dataclass in
mhwarp.physics.laws.
"""

from typing import Any

import warp as wp

from .laws import coulomb_cap, linear_normal_force, viscous_normal_force

ROLES = ("normal", "tangential", "rolling")


@wp.func
def normal_linear(p: wp.array(dtype=Any), base: int, overlap: Any, normal_rate: Any, reduced_mass: Any):
    """Eq. 3a: F_n = K'_n u_n."""
    return linear_normal_force(p[base], overlap)


@wp.func
def normal_linear_dashpot(p: wp.array(dtype=Any), base: int, overlap: Any, normal_rate: Any,
                          reduced_mass: Any):
    """Eq. 3a with a viscous dashpot 2 zeta sqrt(m* K'_n) in parallel; never tensile."""
    fn = linear_normal_force(p[base], overlap) + viscous_normal_force(p[base + 1], p[base], reduced_mass,
                                                                      normal_rate)
    return wp.max(fn, type(overlap)(0.0))


@wp.func
def tangential_coulomb(p: wp.array(dtype=Any), base: int, history: wp.array(dtype=Any), h: int,
                       slip_rate: Any, normal_force: Any, dt: Any):
    """Eq. 3b: incremental spring F_s -= K'_s du_s, capped at mu F_n."""
    fs = coulomb_cap(history[h] - p[base] * slip_rate * dt, p[base + 1], normal_force)
    history[h] = fs
    return fs


@wp.func
def rolling_elastic_plastic(p: wp.array(dtype=Any), base: int, history: wp.array(dtype=Any), h: int,
                            rolling_rate: Any, normal_force: Any, rolling_radius: Any, rolling_inertia: Any,
                            dt: Any):
    """Elastic-plastic rolling spring with a dashpot (type C of Ai et al. 2011).

    Spring: M_s -= k_r (omega_b - omega_a) dt with k_r = k_roll Rbar^2, held within the
    limit mu_r Rbar F_n (the history holds M_s). Dashpot: M_d = -2 eta sqrt(I_r k_r)
    (omega_b - omega_a) while the spring is below its limit, none at full mobilisation.
    The moment M_s + M_d is capped at the limit too (a dashpot never lifts it above).
    Parameters: p[base] k_roll [N/m], p[base + 1] mu_r, p[base + 2] eta.
    """
    k = p[base] * rolling_radius * rolling_radius
    limit = p[base + 1] * rolling_radius * normal_force
    trial = history[h] - k * rolling_rate * dt
    spring = wp.clamp(trial, -limit, limit)
    moment = spring
    if wp.abs(trial) < limit:
        moment = wp.clamp(spring - type(k)(2.0) * p[base + 2] * wp.sqrt(rolling_inertia * k) * rolling_rate,
                          -limit, limit)
    history[h] = spring
    return moment


@wp.func
def normal_hertz(p: wp.array(dtype=Any), base: int, overlap: Any, normal_rate: Any, reduced_mass: Any):
    """Hertz-type spring F_n = k_h u^(3/2), p[base] = k_h [N/m^1.5]."""
    return p[base] * overlap * wp.sqrt(overlap)


# the kernel functions by (role, name): the host's sub-models name theirs (KERNELS)
FUNCS = {
    ("normal", "linear"): normal_linear,
    ("normal", "linear_dashpot"): normal_linear_dashpot,
    ("normal", "hertz"): normal_hertz,
    ("tangential", "coulomb"): tangential_coulomb,
    ("rolling", "elastic_plastic"): rolling_elastic_plastic,
}


def compose(layout):
    """Offsets of a composition: ``layout`` is ((role, name, parameter count, history
    count), ...) in ROLES order, rolling optional (mhwarp.physics.laws.ContactLaw.kernel_layout).
    Returns ({role: (func, parameter base, history base)}, parameter count, history slots)."""
    parts, parameters, history = {}, 0, 0
    for role, name, parameter_count, history_count in layout:
        if (role, name) not in FUNCS:
            raise KeyError(f"no {role} contact kernel function named {name!r} (have: "
                           f"{sorted(n for r, n in FUNCS if r == role)})")
        parts[role] = (FUNCS[(role, name)], parameters, history)
        parameters += int(parameter_count)
        history += int(history_count)
    if tuple(parts) not in (ROLES, ROLES[:2]):
        raise KeyError(f"a contact law has a normal, a tangential and optionally a rolling sub-model, in that "
                       f"order, not {tuple(parts)}")
    return parts, parameters, history
