"""One specimen's shear, in parts a batch can drive (ShearRun), and what it records and
writes: the records of each step (measure, UNITS), the frames and checkpoints on
axial-strain triggers (writers), and the quasi-static check. The stage is Shear (shear.py);
BatchedShear (batched.py) drives several ShearRuns as one batch.

Sign conventions: stresses and strains compression positive; volumetric strain
eps_v = eps_a + eps_l > 0 is contraction, dilation is negative. SI units.
"""

from __future__ import annotations

import math
import shutil
import time

import numpy as np

from ...errors import StageError
from ...io.measures import neighbour_pairs
from ...io.results import read_particle_frame, snapshot, strain_at_steps
from ...io.triggers import AnyOf, Increment, OnEvent
from ...io.vtk import VTKSeries
from ...io.writers import Writer
from ...kernels import BREAK_MODE_NAMES
from ...progress import Progress
from .base import BOTTOM, LEFT, RIGHT, TOP, box_dimensions, compression_wave_speed, wall_stresses

BROKEN_LABELS = list(BREAK_MODE_NAMES[1:])  # tension, compression, shear, rolling
DENSE_RECORDS = 10  # record intervals at the start of the shear recorded ten times as often

UNITS = {"step": "1", "time": "s", "axial_strain": "1", "lateral_strain": "1", "volumetric_strain": "1",
         "sigma1": "Pa", "sigma3": "Pa", "q": "Pa", "p": "Pa", "kinetic_energy": "J/m",
         "unbalanced_force_ratio": "1", "inertial_number": "1", "coordination_contacts": "1",
         "coordination_bonds": "1", "coordination": "1", "width": "m", "height": "m", "intact_bonds": "1",
         **{f"broken_{label}": "1" for label in BROKEN_LABELS}}


def mean_coordination(count, contacts, bonds=None):
    """Mean coordination numbers of ``count`` disks (docs/outputs.md): ``coordination_contacts``
    = 2 C / N over the C touching disk-disk contacts (wall contacts not counted),
    ``coordination_bonds`` = 2 B / N over the B intact bonds, ``coordination`` = 2 P / N over
    the P pairs that touch or are bonded, each pair once (a bonded pair that also touches
    counts once: the mean degree of a planar graph, below 6 by Euler's formula)."""
    touching = len(contacts.pairs) if contacts is not None else 0
    intact = int(np.count_nonzero(bonds.intact)) if bonds is not None and len(bonds.pairs) else 0
    pairs = len(neighbour_pairs(count, contacts, bonds))
    return {"coordination_contacts": 2 * touching / count, "coordination_bonds": 2 * intact / count,
            "coordination": 2 * pairs / count}


def writers(pipeline, stage, progress, checkpoints=True):
    """VTK frames every ``frame_every_strain`` of axial strain and at the start and the
    end of the shear ('stage_start', 'stage_end'), checkpoints (with the results file)
    every ``checkpoint_every_strain`` (``checkpoints=False``: the results file alone, for
    a member of a batch; ``stage`` names the checkpoints): writers on strain triggers and events. A resumed
    shear continues its series; a shear that starts replaces an older one. The disks at
    the start of the shear (the reference of the frames' displacement and rotation) are
    kept in results.h5 and read back on resume."""
    c = pipeline.config
    fresh = "last_checkpoint" not in progress and "last_frame" not in progress
    if fresh:
        pipeline.state.shear_start = None
    else:  # the start of this shear, as results.h5 keeps it
        start = read_particle_frame(pipeline.output_dir / "results.h5", 0)
        ok = start is not None and start["step"] == pipeline.summary.get("shear_start_step", progress["start_step"])
        pipeline.state.shear_start = start if ok else None
    pipeline.state.shear_end = None

    def strain(sim):
        return pipeline.records["axial_strain"][-1]

    def start_snapshot(sim):
        pipeline.state.shear_start = snapshot(sim).frame

    def end_snapshot(sim):
        pipeline.state.shear_end = snapshot(sim)

    def fields(sim):
        width, height = box_dimensions(sim)
        lateral, axial = wall_stresses(sim)
        eps_a = (progress["height0"] - height) / progress["height0"]
        eps_l = (progress["width0"] - width) / progress["width0"]
        return {"axial_strain": eps_a, "lateral_strain": eps_l, "volumetric_strain": eps_a + eps_l,
                "sigma1": axial, "sigma3": lateral, "q": axial - lateral, "p": 0.5 * (axial + lateral),
                "width": width, "height": height}

    def frame(sim):
        progress["last_frame"] = frames.trigger.triggers[0].last
        if progress.get("last_frame_step") == sim.step_count:
            return  # the end of the shear fell on a frame already written
        progress["last_frame_step"] = sim.step_count
        start = pipeline.state.shear_start
        reference = None if start is None else (start["position"], start["angle"])
        break_strain = None
        if sim.model.bond_count:
            break_strain = strain_at_steps(sim.bond_state().break_step, pipeline.records,
                                           pipeline.summary.get("shear_start_step", progress["start_step"]))
        series.write_sim(sim, reference=reference, fields=fields(sim), units=UNITS, break_strain=break_strain)

    def checkpoint(sim):
        progress["last_checkpoint"] = every.trigger.last
        progress["last_frame"] = frames.trigger.triggers[0].last
        if checkpoints:
            pipeline.checkpoint(sim, stage.name, progress)
        pipeline.state.shear_end = snapshot(sim)  # the disks of results.h5: at the start and now
        pipeline.write_results(status="running")

    every = Writer(Increment(strain, c.checkpoint_every_strain, progress.get("last_checkpoint", 0)), checkpoint)
    frames = Writer(AnyOf(Increment(strain, c.frame_every_strain, progress.get("last_frame", 0 if fresh else None)),
                          OnEvent("stage_start", "stage_end")), frame)
    snapshots = [Writer(OnEvent("stage_start"), start_snapshot), Writer(OnEvent("stage_end"), end_snapshot)]
    if not c.output_vtk:
        return [*snapshots, every]
    folder = pipeline.output_dir / "vtk"
    if fresh and folder.exists():
        shutil.rmtree(folder)
    series = VTKSeries(folder, resume=(folder / "particles.pvd").exists(), precision=c.precision)
    return [snapshots[0], frames, every, snapshots[1]]

def quasi_static(records, config, speed, wave_speed):
    """What tells a quasi-static shear: the unbalanced force ratio once the walls are at
    speed (mean and largest), and the wall speed against the compression wave speed."""
    strain = np.asarray(records.get("axial_strain", []))
    ratio = np.asarray(records.get("unbalanced_force_ratio", []))
    after = ratio[strain >= 0.5 * config.shear_ramp_strain]  # the walls are at speed
    if len(after) == 0:
        after = ratio
    return {"unbalanced_force_ratio_mean": float(np.mean(after)) if len(after) else float("nan"),
            "unbalanced_force_ratio_max": float(np.max(after)) if len(after) else float("nan"),
            "wall_speed": speed, "wave_speed": wave_speed, "wall_speed_over_wave_speed": speed / wave_speed}

def measure(sim, width0, height0, inertial):
    width, height = box_dimensions(sim)
    lateral, axial = wall_stresses(sim)
    eps_a = (height0 - height) / height0
    eps_l = (width0 - width) / width0
    contacts = sim.contact_state()
    n = len(sim.scene.radius)
    bonds = sim.bond_state() if sim.model.bond_count else None
    row = {"step": sim.step_count, "time": sim.time, "axial_strain": eps_a, "lateral_strain": eps_l,
           "volumetric_strain": eps_a + eps_l, "sigma1": axial, "sigma3": lateral, "q": axial - lateral,
           "p": 0.5 * (axial + lateral), "kinetic_energy": sim.kinetic_energy(),
           "unbalanced_force_ratio": sim.unbalanced_force_ratio(contacts), "inertial_number": inertial,
           "width": width, "height": height, **mean_coordination(n, contacts, bonds)}
    if bonds is not None:
        b = bonds
        row["intact_bonds"] = float(np.count_nonzero(b.intact))
        for mode, label in enumerate(BROKEN_LABELS, start=1):
            row[f"broken_{label}"] = float(np.count_nonzero(b.break_mode == mode))
    else:
        row["intact_bonds"] = 0.0
        for label in BROKEN_LABELS:
            row[f"broken_{label}"] = 0.0
    return row


class ShearRun:
    """One specimen's shear (Shear's loop, in parts a batch can drive): started from
    ``sim`` (a Simulation, or a member of a mhwarp.batch.Batch) or from its ``resume``
    state; ``next_chunk()`` steps to the next record, ``record()`` after them, ``finish()``
    at the final strain. ``batched``: the batch has set dt and damping for all members, and
    a member has no checkpoint of its own. ``stage``: the Stage it runs (its name labels
    the checkpoints and log lines, its ``report`` is the summary's key)."""

    def __init__(self, pipeline, sim, resume=None, batched=False, *, stage):
        c = pipeline.config
        self.pipeline, self.sim, self.config, self.stage = pipeline, sim, c, stage
        self.started = time.perf_counter()
        progress = resume
        if resume is not None and pipeline.records.get("axial_strain") and "coordination" not in pipeline.records:
            # records of a shear checkpointed before the coordination fix (coordination_contacts
            # counted bonded contacts twice): a resumed series would mix the two meanings
            raise StageError("this shear was checkpointed by an older mhwarp, whose records mean other things "
                             "(coordination_contacts counted bonded contacts twice): rerun the shear from the "
                             "stage checkpoint before it (mhwarp resume <run>/checkpoints/bond.h5, or "
                             "consolidate.h5 without bonds)")
        if progress is None:
            width0, height0 = box_dimensions(sim)
            progress = {"width0": width0, "height0": height0, "start_step": sim.step_count}
            if not batched:
                sim.set_dt(c.shear_dt_fraction * sim.critical_dt)
                if c.shear_local_damping is not None:
                    sim.set_local_damping(c.shear_local_damping)
        self.progress = progress
        self.speed = 0.5 * c.strain_rate * progress["height0"]
        mean_diameter = float(np.mean(2 * sim.scene.radius))
        # of the specimen's own disks (the config refused a rate above max_inertial_number)
        self.inertial = c.inertial_number(mean_diameter)
        if "ramp_step" not in progress:
            # the driven walls start from rest and reach their speed over shear_ramp_strain
            # (half that strain is applied meanwhile); a resumed run keeps its walls' state
            ramp_time = c.shear_ramp_strain / c.strain_rate
            sim.set_wall_velocity(BOTTOM, self.speed, ramp_time=ramp_time)
            sim.set_wall_velocity(TOP, self.speed, ramp_time=ramp_time)
            sim.set_wall_servo(LEFT, c.confining_stress)
            sim.set_wall_servo(RIGHT, c.confining_stress)
            progress["ramp_step"] = sim.step_count
            pipeline.summary["shear_start_step"] = sim.step_count
        self.wave_speed = compression_wave_speed(sim.scene)
        self.record_steps = max(1, round(c.record_every_strain / (c.strain_rate * sim.dt)))
        # the first DENSE_RECORDS intervals are recorded ten times as often: the initial
        # modulus and the ramp rest on more than two points
        self.dense_steps = DENSE_RECORDS * self.record_steps
        self.dense_record_steps = max(1, self.record_steps // 10)
        # the ramp applies half its strain: half a ramp more reaches final_axial_strain
        self.total_steps = round((c.final_axial_strain + 0.5 * c.shear_ramp_strain) / (c.strain_rate * sim.dt))
        self.writers = [sim.add_writer(w) for w in writers(pipeline, stage, progress, checkpoints=not batched)]
        self.records = 0
        self.timer = Progress(self.total_steps, self.steps_done)
        self.logged_percent = math.floor(100 * pipeline.records["axial_strain"][-1]) \
            if pipeline.records.get("axial_strain") else -1
        if resume is None:
            sim.emit("stage_start")  # the frame at 0 % axial strain of a shear that starts

    @property
    def steps_done(self):
        return self.sim.step_count - self.progress["start_step"]

    @property
    def done(self):
        return self.steps_done >= self.total_steps

    def next_chunk(self):
        done = self.steps_done
        if done < self.dense_steps:
            return min(self.dense_record_steps, self.dense_steps - done, self.total_steps - done)
        return min(self.record_steps, self.total_steps - done)

    def record(self):
        sim, records = self.sim, self.pipeline.records
        row = measure(sim, self.progress["width0"], self.progress["height0"], self.inertial)
        for name, value in row.items():
            records.setdefault(name, []).append(value)
        sim.emit("record")
        self.records += 1
        percent = math.floor(100 * row["axial_strain"])
        if percent > self.logged_percent or self.done:  # a line per 1 % of axial strain
            self.logged_percent = percent
            self.stage.log(self.pipeline, f"axial strain {row['axial_strain']:.2%}  q = {row['q'] / 1e6:.3f} MPa  "
                        f"eps_v = {row['volumetric_strain']:.2%}  intact bonds {int(row['intact_bonds'])}  "
                        f"{self.timer.line(self.steps_done)}")

    def finish(self, seconds=None):
        """The final frame and the shear's summary; ``seconds``: the time the shear took
        (default since this run started)."""
        sim, c, pipeline = self.sim, self.config, self.pipeline
        seconds = time.perf_counter() - self.started if seconds is None else seconds
        steady = quasi_static(pipeline.records, c, self.speed, self.wave_speed)
        pipeline.summary[self.stage.report] = {
            "steps": self.total_steps, "dt": sim.dt, "dt_fraction": sim.dt / sim.critical_dt,
            "inertial_number": self.inertial, "seconds": seconds,
            "particle_steps_per_s": self.total_steps * len(sim.scene.radius) / max(seconds, 1e-9),
            "width0": self.progress["width0"], "height0": self.progress["height0"], "ramp_strain": c.shear_ramp_strain,
            **steady}
        if steady["unbalanced_force_ratio_mean"] > c.unbalanced_force_tolerance:
            pipeline.summary["warnings"].append(
                f"shear was not quasi-static: the mean unbalanced force ratio after the ramp was "
                f"{steady['unbalanced_force_ratio_mean']:.2e} (> {c.unbalanced_force_tolerance}); lower "
                f"shear.strain_rate")

