"""The stages as a registry: a stage defined here (and nowhere in mhwarp) runs where a
scene lists it, the order check follows from what stages need, provide and undo, and no
stage is known by its name outside its own module."""

import ast
import io
import re
from pathlib import Path

import numpy as np
import pytest

import mhwarp
from mhwarp.biaxial import Pipeline, load_scene
from mhwarp.biaxial.specimen import void_ratio
from mhwarp.biaxial.stages import STAGE_TYPES, Stage, box_dimensions, mean_coordination
from mhwarp.errors import SceneError

SMALL = dict(particle_count=150, layers=2, output_vtk=False)
RELAX_STEPS = 300


@pytest.fixture
def relax():
    """A stage of this test only: RELAX_STEPS steps of the specimen as it was handed (the
    walls as the stage before left them), recording the step it got the specimen at and
    the coordination numbers at its end."""

    class Relax(Stage):
        name = "relax"
        needs = ("specimen",)
        report = "relaxation"

        def run(self, pipeline, sim, resume=None):
            handed = sim.step_count
            sim.run(RELAX_STEPS)
            contacts = sim.contact_state()
            bonds = sim.bond_state() if sim.model.bond_count else None
            pipeline.summary[self.report] = {"handed_step": handed,
                                             **mean_coordination(len(sim.scene.radius), contacts, bonds)}
            self.log(pipeline, f"{RELAX_STEPS} steps from step {handed}")
            return sim

    yield STAGE_TYPES["relax"]
    del STAGE_TYPES["relax"]


@pytest.fixture
def count_bonds():
    """A stage of this test only that needs the bonds."""

    class CountBonds(Stage):
        name = "count_bonds"
        needs = ("bonds",)
        report = "bond_count"

        def run(self, pipeline, sim, resume=None):
            pipeline.summary[self.report] = int(np.count_nonzero(sim.bond_state().intact))
            return sim

    yield STAGE_TYPES["count_bonds"]
    del STAGE_TYPES["count_bonds"]


def test_a_stage_of_its_own_runs_between_two_stages_where_the_scene_lists_it(relax, tmp_path):
    """Listed between consolidate and bond, the relaxation gets the consolidated specimen,
    hands on the specimen it relaxed (the bonds are made on its box), and records what it
    was defined to: its checkpoint is written like any stage's."""
    config = load_scene(None, **SMALL, stages=["generate", "consolidate", "relax", "bond"])
    log = io.StringIO()
    summary = Pipeline(config, tmp_path, device="cpu", log=log).run()
    order = [line.split(": ")[1] for line in log.getvalue().splitlines() if line.startswith("stage ")]
    assert order == ["generate", "consolidate", "relax", "bond"]
    checkpoints = tmp_path / "checkpoints"
    consolidated = mhwarp.Simulation.from_checkpoint(checkpoints / "consolidate.h5")
    relaxed = mhwarp.Simulation.from_checkpoint(checkpoints / "relax.h5")
    assert relaxed.checkpoint_extra["stage"] == "relax" and relaxed.checkpoint_extra["finished"]
    assert summary["relaxation"]["handed_step"] == consolidated.step_count
    assert relaxed.step_count == consolidated.step_count + RELAX_STEPS
    assert summary["relaxation"]["coordination_contacts"] == 2 * len(relaxed.contact_state().pairs) / 150
    # the servo walls moved in the relaxation; the bonds were formed on the relaxed box
    e_relaxed = void_ratio(relaxed.scene.radius, np.prod(box_dimensions(relaxed)))
    e_consolidated = void_ratio(consolidated.scene.radius, np.prod(box_dimensions(consolidated)))
    assert e_relaxed != e_consolidated
    assert summary["bonding"]["void_ratio"] == e_relaxed


def test_a_stage_is_refused_where_its_needs_are_not_met(relax, count_bonds):
    """The order check is what the stages declare: a stage that needs the bonds is refused
    before the bond stage, in one line naming the field and the fix, and taken after it; a
    stage that needs only the specimen stands anywhere after the generation."""
    with pytest.raises(SceneError) as refused:
        load_scene(None, stages=["generate", "consolidate", "count_bonds", "bond", "shear"])
    message = str(refused.value)
    assert "\n" not in message
    assert message == ("scene field 'run.stages': 'count_bonds' needs bond before it (bonds: the hydrate bonds "
                       "formed at the contacts). Fix: list 'count_bonds' after 'bond'")
    assert load_scene(None, stages=["generate", "consolidate", "bond", "count_bonds", "shear"]).stages[3] == \
        "count_bonds"
    full = ["generate", "consolidate", "bond", "shear"]
    for position in range(1, 5):
        stages = full[:position] + ["relax"] + full[position:]
        assert load_scene(None, stages=stages).stages == stages
    with pytest.raises(SceneError, match="run.stages.*'relax' needs generate before it.*Fix: list 'relax' after "
                                         "'generate'"):
        load_scene(None, stages=["relax", "generate"])
    # what a stage undoes: the shear leaves no consolidated specimen for a bonding after it
    with pytest.raises(SceneError, match="'bond' comes after 'shear', which undoes what 'bond' needs "
                                         r"\(consolidated.*Fix: list 'bond' before 'shear'"):
        load_scene(None, stages=["generate", "consolidate", "shear", "bond"])


STAGE_MODULES = Path(mhwarp.__file__).parent / "biaxial" / "stages"


def named_stage_tests(tree, names):
    """Lines of the comparisons in ``tree`` with a stage's name (or a list of them) as an
    operand: ``"shear" in config.stages``, ``stage == "bond"``, ``stages[-2:] != ["bond", ...]``."""
    def is_name(node):
        if isinstance(node, ast.Constant):
            return node.value in names
        if isinstance(node, (ast.List, ast.Tuple, ast.Set)):
            return any(is_name(e) for e in node.elts)
        return False

    return [node.lineno for node in ast.walk(tree)
            if isinstance(node, ast.Compare) and any(is_name(n) for n in (node.left, *node.comparators))]


def test_no_stage_is_tested_by_its_name_outside_the_stages():
    """The pipeline, config, CLI and campaign ask a stage for its capabilities (loads_specimen,
    forms_bonds, batch, report), never compare against its name."""
    names = set(STAGE_TYPES)
    found = {}
    for path in sorted(Path(mhwarp.__file__).parent.rglob("*.py")):
        if STAGE_MODULES in path.parents:
            continue
        lines = named_stage_tests(ast.parse(path.read_text()), names)
        if lines:
            found[str(path.relative_to(STAGE_MODULES.parent.parent))] = lines
    assert not found
    # the check finds what it looks for
    assert named_stage_tests(ast.parse('if "shear" in config.stages or stages[-2:] != ["bond", "x"]: pass'),
                             names) == [1, 1]


def test_a_stage_after_the_shear_runs_without_the_shears_writers(relax, tmp_path):
    """Listed after the shear, the relaxation continues the sheared specimen, but the
    shear's frames and snapshots ended with the shear: its stage end writes no frame into
    vtk/ and leaves results.h5's end-of-shear disks where the shear ended."""
    import h5py
    short = dict(final_axial_strain=0.004, shear_ramp_strain=0.0004, frame_every_strain=0.002,
                 record_every_strain=0.0005, checkpoint_every_strain=0.002)
    config = load_scene(None, **dict(SMALL, output_vtk=True), **short,
                        stages=["generate", "consolidate", "shear", "relax"])
    Pipeline(config, tmp_path, device="cpu", log=io.StringIO()).run()
    sheared = mhwarp.Simulation.from_checkpoint(tmp_path / "checkpoints" / "shear.h5")
    relaxed = mhwarp.Simulation.from_checkpoint(tmp_path / "checkpoints" / "relax.h5")
    assert relaxed.step_count == sheared.step_count + RELAX_STEPS
    times = [float(t) for t in re.findall(r'timestep="([0-9.e+-]+)"', (tmp_path / "vtk" / "particles.pvd").read_text())]
    assert max(times) <= sheared.time * (1 + 1e-9)  # no frame of the relaxation
    with h5py.File(tmp_path / "results.h5", "r") as f:
        last = f["particles/all/position/step"][()][-1]
    assert last == sheared.step_count


def test_a_batch_starts_where_its_facts_hold_whatever_stands_between(relax):
    """The batched shear starts from bonded specimens: a relaxation between the bonds and
    the shear keeps them (it undoes nothing), so the list batches; without the bond stage
    it is refused in one line naming the stage to list."""
    from mhwarp.biaxial.stages.registry import batched_stage
    assert batched_stage(["generate", "consolidate", "bond", "relax", "shear"]).name == "shear"
    with pytest.raises(SceneError, match="does not end with bond, shear") as refused:
        batched_stage(["generate", "consolidate", "relax", "shear"])
    assert "\n" not in str(refused.value)
