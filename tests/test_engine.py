"""Engine mechanics: the public API, neighbour list against brute force, capacity growth,
determinism, stability refusal, non-finite reporting, CPU/CUDA agreement."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import warp as wp

import mhwarp
from conftest import random_disks


def brute_force_pairs(position, radius, cutoff_extra):
    d = np.linalg.norm(position[:, None, :] - position[None, :, :], axis=2)
    i, j = np.nonzero(np.triu(d < radius[:, None] + radius[None, :] + cutoff_extra, k=1))
    return set(zip(i.tolist(), j.tolist()))


def gas_scene(rng, count=300, box=0.2, precision="float32", speed=2.0):
    position, radius = random_disks(rng, count, box, 0.002, 0.006)  # radius ratio 3
    scene = mhwarp.Scene(position=position, radius=radius, precision=precision,
                         velocity=rng.normal(0.0, speed, size=(count, 2)),
                         angular_velocity=rng.normal(0.0, 50.0, size=count))
    scene.walls = mhwarp.Walls.box(0.0, box, 0.0, box)
    return scene


def test_readme_snippet(device, tmp_path, monkeypatch):
    """The README's Python block, run as written (on this test's device, in a temporary folder)."""
    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    code = readme.split("## A first Python run")[1].split("```python\n")[1].split("```")[0]
    monkeypatch.chdir(tmp_path)
    namespace = {}
    exec(code.replace('device="cpu"', f'device="{device}"'), namespace)
    sim, state, bonds = namespace["sim"], namespace["state"], namespace["bonds"]
    assert state.position.shape == (2, 2) and state.velocity.shape == (2, 2)
    # 1000 steps of 10 ns; the bond only pulls the pair together, so momentum is conserved
    # and the centre of mass flies freely at m_0 v_0 / (m_0 + m_1)
    assert sim.time == pytest.approx(1e-5)
    mass = sim.scene.mass
    v_cm = mass[0] * 1.0 / mass.sum()
    np.testing.assert_allclose(mass @ state.velocity, [mass[0] * 1.0, 0.0], rtol=1e-12, atol=1e-15)
    x_cm0 = mass @ np.array([[-0.01, 0.0], [0.0, 0.0025]]) / mass.sum()
    np.testing.assert_allclose(mass @ state.position / mass.sum(), x_cm0 + [v_cm * 1e-5, 0.0], rtol=0, atol=1e-12)
    assert bonds.intact.all() and state.position[0, 0] > -0.01  # stretched, not broken
    for name in ("particles.pvd", "bonds.pvd", "breaks.vtp", "run.h5"):
        assert (tmp_path / "out" / name).exists(), name
    assert len(list((tmp_path / "out" / "particles").glob("*.vtp"))) == 11  # step 0, then every 100


def test_neighbor_list_matches_brute_force(device, rng):
    scene = gas_scene(rng)
    # capacity 2 forces the list to grow several times
    sim = mhwarp.Simulation(scene, device=device, neighbor_capacity=2)
    assert sim.neighbor_capacity > 2
    assert sim.neighbor_pairs() == brute_force_pairs(scene.position, scene.radius, sim.skin)
    builds = sim.rebuild_count
    for _ in range(6):
        sim.run(400)
        x = sim.state().position
        # every touching pair is listed (the skin guarantee between rebuilds)
        assert brute_force_pairs(x, scene.radius, 0.0) <= sim.neighbor_pairs()
        sim.rebuild_neighbors()
        assert sim.neighbor_pairs() == brute_force_pairs(x, scene.radius, sim.skin)
    assert sim.rebuild_count - builds > 12, "the motion should have triggered rebuilds"


def test_rows_sorted_and_symmetric(device, rng):
    sim = mhwarp.Simulation(gas_scene(rng), device=device)
    sim.run(500)
    index, count, shear = sim.neighbor_rows()
    if sim.device.is_cpu:
        # the CPU's half-pair kernel keeps a pair's history in the lower disk's row only
        from mhwarp.engine.state import symmetrize_history
        shear = symmetrize_history(index, count, shear)
    lookup = {}
    for i in range(len(count)):
        row = index[i, :count[i]]
        assert np.all(np.diff(row) > 0)
        for k, j in enumerate(row):
            lookup[(i, int(j))] = shear[i, k]
    assert any(value != 0 for value in lookup.values())
    for (i, j), value in lookup.items():
        assert lookup[(j, i)] == value  # both rows hold bitwise the same history


def test_bitwise_deterministic(device, rng):
    scene = gas_scene(rng, count=200)
    results = []
    for _ in range(2):
        sim = mhwarp.Simulation(scene, device=device)
        sim.run(1500)
        st = sim.state()
        results.append((st.position, st.velocity, st.angular_velocity, sim.wall_state().force))
    for a, b in zip(*results):
        assert np.array_equal(a, b)


def test_dt_above_critical_is_refused(device):
    scene = mhwarp.Scene(position=[[0.0, 0.0], [0.01, 0.0]], radius=[0.005, 0.005])
    dt_crit, _ = mhwarp.critical_time_step(scene)
    m = 2650.0 * np.pi * 0.005**2
    # K_s / K_n = 2/3: the highest mode of six neighbours is the co-rotating one,
    # omega^2 = 4 z K_s / m with z = 6 (2/omega is a quarter of the single-spring 2 sqrt(m/K_n))
    assert dt_crit == pytest.approx(2.0 / np.sqrt(24 * 2.0e8 / m), rel=1e-9)
    with pytest.raises(mhwarp.StabilityError, match="critical step"):
        mhwarp.Simulation(scene, dt=1.5 * dt_crit, device=device)
    sim = mhwarp.Simulation(scene, dt=1.5 * dt_crit, allow_unstable=True, device=device)
    assert sim.dt == pytest.approx(1.5 * dt_crit)


def test_injected_nan_is_reported(device, rng):
    """A non-finite velocity set after step 120 is reported at step 120, at that disk, before
    any further step; one that a step makes is reported at that step, at the disk whose own
    state went first (not at the lower-numbered neighbours its bonds hand NaN forces to)."""
    sim = mhwarp.Simulation(gas_scene(rng, count=50), device=device)
    sim.run(120)
    velocity = sim.state().velocity
    velocity[37] = [np.nan, 0.0]
    velocity[41] = [np.inf, 0.0]
    sim.set_state(velocity=velocity)
    with pytest.raises(mhwarp.NonFiniteStateError, match="step 120") as error:
        sim.run(200)
    assert error.value.disk == 37 and error.value.step == 120 and error.value.what == "state"
    assert sim.step_count == 120 and error.value.stopped == 120
    # a bonded grid: disk 13's velocity set to NaN after step 5; its bonds hand NaN forces to
    # the lower-numbered neighbours 9 and 12 in the same evaluation
    n = 4
    position = np.array([[i * 0.002, j * 0.002] for i in range(n) for j in range(n)])
    scene = mhwarp.Scene(position=position, radius=np.full(16, 0.001), precision="float64",
                         external_force=np.zeros((16, 2)))
    scene.bonds = mhwarp.Bonds.at_contacts(scene, beta=0.5)
    grid = mhwarp.Simulation(scene, device=device, graph_steps=10)
    grid.run(5)
    velocity = grid.state().velocity
    velocity[13, 1] = np.nan
    grid.set_state(velocity=velocity)
    with pytest.raises(mhwarp.NonFiniteStateError) as error:
        grid.run(100)
    assert (error.value.step, error.value.disk, error.value.what, grid.step_count) == (5, 13, "state", 5)
    # a state set right again is judged afresh (two free disks: no history took the NaN in)
    pair = mhwarp.Simulation(mhwarp.Scene(position=[[0.0, 0.0], [0.1, 0.0]], radius=[0.004, 0.004]),
                             device=device)
    pair.set_state(velocity=[[np.nan, 0.0], [0.0, 0.0]])
    with pytest.raises(mhwarp.NonFiniteStateError):
        pair.run(10)
    pair.set_state(velocity=[[0.1, 0.0], [0.0, 0.0]])
    pair.run(10)
    assert pair.step_count == 10
    # an infinite load on disk 13 from step 6 on (set_external_load refuses one, so it is
    # written to the device as a blow-up would): its force is the first non-finite value,
    # found inside step 6, whether step 6 ends a chunk or not
    load = np.zeros((16, 2))
    load[13, 0] = np.inf
    with pytest.raises(mhwarp.SceneError, match="external_force"):
        grid.set_external_load(force=load)
    for graph_steps, stopped in ((10, 15), (1, 6)):
        grid = mhwarp.Simulation(scene, device=device, graph_steps=graph_steps)
        grid.run(5)
        grid.control.external_force.assign(wp.array(load, dtype=grid.control.external_force.dtype, device=device))
        with pytest.raises(mhwarp.NonFiniteStateError, match="its force") as error:
            grid.run(100)
        assert (error.value.step, error.value.disk, error.value.what, grid.step_count) == (6, 13, "force", stopped)


@pytest.mark.parametrize("precision", ["float32", "mixed", "float64"])
@pytest.mark.parametrize("name", ["gas", "lattice"])
def test_devices_agree_with_cpu_reference(device, name, precision):
    """CPU and CUDA agree: each device reproduces the stored CPU run (tests/make_reference.py)
    within what one rounding error of the input grows to over the same run."""
    from reference_scenes import REFERENCE_STEPS, reference_scene
    ref = np.load(Path(__file__).parent / "data" / f"reference_{name}_{precision}.npz")
    made_with = json.loads(str(ref["made_with"]))  # how, when and from which commit
    assert made_with["steps"] == REFERENCE_STEPS and not made_with["engine_modified"], made_with
    eps = np.finfo(np.float64 if precision == "float64" else np.float32).eps  # of the forces
    runs = []
    for perturbation in (0.0, eps):
        sim = mhwarp.Simulation(reference_scene(name, precision, perturbation), device=device)
        sim.run(REFERENCE_STEPS)
        runs.append(sim)
    x, x_perturbed = runs[0].state().position, runs[1].state().position
    growth = np.max(np.abs(x_perturbed - x))  # one rounding error after the run
    difference = np.max(np.abs(x - ref["position"]))
    scale = np.max(np.abs(ref["position"]))
    assert difference <= 10 * growth + 100 * eps * scale, (difference, growth)
    assert np.array_equal(runs[0].bond_state().intact, ref["intact"])


@pytest.mark.parametrize("formation", ["parallel", "takeover"])
@pytest.mark.parametrize("name", ["gas", "lattice"])
def test_both_sided_pairs_agree_with_half_pairs(device, name, formation):
    """The GPU's way (every pair and bond evaluated from both ends, end copies of the bond
    state, per-disk wall forces reduced level by level), on the CPU or on a GPU, reproduces
    the CPU's half-pair run within what one rounding error of the input grows to, and the
    two ends' copies of every bond stay bitwise equal."""
    from reference_scenes import reference_scene
    if formation == "takeover" and name == "gas":
        pytest.skip("the gas has no bonds")
    runs = []
    # the CPU's half pairs, the same perturbed by one rounding error, and both-sided pairs:
    # the GPU's own on a GPU, the GPU's way on the CPU
    gpu = not wp.get_device(device).is_cpu
    for where, half_pairs, perturbation in (("cpu", None, 0.0), ("cpu", None, 1.2e-7),
                                             (device, None if gpu else False, 0.0)):
        scene = reference_scene(name, "float32", perturbation)
        if scene.bonds is not None:
            scene.bonds = dataclasses.replace(scene.bonds, formation=formation)
        sim = mhwarp.Simulation(scene, device=where, half_pairs=half_pairs)
        if sim.model.wall_count:
            sim.set_wall_servo(3, 2.0e4)
        sim.run(300)
        runs.append(sim)
    reference, perturbed, both = runs
    growth = np.max(np.abs(perturbed.state().position - reference.state().position))
    scale = np.max(np.abs(reference.state().position))
    difference = np.max(np.abs(both.state().position - reference.state().position))
    assert difference <= 10 * growth + 100 * 1.2e-7 * scale, (difference, growth)
    assert np.array_equal(both.bond_state().intact, reference.bond_state().intact)
    assert both.bond_state().intact.size == 0 or not both.bond_state().intact.all()  # bonds did break
    s = both.state_data
    if both.model.bond_count:  # the two ends of every bond hold the same state
        ends = s.end_shear.numpy().reshape(-1)
        ids = both.model.bond_id.numpy()
        order = np.argsort(ids, kind="stable")
        pairs = ends[order].reshape(-1, 2)
        assert np.array_equal(pairs[:, 0], pairs[:, 1])
        intact = s.end_intact.numpy()[order].reshape(-1, 2)
        assert np.array_equal(intact[:, 0], intact[:, 1])
        np.testing.assert_array_equal(intact[:, 0], s.bond_intact.numpy())


def test_unknown_device_is_a_clear_error():
    scene = mhwarp.Scene(position=[[0.0, 0.0]], radius=[0.003])
    with pytest.raises(ValueError, match="'cuda:7' is not available here"):
        mhwarp.Simulation(scene, device="cuda:7")
    from mhwarp.cli import main
    assert main(["run", "--device", "cuda:7"]) == 2


def test_unspecialised_kernels_give_the_same_run(device, rng):
    """specialize=False compiles every optional term in; for a scene that uses none of them
    the terms add exact zeros, so the run is bitwise the same (what the benchmark compares)."""
    scene = gas_scene(rng, count=150)
    a = mhwarp.Simulation(scene, device=device)
    b = mhwarp.Simulation(scene, device=device, specialize=False)
    assert not a.features["bonds"] and b.features["bonds"] and b.features["local_damping"]
    a.run(600)
    b.run(600)
    assert np.array_equal(a.state().position, b.state().position)


@pytest.mark.parametrize("name", ["gas", "lattice"])
def test_fused_captured_steps_equal_separate_kernels(device, name):
    """Inside a captured run one kernel ends a step and starts the next; launched one by one
    the step uses the separate kernels. Same operations in the same order: the same bits
    (positions, velocities, wall positions under a servo, bond state)."""
    from reference_scenes import reference_scene

    runs = []
    for use_graph in (True, False):
        scene = reference_scene(name, "float32")
        sim = mhwarp.Simulation(scene, device=device, use_graph=use_graph)
        if sim.model.wall_count:
            sim.set_wall_servo(3, 2.0e4)
        sim.run(237)  # chunks of 50 and a remainder
        runs.append(sim)
    a, b = runs
    assert a.step_count == b.step_count == 237
    np.testing.assert_array_equal(a.state().position, b.state().position)
    np.testing.assert_array_equal(a.state().velocity, b.state().velocity)
    np.testing.assert_array_equal(a.state().angular_velocity, b.state().angular_velocity)
    np.testing.assert_array_equal(a.wall_state().position, b.wall_state().position)
    np.testing.assert_array_equal(a.bond_state().intact, b.bond_state().intact)


def test_time_is_accumulated_across_dt_changes(device):
    """sim.time sums the steps actually taken: 1,000 steps of 1 us, then dt halved, is 1 ms
    (not 0.5 ms), and a bond that breaks later records that time; a checkpoint keeps it."""
    radius = 0.004
    scene = mhwarp.Scene(position=[[0.0, 0.0], [2 * radius, 0.0]], radius=[radius, radius], precision="float64")
    scene.bonds = mhwarp.Bonds.at_contacts(scene, beta=0.5)
    sim = mhwarp.Simulation(scene, dt=1.0e-7, device=device)
    sim.run(1000)
    assert sim.time == pytest.approx(1.0e-4, rel=1e-12)
    sim.set_dt(0.5e-7)
    assert sim.time == pytest.approx(1.0e-4, rel=1e-12)
    sim.run(1000)
    assert sim.time == pytest.approx(1.5e-4, rel=1e-12)
    sim.set_state(velocity=[[-1.0, 0.0], [1.0, 0.0]])  # pulled apart: the bond breaks in tension
    sim.run(200)
    bonds = sim.bond_state()
    step = int(bonds.break_step[0])
    assert step > 1000
    assert bonds.break_time[0] == pytest.approx(1.0e-4 + (step - 1000) * 0.5e-7, rel=1e-12)
    assert bonds.break_mode[0] == 1  # tension


def test_time_survives_a_checkpoint(device, tmp_path):
    scene = mhwarp.Scene(position=[[0.0, 0.0], [0.02, 0.0]], radius=[0.004, 0.004], precision="float64")
    sim = mhwarp.Simulation(scene, dt=1.0e-6, device=device)
    sim.run(100)
    sim.set_dt(2.5e-7)
    sim.run(40)
    path = sim.save_checkpoint(tmp_path / "c.h5")
    resumed = mhwarp.Simulation.from_checkpoint(path, device=device)
    assert resumed.time == pytest.approx(1.0e-4 + 40 * 2.5e-7, rel=1e-12)
    assert resumed.dt == 2.5e-7


def test_control_changes_reach_captured_graphs(device, rng):
    """Cundall's alpha, friction and dt changed between runs act the same with and without
    captured graphs (alpha and dt are launch arguments, friction a device array)."""
    runs = []
    for use_graph in (True, False):
        scene = gas_scene(np.random.default_rng(3), precision="float64")
        scene.local_damping = 0.7
        sim = mhwarp.Simulation(scene, device=device, use_graph=use_graph, graph_steps=10)
        sim.run(20)
        sim.set_local_damping(0.1)
        sim.run(20)
        sim.set_friction(0.1)
        sim.set_dt(0.5 * sim.dt)
        sim.run(20)
        runs.append(sim.state())
    assert np.array_equal(runs[0].velocity, runs[1].velocity)
    assert np.array_equal(runs[0].position, runs[1].position)


def test_a_new_contact_law_is_checked_and_takes_effect(device, rng):
    """set_contact: a law with a dashpot (one more parameter) replaces the linear one; a law
    whose stable step is below dt is refused, leaving the law in force unchanged."""
    scene = gas_scene(np.random.default_rng(4), precision="float64")
    sim = mhwarp.Simulation(scene, device=device, graph_steps=10)
    sim.run(20)
    damped = mhwarp.LinearContact(3.0e8, 2.0e8, 0.5, damping_ratio=0.3)
    sim.set_contact(damped)
    assert sim.contact == damped
    sim.run(20)
    assert sim.features["contact_law"]["normal"] == "linear_dashpot"
    with pytest.raises(mhwarp.StabilityError, match="new contact law"):
        sim.set_contact(mhwarp.LinearContact(3.0e10, 2.0e10, 0.5))
    assert sim.contact == damped
