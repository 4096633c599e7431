"""The Stage base, the registry it fills (STAGE_TYPES), the state the stages of a run share
(RunState), and the box's geometry every stage reads (walls, stresses, wave speed).

Sign conventions: stresses and strains compression positive; volumetric strain
eps_v = eps_a + eps_l > 0 is contraction, dilation is negative. SI units.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ...engine.timestep import pair_springs

LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3


def compression_wave_speed(scene):
    """Speed of compression waves through the packing [m/s]: one mean diameter per
    sqrt(m/K_n) of the mean disk, K_n the stiffest pair normal spring (bond and contact
    for parallel bonds): the long-wave speed of a chain of such disks."""
    normal = pair_springs(scene)[0]
    return float(np.mean(2.0 * scene.radius)) * math.sqrt(normal / float(np.mean(scene.mass)))


def box_dimensions(sim):
    w = sim.wall_state().position
    return -(w[LEFT] + w[RIGHT]), -(w[BOTTOM] + w[TOP])  # width, height


def wall_stresses(sim):
    """(sigma_lateral, sigma_axial) [Pa] from the wall forces: mean of each opposite pair."""
    width, height = box_dimensions(sim)
    f = sim.wall_state().force
    return 0.5 * (f[LEFT] + f[RIGHT]) / height, 0.5 * (f[BOTTOM] + f[TOP]) / width


# What can hold of the specimen one stage hands the next: the words of the stages' ``needs``,
# ``provides`` and ``undoes``, with their meaning (for the order check's messages). A new
# stage may provide a word of its own (its meaning then: "what <stage> provides").
FACTS = {
    "specimen": "the disks of the specimen in the box of four walls",
    "consolidated": "the specimen at force balance under the confining stress on all four walls",
    "bonds": "the hydrate bonds formed at the contacts",
}

# every stage by name (what a scene lists in run.stages): filled as each Stage subclass
# with a ``name`` of its own is defined (Stage.__init_subclass__)
STAGE_TYPES = {}


@dataclasses.dataclass
class RunState:
    """What the stages of one run share besides the Simulation each hands the next (its
    return value): kept by the Pipeline (``pipeline.state``; ``pipeline.summary`` and
    ``pipeline.records`` are its fields), saved in each stage checkpoint (summary, records)
    and read back on resume. Nothing else of a Pipeline is written by a stage."""

    # the stages' reports, each under its stage's ``report`` key (generation,
    # consolidation, bonding, shear); ``warnings``: lines for the user, any stage appends
    # one; ``shear_start_step``: the step the loading started at (results.h5 reads it);
    # written to summary.json and results.h5 at the end
    summary: dict = dataclasses.field(default_factory=lambda: {"warnings": []})
    # the loading stage's records: name -> list with a value per record (units: shear.UNITS)
    records: dict = dataclasses.field(default_factory=dict)
    # the name of the stage that ended last: its checkpoint and stage frame carry it
    stage: str | None = None
    # the disks at the start of the loading (a particle frame: the reference of the frames'
    # displacement and rotation, frame 0 of results.h5), None before it or where unknown
    shear_start: dict | None = None
    # the disks at the loading's last checkpoint or end (an io.results.snapshot), None before
    shear_end: object | None = None
    # the Simulation where Pipeline.run(until=...) stopped, None otherwise
    sim: object | None = None


class Stage:
    """A loading stage: ``run(pipeline, sim, resume=None) -> sim`` with its own damping, dt
    and stop criterion; ``name`` labels its outputs and checkpoint and is what a scene lists
    in ``run.stages``. ``resume``: the state this stage saved in a checkpoint taken inside it
    (None: the stage starts). A stage that checkpoints inside itself calls
    ``pipeline.checkpoint(sim, self.name, progress)``. It reads the run's settings, device
    and folder from ``pipeline`` and writes only ``pipeline.state`` (RunState).

    A subclass with a ``name`` of its own is registered in STAGE_TYPES as it is defined: a
    new stage is one module of this package (found by mhwarp.biaxial.stages), or a class
    defined by whoever runs the scene. The rest of the code knows a stage only by what it
    declares below, never by its name: the order check (registry.check_stage_list) by
    ``needs``, ``provides`` and ``undoes``; the pipeline, config, CLI and campaign by the
    capabilities."""

    name = "stage"
    needs = ()  # FACTS the specimen handed to it must hold (a stage before it provides them)
    provides = ()  # FACTS that hold of the specimen it hands on
    undoes = ()  # FACTS that no longer hold after it (a later stage that needs one is refused)
    report = None  # its key in the run's summary (pipeline.summary[report]); None: it writes none
    # it loads the specimen to the final strain: its records are the run's results, it writes
    # the VTK series of vtk/ and the disks at its start into results.h5, its steps are estimated
    # before a run (config.shear_steps_estimate)
    loads_specimen = False
    forms_bonds = False  # it bonds the specimen: the stable step is estimated with bonds before a run
    # the class that runs this stage for several runs as one batch (BatchedShear: made with the
    # stage, ``run(pipelines, sims)``); None: it cannot be batched
    batch = None
    # its resume state (its checkpoints inside it) by key: the type of the value, checked
    # before a resume (mhwarp.biaxial.extra.check_extra)
    progress_keys = {}

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "name" not in cls.__dict__:
            return
        if cls.name in STAGE_TYPES:
            raise TypeError(f"two stages are named {cls.name!r}: {type(STAGE_TYPES[cls.name]).__qualname__} and "
                            f"{cls.__qualname__}")
        STAGE_TYPES[cls.name] = cls()

    @property
    def batchable(self):
        return self.batch is not None

    def check_progress(self, progress, step_count):
        """What is wrong with a resume state of this stage that holds its ``progress_keys``
        (a crafted checkpoint), in words; None when nothing. ``step_count``: the checkpoint's."""
        return None

    def log(self, pipeline, message):
        if pipeline.log:
            print(f"  [{self.name}] {message}", file=pipeline.log, flush=True)
