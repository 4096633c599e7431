"""Contact sub-models declared once (mhwarp.physics.laws, kernels/contact_laws.py): a second
normal law, the Hertz-type spring F_n = k_h u^1.5, acts between disks and at walls against
its closed forms, is chosen by a scene key, and is named in no file but the sub-model ones."""

import json
import math
import re
import warnings
from pathlib import Path

import numpy as np
import pytest

import mhwarp
from mhwarp.biaxial.config import SettingWarning
from mhwarp.biaxial.schema import config_from_toml
from mhwarp.io.results import PARAMETER_UNITS
from mhwarp.physics.laws import ContactLaw, CoulombTangential, HertzNormal, LinearNormal
from mhwarp.simulation import scene_parameters

R = 0.00375
RHO = 2650.0
MASS = RHO * np.pi * R**2
KH = 6.0e10  # N/m^1.5
HERTZ = ContactLaw(HertzNormal(KH), CoulombTangential(2.0e8, 0.5))
ROOT = Path(__file__).resolve().parent.parent


def at_rest(scene, device):
    """A Simulation of ``scene`` at rest: its state's forces are those of the given positions."""
    sim = mhwarp.Simulation(scene, dt=1e-9, device=device)
    return sim, sim.state()


@pytest.mark.parametrize("overlap", [2.0e-6, 3.0e-5])
def test_hertz_pair_force_energy_and_wall_force_follow_the_power_law(device, overlap):
    """Two disks overlapping by u push each other apart with k_h u^1.5 (contact_state and
    the disk forces), store 2/5 k_h u^2.5; a disk pressed into a wall of stiffness k_h by u
    feels (and the wall reports) k_h u^1.5, the linear law's k u being another number."""
    scene = mhwarp.Scene(position=[[0.0, 0.0], [2 * R - overlap, 0.0]], radius=[R, R], density=RHO,
                         precision="float64")
    scene.contact = HERTZ
    sim, state = at_rest(scene, device)
    expected = KH * overlap**1.5
    np.testing.assert_allclose(state.force[1], [expected, 0.0], rtol=1e-12, atol=1e-12 * expected)
    np.testing.assert_allclose(state.force[0], [-expected, 0.0], rtol=1e-12, atol=1e-12 * expected)
    np.testing.assert_allclose(sim.contact_state().normal_force, [expected], rtol=1e-12)
    np.testing.assert_allclose(sim.potential_energy(), 0.4 * KH * overlap**2.5, rtol=1e-9)

    wall = mhwarp.Scene(position=[[0.05, R - overlap]], radius=[R], density=RHO, precision="float64")
    wall.contact = HERTZ
    wall.walls = mhwarp.Walls(normal=[[0.0, 1.0]], position=[0.0], stiffness=KH, friction=0.3)
    sim, state = at_rest(wall, device)
    np.testing.assert_allclose(state.force[0], [0.0, expected], rtol=1e-12, atol=1e-12 * expected)
    np.testing.assert_allclose(sim.wall_state().force, [expected], rtol=1e-12)
    np.testing.assert_allclose(sim.potential_energy(), 0.4 * KH * overlap**2.5, rtol=1e-9)
    assert abs(expected - 3.0e8 * overlap) > 1e-3 * expected  # not the linear law's force


def hertz_duration(reduced_mass, speed):
    """Contact time of F = k_h u^1.5 between bodies of reduced mass m* meeting at ``speed``:
    u_max = (5 m* v^2 / (4 k_h))^(2/5), t_c = 2 u_max / v * B(2/5, 1/2) * 2/5."""
    u_max = (5.0 * reduced_mass * speed**2 / (4.0 * KH)) ** 0.4
    integral = 0.4 * math.gamma(0.4) * math.gamma(0.5) / math.gamma(0.9)  # int_0^1 (1 - x^2.5)^-1/2 dx
    return 2.0 * u_max / speed * integral, u_max


@pytest.mark.parametrize("against", ["disk", "wall"])
def test_hertz_collision_is_elastic_and_lasts_the_closed_form_time(device, against):
    """A head-on collision of two disks (reduced mass m/2), or of one disk with a wall (m):
    restitution 1 and the Hertz contact time, within what the step allows."""
    v0 = 0.5
    if against == "disk":
        scene = mhwarp.Scene(position=[[-R - 1e-5, 0.0], [R + 1e-5, 0.0]], radius=[R, R], density=RHO,
                             velocity=[[v0, 0.0], [-v0, 0.0]], precision="float64")
        reduced, speed = MASS / 2.0, 2.0 * v0
    else:
        scene = mhwarp.Scene(position=[[0.05, R + 1e-5]], radius=[R], density=RHO, velocity=[[0.0, -v0]],
                             precision="float64")
        scene.walls = mhwarp.Walls(normal=[[0.0, 1.0]], position=[0.0], stiffness=KH)
        reduced, speed = MASS, v0
    scene.contact = HERTZ
    dt = 0.02 * mhwarp.critical_time_step(scene)[0]
    sim = mhwarp.Simulation(scene, dt=dt, device=device)
    duration, u_max = hertz_duration(reduced, speed)
    assert u_max < 0.01 * R
    in_contact = 0
    for _ in range(int(20 * duration / dt)):
        sim.run(1)
        x = sim.state().position
        overlap = 2 * R - (x[1, 0] - x[0, 0]) if against == "disk" else R - x[0, 1]
        if overlap > 0:
            in_contact += 1
        elif in_contact:
            break
    v = sim.state().velocity
    # the stiffest the contact gets: 3/2 k_h sqrt(u_max); Verlet's error is O((omega dt)^2)
    omega_dt = math.sqrt(1.5 * KH * math.sqrt(u_max) / reduced) * dt
    assert abs(in_contact * dt - duration) <= 2 * dt + duration * omega_dt**2, (in_contact * dt, duration)
    after = v[1, 0] - v[0, 0] if against == "disk" else v[0, 1]
    assert abs(after / speed - 1.0) <= omega_dt**2
    # linear at the same peak force would last pi sqrt(m*/k) with k = k_h sqrt(u_max): another time
    assert abs(math.pi * math.sqrt(reduced / (KH * math.sqrt(u_max))) - duration) > 10 * dt


def test_scene_key_selects_the_variant_with_its_outputs():
    """contact.normal_model = "hertz" with contact.hertz_stiffness [N/m^1.5] makes the law,
    the walls of the specimen take that stiffness, the results name the parameter with its
    unit, and a linear key set beside it is reported as unused."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", SettingWarning)
        config = config_from_toml('[contact]\nnormal_model = "hertz"\nhertz_stiffness = 5.0e10\n')
    law = config.contact
    assert law.normal == HertzNormal(5.0e10) and law.wall_stiffness == 5.0e10
    assert config.contact_with_friction(0.2).tangential.friction == 0.2
    scene = mhwarp.Scene(position=[[0.0, 0.0]], radius=[R])
    scene.contact = law
    params = scene_parameters(scene)
    assert params["contact_hertz_stiffness"] == 5.0e10 and "contact_normal_stiffness" not in params
    assert PARAMETER_UNITS["contact_hertz_stiffness"] == "N/m^1.5"
    with pytest.warns(SettingWarning, match='contact.normal_stiffness act only with contact.normal_model = "linear"'):
        config_from_toml('[contact]\nnormal_model = "hertz"\nnormal_stiffness = 1.0e8\n')
    with pytest.raises(mhwarp.SceneError, match="contact.hertz_stiffness"):
        config_from_toml('[contact]\nnormal_model = "hertz"\nhertz_stiffness = -1.0\n')
    assert isinstance(config_from_toml("").contact.normal, LinearNormal)


def test_laws_read_back_from_checkpoint_dicts():
    """A law's dict (checkpoints) reads back to the same law, a Hertz one too; a dict as the
    linear law wrote it before the sub-models were declared reads back to that law."""
    for law in (HERTZ, mhwarp.LinearContact(rolling=mhwarp.RollingResistance(0.2, 1e8, 0.1)),
                mhwarp.LinearContact(damping_ratio=0.3)):
        assert ContactLaw.from_dict(law.to_dict()) == law
    stored = {"normal": {"stiffness": 3.0e8, "damping_ratio": 0.0, "model": "LinearNormal"},
              "tangential": {"stiffness": 2.0e8, "friction": 0.4, "model": "CoulombTangential"}, "rolling": None}
    assert ContactLaw.from_dict(stored) == mhwarp.LinearContact(3.0e8, 2.0e8, 0.4)


def test_the_variant_is_named_only_in_the_sub_model_files():
    """Adding the Hertz law took its kernel function and its host declaration: no other
    source file of the package names it (the settings, outputs, stable step, servo, wall
    rows and observers iterate the sub-models)."""
    naming = set()
    for path in list((ROOT / "mhwarp").rglob("*.py")) + list((ROOT / "kernels").rglob("*.py")):
        if re.search(r"hertz", path.read_text(), flags=re.IGNORECASE):
            naming.add(path.relative_to(ROOT).as_posix())
    assert naming == {"kernels/contact_laws.py", "mhwarp/physics/laws.py"}


def test_walls_of_no_given_stiffness_take_the_normal_laws_default(tmp_path):
    """Walls.box() under the Hertz law meets disks with the Hertz law's default k_h (not the
    linear law's 3e8 N/m), its results file names the unit N/m^1.5; under the linear law
    the same walls take 3e8 N/m; a run cannot change its normal model (the walls' stiffness
    and the servo are that law's): set_contact refuses it in one line."""
    import h5py
    from mhwarp.io.writers import ResultsWriter
    from mhwarp.io.triggers import Periodic
    for law, stiffness, unit in ((HERTZ, HertzNormal.stiffness, "N/m^1.5"), (mhwarp.LinearContact(), 3.0e8, "N/m")):
        scene = mhwarp.Scene(position=[[0.01, 0.01]], radius=[R], density=RHO)
        scene.contact = law
        scene.walls = mhwarp.Walls.box(0.0, 0.02, 0.0, 0.02)
        out = tmp_path / law.normal.model
        sim = mhwarp.Simulation(scene, dt=1e-8, device="cpu", output_dir=out, writers=[ResultsWriter(Periodic(10))])
        assert scene.walls.stiffness_default  # the scene given is left as it was
        np.testing.assert_array_equal(sim.scene.walls.stiffness, [stiffness] * 4)
        sim.run(10)
        sim.close()
        with h5py.File(out / "run.h5", "r") as f:
            assert json.loads(f["parameters"].attrs["units"])["wall_stiffness"] == unit
    hertz = mhwarp.Scene(position=[[0.01, 0.01]], radius=[R], density=RHO)
    hertz.contact = HERTZ
    with pytest.raises(ValueError, match="normal model 'hertz' cannot become 'linear'") as refused:
        mhwarp.Simulation(hertz, dt=1e-8, device="cpu").set_contact(mhwarp.LinearContact())
    assert "\n" not in str(refused.value)


def test_a_default_wall_stiffness_is_replaced_whole_or_not_at_all():
    """The placeholder of walls of no given stiffness cannot be edited in place (the
    Simulation would overwrite the edit with the law's default); set whole, it is a given
    stiffness, checked as the constructor checks it."""
    walls = mhwarp.Walls.box(0.0, 0.02, 0.0, 0.02)
    with pytest.raises(ValueError, match="read-only"):
        walls.stiffness[0] = 5.0e8
    walls.stiffness = 5.0e8
    assert not walls.stiffness_default
    np.testing.assert_array_equal(walls.stiffness, [5.0e8] * 4)
    walls.stiffness[1] = 6.0e8  # a given stiffness is the user's to edit
    scene = mhwarp.Scene(position=[[0.01, 0.01]], radius=[R], density=RHO)
    scene.walls = walls
    np.testing.assert_array_equal(mhwarp.Simulation(scene, dt=1e-8, device="cpu").scene.walls.stiffness,
                                  [5.0e8, 6.0e8, 5.0e8, 5.0e8])
    walls.stiffness[2] = -5.0e8  # an edit in place that no setter sees: the Simulation names the wall
    with pytest.raises(mhwarp.SceneError, match=r"walls.stiffness\[2\]"):
        mhwarp.Simulation(scene, dt=1e-8, device="cpu")
    with pytest.raises(mhwarp.SceneError, match="walls.stiffness"):
        walls.stiffness = [1.0, -1.0, 1.0, 1.0]
