"""Shear: the biaxial shear of the consolidated (and bonded) specimen: top and bottom walls
at a constant strain rate, lateral walls servo-held at the confining stress (the loop and
its records: shear_run.py; several runs as one batch: batched.py)."""

from __future__ import annotations

from .base import Stage
from .batched import BatchedShear
from .shear_run import ShearRun


class Shear(Stage):
    """Top and bottom walls driven at ``strain_rate`` (ramped over ``shear_ramp_strain``),
    lateral walls servo-held at ``confining_stress``, to ``final_axial_strain``. Records
    every ``record_every_strain``; VTK frames and checkpoints are writers on axial-strain
    triggers. Its resume state: the initial box and step, the ramp's start, the frames
    and checkpoints written."""

    name = "shear"
    needs = ("consolidated",)
    undoes = ("consolidated",)  # the sheared specimen is no longer the isotropically balanced one
    report = "shear"
    loads_specimen = True
    batch = BatchedShear
    progress_keys = {"width0": float, "height0": float, "start_step": int, "ramp_step": int}

    def run(self, pipeline, sim, resume=None):
        shear = ShearRun(pipeline, sim, resume, stage=self)
        while not shear.done:
            sim.run(shear.next_chunk())
            shear.record()
        shear.finish()
        return sim

    def check_progress(self, progress, step_count):
        if not (progress["width0"] > 0 and progress["height0"] > 0):
            return "progress holds a box of no size"
        if not 0 <= progress["start_step"] <= step_count:
            return f"progress.start_step outside [0, {step_count}]"
        return None
