"""BatchedShear: the shear of several runs as one batch of specimens (mhwarp.batch), and
the settings the members of such a batch must share (BATCH_SHARED, check_batchable)."""

from __future__ import annotations

import time

from ...batch import Batch
from ...errors import SceneError, StageError
from ..settings import CONTACT_LAW_KEYS, SETTINGS
from .shear_run import ShearRun

# the settings every member of a batched shear shares (the rest may differ: sigma3, S_Hb,
# seed, size, hydrate, ...): the shear's strain path, outputs and damping, the contact law,
# the bond formation; without shear_local_damping the damping the consolidation leaves
BATCH_SHARED = ("precision", "strain_rate", "final_axial_strain", "shear_ramp_strain", "record_every_strain",
                "shear_dt_fraction", "shear_local_damping", "frame_every_strain", "checkpoint_every_strain",
                "bond_formation", *CONTACT_LAW_KEYS)


def check_batchable(configs):
    """Refuse runs ({name: BiaxialConfig}) whose shears cannot be one batch, naming the
    first run and setting (as the scene file names it) that differs from the first run's."""
    section = {s.name: s.section for s in SETTINGS}

    def shared(c):
        names = list(BATCH_SHARED)
        if c.shear_local_damping is None:
            names.append("consolidation_local_damping" if c.consolidation_local_damping is not None
                         else "local_damping")
        return {f"{section.get(name, 'run')}.{name}": getattr(c, name) for name in names}

    names = list(configs)
    first = shared(configs[names[0]])
    for name in names[1:]:
        values = shared(configs[name])
        for key in sorted(set(values) | set(first)):
            if values.get(key) != first.get(key):
                raise SceneError(key, f"run {name} has {values.get(key)!r} where run {names[0]} has "
                                 f"{first.get(key)!r}", "batch runs whose shear settings and contact law agree "
                                 "(or run without --batched)")


class BatchedShear:
    """The shear of several runs as one batch (mhwarp.batch): each pipeline's ``sim`` at the
    end of its bonding, stepped side by side at one dt (shear_dt_fraction of the batch's
    critical step, the smallest member's: the stiffest member shears at its own dt, the
    others at a smaller one) with one local damping; each run keeps its own
    walls, records, frames and results. The members' shear settings (BATCH_SHARED) must
    agree. A batch writes no checkpoint of its own: after a stop each run can be resumed
    alone from its bonding checkpoint (``mhwarp resume``, at its own dt). ``stage``: the
    Shear stage it runs for all members."""

    # what the stage before the batched one provides: the batch starts from that stage's
    # checkpoint, where every member's shear starts together, at the bonding
    starts_after = "bonds"

    def __init__(self, stage):
        self.stage = stage

    def run(self, pipelines, sims):
        first = pipelines[0].config
        check_batchable({p.output_dir.name: p.config for p in pipelines})
        started = time.perf_counter()
        if first.shear_local_damping is not None:  # as a shear alone sets it at its start
            for sim in sims:
                sim.set_local_damping(first.shear_local_damping)
        batch = Batch(sims, threads=pipelines[0].threads)
        batch.sim.set_dt(first.shear_dt_fraction * batch.sim.critical_dt)
        if first.shear_local_damping is not None:
            batch.sim.set_local_damping(first.shear_local_damping)
        runs = [ShearRun(p, member, batched=True, stage=self.stage) for p, member in zip(pipelines, batch.members)]
        if len({(r.total_steps, r.record_steps, r.progress["start_step"]) for r in runs}) != 1:
            raise StageError("the members of a batched shear would record at different steps (one dt, one "
                             "strain path, one start): batch runs that start their shear together")
        lead = runs[0]
        while not lead.done:
            batch.run(lead.next_chunk())
            with batch.caching():  # the batch observed once for all members' records
                for r in runs:
                    r.record()
        seconds = time.perf_counter() - started
        for p, r in zip(pipelines, runs):
            r.sim.emit("stage_end")  # the frame at the final strain (a run alone: its Pipeline emits it)
            r.finish(seconds)
            p.summary[self.stage.report]["batch"] = {
                "members": len(runs), "particles": batch.sim.model.particle_count,
                "particle_steps_per_s": r.total_steps * batch.sim.model.particle_count / max(seconds, 1e-9)}
        return batch

