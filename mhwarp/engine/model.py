"""Device data of a simulation: the static :class:`Model`, structure-of-arrays ``wp.array``s
on one device (the time-varying State: mhwarp.engine.state). Only what the scene has is
allocated: without walls or bonds their arrays have length zero and their kernels are
compiled out.
"""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import warp as wp

from ..errors import SceneError
from ..scene import BOX_NORMALS
from .state_dict import StateDictError, device_arrays


def warp_types(precision: str):
    """(scalar dtype, 2-vector dtype) of the forces and state of a precision name."""
    dtype = wp.float64 if precision == "float64" else wp.float32
    return dtype, wp.types.vector(2, dtype)


def position_types(precision: str):
    """(scalar dtype, 2-vector dtype) of positions: float64 in 'mixed' and 'float64', so
    that a step of any size is added exactly anywhere in the box (float32 positions 30 m
    from the origin are 2 um apart: smaller steps are lost, and contact and bond lengths
    carry that rounding)."""
    dtype = wp.float32 if precision == "float32" else wp.float64
    return dtype, wp.types.vector(2, dtype)


class Model:
    """Static data of a scene on a device.

    Disks (shape (particle_count,)): ``radius`` [m], ``mass`` [kg/m], ``inverse_mass``
    [m/kg], ``inverse_inertia`` [1/(kg m)].
    Walls (shape (wall_count,)): ``wall_normal`` (inward unit vectors), ``wall_stiffness``
    [N/m] (one disk's normal stiffness on the wall: the servo's), ``wall_friction``,
    ``wall_length_walls`` (vec2i, the opposite pair giving the length, or -1),
    ``wall_fixed_length`` [m], ``wall_servo_max_speed`` [m/s] (a servo's speed limit).
    Bonds (shape (bond_count,)): ``bond_a < bond_b`` disk indices, ``bond_rest_length`` [m];
    ``bond_power_laws`` (18,): the bond law's stiffnesses, strengths and envelope terms as
    (c, p) of c Rbar^p (Bonds.power_laws; ``bond_properties``: the same per bond, float64,
    for the host); ``bond_offset`` (particle_count + 1,) and ``bond_id``/``bond_partner`` (2 bond_count,):
    the bonds of each disk (CSR).
    ``history_slots``: contact history values per listed pair (the contact law's sub-models);
    ``wall_history_slots`` per disk and wall.
    A batch of specimens (mhwarp.batch; ``scene.members``: the first disk of each member and
    the disk count, (M + 1,)): ``member_start`` (host and ``member_start_device``),
    ``disk_member`` (N,), the member of each disk; member m owns walls 4m ... 4m + 3 and
    values 18m ... 18m + 17 of ``bond_power_laws``. ``disk_walls``: the walls a disk meets
    (its member's four in a batch, else all). What changes between steps (wall targets,
    the contact law's parameters, loads, dt) is in mhwarp.engine.control.Control.
    Nothing changes a Model after its creation: ``state_dict()`` gives its arrays, and
    ``Model.from_state_dict`` makes a new one of a scene that must give them.
    """

    # derived on the host for a batch, or the scene's own servo limit: not in its state dict
    NOT_SAVED = frozenset({"disk_member", "member_start_device", "wall_servo_max_speed"})

    def __init__(self, scene, device, generic=False, half_pairs=None):
        self.device = device
        self.generic = generic  # every optional term compiled in, for measuring specialisation
        # each pair evaluated once, by its lower disk: needs threads run in index order (CPU)
        if half_pairs not in (None, True, False):
            raise ValueError(f"half_pairs = {half_pairs!r}: use None (the device's way), True or False")
        self.half_pairs = device.is_cpu if half_pairs is None else bool(half_pairs)
        if self.half_pairs and not device.is_cpu:
            raise ValueError(f"half_pairs needs the CPU (threads in index order), not {device}")
        self.dtype, self.vec = warp_types(scene.precision)
        self.pdtype, self.pvec = position_types(scene.precision)
        dtype, vec = self.dtype, self.vec
        self.particle_count = scene.count
        members = getattr(scene, "members", None)
        self.batched = members is not None
        self.member_start = None if members is None else np.asarray(members, dtype=np.int64)
        self.member_count = 0 if members is None else len(members) - 1

        def array(values, dt=dtype):
            return wp.array(np.asarray(values), dtype=dt, device=device)

        self.radius = array(scene.radius)
        self.mass = array(scene.mass)
        self.inverse_mass = array(1.0 / scene.mass)
        self.inertia = array(scene.inertia)
        self.inverse_inertia = array(1.0 / scene.inertia)
        self.history_slots = scene.contact.history_slots
        self.has_rolling = scene.contact.rolling is not None

        walls = scene.walls
        self.wall_count = 0 if walls is None else walls.count
        if walls is None:
            self.wall_normal = wp.zeros(0, dtype=vec, device=device)
            self.wall_stiffness = wp.zeros(0, dtype=dtype, device=device)
            self.wall_friction = wp.zeros(0, dtype=dtype, device=device)
            self.wall_length_walls = wp.zeros(0, dtype=wp.vec2i, device=device)
            self.wall_fixed_length = wp.zeros(0, dtype=dtype, device=device)
            self.servo_relaxation = 0.5
            self.wall_servo_max_speed = wp.zeros(0, dtype=dtype, device=device)
        else:
            self.wall_normal = array(walls.normal, vec)
            # the servo's stiffness of one disk on the wall (walls.stiffness is the normal law's
            # parameter there); the force kernel reads the law's wall rows (Control)
            largest = float(np.max(scene.radius))
            self.wall_stiffness = array(scene.contact.wall_stiffness_bounds(walls.stiffness, largest))
            self.wall_friction = array(walls.friction)
            self.wall_length_walls = array(walls.length_walls.astype(np.int32), wp.vec2i)
            self.wall_fixed_length = array(walls.fixed_length)
            self.servo_relaxation = walls.servo_relaxation
            # a servo's speed limit [m/s], per wall (a batch's members keep their own)
            if not self.batched and np.ndim(walls.servo_max_speed) != 0:
                raise SceneError("walls.servo_max_speed", "is not one number",
                                 "give one speed limit [m/s] for the scene's servos (Walls.set_servo)")
            self.wall_servo_max_speed = array(np.broadcast_to(np.asarray(walls.servo_max_speed, float), (walls.count,)))
        # the four walls of Walls.box, whose gaps the force kernel takes without a dot product
        self.box_walls = bool(walls is not None and not generic and walls.count == 4
                              and np.array_equal(walls.normal, BOX_NORMALS))
        self.disk_walls = 4 if self.batched else self.wall_count
        member_of = (np.repeat(np.arange(self.member_count), np.diff(self.member_start)) if self.batched
                     else np.zeros(0))
        self.disk_member = array(member_of.astype(np.int32), wp.int32)
        self.member_start_device = array(np.zeros(0) if members is None else self.member_start.astype(np.int32),
                                         wp.int32)
        if self.batched:
            box = np.tile(BOX_NORMALS, (self.member_count, 1))
            if generic or walls is None or walls.count != 4 * self.member_count or not np.array_equal(walls.normal,
                                                                                                     box):
                raise ValueError("a batch of specimens needs the four walls of Walls.box per member")
            self.box_walls = True
        self.has_wall_friction = bool(walls is not None and (generic or np.any(walls.friction > 0.0)))
        # as a listed pair's: the contact law's (walls turn no disk without friction)
        self.wall_history_slots = scene.contact.history_slots

        bonds = scene.bonds
        pairs = np.zeros((0, 2), dtype=np.int64) if bonds is None else bonds.pairs
        self.bond_count = len(pairs)
        self.bond_pairs = pairs
        if self.bond_count:
            props = bonds.properties(scene.radius)
            if bonds.rest_length is not None:
                rest = bonds.rest_length  # bonds formed before this scene (Simulation.scene_now)
            else:
                # the distance of the positions as the device holds them
                x = scene.position.astype(np.float32 if self.pdtype == wp.float32 else np.float64)
                distance = np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1).astype(np.float64)
                # F_n = K_n (d0 - d) starts at the given initial normal force
                rest = distance + bonds.initial_normal_force / props.normal_stiffness
        else:
            props = None
            rest = np.zeros(0)
        self.bond_properties = props
        self.bond_a = array(pairs[:, 0].astype(np.int32), wp.int32)
        self.bond_b = array(pairs[:, 1].astype(np.int32), wp.int32)
        self.bond_rest_length = array(rest, self.pdtype)
        # the bond law's properties as c Rbar^p, derived on the device from the two radii
        laws = np.zeros((0, 9, 2)) if props is None else bonds.power_laws().reshape(-1, 9, 2)
        if props is not None and len(laws) != max(self.member_count, 1):
            raise ValueError("the bond laws must be 9 (c, p) pairs a specimen (kernels/forces.py reads 18 values "
                             "a member)")
        self.bond_power_laws = array(laws.ravel())
        # the exponents p, compiled into the bond law: one set for every member with bonds
        exponents = {tuple(int(p) for p in member[:, 1]) for member in laws if np.any(member[:, 0] != 0.0)}
        if len(exponents) > 1:
            raise ValueError("the members' bond properties scale with other powers of the radius (bond thickness "
                             "given in one, derived in another): batch specimens of one choice")
        self.bond_exponents = exponents.pop() if exponents else (0,) * 9
        # CSR adjacency: for each disk, its bonds in ascending partner order
        ends = np.concatenate([pairs[:, 0], pairs[:, 1]])
        partners = np.concatenate([pairs[:, 1], pairs[:, 0]])
        ids = np.concatenate([np.arange(self.bond_count)] * 2)
        order = np.lexsort((partners, ends))
        offsets = np.zeros(scene.count + 1, dtype=np.int32)
        np.add.at(offsets, ends + 1, 1)
        self.bond_offset = array(np.cumsum(offsets).astype(np.int32) if self.bond_count or generic
                                 else np.zeros(0, np.int32), wp.int32)
        self.bond_id = array(ids[order].astype(np.int32), wp.int32)
        self.bond_partner = array(partners[order].astype(np.int32), wp.int32)

    def state_dict(self):
        """{name: numpy copy} of the device arrays (what its scene gives them)."""
        return {name: array.numpy() for name, array in device_arrays(self, self.NOT_SAVED).items()}

    @classmethod
    def from_state_dict(cls, state, scene, device, generic=False, half_pairs=None):
        """A new Model of ``scene`` holding ``state`` (a Model.state_dict): each array it
        holds must be what the scene gives (StateDictError), but those saved in another
        precision (a run continued in another): the scene's in this one, and the bonds'
        rest lengths the saved ones rounded (they are where the bonds formed, which the
        scene's positions need not be). An array it lacks (an older checkpoint's) is the
        scene's."""
        rest = state.get("bond_rest_length")
        saved_pdtype = None if rest is None else np.asarray(rest).dtype
        if (scene.bonds is not None and scene.bonds.rest_length is None and saved_pdtype is not None
                and saved_pdtype != np.dtype(np.float32 if scene.precision == "float32" else np.float64)):
            scene = copy.copy(scene)
            scene.bonds = dataclasses.replace(scene.bonds, rest_length=np.asarray(rest, dtype=np.float64))
        model = cls(scene, device, generic=generic, half_pairs=half_pairs)
        model.check_state_dict(state)
        return model

    def check_state_dict(self, state):
        """Refuse (StateDictError) a Model.state_dict whose arrays of this precision are not
        this Model's (what another scene gives)."""
        for name, value in self.state_dict().items():
            saved = None if name not in state else np.asarray(state[name])
            if saved is not None and saved.dtype == value.dtype and not np.array_equal(saved, value):
                raise StateDictError(name, "is not what its scene gives")
