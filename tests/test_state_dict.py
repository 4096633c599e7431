"""Owners that save themselves: every trigger and writer, the Model, State, Control and
Solver through Simulation.state_dict; a resumed run fires its writers at the steps of the
uninterrupted one; a batch of members made from scene_now keeps their bonds' rest lengths."""

import json
import re
from pathlib import Path
from types import SimpleNamespace

import h5py
import numpy as np
import pytest

import mhwarp
from mhwarp.batch import Batch
from mhwarp.engine.state_dict import StateDictError
from mhwarp.io.triggers import AnyOf, Increment, OnEvent, Periodic, trigger_from_state_dict
from mhwarp.io.writers import CheckpointWriter, ResultsWriter, VTKWriter, Writer, writer_from_state_dict
from test_batch import box_specimen, loaded
from test_outputs import bonded_box_scene


def test_every_trigger_is_saved_and_made_anew_from_its_state():
    triggers = [Periodic(7), OnEvent("stage_start", "stage_end"), Increment("time", 1e-3, last=4, on="step"),
                AnyOf(Periodic(3), Increment("kinetic_energy", 0.5), OnEvent("record"))]
    for trigger in triggers:
        saved = json.loads(json.dumps(trigger.state_dict()))  # plain values only
        again = trigger_from_state_dict(saved)
        assert type(again) is type(trigger) and again.state_dict() == trigger.state_dict()
    # what an Increment counted goes with it, also inside an AnyOf
    sim = SimpleNamespace(step_count=0, time=2.5)
    every = AnyOf(Periodic(10), Increment("time", 1.0, last=0, on="step"))
    assert every.fires(sim, "step") and every.state_dict()["triggers"][1]["last"] == 2
    resumed = trigger_from_state_dict(every.state_dict())
    sim.step_count, sim.time = 1, 2.9
    assert not resumed.fires(sim, "step")  # multiple 2 was written before the save
    sim.time = 3.0
    assert resumed.fires(sim, "step") and not resumed.fires(sim, "record")
    with pytest.raises(ValueError, match="2 triggers cannot load the state of one of 3"):
        AnyOf(Periodic(1), Periodic(2)).load_state_dict(AnyOf(Periodic(1), Periodic(2), Periodic(3)).state_dict())


def test_an_increment_of_a_callable_quantity_loads_into_the_one_its_code_makes_again():
    strain = Increment(lambda sim: sim.strain, 0.005, last=3)
    saved = strain.state_dict()
    assert saved["quantity"] is None and saved["last"] == 3
    with pytest.raises(ValueError, match="callable quantity is not made from a state dict"):
        trigger_from_state_dict(saved)
    again = Increment(lambda sim: sim.strain, 0.005)
    again.load_state_dict(saved)
    assert not again.fires(SimpleNamespace(strain=0.0199), "record")
    assert again.fires(SimpleNamespace(strain=0.0201), "record")
    # a callable writer's trigger state is its own to keep; a writer a checkpoint remakes
    # refuses a trigger it could not remake, when saved
    assert Writer(Increment(lambda sim: 0.0, 1.0)).state_dict()["trigger"]["quantity"] is None
    with pytest.raises(ValueError, match="named quantity"):
        VTKWriter(AnyOf(Increment(lambda sim: 0.0, 1.0))).state_dict()
    frames = VTKWriter(AnyOf(Increment("time", 1e-6, last=2, on="step"), OnEvent("stage_end")), "vtkhdf")
    again = writer_from_state_dict(json.loads(json.dumps(frames.state_dict())))
    assert isinstance(again, VTKWriter) and again.vtk_format == "vtkhdf"
    assert again.state_dict() == frames.state_dict()


def written_steps(folder):
    """(VTK frame steps of the particle series, in the order of its .pvd; steps of the
    results file's records)."""
    text = (folder / "particles.pvd").read_text()
    frames = [int(step) for step in re.findall(r"frame_(\d+)\.vtp", text)]
    with h5py.File(folder / "run.h5", "r") as f:
        records = [int(step) for step in f["observables/kinetic_energy/step"][()]]
    return frames, records


def test_writers_on_every_trigger_fire_at_the_same_steps_after_a_resume(device, tmp_path):
    """A run checkpointed at step 200 and resumed there writes its frames and records at
    the steps of the run that went on: Periodic (records, checkpoints), and the frames on
    AnyOf(Increment of simulated time, OnEvent, Periodic) (the Increment's count is in the
    checkpoint: the checkpoint writer, though listed first, runs after the others)."""
    dt = 1.0e-7

    def writers():
        return [CheckpointWriter(Periodic(100)), ResultsWriter(Periodic(40)),
                VTKWriter(AnyOf(Increment("time", 90 * dt, last=0, on="step"), OnEvent("stage_end"), Periodic(130)))]

    straight = mhwarp.Simulation(bonded_box_scene(), dt=dt, device=device, output_dir=tmp_path / "a",
                                 writers=writers())
    straight.run(330)
    straight.emit("stage_end")
    straight.close()
    stopped = mhwarp.Simulation(bonded_box_scene(), dt=dt, device=device, output_dir=tmp_path / "b",
                                writers=writers())
    stopped.run(200)  # stopped at its checkpoint
    resumed = mhwarp.Simulation.from_checkpoint(tmp_path / "b" / "checkpoint.h5", device=device)
    assert resumed.step_count == 200 and [w.kind for w in resumed.writers] == ["checkpoint", "results", "vtk"]
    resumed.run(130)
    resumed.emit("stage_end")
    resumed.close()
    frames, records = written_steps(tmp_path / "a")
    # chunks end at every periodic step (40, 100, 130) and every 50 steps: the Increment
    # fires at the first chunk end past each 90 steps of time (100, 200, 280)
    assert frames == [0, 100, 130, 200, 260, 280, 330]
    assert records == [0, 40, 80, 120, 160, 200, 240, 280, 320]
    assert written_steps(tmp_path / "b") == (frames, records)
    assert np.array_equal(resumed.state().position, straight.state().position)


def test_a_simulation_continues_bitwise_from_its_state_dict(device):
    """Simulation.state_dict into a new Simulation (from_state_dict) and into a running one
    (load_state_dict): both continue bitwise like the original, under its later dt, damping
    and wall control."""
    sim = mhwarp.Simulation(bonded_box_scene(speed=0.2), dt=1.0e-7, device=device)
    sim.set_wall_servo(3, 2.0e4)
    sim.set_local_damping(0.3)
    sim.run(150)
    sim.set_dt(5.0e-8)
    sim.run(60)
    state = sim.state_dict()
    made = mhwarp.Simulation.from_state_dict(state, sim.scene, device=device)
    other = mhwarp.Simulation(bonded_box_scene(speed=0.2), dt=1.0e-7, device=device)
    other.run(30)
    other.load_state_dict(state)
    assert made.step_count == other.step_count == 210 and made.time == other.time == sim.time
    for copy in (made, other):
        assert copy.dt == 5.0e-8 and copy.local_damping == 0.3
    for s in (sim, made, other):
        s.run(250)
    for copy in (made, other):
        assert np.array_equal(copy.state().position, sim.state().position)
        assert np.array_equal(copy.state().angular_velocity, sim.state().angular_velocity)
        assert np.array_equal(copy.wall_state().position, sim.wall_state().position)
        assert np.array_equal(copy.bond_state().intact, sim.bond_state().intact)
        assert copy.time == sim.time


def test_a_state_dict_of_another_scene_or_shape_is_refused_by_its_owner(device):
    sim = mhwarp.Simulation(bonded_box_scene(), dt=1.0e-7, device=device)
    state = sim.state_dict()
    scene = bonded_box_scene()
    scene.radius = 0.99 * scene.radius
    with pytest.raises(StateDictError, match="^/model/radius is not what its scene gives"):
        mhwarp.Simulation(scene, dt=1.0e-7, device=device).load_state_dict(state)
    short = dict(state, state=dict(state["state"], velocity=state["state"]["velocity"][:-1]))
    with pytest.raises(StateDictError, match="^/state/velocity has 35 rows, expected 36"):
        sim.load_state_dict(short)
    late = dict(state, control=dict(state["control"], time_segments=[[5, 0.0, 1.0e-7]]))
    with pytest.raises(StateDictError, match="^/control/time_segments .* do not start at step 0"):
        sim.load_state_dict(late)
    with pytest.raises(StateDictError, match="^step_count = -1 is not a count of steps"):
        sim.load_state_dict(dict(state, step_count=-1))


def test_a_batch_of_members_made_from_scene_now_keeps_their_bonds_rest_lengths(device, tmp_path):
    """A Simulation continued from scene_now(bonds=sim.scene.bonds) keeps its bonds' rest
    lengths (the distances they formed at, not the ones now), so does its checkpoint, and so
    does a Batch of it (on main the batch's came from the member's Model, which held
    the distances at scene_now plus the initial force's stretch)."""
    first = loaded(mhwarp.Simulation(box_specimen(1, 90, 0.08, 0.6), device=device))
    first.run(300)
    formed = first.model.state_dict()["bond_rest_length"]
    later = mhwarp.Simulation(first.scene_now(bonds=first.scene.bonds), dt=first.dt, device=device)
    later.carry_contacts_from(first)
    assert np.array_equal(later.model.state_dict()["bond_rest_length"], formed)
    resumed = mhwarp.Simulation.from_checkpoint(later.save_checkpoint(tmp_path / "later.h5"), device=device)
    assert np.array_equal(resumed.model.state_dict()["bond_rest_length"], formed)
    other = loaded(mhwarp.Simulation(box_specimen(2, 140, 0.1, 0.45), dt=first.dt, device=device))
    batch = Batch([later, other])
    rest = batch.sim.model.state_dict()["bond_rest_length"]
    a, b, c = batch.bond_starts
    assert np.array_equal(rest[a:b], formed)
    assert np.array_equal(rest[b:c], other.model.state_dict()["bond_rest_length"])
    # the distances now are not where the bonds formed: the scene alone could not give them
    x = first.state().position.astype(np.float32)
    pairs = first.scene.bonds.pairs
    assert not np.allclose(np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1), formed, rtol=1e-6, atol=0)


def test_a_checkpoint_of_format_7_resumes_bitwise(device, tmp_path):
    """A checkpoint in the layout of format version 7 (the cell capacity a top-level setting,
    no state or solver settings, no /solver group) resumes to the bits of today's, with its
    writers."""
    from mhwarp.io.checkpoint import _attrs_checksum
    from mhwarp.io.writers import standard_writers
    sim = mhwarp.Simulation(bonded_box_scene(speed=0.2), dt=1.0e-7, device=device, output_dir=tmp_path,
                            writers=standard_writers(100))
    sim.set_wall_servo(3, 2.0e4)
    sim.run(200)
    now = sim.save_checkpoint(tmp_path / "now.h5")
    old = tmp_path / "old.h5"
    old.write_bytes(now.read_bytes())
    with h5py.File(old, "r+") as f:
        settings = json.loads(f.attrs["settings"])
        settings["cell_capacity"] = settings.pop("state")["cell_capacity"]
        del settings["solver"]
        f.attrs["settings"] = json.dumps(settings)
        del f["solver"]
        f.attrs["format_version"] = 7
        f.attrs["attrs_crc32"] = _attrs_checksum(f)
    sim.run(300)
    for path in (now, old):
        resumed = mhwarp.Simulation.from_checkpoint(path, device=device)
        assert [w.kind for w in resumed.writers] == ["vtk", "results"]
        resumed.run(300)
        assert np.array_equal(resumed.state().position, sim.state().position), path.name
        assert np.array_equal(resumed.wall_state().force, sim.wall_state().force), path.name


def test_a_checkpoint_written_by_format_7_code_resumes_to_its_bits(tmp_path):
    """tests/data/checkpoint-format7.h5 was written by the code of format 7 (commit 3823715,
    tests/data/make_format7.py): loaded today it has its writers back, and 50 more steps
    reach the positions that code reached (no wall parameter rows in the file: they are the
    law's)."""
    import shutil
    data = Path(__file__).parent / "data"
    path = tmp_path / "checkpoint-format7.h5"
    shutil.copy(data / "checkpoint-format7.h5", path)
    with h5py.File(path, "r") as f:
        assert f.attrs["format_version"] == 7 and "wall_contact_parameters" not in f["control"]
    sim = mhwarp.Simulation.from_checkpoint(path, device="cpu")
    assert [w.kind for w in sim.writers] == ["vtk", "results"]
    sim.run(50)
    np.testing.assert_array_equal(sim.state().position, np.load(data / "checkpoint-format7-after50.npy"))


def test_a_state_of_a_stiffer_law_and_its_smaller_dt_loads(device):
    """A Simulation whose dt is above the stable step of a stiffer law takes a state saved
    under that law with its smaller dt: the saved dt is checked against the saved law, not
    against the law in force while loading (and a dt above the saved law's step is refused)."""
    from mhwarp.errors import StabilityError
    scene = mhwarp.Scene(position=[[0.0, 0.0], [0.0074, 0.0]], radius=[0.00375, 0.00375])
    stiff = mhwarp.LinearContact(normal_stiffness=3.0e10)
    scene_stiff = mhwarp.Scene(position=scene.position, radius=scene.radius)
    scene_stiff.contact = stiff
    saved = mhwarp.Simulation(scene_stiff, device=device)
    saved.run(10)
    soft = mhwarp.Simulation(scene, device=device)
    assert soft.dt > saved.critical_dt  # soft's dt is unstable under the stiff law
    soft.load_state_dict(saved.state_dict())
    assert soft.dt == saved.dt and soft.control.contact == stiff and soft.step_count == 10
    np.testing.assert_array_equal(soft.state().position, saved.state().position)
    state = saved.state_dict()
    state["control"]["dt"] = 2.0 * saved.critical_dt
    state["control"]["time_segments"] = [[0, 0.0, 2.0 * saved.critical_dt]]
    with pytest.raises(StabilityError, match="critical step"):
        mhwarp.Simulation(scene, device=device).load_state_dict(state)
