"""Device data of a simulation: the static :class:`Model` and the time-varying :class:`State`,
structure-of-arrays ``wp.array``s on one device. Only what the scene has is allocated:
without walls or bonds their arrays have length zero and their kernels are compiled out.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from ..kernels import STATUS_BAD_INDEX, STATUS_BAD_STEP, STATUS_DEEP_OVERLAP, STATUS_SIZE
from ..kernels.reduce import reduction_group
from ..errors import SceneError
from ..scene import BOX_NORMALS

INT_MAX = int(np.iinfo(np.int32).max)


class StateDictError(ValueError):
    """A state dict that its owner cannot load: ``name`` (the entry), ``problem``."""

    def __init__(self, name, problem):
        super().__init__(f"{name} {problem}")
        self.name, self.problem = name, problem

    def within(self, group):
        """The same error, its entry named inside ``group`` ('/state/position')."""
        return StateDictError(f"/{group}/{self.name.lstrip('/')}", self.problem)


def device_arrays(obj, skip=()):
    """{name: wp.array} of ``obj``'s attributes, but those named in ``skip``."""
    return {name: value for name, value in vars(obj).items() if isinstance(value, wp.array) and name not in skip}


def load_arrays(arrays, state, strict, sized=()):
    """Assign ``state``'s numpy arrays to the wp.arrays ``arrays`` {name: array} (in their
    dtype: values of another precision are rounded or widened). ``strict``: every array
    must be in ``state``; ``sized``: names whose length depends on the device's layout, left
    as they are when ``state``'s is another (returns those names)."""
    missing = [name for name in arrays if name not in state]
    if strict and missing:
        raise StateDictError(missing[0], f"is missing{f' (and {len(missing) - 1} more)' if len(missing) > 1 else ''}")
    skipped = []
    for name, array in arrays.items():
        if name not in state:
            continue
        data = np.asarray(state[name])
        if data.shape[:1] != array.shape[:1]:
            if name in sized:
                skipped.append(name)
                continue
            raise StateDictError(name, f"has {data.shape[0] if data.ndim else 'no'} rows, expected {array.shape[0]}")
        array.assign(wp.array(data, dtype=array.dtype, device=array.device))
    return skipped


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
    [N/m], ``wall_friction``, ``wall_length_walls`` (vec2i, the opposite pair giving the length, or -1),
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
            self.wall_stiffness = array(walls.stiffness)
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
        # the tangential value, then the rolling one (walls turn no disk without friction)
        self.wall_history_slots = 1 + int(self.has_rolling)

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

    def state(self, scene, capacity: int) -> "State":
        return State(self, scene, capacity)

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
            import copy
            import dataclasses
            scene = copy.copy(scene)
            scene.bonds = dataclasses.replace(scene.bonds, rest_length=np.asarray(rest, dtype=np.float64))
        model = cls(scene, device, generic=generic, half_pairs=half_pairs)
        for name, value in model.state_dict().items():
            if name not in state:
                continue
            saved = np.asarray(state[name])
            if saved.dtype == value.dtype and not np.array_equal(saved, value):
                raise StateDictError(name, "is not what its scene gives")
        return model


class State:
    """Time-varying data.

    Positions (``position``, ``position_at_build``, ``wall_position``,
    ``bond_break_position``) have the position dtype (float64 unless the precision is
    'float32'); everything else the state dtype.
    Disks: ``position`` (N,) vec2 [m], ``velocity`` [m/s], ``angle`` [rad],
    ``angular_velocity`` [rad/s], ``force`` [N/m] and ``torque`` [N m/m] (total, damping
    included), ``position_at_build`` [m].
    Neighbour list (rows of ``capacity``): ``neighbor_index``, ``neighbor_count``,
    ``neighbor_history`` (``history_slots`` values per entry: the tangential force [N/m],
    then the rolling moment [N m/m] when the law has one), ``neighbor_bond`` (bond id or
    -1), and the ``previous_*`` copies the next build carries history from.
    Walls: ``wall_position`` (n . x on the wall [m]), ``wall_velocity`` (along the normal
    [m/s]), ``wall_ramp`` (progress of the speed ramp, 1 at speed), ``wall_force`` (total
    normal force from the disks [N/m]), ``wall_contacts``, ``wall_shear`` (N * disk_walls *
    wall_history_slots histories, disk-major), ``wall_particle_force`` (disk_walls * N,
    wall-major: one contiguous column per wall a disk meets; empty with half pairs, whose
    force kernel sums the walls itself or lists them).
    Split half pairs (several CPU threads, kernels/forces.py ``stage``): ``pair_force``
    [N/m] (the force on the higher disk), ``pair_shear`` [N/m] and ``pair_moment`` [N m/m]
    (rolling laws only) per neighbour slot, ``bond_force`` [N/m] per bond; the wall contacts
    that a range [a, b) found, in disk order from entry disk_walls * a: their forces
    ``wall_entry_force`` [N/m], their walls ``wall_entry_wall``, their number
    ``wall_entry_count[a]``, and b in ``wall_range_next[a]``; empty otherwise.
    Bonds: ``bond_intact``, ``bond_normal_force`` [N/m], ``bond_shear_force`` [N/m],
    ``bond_moment`` [N m/m], ``bond_break_step`` (the time of a break is
    Control.time_at(step)), ``bond_break_position`` [m], ``bond_break_mode``: the bond's
    record, kept by its lower end; ``end_intact``, ``end_shear``, ``end_moment``: each end's
    working copy (2 bond_count, adjacency order), derived from the record.
    Cells: ``cell_count`` (grid_dim^2,), ``cell_particles`` (grid_dim^2 * cell_capacity,).
    ``status``: int32 flags and counters (layout in mhwarp.kernels); ``rebuild_flag`` (1,).
    ``state_dict()``: every array but the scratch ones (rebuilt before use) and the end
    copies (derived from the record), with ``capacity`` and ``cell_capacity``;
    ``load_state_dict`` restores them.
    """

    # rebuilt before use (cells; the split gather's hand-overs, made anew every evaluation)
    # or derived from the bond record (each end's copy): not in the state dict
    NOT_SAVED = frozenset({"cell_count", "cell_particles", "end_intact", "end_shear", "end_moment", "pair_force",
                           "pair_shear", "pair_moment", "bond_force", "wall_entry_force", "wall_entry_wall",
                           "wall_entry_count", "wall_range_next"})
    # their size depends on the device's layout (the CPU's half-pair reactions, the per-disk
    # wall forces a GPU keeps): another layout's are not loaded (remade at the next evaluation)
    DEVICE_SIZED = frozenset({"reaction_force", "reaction_torque", "wall_particle_force"})
    BOND_RECORD = ("bond_intact", "bond_normal_force", "bond_shear_force", "bond_moment", "bond_break_step",
                   "bond_break_position", "bond_break_mode")

    def __init__(self, model: Model, scene, capacity: int):
        self.model = model
        device, dtype, vec = model.device, model.dtype, model.vec
        pdtype, pvec = model.pdtype, model.pvec
        n, w, b = model.particle_count, model.wall_count, model.bond_count

        def array(values, dt=dtype):
            return wp.array(np.asarray(values), dtype=dt, device=device)

        self.position = array(scene.position, pvec)
        self.velocity = array(scene.velocity, vec)
        self.angle = array(scene.angle)
        self.angular_velocity = array(scene.angular_velocity)
        self.force = wp.zeros(n, dtype=vec, device=device)
        self.torque = wp.zeros(n, dtype=dtype, device=device)
        self.position_at_build = wp.zeros(n, dtype=pvec, device=device)
        # reactions handed from lower to higher disks by the CPU's half-pair force kernel
        half = model.half_pairs
        self.reaction_force = wp.zeros(n if half else 0, dtype=vec, device=device)
        self.reaction_torque = wp.zeros(n if half else 0, dtype=dtype, device=device)
        self.neighbor_count = wp.zeros(n, dtype=wp.int32, device=device)
        self.previous_count = wp.zeros(n, dtype=wp.int32, device=device)
        self.split_pairs = False  # (allocate_split_pairs)
        self.bond_force = wp.zeros(0, dtype=vec, device=device)
        self.wall_entry_force = wp.zeros(0, dtype=dtype, device=device)
        self.wall_entry_wall = wp.zeros(0, dtype=wp.int32, device=device)
        self.wall_entry_count = wp.zeros(0, dtype=wp.int32, device=device)
        self.wall_range_next = wp.zeros(0, dtype=wp.int32, device=device)
        self.allocate_neighbors(model, capacity)

        walls = scene.walls
        self.wall_position = array(np.zeros(0) if walls is None else walls.position, pdtype)
        self.wall_velocity = array(np.zeros(0) if walls is None else walls.velocity)
        # speed ramps of driven walls (Control.set_wall_velocity): progress 1 = at speed
        self.wall_ramp = array(np.ones(0) if walls is None else walls.ramp, wp.float64)
        self.wall_force = wp.zeros(w, dtype=dtype, device=device)
        self.wall_contacts = wp.zeros(w, dtype=wp.int32, device=device)
        dw = model.disk_walls
        self.wall_shear = wp.zeros(n * dw * model.wall_history_slots if model.has_wall_friction else 0, dtype=dtype,
                                   device=device)
        # per-disk wall forces and the partial sums of their reduction, one array per level
        # (mhwarp.kernels.reduce); the CPU's force kernel sums the wall forces itself
        self.wall_particle_force = wp.zeros(0 if half else n * dw, dtype=dtype, device=device)
        self.wall_levels = []
        self.reduction_group = reduction_group(device)
        length = n
        if model.batched and not half:
            # a batch's first level sums each member's disks alone (reduce.make_column_sum, segmented)
            length = int(max(-(-np.diff(model.member_start) // self.reduction_group)))
            if length > 1:
                self.wall_levels.append((wp.zeros(w * length, dtype=dtype, device=device),
                                         wp.zeros(w * length, dtype=wp.int32, device=device)))
        while w and length > 1 and not half:
            length = -(-length // self.reduction_group)
            if length == 1:
                break
            self.wall_levels.append((wp.zeros(w * length, dtype=dtype, device=device),
                                     wp.zeros(w * length, dtype=wp.int32, device=device)))

        self.bond_intact = array(np.ones(b, dtype=np.int32), wp.int32)
        bonds = scene.bonds
        self.bond_normal_force = array(bonds.initial_normal_force if b else np.zeros(0))
        self.bond_shear_force = array(bonds.initial_shear_force if b else np.zeros(0))
        self.bond_moment = wp.zeros(b, dtype=dtype, device=device)
        self.bond_break_step = array(-np.ones(b, dtype=np.int32), wp.int32)
        self.bond_break_position = array(np.full((b, 2), np.nan), pvec)
        self.bond_break_mode = wp.zeros(b, dtype=wp.int32, device=device)
        # each end's copy of the bond state, in adjacency order (kernels/bonds.py)
        self.end_intact = wp.zeros(2 * b, dtype=wp.int32, device=device)
        self.end_shear = wp.zeros(2 * b, dtype=dtype, device=device)
        self.end_moment = wp.zeros(2 * b, dtype=dtype, device=device)
        self.spread_bond_state(model)

        status = np.zeros(STATUS_SIZE, dtype=np.int32)
        status[STATUS_BAD_STEP] = INT_MAX
        status[STATUS_BAD_INDEX] = INT_MAX
        status[STATUS_DEEP_OVERLAP] = INT_MAX
        self.status = wp.array(status, dtype=wp.int32, device=device)
        self.rebuild_flag = wp.ones(1, dtype=wp.int32, device=device)

    def state_dict(self):
        """{name: numpy copy} of the arrays, and ``capacity`` (neighbour slots a disk),
        ``cell_capacity`` (slots a cell)."""
        arrays = {name: array.numpy() for name, array in device_arrays(self, self.NOT_SAVED).items()}
        return dict(arrays, capacity=self.capacity, cell_capacity=self.cell_capacity)

    def load_state_dict(self, state, strict=True):
        """Restore ``state`` (a State.state_dict; ``strict=False``: the entries it holds):
        neighbour rows and cells grown or shrunk to its capacities, its arrays assigned in
        this state's precision (rounded or widened), a pair's contact history copied into
        both rows where this device reads both (from the CPU's half pairs, which keep it in
        the lower row), each bond end's copy derived from the record. The device-sized
        arrays of another layout are left (remade at the next force evaluation)."""
        model, n = self.model, self.model.particle_count
        state = dict(state)
        capacity = state.pop("capacity", None)
        if capacity is None and "neighbor_index" in state:
            capacity = len(state["neighbor_index"]) // max(n, 1)
        if capacity is not None:
            if isinstance(capacity, bool) or not isinstance(capacity, (int, np.integer)) or capacity < 1:
                raise StateDictError("capacity", f"= {capacity!r} is not a count of neighbour slots >= 1")
            if int(capacity) != self.capacity:
                self.allocate_neighbors(model, int(capacity))
        cell_capacity = state.pop("cell_capacity", None)
        if cell_capacity is not None and int(cell_capacity) != self.cell_capacity:
            self.allocate_cells(model, self.grid_dim, int(cell_capacity))
        if not model.half_pairs and all(k in state for k in ("neighbor_history", "neighbor_index", "neighbor_count")):
            c = self.capacity
            state["neighbor_history"] = symmetrize_history(
                np.asarray(state["neighbor_index"]).reshape(-1, c), np.asarray(state["neighbor_count"]),
                np.asarray(state["neighbor_history"]).reshape(-1, c, model.history_slots)).ravel()
        load_arrays(device_arrays(self, self.NOT_SAVED), state, strict, sized=self.DEVICE_SIZED)
        if any(name in state for name in self.BOND_RECORD):
            self.spread_bond_state(model)

    def spread_bond_state(self, model: Model):
        """Every end's copy of its bond's intact flag, shear force and moment, from the
        bond record (after the record was set from the host: creation, checkpoint)."""
        if not model.bond_count:
            return
        ids = model.bond_id.numpy()
        for end, record in ((self.end_intact, self.bond_intact), (self.end_shear, self.bond_shear_force),
                            (self.end_moment, self.bond_moment)):
            end.assign(record.numpy()[ids])

    def allocate_cells(self, model: Model, grid_dim: int, cell_capacity: int):
        self.grid_dim = grid_dim
        self.cell_capacity = cell_capacity
        self.cell_count = wp.zeros(grid_dim * grid_dim, dtype=wp.int32, device=model.device)
        self.cell_particles = wp.zeros(grid_dim * grid_dim * cell_capacity, dtype=wp.int32, device=model.device)

    def allocate_split_pairs(self, model: Model):
        """The arrays of the half-pair gather in two launches (several CPU threads): the
        per-slot and per-bond hand-overs, and the lists of wall contacts it sums in disk order."""
        self.split_pairs = True
        n, device = model.particle_count, model.device
        self.bond_force = wp.zeros(model.bond_count, dtype=model.vec, device=device)
        walls = n * model.disk_walls if model.wall_count else 0
        self.wall_entry_force = wp.zeros(walls, dtype=model.dtype, device=device)
        self.wall_entry_wall = wp.zeros(walls, dtype=wp.int32, device=device)
        self.wall_entry_count = wp.zeros(n + 1, dtype=wp.int32, device=device)
        self.wall_range_next = wp.zeros(n + 1, dtype=wp.int32, device=device)
        self.allocate_neighbors(model, self.capacity)

    def allocate_neighbors(self, model: Model, capacity: int):
        device, dtype = model.device, model.dtype
        size = model.particle_count * capacity
        slots = size if self.split_pairs else 0
        self.pair_force = wp.zeros(slots, dtype=model.vec, device=device)
        self.pair_shear = wp.zeros(slots, dtype=dtype, device=device)
        self.pair_moment = wp.zeros(slots if model.history_slots > 1 else 0, dtype=dtype, device=device)
        self.capacity = capacity
        self.neighbor_index = wp.zeros(size, dtype=wp.int32, device=device)
        self.neighbor_history = wp.zeros(size * model.history_slots, dtype=dtype, device=device)
        self.neighbor_bond = wp.zeros(size if model.bond_count or model.generic else 0, dtype=wp.int32,
                                      device=device)
        self.previous_index = wp.zeros(size, dtype=wp.int32, device=device)
        self.previous_history = wp.zeros(size * model.history_slots, dtype=dtype, device=device)


def symmetrize_history(index, count, history):
    """Each pair's contact history (N, capacity[, slots]) copied from its lower disk's row
    into the higher disk's row (the CPU's half-pair kernel keeps it in the lower row only;
    GPUs read both)."""
    capacity = index.shape[1]
    n = len(count)
    rows = np.repeat(np.arange(n), count)
    cols = np.concatenate([np.arange(c) for c in count]) if n else np.zeros(0, int)
    j = index[rows, cols]
    lower = j > rows
    i_low, k_low, j_high = rows[lower], cols[lower], j[lower]
    # slot of i in row j: rows are sorted, so search each higher row for its partner
    key = j_high.astype(np.int64) * n + i_low
    flat_keys = rows.astype(np.int64) * n + j
    order = np.argsort(flat_keys)
    found = order[np.searchsorted(flat_keys[order], key)]
    history = history.copy()
    history[j_high, cols[found]] = history[i_low, k_low]
    assert capacity == history.shape[1]
    return history
