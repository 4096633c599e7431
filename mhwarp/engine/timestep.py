"""The stable time step of a scene: the highest natural frequency of its springs.

Velocity Verlet is stable for every mode while ``omega dt < 2``. A single spring k on a
mass m gives ``omega^2 = k/m``, but a disk among neighbours is stiffer: its shear springs
couple translation to rotation, and neighbours moving against it double every spring's
stretch. The highest of these modes is that of the densest packing the scene can form:
the triangular lattice (six neighbours, the most a disk can touch among disks at least as
large), of the lightest disk, with the stiffest pair springs of the scene. Its
dynamical matrix (translation and rotation of one disk, Bloch waves over the Brillouin
zone) is diagonalised numerically; ``dt_crit = 2 / omega_max``. Co-rotating neighbours
alone give ``omega^2 = 4 z K_s / m`` (``z = 6``), which is the highest mode for the
paper's ``K_s / K_n = 2/3``: the single-spring step ``2 sqrt(m / K_n)`` overestimates
the stable step four times. A disk on a wall has at most three neighbours besides it.
"""

from __future__ import annotations

import copy
import math

import numpy as np

# Brillouin-zone samples per reciprocal direction (the maximum sits at a zone corner,
# centre or edge midpoint, all on this grid)
_ZONE_SAMPLES = 24


def _pair_stiffness(normal, tangent, radius, normal_stiffness, shear_stiffness, rolling_stiffness):
    """6x6 stiffness of one pair in the unknowns (x_i, y_i, theta_i, x_j, y_j, theta_j):
    normal stretch (u_j - u_i).n, tangential slip (u_j - u_i).t - R theta_i - R theta_j,
    relative rotation theta_j - theta_i."""
    g_n = np.array([-normal[0], -normal[1], 0.0, normal[0], normal[1], 0.0])
    g_t = np.array([-tangent[0], -tangent[1], -radius, tangent[0], tangent[1], -radius])
    g_r = np.array([0.0, 0.0, -1.0, 0.0, 0.0, 1.0])
    return (normal_stiffness * np.outer(g_n, g_n) + shear_stiffness * np.outer(g_t, g_t)
            + rolling_stiffness * np.outer(g_r, g_r))


def lattice_max_frequency(mass, radius, normal_stiffness, shear_stiffness, rolling_stiffness=0.0):
    """Highest angular frequency [rad/s] of a triangular lattice of disks of ``mass``
    [kg/m] and ``radius`` [m] (inertia m R^2 / 2), each pair joined by a normal spring
    [N/m], a shear spring [N/m] at the contact point and a rolling spring [N m/rad per m]."""
    inertia = 0.5 * mass * radius**2
    spacing = 2.0 * radius
    angles = np.arange(6) * np.pi / 3.0
    blocks = []
    for phi in angles:
        n = np.array([math.cos(phi), math.sin(phi)])
        t = np.array([-n[1], n[0]])
        k = _pair_stiffness(n, t, radius, normal_stiffness, shear_stiffness, rolling_stiffness)
        blocks.append((k[:3, :3], k[:3, 3:], spacing * n))
    # reciprocal vectors of a1 = s (1, 0), a2 = s (1/2, sqrt(3)/2)
    b1 = 2.0 * np.pi / spacing * np.array([1.0, -1.0 / math.sqrt(3.0)])
    b2 = 2.0 * np.pi / spacing * np.array([0.0, 2.0 / math.sqrt(3.0)])
    s = np.arange(_ZONE_SAMPLES) / _ZONE_SAMPLES
    q = (s[:, None, None] * b1 + s[None, :, None] * b2).reshape(-1, 2)
    dynamical = np.zeros((len(q), 3, 3), dtype=np.complex128)
    for k_ii, k_ij, r in blocks:
        phase = np.exp(1j * (q @ r))
        dynamical += k_ii[None] + k_ij[None] * phase[:, None, None]
    scale = 1.0 / np.sqrt(np.array([mass, mass, inertia]))
    dynamical *= scale[None, :, None] * scale[None, None, :]
    omega_squared = np.linalg.eigvalsh(dynamical)[:, -1].max()
    return math.sqrt(max(float(omega_squared), 0.0))


def pair_springs(scene):
    """The stiffest springs one pair of the scene can carry: (normal [N/m], shear [N/m],
    rolling [N m/rad per m], what sets them): the contact law's sub-models' stiffnesses
    (ContactLaw.springs) for disks of the lightest disk's radius R. Walls count as normal
    springs, under the law at each wall; a parallel bond adds its springs to the contact's, a
    takeover bond replaces them. The contact's rolling spring k_roll Rbar^2 (rolling
    resistance) is taken at Rbar = R, its value on a wall, twice that between two such
    disks: an upper bound."""
    c = scene.contact
    radius = float(scene.radius[int(np.argmin(scene.mass))])
    normal, shear, rolling = c.springs(radius)
    what = "contact"
    bonds = scene.bonds
    if bonds is not None and len(bonds.pairs):
        props = bonds.properties(scene.radius)
        bn, bs, br = (float(np.max(props.normal_stiffness)), float(np.max(props.shear_stiffness)),
                      float(np.max(props.rolling_stiffness)))
        if bonds.formation == "parallel":
            normal, shear, rolling = normal + bn, shear + bs, rolling + br
            what = "contact + parallel bond"
        else:
            normal, shear, rolling = max(normal, bn), max(shear, bs), max(rolling, br)
            what = "bond"
    if scene.walls is not None and scene.walls.count:
        normal = max(normal, float(np.max(c.wall_stiffness_bounds(walls_stiffness(scene), radius))))
    return normal, shear, rolling, what


def critical_time_step(scene):
    """(dt_crit [s], description): ``2 / omega_max`` of the triangular lattice of the
    lightest disk with the scene's stiffest pair springs (module docstring), lowered for
    viscous contact damping of ratio zeta to ``2 (sqrt(1 + zeta^2) - zeta) / omega_max``
    (velocity Verlet's limit for a damped oscillator). The lattice of the lightest disk is
    the stiffest one when the disks share one density (the biaxial pipeline's case): a
    larger disk touches more neighbours but is heavier by more. A batch of specimens
    (mhwarp.batch: ``scene.member_scenes``) has the smallest of its members' steps: they
    never touch."""
    members = getattr(scene, "member_scenes", None)
    if members:
        def under_batch_law(member):  # the law in force is the batch's (Control.set_contact)
            member = copy.copy(member)
            member.contact = scene.contact
            return member

        steps = [critical_time_step(under_batch_law(member)) for member in members]
        k = min(range(len(steps)), key=lambda m: steps[m][0])
        return steps[k][0], f"member {k} of the batch, the stiffest: {steps[k][1]}"
    lightest = int(np.argmin(scene.mass))
    mass, radius = float(scene.mass[lightest]), float(scene.radius[lightest])
    normal, shear, rolling, what = pair_springs(scene)
    omega = lattice_max_frequency(mass, radius, normal, shear, rolling)
    # the largest damping ratio of the sub-models lowers the step most (normal dashpot, rolling dashpot)
    zeta = scene.contact.largest_damping_ratio
    dt = 2.0 * (math.sqrt(1.0 + zeta * zeta) - zeta) / omega
    single = 2.0 * math.sqrt(mass / normal)
    description = (f"triangular lattice of the lightest disk ({mass:.4g} kg/m, R = {radius:.4g} m) with {what} "
                   f"springs K_n = {normal:.4g} N/m, K_s = {shear:.4g} N/m, K_m = {rolling:.4g} N m/rad: "
                   f"omega_max = {omega:.4g} rad/s, {dt / single:.3f} of the single-spring step 2 sqrt(m/K_n)")
    return dt, description


def walls_stiffness(scene):
    """The walls' stiffness, the normal law's default where none was given (Walls(stiffness=None))."""
    if not getattr(scene.walls, "stiffness_default", False):
        return scene.walls.stiffness
    return np.full(scene.walls.count, scene.contact.wall_stiffness_parameter.default)
