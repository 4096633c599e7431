"""Batched ensembles (mhwarp.batch): members of a batch step bitwise like the specimens
run alone at the batch's time step, and a batch never couples its members."""

import numpy as np
import pytest

import mhwarp
from conftest import random_disks
from mhwarp.batch import Batch

LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3


def box_specimen(seed, count, box, beta, precision="float32", rolling=False):
    """Disks in a wall box with bonds at their near contacts, walls with friction, moving."""
    rng = np.random.default_rng(seed)
    position, radius = random_disks(rng, count, box, 0.002, 0.004)
    scene = mhwarp.Scene(position=position, radius=radius, precision=precision,
                         velocity=rng.normal(0.0, 0.3, size=(count, 2)),
                         angular_velocity=rng.normal(0.0, 20.0, size=count))
    if rolling:
        scene.contact = mhwarp.ContactLaw(rolling=mhwarp.RollingResistance(coefficient=0.1))
    scene.walls = mhwarp.Walls.box(0.001, box - 0.001, 0.001, box - 0.001, friction=0.3)  # pressing
    scene.bonds = mhwarp.Bonds.at_contacts(scene, beta=beta, gap_tolerance=0.002)
    return scene


def loaded(sim):
    """A shear's wall control: lateral walls servo-held, top and bottom driven in (ramped)."""
    sim.set_wall_servo(LEFT, 2.0e6)
    sim.set_wall_servo(RIGHT, 2.0e6)
    sim.set_wall_velocity(BOTTOM, 4.0, ramp_time=2e-5)
    sim.set_wall_velocity(TOP, 4.0, ramp_time=2e-5)
    return sim


def members(device, half_pairs, precision="float32", rolling=False):
    scenes = [box_specimen(1, 90, 0.08, 0.6, precision, rolling), box_specimen(2, 140, 0.1, 0.45, precision, rolling)]
    scenes[0].walls.servo_max_speed = 0.9  # a servo speed limit of its own (it binds)
    return [loaded(mhwarp.Simulation(s, device=device, half_pairs=half_pairs)) for s in scenes]


def at_one_dt(sims, steps=0):
    """The specimens at the smallest of their time steps (the batch's), run ``steps`` each."""
    dt = min(s.dt for s in sims)
    for sim in sims:
        sim.set_dt(dt)
        sim.run(steps)
    return sims


def assert_same(member, solo):
    """Every disk, wall and bond quantity of ``member`` bitwise equal to ``solo``'s."""
    a, b = member.state(), solo.state()
    for name in ("position", "velocity", "angle", "angular_velocity", "force", "torque"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    wa, wb = member.wall_state(), solo.wall_state()
    for name in ("position", "velocity", "force", "contacts"):
        np.testing.assert_array_equal(getattr(wa, name), getattr(wb, name), err_msg=f"wall {name}")
    ba, bb = member.bond_state(), solo.bond_state()
    for name in ("pairs", "intact", "break_step", "break_mode", "normal_force", "shear_force", "moment"):
        np.testing.assert_array_equal(getattr(ba, name), getattr(bb, name), err_msg=f"bond {name}")
    ca, cb = member.contact_state(), solo.contact_state()
    np.testing.assert_array_equal(ca.pairs, cb.pairs)
    np.testing.assert_array_equal(ca.shear_force, cb.shear_force)
    assert member.unbalanced_force_ratio() == solo.unbalanced_force_ratio()
    assert member.kinetic_energy() == pytest.approx(solo.kinetic_energy(), rel=1e-12)


@pytest.mark.parametrize("half_pairs", [None, False])
def test_a_member_steps_bitwise_like_its_specimen_alone(device, half_pairs, monkeypatch):
    """Two specimens (different sizes, boxes and beta) under servo and driven walls with
    wall friction: batched after 120 steps of their own, then 400 more in the batch, each
    member equals its specimen run alone at the batch's dt, bit for bit; bonds broke.
    half_pairs=False: the GPU's way, its wall sums in groups of 16 disks on the CPU (so
    they take two levels, as on a GPU)."""
    where_half = half_pairs if device == "cpu" else None
    if half_pairs is False:
        import mhwarp.engine.state as state
        monkeypatch.setattr(state, "reduction_group", lambda device: 16)
    solos = at_one_dt(members(device, where_half), 120)
    batch = Batch(solos)
    assert batch.sim.model.member_count == 2 and batch.sim.model.wall_count == 8
    pressed = np.zeros((2, 4), dtype=bool)
    for _ in range(10):
        batch.run(40)
        for k, sim in enumerate(solos):
            sim.run(40)
            pressed[k] |= sim.wall_state().contacts > 0
    assert pressed.all()  # every wall of both specimens met disks
    for member, solo in zip(batch.members, solos):
        assert member.step_count == solo.step_count == 520
        assert member.time == pytest.approx(solo.time, rel=1e-12)
        assert_same(member, solo)
    broken = [np.count_nonzero(~s.bond_state().intact) for s in solos]
    assert all(b > 0 for b in broken), broken


def test_a_member_with_rolling_resistance_in_mixed_precision(device):
    """The same in the default precision with rolling resistance (wall histories of two
    slots a disk and wall)."""
    solos = at_one_dt(members(device, None, precision="mixed", rolling=True))
    batch = Batch(solos)
    batch.run(300)
    for sim in solos:
        sim.run(300)
    for member, solo in zip(batch.members, solos):
        assert_same(member, solo)


def test_members_do_not_touch(device):
    """Two copies of one specimen on the same coordinates: the batch never pairs their
    disks (each member's contacts are its own, the copies stay equal)."""
    scene = box_specimen(3, 100, 0.08, 0.8)
    copies = [loaded(mhwarp.Simulation(scene, device=device)) for _ in range(2)]
    batch = Batch(copies)
    batch.run(200)
    a, b = batch.members
    np.testing.assert_array_equal(a.state().position, b.state().position)
    index, count, _ = batch.sim.neighbor_rows()
    rows = np.repeat(np.arange(len(count)), count)
    partners = index[rows, np.concatenate([np.arange(c) for c in count])]
    assert np.all((rows < 100) == (partners < 100))


def test_a_batch_refuses_members_it_cannot_step_together(device):
    a = mhwarp.Simulation(box_specimen(1, 90, 0.08, 0.6), device=device)
    b = mhwarp.Simulation(box_specimen(2, 90, 0.08, 0.6, precision="float64"), device=device)
    with pytest.raises(ValueError, match="precision"):
        Batch([a, b])
    c = mhwarp.Simulation(box_specimen(2, 90, 0.08, 0.6), device=device)
    c.run(3)
    with pytest.raises(ValueError, match="step count"):
        Batch([a, c])
    batch = Batch([a, mhwarp.Simulation(box_specimen(2, 90, 0.08, 0.6), device=device)])
    with pytest.raises(ValueError, match="walls 0 ... 3"):
        batch.members[0].set_wall_servo(4, 1e5)
    with pytest.raises(AttributeError, match="a member of a batch has no 'run'"):
        batch.members[0].run(10)
    thick = box_specimen(2, 90, 0.08, 0.6)
    thick.bonds.thickness = 0.001  # bond properties of other powers of the radius
    with pytest.raises(ValueError, match="other powers of the radius"):
        Batch([mhwarp.Simulation(box_specimen(1, 90, 0.08, 0.6), device=device),
               mhwarp.Simulation(thick, device=device)])
    with pytest.raises(ValueError, match="checkpoint"):
        batch.sim.save_checkpoint("unused.h5")
    scene = box_specimen(2, 90, 0.08, 0.6)
    scene.walls.servo_max_speed = np.array([1.0, 1.0, 0.5, 0.5])  # per wall: a batch's, not a scene's
    with pytest.raises(mhwarp.SceneError, match="walls.servo_max_speed"):
        mhwarp.Simulation(scene, device=device)


def test_a_non_finite_member_is_named(device):
    """A NaN put into one member's disk stops the batch with that member and its own disk."""
    sims = [loaded(mhwarp.Simulation(box_specimen(k, 90, 0.08, 0.6), device=device)) for k in (1, 2)]
    batch = Batch(sims)
    velocity = batch.sim.state().velocity
    velocity[90 + 17] = np.nan
    batch.sim.set_state(velocity=velocity)
    with pytest.raises(mhwarp.NonFiniteStateError, match=r"member 1, its disk 17 ") as caught:
        batch.run(10)
    assert caught.value.member == 1 and caught.value.disk == 107


def test_a_batch_starts_where_its_members_are(device, tmp_path):
    """Before any batched step each member reads as its specimen (walls' sums included);
    the batch's stable step is its stiffest member's; reads outside ``caching`` are fresh;
    a plain checkpoint holds no batch arrays and loads, a batch's is refused."""
    sims = at_one_dt(members(device, None), 60)
    batch = Batch(sims)
    for member, solo in zip(batch.members, sims):
        assert_same(member, solo)
    assert batch.sim.critical_dt == min(s.critical_dt for s in sims)
    a = batch.members[0]
    a.set_wall_velocity(TOP, 0.25)
    assert a.wall_state().velocity[TOP] == pytest.approx(0.25)
    import h5py

    import mhwarp.io.checkpoint as checkpoint
    sims[0].save_checkpoint(tmp_path / "plain.h5")
    with h5py.File(tmp_path / "plain.h5", "r") as f:
        assert "disk_member" not in f["model"] and "member_start_device" not in f["model"]
    mhwarp.Simulation.from_checkpoint(tmp_path / "plain.h5", device=device)
    with pytest.raises(ValueError, match="no checkpoint of its own"):
        checkpoint.save(batch.sim, tmp_path / "batch.h5")
    assert not (tmp_path / "batch.h5").exists()
    with pytest.raises(ValueError, match="join its members"):
        batch.sim.scene_now()


def test_members_must_agree_on_time_and_wall_friction(device):
    a, b = members(device, None)
    a.set_dt(0.5 * a.dt)
    a.run(10)
    b.run(10)
    with pytest.raises(ValueError, match="different simulated times"):
        Batch([a, b])
    scene = box_specimen(2, 140, 0.1, 0.45)
    scene.walls.friction[:] = 0.0
    with pytest.raises(ValueError, match="wall friction"):
        Batch([mhwarp.Simulation(box_specimen(1, 90, 0.08, 0.6), device=device),
               mhwarp.Simulation(scene, device=device)])


def test_a_batch_takes_its_stable_step_under_the_law_in_force(device):
    """set_contact on a batch: the critical step is its members' under the new law."""
    import copy
    sims = members(device, None)
    batch = Batch(sims)
    before = batch.sim.critical_dt
    stiff = mhwarp.LinearContact(3.0e10, 2.0e10, friction=0.5)
    with pytest.raises(mhwarp.StabilityError):
        batch.sim.set_contact(stiff)
    batch.sim.set_dt(0.05 * before)
    batch.sim.set_contact(stiff)
    alone = []
    for sim in sims:  # each specimen under the stiff law, on its own
        scene = copy.copy(sim.scene)
        scene.contact = stiff
        alone.append(mhwarp.critical_time_step(scene)[0])
    assert batch.sim.critical_dt == min(alone) < 0.5 * before
