"""Velocity-Verlet integration of translation and rotation.

A step is ``kick_drift`` (half kick with F(t), drift to t+dt), forces at t+dt, then
``kick`` (second half kick) and the walls' update. ``kick_drift`` also raises the rebuild
flag when a disk has moved more than half the skin since the last build. The force kernel
records the first non-finite state (step and lowest disk index) for the host to report,
and ``kick``, which ends every captured run of steps, checks the state it leaves.

Inside a captured run of steps, ``kick_walls_kick_drift`` does the second half kick and the
walls of one step and the first half kick and drift of the next in one pass over the disks
(the same operations in the same order, so the same bits as the separate kernels): two
kernels fewer per step, and one pass less over the disk state. These kernels are compiled
without floating-point contraction (``EXACT``): CUDA would otherwise fuse multiply-adds
differently in the fused and the separate kernels, and the two paths would differ in the
last bit.

Each kernel over the disks takes ``offset``, the first disk of the launch (0, or the start
of a CPU thread's range: mhwarp.engine.threads).
"""

import functools

import warp as wp

from . import EXACT, STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_OVERFLOW, STATUS_STEP
from .walls import make_wall_kernels


@functools.cache
def _integrator_funcs(dtype, has_gravity: bool, pdtype):
    vec = wp.types.vector(2, dtype)
    pvec = wp.types.vector(2, pdtype)

    @wp.func
    def half_kick(velocity: vec, angular_velocity: dtype, force: vec, torque: dtype, inverse_mass: dtype,
                  inverse_inertia: dtype, gravity: vec, half: dtype):
        """Velocities after half a step of the current force and torque (and gravity)."""
        acceleration = force * inverse_mass
        if wp.static(has_gravity):
            acceleration = acceleration + gravity
        return velocity + half * acceleration, angular_velocity + half * torque * inverse_inertia

    @wp.func
    def drift(i: int, dt: dtype, half_skin: dtype, v: vec, w: dtype, position: wp.array(dtype=pvec),
              angle: wp.array(dtype=dtype), position_at_build: wp.array(dtype=pvec),
              rebuild_flag: wp.array(dtype=wp.int32)):
        """Move disk i over dt (the step dt v, in the state dtype, added in the position
        dtype); raise the rebuild flag past half the skin."""
        x = position[i] + pvec(dt * v)
        position[i] = x
        angle[i] = angle[i] + dt * w
        if wp.length(x - position_at_build[i]) > pdtype(half_skin):
            rebuild_flag[0] = 1

    @wp.func
    def check_finite(status: wp.array(dtype=wp.int32), i: int, n: int, step: int, x: pvec, v: vec, w: dtype,
                     f: vec, tq: dtype):
        """Record the first non-finite state after a kick, with the force kernel's key: i when
        the kick made it from a finite force (an overflow), n + i when the force was not
        (which the force kernel has recorded for this step already). Earlier steps win."""
        # one test for all: a NaN or an infinity anywhere makes the sum non-finite
        if not wp.isfinite(dtype(x[0] + x[1]) + v[0] + v[1] + w):
            key = i
            if not wp.isfinite(f[0] + f[1] + tq):
                key = n + i
            if status[wp.static(STATUS_BAD_STEP)] >= step:
                wp.atomic_min(status, wp.static(STATUS_BAD_STEP), step)
                wp.atomic_min(status, wp.static(STATUS_BAD_INDEX), key)

    return half_kick, drift, check_finite


@functools.cache
def make_integrator(dtype, has_gravity: bool, pdtype=None):
    """(kick_drift, kick) over ``dtype`` state and ``pdtype`` positions (default ``dtype``)."""
    pdtype = dtype if pdtype is None else pdtype
    vec = wp.types.vector(2, dtype)
    pvec = wp.types.vector(2, pdtype)
    half_kick, drift, check_finite = _integrator_funcs(dtype, has_gravity, pdtype)

    @wp.kernel(module="unique", module_options=EXACT)
    def kick_drift(status: wp.array(dtype=wp.int32), rebuild_flag: wp.array(dtype=wp.int32),
                   dt: dtype, gravity: vec,
                   half_skin: dtype,
                   inverse_mass: wp.array(dtype=dtype), inverse_inertia: wp.array(dtype=dtype),
                   force: wp.array(dtype=vec), torque: wp.array(dtype=dtype),
                   position: wp.array(dtype=pvec), velocity: wp.array(dtype=vec),
                   angle: wp.array(dtype=dtype), angular_velocity: wp.array(dtype=dtype),
                   position_at_build: wp.array(dtype=pvec), offset: int):
        i = wp.tid() + offset
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        v, w = half_kick(velocity[i], angular_velocity[i], force[i], torque[i], inverse_mass[i],
                         inverse_inertia[i], gravity, dtype(0.5) * dt)
        velocity[i] = v
        angular_velocity[i] = w
        drift(i, dt, half_skin, v, w, position, angle, position_at_build, rebuild_flag)

    @wp.kernel(module="unique", module_options=EXACT)
    def kick(status: wp.array(dtype=wp.int32), dt: dtype, gravity: vec,
             inverse_mass: wp.array(dtype=dtype), inverse_inertia: wp.array(dtype=dtype),
             force: wp.array(dtype=vec), torque: wp.array(dtype=dtype),
             position: wp.array(dtype=pvec), velocity: wp.array(dtype=vec),
             angular_velocity: wp.array(dtype=dtype), offset: int):
        i = wp.tid() + offset
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        f = force[i]
        tq = torque[i]
        v, w = half_kick(velocity[i], angular_velocity[i], f, tq, inverse_mass[i], inverse_inertia[i], gravity,
                         dtype(0.5) * dt)
        velocity[i] = v
        angular_velocity[i] = w
        check_finite(status, i, position.shape[0], status[wp.static(STATUS_STEP)] + 1, position[i], v, w, f, tq)

    return kick_drift, kick


@functools.cache
def make_fused_step(dtype, has_gravity: bool, pdtype=None):
    """The kernel that ends one step and starts the next (see the module docstring)."""
    pdtype = dtype if pdtype is None else pdtype
    vec = wp.types.vector(2, dtype)
    pvec = wp.types.vector(2, pdtype)
    half_kick, drift, _ = _integrator_funcs(dtype, has_gravity, pdtype)
    advance_walls = make_wall_kernels(dtype, pdtype)[1]

    @wp.kernel(module="unique", module_options=EXACT)
    def kick_walls_kick_drift(
            status: wp.array(dtype=wp.int32), rebuild_flag: wp.array(dtype=wp.int32), dt: dtype, gravity: vec,
            half_skin: dtype, inverse_mass: wp.array(dtype=dtype), inverse_inertia: wp.array(dtype=dtype),
            force: wp.array(dtype=vec), torque: wp.array(dtype=dtype), position: wp.array(dtype=pvec),
            velocity: wp.array(dtype=vec), angle: wp.array(dtype=dtype), angular_velocity: wp.array(dtype=dtype),
            position_at_build: wp.array(dtype=pvec),
            wall_count: int, wall_mode: wp.array(dtype=wp.int32), wall_target_stress: wp.array(dtype=dtype),
            wall_length_walls: wp.array(dtype=wp.vec2i), wall_fixed_length: wp.array(dtype=dtype),
            wall_stiffness: wp.array(dtype=dtype), servo_relaxation: dtype, servo_max_speed: wp.array(dtype=dtype),
            wall_force: wp.array(dtype=dtype), wall_contacts: wp.array(dtype=wp.int32),
            wall_position: wp.array(dtype=pdtype), wall_velocity: wp.array(dtype=dtype),
            wall_target_velocity: wp.array(dtype=dtype), wall_ramp: wp.array(dtype=wp.float64),
            wall_ramp_rate: wp.array(dtype=wp.float64), offset: int):
        i = wp.tid() + offset
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        if i == 0:
            # thread 0 alone moves the walls and counts the step; no disk reads them here
            advance_walls(status, dt, wall_count, wall_mode, wall_target_stress, wall_length_walls,
                          wall_fixed_length, wall_stiffness, servo_relaxation, servo_max_speed, wall_force,
                          wall_contacts, wall_position, wall_velocity, wall_target_velocity,
                          wall_ramp, wall_ramp_rate)
        half = dtype(0.5) * dt
        f = force[i]
        tq = torque[i]
        # (non-finite states: the force kernel checked them just before)
        v, w = half_kick(velocity[i], angular_velocity[i], f, tq, inverse_mass[i], inverse_inertia[i], gravity, half)
        v, w = half_kick(v, w, f, tq, inverse_mass[i], inverse_inertia[i], gravity, half)
        velocity[i] = v
        angular_velocity[i] = w
        drift(i, dt, half_skin, v, w, position, angle, position_at_build, rebuild_flag)

    return kick_walls_kick_drift
