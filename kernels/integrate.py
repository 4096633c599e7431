"""Velocity-Verlet integration of translation and rotation.

A step is ``kick_drift`` (half kick with F(t), drift to t+dt), forces at t+dt, then
``kick`` (second half kick). ``kick_drift`` also raises the rebuild flag when a disk has
moved more than half the skin since the last build; ``kick`` records the first non-finite
state (step and lowest disk index) for the host to report.
"""

import functools

import warp as wp

from . import STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_OVERFLOW, STATUS_STEP


@functools.cache
def make_integrator(dtype, has_gravity: bool):
    vec = wp.types.vector(2, dtype)

    @wp.func
    def half_kick(velocity: vec, angular_velocity: dtype, force: vec, torque: dtype, inverse_mass: dtype,
                  inverse_inertia: dtype, gravity: vec, half: dtype):
        """Velocities after half a step of the current force and torque (and gravity)."""
        acceleration = force * inverse_mass
        if wp.static(has_gravity):
            acceleration = acceleration + gravity
        return velocity + half * acceleration, angular_velocity + half * torque * inverse_inertia

    @wp.kernel(module="unique")
    def kick_drift(status: wp.array(dtype=wp.int32), rebuild_flag: wp.array(dtype=wp.int32),
                   dt: dtype, gravity: vec,
                   half_skin: dtype,
                   inverse_mass: wp.array(dtype=dtype), inverse_inertia: wp.array(dtype=dtype),
                   force: wp.array(dtype=vec), torque: wp.array(dtype=dtype),
                   position: wp.array(dtype=vec), velocity: wp.array(dtype=vec),
                   angle: wp.array(dtype=dtype), angular_velocity: wp.array(dtype=dtype),
                   position_at_build: wp.array(dtype=vec)):
        i = wp.tid()
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        v, w = half_kick(velocity[i], angular_velocity[i], force[i], torque[i], inverse_mass[i],
                         inverse_inertia[i], gravity, dtype(0.5) * dt)
        x = position[i] + dt * v
        velocity[i] = v
        angular_velocity[i] = w
        position[i] = x
        angle[i] = angle[i] + dt * w
        if wp.length(x - position_at_build[i]) > half_skin:
            rebuild_flag[0] = 1

    @wp.kernel(module="unique")
    def kick(status: wp.array(dtype=wp.int32), dt: dtype, gravity: vec,
             inverse_mass: wp.array(dtype=dtype), inverse_inertia: wp.array(dtype=dtype),
             force: wp.array(dtype=vec), torque: wp.array(dtype=dtype),
             position: wp.array(dtype=vec), velocity: wp.array(dtype=vec),
             angular_velocity: wp.array(dtype=dtype)):
        i = wp.tid()
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        v, w = half_kick(velocity[i], angular_velocity[i], force[i], torque[i], inverse_mass[i],
                         inverse_inertia[i], gravity, dtype(0.5) * dt)
        velocity[i] = v
        angular_velocity[i] = w
        x = position[i]
        # one test for all: a NaN or an infinity anywhere makes the sum non-finite (a
        # non-finite force has just made v non-finite)
        if not wp.isfinite(x[0] + x[1] + v[0] + v[1] + w):
            step = status[wp.static(STATUS_STEP)] + 1
            # earlier steps win; within the step, the lowest index
            if status[wp.static(STATUS_BAD_STEP)] >= step:
                wp.atomic_min(status, wp.static(STATUS_BAD_STEP), step)
                wp.atomic_min(status, wp.static(STATUS_BAD_INDEX), i)

    return kick_drift, kick
