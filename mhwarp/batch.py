"""Batched ensembles: several independent specimens stepped as one simulation.

A small specimen leaves most of a GPU idle (a 6,000-disk step is bound by its launches);
a batch runs the members side by side in one set of launches. The members keep their
own coordinates: the broad phase shifts each member's cell coordinates by a whole number
of cells (kernels/broadphase.py), so disks of two members are never paired and no position
is touched. Disks and bonds are stored member by member; member m owns walls 4m ... 4m + 3
(each member has the four walls of ``Walls.box``) and its own bond laws (its beta). One
contact law, one local damping and one time step serve all members.

Each member's forces are summed in the order the specimen alone sums them (its neighbour
rows, its bond adjacency, its wall sums from its own first disk), so a member of a batch
steps bitwise like the specimen run alone at the batch's time step
(tests/test_batch.py). On a CPU a batch gains nothing (one thread does every member's work
in turn): campaigns there run one process per core.
"""

from __future__ import annotations

import contextlib
import dataclasses
from types import SimpleNamespace

import numpy as np
import warp as wp

from .engine.observe import force_ratio, kinetic_energy
from .errors import NonFiniteStateError
from .io.writers import fire
from .kernels import STATUS_STEP
from .scene import Scene, Walls
from .simulation import Simulation

WALLS = 4  # walls of a member (Walls.box: left, right, bottom, top)


class MemberBonds:
    """The bonds of a batch: each member's Bonds (or None) with its pairs shifted by the
    member's first disk; read by the Model like one Bonds (pairs, initial forces, rest
    lengths, formation, properties, power laws: 9 (c, p) rows a member)."""

    def __init__(self, bonds, starts):
        present = [b for b in bonds if b is not None]
        formations = {b.formation for b in present}
        if len(formations) > 1:
            raise ValueError(f"the members' bonds form differently ({sorted(formations)}): batch specimens "
                             "of one bond formation")
        self.formation = formations.pop() if formations else "parallel"
        self.members = list(bonds)
        self.starts = np.asarray(starts, dtype=np.int64)

        def joined(get, empty):
            parts = [get(b) for b in bonds if b is not None]
            return np.concatenate(parts) if parts else empty

        self.pairs = joined(lambda b: b.pairs, np.zeros((0, 2), np.int64)).copy()
        offsets = np.concatenate([np.full(len(b.pairs), start) for b, start in zip(bonds, starts[:-1])
                                  if b is not None] or [np.zeros(0, np.int64)])
        self.pairs += offsets[:, None].astype(np.int64)
        self.initial_normal_force = joined(lambda b: b.initial_normal_force, np.zeros(0))
        self.initial_shear_force = joined(lambda b: b.initial_shear_force, np.zeros(0))
        # where each member's bonds formed (its scene_now keeps them), not the distances now
        if any(b.rest_length is None for b in present):
            raise ValueError("a member's bonds have no rest lengths: batch members' scenes of scene_now(bonds="
                             "sim.scene.bonds), which keeps them")
        self.rest_length = joined(lambda b: b.rest_length, np.zeros(0))

    def member_bond_ranges(self):
        """(M + 1,) first bond of each member, then the bond count."""
        counts = [0 if b is None else len(b.pairs) for b in self.members]
        return np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)

    def properties(self, radius):
        """The members' BondProperties, concatenated in bond order."""
        parts = [b.properties(radius[a:z]) for b, a, z in zip(self.members, self.starts[:-1], self.starts[1:])
                 if b is not None]
        kind = type(parts[0])
        return kind(**{f.name: np.concatenate([getattr(p, f.name) for p in parts])
                       for f in dataclasses.fields(kind)})

    def power_laws(self):
        """(9 M, 2): each member's (c, p) rows (zeros for a member without bonds)."""
        return np.concatenate([np.zeros((9, 2)) if b is None else b.power_laws() for b in self.members])


def _agree(values, what, fix):
    first = values[0]
    for k, value in enumerate(values[1:], start=1):
        if value != first:
            raise ValueError(f"member {k} has another {what} ({value!r} against {first!r}): {fix}")
    return first


def batch_scene(sims):
    """One Scene of the present state of the Simulations ``sims`` (box walls each), member
    by member; ``scene.members``: the first disk of each member, then the disk count."""
    scenes = [sim.scene_now(bonds=sim.scene.bonds) for sim in sims]
    _agree([s.precision for s in scenes], "precision", "batch specimens of one precision")
    _agree([tuple(float(g) for g in s.gravity) for s in scenes], "gravity", "batch specimens under one gravity")
    _agree([s.local_damping for s in scenes], "local damping", "set one local damping for all")
    _agree([s.contact.to_dict() for s in scenes], "contact law", "batch specimens sheared with one contact law")
    if any(s.has_external_load for s in scenes):
        raise ValueError("a member has external loads: batches take specimens loaded by their walls only")
    if any(s.walls is None or s.walls.count != WALLS for s in scenes):
        raise ValueError("every member needs the four walls of Walls.box")
    _agree([s.walls.servo_relaxation for s in scenes], "servo relaxation", "batch specimens of one servo relaxation")
    # wall friction (and with it the walls' rolling moment) is compiled in for all or none
    _agree([bool(np.any(s.walls.friction > 0.0)) for s in scenes], "wall friction (some > 0)",
           "batch specimens whose walls all have friction, or none")
    starts = np.concatenate([[0], np.cumsum([s.count for s in scenes])]).astype(np.int64)

    def joined(name):
        return np.concatenate([getattr(s, name) for s in scenes])

    first = scenes[0]
    scene = Scene(position=joined("position"), radius=joined("radius"), density=joined("density"),
                  velocity=joined("velocity"), angular_velocity=joined("angular_velocity"), angle=joined("angle"),
                  precision=first.precision, gravity=tuple(first.gravity), local_damping=first.local_damping)
    scene.contact = first.contact
    walls = [s.walls for s in scenes]
    box = Walls(normal=np.concatenate([w.normal for w in walls]), position=np.concatenate([w.position for w in walls]),
                stiffness=np.concatenate([w.stiffness for w in walls]),
                friction=np.concatenate([w.friction for w in walls]))
    for name in ("velocity", "target_velocity", "ramp", "ramp_rate", "mode", "target_stress", "fixed_length"):
        setattr(box, name, np.concatenate([getattr(w, name) for w in walls]))
    box.length_walls = np.concatenate([np.where(w.length_walls >= 0, w.length_walls + WALLS * m, -1)
                                       for m, w in enumerate(walls)]).astype(np.int32)
    box.servo_relaxation = first.walls.servo_relaxation
    # each member's servo speed limit (the generation sets it from its own layers)
    box.servo_max_speed = np.concatenate([np.broadcast_to(w.servo_max_speed, (WALLS,)) for w in walls])
    scene.walls = box
    if any(s.bonds is not None and len(s.bonds.pairs) for s in scenes):
        scene.bonds = MemberBonds([s.bonds if s.bonds is not None and len(s.bonds.pairs) else None
                                   for s in scenes], starts)
    scene.members = starts
    scene.member_scenes = scenes  # the stable step is the stiffest member's (engine/timestep.py)
    return scene


class Batch:
    """The Simulations ``sims`` (at one step and simulated time; box walls; one precision,
    contact law, local damping and wall friction on or off) continued as one: ``sim``, the
    batch's Simulation, and ``members``, a MemberView of each. dt: the batch's time step [s]
    (default the smallest of the members'); its critical step is the smallest member's
    (members never touch). The members' disk, wall and bond state, contact histories, last
    forces and wall sums are carried over, so the batch continues each member exactly; their
    writers and output folders are not (a batch writes through its members, e.g.
    BatchedShear). ``with batch.caching():`` observes the whole batch once a step for all
    members' reads (outside it every read is fresh). threads: the batch's CPU threads, as for a
    Simulation (None: one, 0: the cores this process may use; any count gives the same bits)."""

    def __init__(self, sims, dt=None, graph_steps=None, threads=None):
        sims = list(sims)
        if not sims:
            raise ValueError("a batch needs at least one member")
        step = _agree([s.step_count for s in sims], "step count", "batch specimens at the same step")
        times = [s.time for s in sims]
        if max(times) - min(times) > 1e-12 * max(abs(t) for t in times):
            raise ValueError(f"the members are at step {step} at different simulated times ({min(times):.9g} to "
                             f"{max(times):.9g} s): batch specimens that went through the same time steps")
        _agree([s.model.half_pairs for s in sims], "pair evaluation", "give every member the same half_pairs")
        _agree([str(s.device) for s in sims], "device", "batch specimens of one device")
        first = sims[0]
        self.starts = np.concatenate([[0], np.cumsum([s.model.particle_count for s in sims])]).astype(np.int64)
        scene = batch_scene(sims)
        dt = min(s.dt for s in sims) if dt is None else float(dt)
        self.sim = Simulation(scene, dt=dt, device=str(first.device), skin=min(s.skin for s in sims),
                              graph_steps=first.graph_steps if graph_steps is None else graph_steps,
                              max_initial_overlap=None,
                              half_pairs=first.model.half_pairs, threads=threads)
        self.bond_starts = (scene.bonds.member_bond_ranges() if scene.bonds is not None
                            else np.zeros(len(sims) + 1, np.int64))
        self._carry(sims, step)
        self.members = [MemberView(self, k, s) for k, s in enumerate(sims)]
        self._cache = None  # {step: ..., what: ...} while caching

    def _carry(self, sims, step):
        """The members' state, loaded into the batch's Simulation through its state dict:
        bond records, contact histories (the rows, shifted to the batch's disk numbers, as
        the list saved before a build, then built), disk-wall histories, last forces and
        wall sums, their step and simulated time. (Their rest lengths are in the batch's
        Model already: each member's scene_now keeps its bonds'.)"""
        sim, m = self.sim, self.sim.model
        for x in sims:
            x.solver.state_dict()  # its wall sums made current, then saved with its State
        states = [x.state_data.state_dict() for x in sims]

        def join(name):
            return np.concatenate([st[name] for st in states])

        carried = {}
        if m.bond_count:
            bonded = [st for st, x in zip(states, sims) if x.model.bond_count]
            for name in sim.state_data.BOND_RECORD:
                carried[name] = np.concatenate([st[name] for st in bonded])
        capacity = max(max(st["capacity"] for st in states), sim.neighbor_capacity)
        slots = m.history_slots
        index = np.zeros((m.particle_count, capacity), np.int32)
        history = np.zeros((m.particle_count, capacity, slots))
        count = np.zeros(m.particle_count, np.int32)
        for st, start in zip(states, self.starts[:-1]):
            c = st["capacity"]
            rows = st["neighbor_index"].reshape(-1, c)
            n = len(rows)
            index[start:start + n, :c] = rows + start
            history[start:start + n, :c] = st["neighbor_history"].reshape(n, c, slots)
            count[start:start + n] = st["neighbor_count"]
        carried.update(capacity=capacity, previous_index=index.ravel(), previous_history=history.ravel(),
                       previous_count=count, force=join("force"), torque=join("torque"),
                       wall_force=join("wall_force"), wall_contacts=join("wall_contacts"))
        if m.has_wall_friction:
            carried["wall_shear"] = np.concatenate([
                st["wall_shear"] if len(st["wall_shear"]) else np.zeros(x.model.particle_count * WALLS
                                                                        * m.wall_history_slots)
                for st, x in zip(states, sims)])
        if not m.half_pairs:
            # a GPU's per-disk wall columns (half pairs make theirs anew at every evaluation)
            columns = [st["wall_particle_force"].reshape(WALLS, -1) for st in states]
            carried["wall_particle_force"] = np.concatenate(columns, axis=1).ravel()
        status = sim.solver.status()
        status[STATUS_STEP] = step
        carried["status"] = status
        time_now = sims[0].time
        segments = [seg for seg in sims[0].control.state_dict()["time_segments"] if seg[0] < step] + [
            [step, time_now, sim.dt]]
        sim.load_state_dict({"state": carried, "control": {"time_segments": segments},
                             "solver": {"wall_force_current": True}, "step_count": step}, strict=False)
        sim.solver.rebuild_from_previous()  # the list, from the rows and histories carried
        wp.synchronize_device(sim.device)

    # -- observations of the whole batch ------------------------------------------------------
    @contextlib.contextmanager
    def caching(self):
        """Within it, each observation of the whole batch is made once a step and shared by
        the members' reads (nothing may change the batch but its steps meanwhile)."""
        self._cache = {}
        try:
            yield self
        finally:
            self._cache = None

    def observed(self, what):
        """'disks', 'contacts', 'bonds' or 'walls' of the whole batch now."""
        sim = self.sim
        read = {"disks": sim.state, "contacts": sim.contact_state, "bonds": sim.bond_state,
                "walls": sim.wall_state}[what]
        if self._cache is None:
            return read()
        if self._cache.get("step") != sim.step_count:
            self._cache = {"step": sim.step_count}
        if what not in self._cache:
            self._cache[what] = read()
        return self._cache[what]

    def member_of(self, disk):
        """(member, its own disk number) of the batch's disk ``disk``."""
        member = int(np.searchsorted(self.starts, disk, side="right")) - 1
        return member, int(disk - self.starts[member])

    def run(self, steps, progress=None):
        """Advance every member ``steps`` steps; a non-finite state names its member."""
        try:
            self.sim.run(steps, progress=progress)
        except NonFiniteStateError as error:
            member, disk = self.member_of(error.disk)
            error.member = member
            error.args = (f"member {member}, its disk {disk} (below, the batch's disk numbers): {error.args[0]}",)
            raise
        return self


class MemberView:
    """Member ``index`` of a Batch, read like the Simulation it came from (the calls the
    biaxial shear and its outputs make): its disks, walls (0 ... 3), contacts and bonds in
    its own numbering; wall controls go to its walls of the batch."""

    def __init__(self, batch, index, source):
        self.batch, self.index = batch, index
        self.scene = source.scene  # its disks at the start of its own Simulation (the frames' reference)
        self.start, self.stop = int(batch.starts[index]), int(batch.starts[index + 1])
        self.bond_start, self.bond_stop = int(batch.bond_starts[index]), int(batch.bond_starts[index + 1])
        self.critical_dt = source.critical_dt
        self.device = batch.sim.device
        bm = batch.sim.model
        self.model = SimpleNamespace(bond_count=self.bond_stop - self.bond_start, wall_count=WALLS,
                                     has_rolling=bm.has_rolling, particle_count=self.stop - self.start,
                                     precision=batch.sim.features["precision"])
        self.writers = []

    def add_writer(self, writer):
        """Attach a writer of the events its caller emits on the member ('record',
        'stage_start', 'stage_end'); it writes through the member (no output folder)."""
        if writer.kind != "callable" or writer.trigger.next_step(self.step_count) is not None:
            raise ValueError("a member of a batch runs callable writers at the events emitted on it, not on "
                             "steps or into files: attach step writers to batch.sim")
        self.writers.append(writer)
        return writer

    def emit(self, event):
        """Run the member's writers whose trigger fires at ``event`` (as Simulation.emit)."""
        fire(self.writers, self, event)

    def __getattr__(self, name):
        # only called for what a member lacks: say what to use instead
        raise AttributeError(f"a member of a batch has no {name!r}: step, set dt, damping or checkpoint the batch "
                             "(batch.run, batch.sim), or read the member (state, wall_state, contact_state, "
                             "bond_state, kinetic_energy, unbalanced_force_ratio)")

    dt = property(lambda self: self.batch.sim.dt)
    step_count = property(lambda self: self.batch.sim.step_count)
    time = property(lambda self: self.batch.sim.time)
    local_damping = property(lambda self: self.batch.sim.local_damping)

    def _wall(self, wall):
        if isinstance(wall, bool) or not isinstance(wall, (int, np.integer)) or not 0 <= wall < WALLS:
            raise ValueError(f"wall = {wall!r}: a member has walls 0 ... {WALLS - 1} (left, right, bottom, top)")
        return WALLS * self.index + int(wall)

    def set_wall_velocity(self, wall, speed, ramp_time=0.0):
        self.batch.sim.set_wall_velocity(self._wall(wall), speed, ramp_time)

    def set_wall_servo(self, wall, stress):
        self.batch.sim.set_wall_servo(self._wall(wall), stress)

    def state(self):
        d = self.batch.observed("disks")
        part = slice(self.start, self.stop)
        return SimpleNamespace(**{name: value[part] for name, value in vars(d).items()})

    def wall_state(self):
        w = self.batch.observed("walls")
        part = slice(WALLS * self.index, WALLS * (self.index + 1))
        return SimpleNamespace(**{name: value[part] for name, value in vars(w).items()})

    def contact_state(self):
        c = self.batch.observed("contacts")
        mine = (c.pairs[:, 0] >= self.start) & (c.pairs[:, 0] < self.stop)
        return SimpleNamespace(pairs=c.pairs[mine] - self.start, normal_force=c.normal_force[mine],
                               shear_force=c.shear_force[mine], rolling_moment=c.rolling_moment[mine])

    def bond_state(self):
        b = self.batch.observed("bonds")
        part = slice(self.bond_start, self.bond_stop)
        view = SimpleNamespace(**{name: value[part] for name, value in vars(b).items()})
        view.pairs = view.pairs - self.start
        return view

    def kinetic_energy(self):
        return kinetic_energy(self.state(), self.scene.mass, self.scene.inertia)

    def unbalanced_force_ratio(self, contacts=None):
        contacts = self.contact_state() if contacts is None else contacts
        bonds = self.bond_state() if self.model.bond_count else None
        return force_ratio(self.state(), self.local_damping, contacts, bonds)
