"""Rigid walls: servo control toward a target stress, driven walls ramped smoothly up to
their speed, wall motion (in the position dtype), and the step counter.

The per-disk wall forces come from forces.py and are summed per wall by reduce.py in a
fixed order, so the wall force (and so the servo) is bitwise reproducible.
"""

import functools
from typing import Any

import warp as wp

from . import EXACT, STATUS_OVERFLOW, STATUS_STEP
from .laws import servo_velocity

WALL_VELOCITY = 0  # driven at a set speed along its normal
WALL_SERVO = 1     # servo-controlled toward a target stress


@wp.func
def ramp_profile(progress: Any):
    """Smoothstep 3 p^2 - 2 p^3: speed and acceleration continuous at the start, the
    speed reached with zero acceleration at p = 1."""
    return progress * progress * (type(progress)(3.0) - type(progress)(2.0) * progress)


@functools.cache
def make_wall_kernels(dtype, pdtype=None):
    """(end_step kernel, advance_walls func) over ``dtype`` forces and ``pdtype`` wall
    positions (default ``dtype``): the func is shared with the fused integrator."""
    pdtype = dtype if pdtype is None else pdtype

    @wp.func
    def advance_walls(status: wp.array(dtype=wp.int32), dt: dtype, wall_count: int,
                      wall_mode: wp.array(dtype=wp.int32), wall_target_stress: wp.array(dtype=dtype),
                      wall_length_walls: wp.array(dtype=wp.vec2i), wall_fixed_length: wp.array(dtype=dtype),
                      wall_stiffness: wp.array(dtype=dtype), servo_relaxation: dtype,
                      servo_max_speed: wp.array(dtype=dtype),
                      wall_force: wp.array(dtype=dtype), wall_contacts: wp.array(dtype=wp.int32),
                      wall_position: wp.array(dtype=pdtype), wall_velocity: wp.array(dtype=dtype),
                      wall_target_velocity: wp.array(dtype=dtype), wall_ramp: wp.array(dtype=wp.float64),
                      wall_ramp_rate: wp.array(dtype=wp.float64)):
        """Servo speeds (each wall's own speed limit), ramped speeds, wall motion over dt, and
        one more completed step.

        A driven wall whose ramp progress is below 1 advances it by ``ramp_rate dt`` and
        moves at ``target_velocity * ramp_profile(progress)``. The progress is float64 in
        every precision: a float32 sum of a million small increments would end the ramp
        early, late, or never."""
        for w in range(wall_count):
            if wall_mode[w] == wp.static(WALL_SERVO):
                pair = wall_length_walls[w]
                length = wall_fixed_length[w]
                if pair[0] >= 0:
                    # opposite walls: the gap between them along the normal of the first
                    length = dtype(-(wall_position[pair[0]] + wall_position[pair[1]]))
                stiffness = wall_stiffness[w] * dtype(wp.max(wall_contacts[w], 1))
                wall_velocity[w] = servo_velocity(wall_force[w] / length, wall_target_stress[w], length,
                                                  stiffness, servo_relaxation, dt, servo_max_speed[w])
            elif wall_ramp[w] < wp.float64(1.0):
                progress = wp.min(wall_ramp[w] + wall_ramp_rate[w] * wp.float64(dt), wp.float64(1.0))
                wall_ramp[w] = progress
                wall_velocity[w] = wall_target_velocity[w] * dtype(ramp_profile(progress))
            wall_position[w] = wall_position[w] + pdtype(wall_velocity[w]) * pdtype(dt)
        status[wp.static(STATUS_STEP)] = status[wp.static(STATUS_STEP)] + 1

    @wp.kernel(module="unique", module_options=EXACT)
    def end_step(status: wp.array(dtype=wp.int32), dt: dtype, wall_count: int,
                 wall_mode: wp.array(dtype=wp.int32), wall_target_stress: wp.array(dtype=dtype),
                 wall_length_walls: wp.array(dtype=wp.vec2i), wall_fixed_length: wp.array(dtype=dtype),
                 wall_stiffness: wp.array(dtype=dtype), servo_relaxation: dtype,
                 servo_max_speed: wp.array(dtype=dtype),
                 wall_force: wp.array(dtype=dtype), wall_contacts: wp.array(dtype=wp.int32),
                 wall_position: wp.array(dtype=pdtype), wall_velocity: wp.array(dtype=dtype),
                 wall_target_velocity: wp.array(dtype=dtype), wall_ramp: wp.array(dtype=wp.float64),
                 wall_ramp_rate: wp.array(dtype=wp.float64)):
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        advance_walls(status, dt, wall_count, wall_mode, wall_target_stress, wall_length_walls, wall_fixed_length,
                      wall_stiffness, servo_relaxation, servo_max_speed, wall_force, wall_contacts, wall_position,
                      wall_velocity, wall_target_velocity, wall_ramp, wall_ramp_rate)

    return end_step, advance_walls
