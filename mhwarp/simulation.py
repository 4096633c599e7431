"""Simulation: a thin facade that wires the engine together for one scene on one device.

- ``model`` (mhwarp.engine.model.Model): what the scene fixes; never changed.
- ``state_data`` (State): what the steps change.
- ``control`` (mhwarp.engine.control.Control): what the user changes between steps
  (contact law, damping, dt and the accumulated time, wall targets, loads).
- ``solver`` (mhwarp.engine.solver.Solver): kernel choice, launches, graphs, list growth.
- ``observe`` (mhwarp.engine.observe.Observer): read-only state, energies, contacts.
- ``writers`` (mhwarp.io.writers): outputs run on triggers, fired at one place (``emit``).

Each owner saves and restores itself (``state_dict`` / ``load_state_dict``; the Model,
never changed, is made anew by ``Model.from_state_dict``); ``Simulation.state_dict`` is
theirs together with the run's settings and step, what checkpoints (mhwarp.io.checkpoint)
and batches (mhwarp.batch) use.
"""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import numbers
import sys
import time as _time
from pathlib import Path

import numpy as np
import warp as wp

from .arguments import check_arguments, check_time_step, scene_parameters
from .engine.control import Control
from .engine.model import Model
from .engine.observe import Observer
from .engine.solver import Solver, resolve_device
from .engine.state import State
from .engine.state_dict import StateDictError
from .engine.timestep import critical_time_step
from .errors import NonFiniteStateError
from .io import checkpoint
from .io.writers import fire, writer_from_state_dict
from .kernels import STATUS_REBUILDS
from .scene import Scene, Walls

__all__ = ["Simulation", "resolve_device"]


class Simulation:
    """Run a scene on a device.

    dt: time step [s] (default 0.5 of the critical step, mhwarp.engine.timestep); device:
    'cpu' or 'cuda:0'; skin: neighbour-list skin [m] (default 0.25 mean radius); rebuild:
    'skin' or 'always'; allow_unstable: accept dt above the critical step; graph_steps:
    steps per captured graph and per host check; specialize: False compiles every optional
    term in (to measure what specialisation saves); neighbor_capacity, cell_capacity:
    initial slots per disk and per hashed cell (both grow on overflow, nothing is dropped);
    max_initial_overlap: refuse a scene whose disks overlap by more than this fraction of
    the smaller radius; None accepts any overlap. half_pairs: None (default) evaluates each
    pair once on the CPU (threads run in disk order) and from both sides on a GPU; False on
    the CPU runs the GPU's way (what the tests use to check it without a GPU). threads: CPU
    threads for the steps, None (default) one, 0 the cores this process may use
    (``os.sched_getaffinity``), 1 one thread (the captured graph); any count gives the same
    bits (mhwarp.engine.threads); ignored on a GPU.
    Outputs: ``writers`` (mhwarp.io.writers, e.g. ``standard_writers(100, 600)``) into
    ``output_dir``; seed and parameters go to the results.
    """

    def __init__(self, scene, dt=None, device="cpu", skin=None, rebuild="skin", allow_unstable=False,
                 graph_steps=50, neighbor_capacity=12, cell_capacity=8, use_graph=True, max_initial_overlap=0.5,
                 specialize=True, output_dir=None, writers=None, seed=None, parameters=None, half_pairs=None,
                 threads=None, _model_state=None):
        if scene.walls is not None and getattr(scene.walls, "stiffness_default", False):
            # walls of no given stiffness: the normal law's default (the scene itself is left as it is)
            scene = copy.copy(scene)
            scene.walls = scene.walls.with_stiffness(scene.contact.wall_stiffness_parameter.default)
        check_arguments(scene, dt=dt, skin=skin, rebuild=rebuild, allow_unstable=allow_unstable,
                        graph_steps=graph_steps, neighbor_capacity=neighbor_capacity, cell_capacity=cell_capacity,
                        use_graph=use_graph, max_initial_overlap=max_initial_overlap, specialize=specialize,
                        seed=seed, parameters=parameters)
        self.scene = scene
        self.device = resolve_device(device)
        critical_dt, reason = critical_time_step(scene)
        if _model_state is None:
            self.model = Model(scene, self.device, generic=not specialize, half_pairs=half_pairs)
        else:  # (from_state_dict)
            try:
                self.model = Model.from_state_dict(_model_state, scene, self.device, generic=not specialize,
                                                   half_pairs=half_pairs)
            except StateDictError as error:
                raise error.within("model") from None
        self.state_data = State(self.model, scene, int(neighbor_capacity))
        self.control = Control(self.model, scene, 0.5 * critical_dt if dt is None else dt, critical_dt, reason,
                               allow_unstable)
        self.solver = Solver(self.model, self.state_data, self.control, scene,
                             skin=float(0.25 * np.mean(scene.radius) if skin is None else skin), rebuild=rebuild,
                             use_graph=use_graph, cell_capacity=cell_capacity,
                             max_initial_overlap=max_initial_overlap, threads=threads)
        self.observe = Observer(self.solver, scene.radius, scene.mass, scene.inertia,
                                None if scene.bonds is None else scene.bonds.formation)
        self.graph_steps = int(graph_steps)
        if self.graph_steps < 1:
            raise ValueError(f"graph_steps = {graph_steps} must be >= 1")
        self.seed = seed
        self.parameters = dict(parameters or {})
        self.checkpoint_extra = {}  # caller data stored with each checkpoint
        self.step_count = 0
        self._state_set = False  # set_state since the last run: checked before its first step
        self.solver.prime()
        self.solver.check_initial_overlaps(scene.position, scene.radius)
        self.output_dir = None if output_dir is None else Path(output_dir)
        self.writers = []
        for writer in writers or []:
            self.add_writer(writer)

    # -- the facade's read-only views ---------------------------------------------------------
    dt = property(lambda self: self.control.dt, doc="Time step [s].")
    critical_dt = property(lambda self: self.control.critical_dt, doc="Critical step [s] (mhwarp.engine.timestep).")
    critical_dt_reason = property(lambda self: self.control.critical_reason)
    allow_unstable = property(lambda self: self.control.allow_unstable)
    local_damping = property(lambda self: self.control.local_damping, doc="Cundall alpha in force.")
    contact = property(lambda self: self.control.contact, doc="The contact law in force (ContactLaw).")
    skin = property(lambda self: self.solver.skin)
    features = property(lambda self: self.solver.features, doc="What the compiled kernels include.")
    neighbor_capacity = property(lambda self: self.state_data.capacity)
    threads = property(lambda self: self.solver.threads, doc="CPU threads that run the steps (1 on a GPU).")

    @property
    def time(self) -> float:
        """Simulated time [s], accumulated over every change of dt."""
        return self.control.time_at(self.step_count)

    @property
    def rebuild_count(self) -> int:
        return int(self.solver.status()[STATUS_REBUILDS])

    @property
    def settings(self):
        """The arguments it was made with that a restored run keeps (JSON-ready)."""
        return {"dt": self.dt, "allow_unstable": self.allow_unstable, "device": str(self.device), "skin": self.skin,
                "rebuild": self.solver.rebuild_policy, "graph_steps": self.graph_steps,
                "output_dir": None if self.output_dir is None else str(self.output_dir),
                "seed": self.seed, "parameters": self.parameters,
                # the both-sided evaluation on the CPU is the one choice to keep
                "half_pairs": False if self.device.is_cpu and not self.model.half_pairs else None}

    # -- saving and restoring ---------------------------------------------------------------------
    OWNERS = ("model", "state", "control", "solver")  # the state dict's entries of the owners

    def state_dict(self):
        """What a run is restored from, with the scene it was made from
        (Simulation.from_state_dict): ``settings``, ``step_count``, each owner's state dict
        (``model``, ``state``, ``control``, ``solver``: numpy arrays and plain values) and
        ``writers``: those a checkpoint makes anew (VTK, results, checkpoints; a plain
        callable's action is code: its state is its own Writer.state_dict)."""
        solver = self.solver.state_dict()  # first: the wall sums the State then holds are current
        return {"settings": self.settings, "step_count": self.step_count, "model": self.model.state_dict(),
                "state": self.state_data.state_dict(), "control": self.control.state_dict(), "solver": solver,
                "writers": [w.state_dict() for w in self.writers if w.restorable]}

    def load_state_dict(self, state, strict=True):
        """Restore ``state`` (a Simulation.state_dict of this scene; ``strict=False``: the
        entries it holds, as a batch sets its members' state): the State, Control and
        Solver load theirs, the Model must equal its own, the step count is set and the
        restorable writers attached (as many, of the same kinds) load their triggers'
        state. StateDictError names a wrong entry by its path ('/state/position')."""
        for group, owner in (("model", None), ("state", self.state_data), ("control", self.control),
                             ("solver", self.solver)):
            if group not in state:
                if strict:
                    raise StateDictError(f"/{group}", "is missing")
                continue
            try:
                if owner is None:
                    self.model.check_state_dict(state[group])  # (a Model never changes)
                else:
                    owner.load_state_dict(state[group], strict=strict)
            except StateDictError as error:
                raise error.within(group) from None
        if "step_count" in state or strict:
            step = state.get("step_count")
            if isinstance(step, bool) or not isinstance(step, numbers.Integral) or step < 0:
                raise StateDictError("step_count", f"= {step!r} is not a count of steps")
            self.step_count = int(step)
        restorable = [w for w in self.writers if w.restorable]
        if restorable and "writers" in state:
            saved = state["writers"]
            if [w.kind for w in restorable] != [d.get("kind") for d in saved]:
                raise StateDictError("writers", f"{[d.get('kind') for d in saved]} are not the writers attached "
                                     f"{[w.kind for w in restorable]}")
            for writer, part in zip(restorable, saved):
                writer.load_state_dict(part)

    @classmethod
    def from_state_dict(cls, state, scene, device=None, half_pairs=None, threads=None, output_dir=None):
        """The Simulation of ``state`` (a Simulation.state_dict) and ``scene``, the scene it
        was made from (in another precision: the state rounded or widened into it): bitwise
        the saved one, under its contact law and damping in force. Its writers are made
        anew into ``output_dir``, continuing their files (None: without writers).
        ``device``, ``half_pairs``, ``threads``: as for a new Simulation (default: the
        saved device and pair evaluation)."""
        settings, control = state["settings"], state["control"]
        stored_half_pairs = settings.get("half_pairs")
        if stored_half_pairs not in (None, False):  # only the CPU's both-sided evaluation is a choice kept
            raise StateDictError("settings half_pairs", f"= {stored_half_pairs!r} (None or false)")
        scene = copy.copy(scene)  # the law and damping in force when it was saved
        scene.contact = type(scene.contact).from_dict(control["contact"])
        scene.local_damping = float(control["local_damping"])
        capacity = state["state"].get("capacity")
        sim = cls(scene, dt=settings["dt"], device=device or settings["device"], skin=settings["skin"],
                  rebuild=settings["rebuild"], allow_unstable=bool(settings.get("allow_unstable")),
                  graph_steps=settings["graph_steps"], neighbor_capacity=12 if capacity is None else int(capacity),
                  seed=settings["seed"], parameters=settings["parameters"],
                  half_pairs=stored_half_pairs if half_pairs is None else half_pairs, threads=threads,
                  output_dir=output_dir, _model_state=state["model"])
        sim.load_state_dict(state)
        if output_dir is not None:
            for part in state.get("writers", []):
                sim.add_writer(writer_from_state_dict(part), resume=True)
        return sim

    def scene_parameters(self):
        return scene_parameters(self.scene, self.contact)

    # -- outputs ------------------------------------------------------------------------------
    def add_writer(self, writer, resume=False):
        """Attach a writer (mhwarp.io.writers); it runs whenever its trigger fires."""
        if self.output_dir is None and writer.kind != "callable":
            raise ValueError(f"a {writer.kind} writer needs an output_dir")
        if self.output_dir is not None:
            self.output_dir.mkdir(parents=True, exist_ok=True)
        writer.open(self, resume=resume)
        self.writers.append(writer)
        return writer

    def remove_writer(self, writer):
        """Detach ``writer`` (its files stay as they are: close them with writer.close)."""
        self.writers.remove(writer)

    @contextlib.contextmanager
    def attached(self, writers):
        """Within it, ``writers`` are attached too (e.g. what a pipeline writes at the end
        of each stage, whose Simulation the next stage may continue)."""
        writers = [self.add_writer(w) for w in writers]
        try:
            yield writers
        finally:
            for writer in writers:
                self.remove_writer(writer)

    def emit(self, event):
        """Run the writers whose trigger fires at ``event`` ('step' after each chunk of
        steps, 'record', 'stage_start', 'stage_end'): the one place writers are fired."""
        fire(self.writers, self, event)

    def save_checkpoint(self, path=None, extra=None):
        """Write the full state atomically to ``path`` (default output_dir/checkpoint.h5)."""
        if path is None:
            if self.output_dir is None:
                raise ValueError("save_checkpoint needs a path or an output_dir")
            path = self.output_dir / "checkpoint.h5"
        return checkpoint.save(self, path, extra=dict(self.checkpoint_extra, **(extra or {})))

    @classmethod
    def from_checkpoint(cls, path, device=None, precision=None, half_pairs=None, threads=None):
        """Restore a Simulation from a checkpoint; its outputs continue in the same folder.
        ``precision``: continue in another precision (the state is converted); ``half_pairs``,
        ``threads``: as for a new Simulation (a checkpoint does not depend on the threads)."""
        sim, extra = checkpoint.load(path, cls, device=device, precision=precision, half_pairs=half_pairs,
                                     threads=threads)
        sim.checkpoint_extra = extra
        return sim

    def close(self, status="complete"):
        """End the writers' files with their final status."""
        for writer in self.writers:
            writer.close(self, status)

    # -- control (delegated) -------------------------------------------------------------------
    def set_local_damping(self, alpha):
        """Cundall's local damping alpha for the next steps (0 turns it off, compiled out)."""
        self.control.set_local_damping(alpha)

    def set_friction(self, friction):
        """Coulomb friction of the disk-disk contacts for the next steps (the tangential
        history is kept; a contact above the new cap slips at its next step)."""
        self.control.set_friction(friction)

    def set_contact(self, contact, allow_unstable=False):
        """Another ContactLaw with the same history slots for the next steps (its stable
        step is checked against dt)."""
        self.control.set_contact(contact, allow_unstable)

    def set_dt(self, dt, allow_unstable=False):
        """Change the time step [s] (checked against the critical step like at creation);
        the simulated time reached so far is kept."""
        check_time_step("dt", dt)
        self.control.set_dt(dt, self.step_count, allow_unstable)

    def set_wall_velocity(self, wall, speed, ramp_time=0.0):
        """Drive ``wall`` at ``speed`` [m/s] along its inward normal from now on; with
        ``ramp_time`` [s] > 0 the wall starts from rest and reaches the speed along a
        smoothstep 3 p^2 - 2 p^3 of p = elapsed / ramp_time (travelling half of
        speed * ramp_time meanwhile)."""
        self.control.set_wall_velocity(self.state_data, wall, speed, ramp_time)

    def set_wall_servo(self, wall, stress):
        """Servo ``wall`` toward the compressive ``stress`` [Pa] from now on."""
        self.control.set_wall_servo(wall, stress)

    def set_external_load(self, force=None, torque=None):
        """Change the constant external loads: force (N, 2) [N/m], torque (N,) [N m/m]. The
        scene must have been built with an external load (Scene(external_force=...))."""
        self.control.set_external_load(force, torque)

    def set_state(self, position=None, velocity=None, angular_velocity=None):
        """Overwrite part of the disk state (numpy arrays), then rebuild and re-evaluate forces."""
        s = self.state_data
        for name, value in (("position", position), ("velocity", velocity),
                            ("angular_velocity", angular_velocity)):
            if value is not None:
                getattr(s, name).assign(wp.array(np.asarray(value), dtype=getattr(s, name).dtype,
                                                 device=self.device))
        self.solver.clear_non_finite()  # the new state is judged afresh by the evaluation below
        self.solver.prime()
        self._state_set = True

    def rebuild_neighbors(self):
        """Rebuild the neighbour list now (contact histories carried over)."""
        self.solver.rebuild()
        self.solver.build_until_fits()

    def carry_contacts_from(self, other):
        """Take over the neighbour list and contact histories of ``other`` (same disks), then
        rebuild, so that a following stage continues every unbonded contact exactly."""
        self.solver.carry_contacts_from(other.solver)

    def scene_now(self, bonds=None):
        """A Scene of the current disk and wall state and contact law (for a following
        stage), with ``bonds``: new ones (formed at the positions now), or this
        simulation's own (``self.scene.bonds``), which keep their rest lengths (the
        distances they formed at, not the ones now)."""
        if self.model.batched:
            raise ValueError("scene_now of a batch would join its members into one specimen: take each "
                             "member's state through batch.members instead")
        st, old = self.state(), self.scene
        c = self.control
        scene = Scene(position=st.position, radius=old.radius, density=old.density, velocity=st.velocity,
                      angular_velocity=st.angular_velocity, angle=st.angle, precision=old.precision,
                      gravity=tuple(old.gravity), local_damping=c.local_damping,
                      external_force=c.external_force.numpy() if old.has_external_load else None,
                      external_torque=c.external_torque.numpy() if old.has_external_load else None)
        scene.contact = c.contact
        if old.walls is not None:
            ws = self.wall_state()
            walls = Walls(normal=old.walls.normal, position=ws.position, stiffness=old.walls.stiffness,
                          friction=old.walls.friction)
            walls.length_walls = old.walls.length_walls.copy()
            walls.fixed_length = old.walls.fixed_length.copy()
            walls.mode = c.wall_mode.numpy().copy()
            walls.target_stress = c.wall_target_stress.numpy().astype(np.float64)
            walls.velocity = ws.velocity
            walls.target_velocity = c.wall_target_velocity.numpy().astype(np.float64)
            walls.ramp = self.state_data.wall_ramp.numpy().astype(np.float64)
            walls.ramp_rate = c.wall_ramp_rate.numpy().astype(np.float64)
            walls.servo_relaxation, walls.servo_max_speed = old.walls.servo_relaxation, old.walls.servo_max_speed
            scene.walls = walls
        if bonds is not None and bonds is self.scene.bonds:
            rest = self.model.bond_rest_length.numpy().astype(np.float64)
            bonds = dataclasses.replace(bonds, rest_length=rest)
        scene.bonds = bonds
        return scene

    # -- the time loop --------------------------------------------------------------------------
    def _raise_if_non_finite(self, status):
        bad = self.solver.bad_step(status)
        if bad is not None:
            error = NonFiniteStateError(bad[0], bad[1], self.control.time_at(bad[0]), bad[2], self.step_count)
            self.close(status=f"failed: {error}")
            raise error

    def run(self, steps, progress=None):
        """Advance ``steps`` steps, running the writers whose triggers fire. ``progress``:
        None (a line on stderr for long runs at a terminal), True or False."""
        if isinstance(steps, bool) or not isinstance(steps, numbers.Integral) or steps < 0:
            raise ValueError(f"steps = {str(steps)[:40]!r} is not a whole number of steps >= 0: give an int, "
                             "e.g. 1000")
        steps = int(steps)
        if progress is not None and not isinstance(progress, (bool, np.bool_)):
            raise ValueError(f"progress = {str(progress)[:40]!r}: give None, True or False")
        show = progress if progress is not None else steps >= 20 * self.graph_steps and sys.stderr.isatty()
        target = self.step_count + steps
        self.checkpoint_extra["target_step"] = target  # `mhwarp resume` finishes this run
        started = _time.perf_counter()
        if self._state_set:  # a state set from the host is judged before any step
            self._raise_if_non_finite(self.solver.status())
            self._state_set = False
        while self.step_count < target:
            chunk = min(target - self.step_count, self.graph_steps)
            for writer in self.writers:
                stop = writer.trigger.next_step(self.step_count)
                if stop is not None:
                    chunk = min(chunk, stop - self.step_count)
            status = self.solver.advance(chunk)
            self.step_count = self.solver.step_of(status)
            self._raise_if_non_finite(status)  # before any writer sees the state
            self.emit("step")
            if show:
                done = steps - (target - self.step_count)
                rate = done / max(_time.perf_counter() - started, 1e-9)
                sys.stderr.write(f"\r  step {done}/{steps}  {rate:,.0f} steps/s")
                if self.step_count >= target:
                    sys.stderr.write("\n")
        return self

    # -- observers (delegated) -------------------------------------------------------------------
    def state(self):
        """Numpy copies of the disk state: position (N,2) [m], velocity (N,2) [m/s], angle (N,)
        [rad], angular_velocity (N,) [rad/s], force (N,2) [N/m], torque (N,) [N m/m]."""
        return self.observe.disks()

    def kinetic_energy(self) -> float:
        return self.observe.kinetic_energy()

    def potential_energy(self) -> float:
        return self.observe.potential_energy()

    def bond_energy(self) -> float:
        return self.observe.bond_energy()

    def neighbor_pairs(self):
        return self.observe.neighbor_pairs()

    def neighbor_rows(self):
        """(index (N, capacity), count (N,), tangential history (N, capacity)) of the list."""
        index, count, history = self.observe.neighbor_rows()
        return index, count, history[:, :, 0]

    def contact_state(self):
        return self.observe.contacts()

    def unbalanced_force_ratio(self, contacts=None):
        return self.observe.unbalanced_force_ratio(contacts)

    def wall_state(self):
        return self.observe.walls()

    def bond_state(self):
        return self.observe.bonds()
