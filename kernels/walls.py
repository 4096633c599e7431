"""Rigid frictionless (or frictional) walls: deterministic reduction of the forces that
the disks put on each wall, servo control toward a target stress, and wall motion.

The per-disk wall forces come from forces.py; here they are summed in a fixed order
(``partials`` strided sums, then one thread), so the wall force is bitwise reproducible.
"""

import functools

import warp as wp

from . import STATUS_OVERFLOW, STATUS_STEP
from .laws import servo_velocity

WALL_VELOCITY = 0  # driven at a set speed along its normal
WALL_SERVO = 1     # servo-controlled toward a target stress


@functools.cache
def make_wall_kernels(dtype):
    @wp.kernel(module="unique")
    def wall_partials(status: wp.array(dtype=wp.int32), particle_count: int, wall_count: int, chunks: int,
                      wall_particle_force: wp.array(dtype=dtype),
                      partial_force: wp.array(dtype=dtype), partial_contacts: wp.array(dtype=wp.int32)):
        w, c = wp.tid()
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        total = dtype(0.0)
        contacts = int(0)
        i = c
        while i < particle_count:
            value = wall_particle_force[i * wall_count + w]
            if value > dtype(0.0):
                total += value
                contacts += 1
            i += chunks
        partial_force[w * chunks + c] = total
        partial_contacts[w * chunks + c] = contacts

    @wp.kernel(module="unique")
    def end_step(status: wp.array(dtype=wp.int32), dt: dtype,
                 wall_count: int, chunks: int,
                 partial_force: wp.array(dtype=dtype), partial_contacts: wp.array(dtype=wp.int32),
                 wall_mode: wp.array(dtype=wp.int32), wall_target_stress: wp.array(dtype=dtype),
                 wall_length_walls: wp.array(dtype=wp.vec2i), wall_fixed_length: wp.array(dtype=dtype),
                 wall_stiffness: wp.array(dtype=dtype), servo_relaxation: dtype, servo_max_speed: dtype,
                 wall_force: wp.array(dtype=dtype), wall_contacts: wp.array(dtype=wp.int32),
                 wall_position: wp.array(dtype=dtype), wall_velocity: wp.array(dtype=dtype)):
        if status[wp.static(STATUS_OVERFLOW)] != 0:
            return
        for w in range(wall_count):
            total = dtype(0.0)
            contacts = int(0)
            for c in range(chunks):
                total += partial_force[w * chunks + c]
                contacts += partial_contacts[w * chunks + c]
            wall_force[w] = total
            wall_contacts[w] = contacts
        for w in range(wall_count):
            if wall_mode[w] == wp.static(WALL_SERVO):
                pair = wall_length_walls[w]
                length = wall_fixed_length[w]
                if pair[0] >= 0:
                    # opposite walls: the gap between them along the normal of the first
                    length = -(wall_position[pair[0]] + wall_position[pair[1]])
                stiffness = wall_stiffness[w] * dtype(wp.max(wall_contacts[w], 1))
                wall_velocity[w] = servo_velocity(wall_force[w] / length, wall_target_stress[w], length,
                                                  stiffness, servo_relaxation, dt, servo_max_speed)
            wall_position[w] = wall_position[w] + wall_velocity[w] * dt
        status[wp.static(STATUS_STEP)] = status[wp.static(STATUS_STEP)] + 1

    return wall_partials, end_step
