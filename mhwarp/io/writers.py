"""Writers run on triggers (mhwarp.io.triggers): the VTK series, the results file and
checkpoints of a Simulation, or any callable of the simulation. Writers are registered with
the Simulation (``add_writer``), which fires them at one place, ``Simulation.emit``: after
each chunk of steps ('step'; the run stops exactly at their periodic steps) and at the
events its caller emits (``sim.emit('record')``, 'stage_start', 'stage_end').

A writer saves itself (``state_dict``: its kind, settings and its trigger's state);
``writer_from_state_dict`` makes the VTK, results and checkpoint writers anew (a
checkpoint restores them, resuming their files); a plain callable's action is code, so
its state loads into the Writer that code makes again (``load_state_dict``)."""

from __future__ import annotations

import numpy as np

from ..kernels import BREAK_MODE_NAMES
from .results import Results, box_edges, provenance, snapshot
from .triggers import Periodic, trigger_from_state_dict
from .vtk import VTKSeries


def fire(writers, sim, event):
    """Run each of ``writers`` whose trigger fires at ``event`` ('step', 'record',
    'stage_start', 'stage_end', ...) on ``sim``; writers that save the simulation
    (``saves_state``) after the others, so that a checkpoint holds every trigger's count
    of its step whatever the order the writers were added in."""
    for last in (False, True):
        for writer in writers:
            if writer.saves_state == last and writer.trigger.fires(sim, event):
                writer.write(sim)


class Writer:
    """``action(sim)`` whenever ``trigger`` fires."""

    kind = "callable"
    restorable = False  # made anew from its state dict (a checkpoint's writers)
    saves_state = False  # writes a checkpoint (run after the other writers of an event)

    def __init__(self, trigger, action=None):
        self.trigger = trigger
        self.action = action

    def open(self, sim, resume=False):
        """Called once when attached to ``sim`` (files are opened here)."""

    def write(self, sim):
        self.action(sim)

    def close(self, sim, status):
        """Called when the run ends (``status``: 'complete' or why not)."""

    def state_dict(self):
        """Its kind, settings and trigger's state (JSON-ready); a writer a checkpoint
        restores needs a trigger made anew from its state (a named Increment quantity)."""
        if self.restorable and not self.trigger.restorable:
            raise ValueError(f"a {self.kind} writer is restored from checkpoints, its trigger "
                             f"({type(self.trigger).__name__}) is not: give Increment a named quantity "
                             "(an attribute of the Simulation, e.g. 'time') instead of a callable")
        return {"kind": self.kind, "trigger": self.trigger.state_dict()}

    def load_state_dict(self, state):
        if not isinstance(state, dict) or state.get("kind") != self.kind:
            raise ValueError(f"a {self.kind} writer cannot load the state of {state!r}")
        self.trigger.load_state_dict(state["trigger"])


class VTKWriter(Writer):
    """Disk, bond, contact, break and wall frames into the simulation's output folder
    (mhwarp.io.vtk)."""

    kind = "vtk"
    restorable = True

    def __init__(self, trigger, vtk_format="pvd"):
        super().__init__(trigger)
        self.vtk_format = vtk_format

    def open(self, sim, resume=False):
        self.series = VTKSeries(sim.output_dir, self.vtk_format, resume=resume, precision=sim.scene.precision)
        if not resume:
            self.write(sim)

    def write(self, sim):
        self.series.write_sim(sim)  # displacement and rotation since the simulation's scene

    def state_dict(self):
        return dict(super().state_dict(), vtk_format=self.vtk_format)


class ResultsWriter(Writer):
    """Energies, wall and bond counts into ``output_dir/run.h5`` (mhwarp.io.results)."""

    kind = "results"
    restorable = True

    def open(self, sim, resume=False):
        parameters = dict(sim.parameters, **sim.scene_parameters(), dt=sim.dt, critical_dt=sim.critical_dt,
                          skin=sim.skin, rebuild=sim.solver.rebuild_policy)
        units = {"wall_stiffness": sim.scene.contact.wall_stiffness_parameter.unit}  # the normal law's
        self.results = Results(sim.output_dir / "run.h5", parameters,
                               provenance(str(sim.device), sim.seed, device_name=sim.device.name), resume=resume,
                               units=units)
        if not resume:
            self.write(sim)

    def write(self, sim):
        r = self.results
        step, t = sim.step_count, sim.time
        walls, bonds = sim.wall_state(), sim.bond_state()
        r.record("kinetic_energy", step, t, sim.kinetic_energy(), "J/m")
        if len(walls.force):
            r.record("wall_force", step, t, walls.force, "N/m")
            r.record("wall_position", step, t, walls.position, "m")
        if len(bonds.pairs):
            r.record("intact_bonds", step, t, np.count_nonzero(bonds.intact), "1")
            modes = range(1, len(BREAK_MODE_NAMES))  # the break modes (0: intact)
            r.record("broken_bonds_by_mode", step, t, [np.count_nonzero(bonds.break_mode == k) for k in modes],
                     f"1 ({', '.join(BREAK_MODE_NAMES[1:])})")
            r.set_breaks(bonds)
        # the disks at the start (the scene) and now, as H5MD particles
        scene = sim.scene
        start = {"step": 0, "time": 0.0, "position": scene.position, "velocity": scene.velocity,
                 "angle": scene.angle, "angular_velocity": scene.angular_velocity}
        now = snapshot(sim)
        if "edges" in now.frame:
            start["edges"] = box_edges(scene.walls.normal, scene.walls.position)
        r.set_particles([start] if step == 0 else [start, now.frame], scene.radius, scene.mass)
        r.flush()

    def close(self, sim, status):
        self.results.flush(status=status)


class CheckpointWriter(Writer):
    """An atomic checkpoint ``output_dir/checkpoint.h5`` (mhwarp.io.checkpoint)."""

    kind = "checkpoint"
    restorable = True
    saves_state = True

    def write(self, sim):
        sim.save_checkpoint()


def writer_from_state_dict(state):
    """A new VTK, results or checkpoint writer of ``state`` (a Writer.state_dict)."""
    kind = state.get("kind") if isinstance(state, dict) else None
    if kind not in ("vtk", "results", "checkpoint"):
        raise ValueError(f"writer {state!r} is not made from a state dict (kinds: vtk, results, checkpoint)")
    trigger = trigger_from_state_dict(state["trigger"])
    if kind == "vtk":
        return VTKWriter(trigger, state.get("vtk_format", "pvd"))
    return ResultsWriter(trigger) if kind == "results" else CheckpointWriter(trigger)


def standard_writers(every=1000, checkpoint_every=None, vtk_format="pvd"):
    """VTK frames and results records every ``every`` steps, and checkpoints every
    ``checkpoint_every`` steps (None: none)."""
    writers = [VTKWriter(Periodic(every), vtk_format), ResultsWriter(Periodic(every))]
    if checkpoint_every:
        writers.append(CheckpointWriter(Periodic(checkpoint_every)))
    return writers
