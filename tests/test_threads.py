"""Several CPU threads for one run (mhwarp.engine.threads): the state after N steps is the
same to the bit for 1, 2 and 3 threads, on a bonded specimen under servo walls (bonds
breaking, the neighbour rows growing) and on a batch; the first non-finite state is
reported alike. One thread is the captured graph of the one-pass half-pair kernel, so
these tests hold the split gather (kernels/forces.py, ``stage``) to that kernel's bits."""

import numpy as np
import pytest
import warp as wp

import mhwarp
from mhwarp.batch import Batch
from mhwarp.engine.threads import available_cores, resolve_threads, split
from test_batch import BOTTOM, LEFT, RIGHT, TOP, assert_same, at_one_dt, box_specimen, loaded

THREADS = (1, 2, 3)
# (threads, how the threaded replays run): spinning graphs and lock-woken launches, which
# the threads choose between by the machine's load (engine/threads.py, may_spin)
RUNS = ((1, None), (2, "spin"), (2, "lock"), (3, "spin"), (3, "lock"), (2, "single"))


def set_mode(sim, mode):
    if mode is not None:
        sim.solver._pool.mode = mode
    return sim


@pytest.fixture
def cpu_only(device):
    if device != "cpu":
        pytest.skip("threads apply to the CPU only (a GPU ignores them)")
    return device


def lattice_scene(rolling=False, formation="parallel", columns=15, rows=16):
    """Disks on a triangular lattice whose pitch is below the largest diameter, in a wall box
    with friction: about half the neighbours overlap, and every neighbour pair is bonded, so
    many pairs act as a bond and a contact at once."""
    rng = np.random.default_rng(27)
    r_max, pitch = 0.004, 0.00795
    k = np.arange(columns * rows)
    row, col = k // columns, k % columns
    position = np.stack([(col + 0.5 * (row % 2)) * pitch + r_max, row * pitch * np.sqrt(3) / 2 + r_max], axis=1)
    radius = rng.uniform(0.0039, r_max, size=k.size)
    scene = mhwarp.Scene(position=position, radius=radius, precision="mixed",
                         velocity=rng.normal(0.0, 0.1, size=(k.size, 2)),
                         angular_velocity=rng.normal(0.0, 20.0, size=k.size))
    if rolling:
        scene.contact = mhwarp.ContactLaw(rolling=mhwarp.RollingResistance(coefficient=0.1))
    top = position.max(axis=0) + r_max
    scene.walls = mhwarp.Walls.box(0.0, top[0], 0.0, top[1], friction=0.3)
    scene.bonds = mhwarp.Bonds.at_contacts(scene, beta=0.5, gap_tolerance=0.0003, formation=formation)
    return scene


def specimen(threads, formation="parallel", rolling=False, half_pairs=None, capacity=12):
    """240 bonded disks, lateral walls servo-held, platens driven in: about half the bonds
    break in 300 steps."""
    sim = mhwarp.Simulation(lattice_scene(rolling, formation), device="cpu", threads=threads, half_pairs=half_pairs,
                            neighbor_capacity=capacity, skin=2.0e-5)  # (a thin skin: rebuilds every few steps)
    sim.set_wall_servo(LEFT, 2.0e5)
    sim.set_wall_servo(RIGHT, 2.0e5)
    sim.set_wall_velocity(BOTTOM, 0.4, ramp_time=2e-5)
    sim.set_wall_velocity(TOP, 0.4, ramp_time=2e-5)
    return sim


@pytest.mark.parametrize("formation, rolling, half_pairs, capacity", [
    ("parallel", False, None, 12), ("takeover", True, None, 3), ("parallel", True, False, 12)])
def test_any_thread_count_gives_the_bits_of_one(cpu_only, formation, rolling, half_pairs, capacity):
    """300 steps at 1, 2 and 3 threads (both ways of replaying): every disk, wall, bond and contact quantity equal to
    the bit. Cases: parallel bonds (the CPU's half pairs); takeover bonds with rolling
    resistance from 3 neighbour slots (the rows grow while threaded); the GPU's both-sided
    evaluation on the CPU (half_pairs=False)."""
    sims = [set_mode(specimen(t, formation, rolling, half_pairs, capacity), mode) for t, mode in RUNS]
    for sim in sims:
        sim.run(300)
    assert [s.threads for s in sims] == [t for t, _ in RUNS]
    assert [sims[k].solver._pool.spun > 0 for k in (1, 3)] == [True, True]
    assert [sims[k].solver._pool.locked > 0 for k in (2, 4)] == [True, True]
    assert sims[5].solver._pool.singled > 0 and sims[5].solver._pool.spun == 0
    reference = sims[0]
    broken = int(np.sum(~reference.bond_state().intact))
    assert 0 < broken < 0.8 * reference.model.bond_count, "the test would not see both breaks and intact bonds"
    assert reference.rebuild_count > 1
    if capacity < 12:
        assert reference.neighbor_capacity > capacity  # the rows grew
    for sim in sims[1:]:
        assert_same(sim, reference)
        a, b = sim.neighbor_rows(), reference.neighbor_rows()
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)


def test_a_batch_gives_the_bits_of_one_thread(cpu_only):
    """A batch of two specimens (their own walls and servo limits), 250 steps in the batch at
    1, 2 and 3 threads: every member equal to the bit."""
    batches = []
    for threads, mode in RUNS:
        scenes = [box_specimen(1, 90, 0.08, 0.6, "mixed"), box_specimen(2, 140, 0.1, 0.45, "mixed")]
        scenes[0].walls.servo_max_speed = 0.9
        sims = at_one_dt([loaded(mhwarp.Simulation(s, device="cpu", threads=1)) for s in scenes], 50)
        batch = Batch(sims, threads=threads)
        set_mode(batch.sim, mode)
        assert batch.sim.threads == threads
        batch.sim.run(250)
        batches.append(batch)
    assert int(np.sum(~batches[0].members[1].bond_state().intact)) > 0
    for batch in batches[1:]:
        for member, reference in zip(batch.members, batches[0].members):
            assert_same(member, reference)


def test_the_first_non_finite_state_is_reported_alike(cpu_only):
    """A disk set far inside another makes a non-finite state (an infinite velocity): the
    step, the disk and what was non-finite are the same on 1 and 3 threads (both ways) (the status
    flags of each thread's range are merged, not raced)."""
    reports = []
    for threads, mode in ((1, None), (3, "spin"), (3, "lock")):
        sim = set_mode(specimen(threads), mode)
        sim.run(20)
        velocity = sim.state().velocity
        velocity[[181, 100]] = np.inf  # in the ranges of the second and third of 3 threads
        sim.set_state(velocity=velocity)
        with pytest.raises(mhwarp.NonFiniteStateError) as caught:
            sim.run(10)
        reports.append(str(caught.value))
    assert reports[0] == reports[1] == reports[2]
    assert "disk 100" in reports[0]


def test_threads_resolve_to_one_or_the_cores_this_process_may_use():
    cpu = wp.get_device("cpu")
    assert resolve_threads(None, cpu) == 1  # one unless asked (threads gain little on small CPUs)
    assert resolve_threads(0, cpu) == available_cores()
    assert resolve_threads(3, cpu) == 3
    for bad in (-1, 1.5, "2", True):
        with pytest.raises(ValueError):
            resolve_threads(bad, cpu)
    assert split(10, 3) == [(0, 4), (4, 7), (7, 10)]
    assert split(2, 3) == [(0, 1), (1, 2)]


def test_a_gpu_ignores_threads(device):
    if device == "cpu":
        pytest.skip("a GPU's case")
    assert resolve_threads(8, wp.get_device(device)) == 1


def test_many_ranges_and_a_change_of_replay_on_the_way(cpu_only):
    """8 threads (ranges of 30 disks: pairs cross several ranges) launch by launch, and 2
    threads switching between spinning graphs, lock-woken launches and one thread's graph
    every 50 steps: the bits of one thread after 300 steps."""
    reference = specimen(1)
    reference.run(300)
    many = set_mode(specimen(8), "lock")
    many.run(300)
    assert_same(many, reference)
    switching = specimen(2)
    for chunk in range(6):
        set_mode(switching, ("spin", "lock", "single")[chunk % 3])
        switching.run(50)
    pool = switching.solver._pool
    assert pool.spun > 0 and pool.locked > 0 and pool.singled > 0
    assert_same(switching, reference)


def brute_windows(rows, bond_rows, n):
    """cross_from and handover_to of kernels/windows.py by their definitions."""
    partners = [sorted(set(r) | set(b)) for r, b in zip(rows, bond_rows)]
    cross = [min([i for i in range(b) if partners[i] and max(partners[i]) >= b], default=b) for b in range(n + 1)]
    hand = [max([j + 1 for j in range(a, n) if partners[j] and min(partners[j]) < a], default=a)
            for a in range(n + 1)]
    return np.array(cross), np.array(hand)


@pytest.mark.parametrize("bonded", [False, True])
def test_the_split_gathers_windows_are_those_of_their_definition(cpu_only, bonded):
    """Random symmetric rows (some empty, some partners far away) and bond rows: the windows
    the kernel finds in one walk are the brute-force ones for every possible boundary."""
    from mhwarp.kernels.windows import pair_windows
    rng = np.random.default_rng(5)
    n, capacity = 60, 6
    pairs = set()
    for i in range(n):
        for _ in range(rng.integers(0, 3)):
            j = int(np.clip(i + rng.integers(-4, 5) + (25 if rng.random() < 0.05 else 0), 0, n - 1))
            if j != i:
                pairs.add((min(i, j), max(i, j)))
    rows = [[] for _ in range(n)]
    for a, b in pairs:
        rows[a].append(b)
        rows[b].append(a)
    bond_rows = [[] for _ in range(n)]
    if bonded:
        for _ in range(20):
            a, b = sorted(rng.choice(n, 2, replace=False))
            bond_rows[a].append(b)
            bond_rows[b].append(a)
    rows, bond_rows = [sorted(r)[:capacity] for r in rows], [sorted(set(b)) for b in bond_rows]
    index = np.zeros((n, capacity), np.int32)
    for i, r in enumerate(rows):
        index[i, :len(r)] = r
    offset = np.concatenate([[0], np.cumsum([len(b) for b in bond_rows])]).astype(np.int32)
    partner = np.array([j for b in bond_rows for j in b], np.int32)
    arr = lambda x: wp.array(np.asarray(x, np.int32), dtype=wp.int32, device="cpu")  # noqa: E731
    cross, hand = wp.zeros(n + 1, dtype=wp.int32, device="cpu"), wp.zeros(n + 1, dtype=wp.int32, device="cpu")
    wp.launch(pair_windows, 1, [wp.zeros(8, dtype=wp.int32, device="cpu"), capacity, arr(index.ravel()),
                                arr([len(r) for r in rows]), arr(offset if bonded else np.zeros(0)),
                                arr(partner), cross, hand], device="cpu")
    expected_cross, expected_hand = brute_windows(rows, bond_rows, n)
    np.testing.assert_array_equal(cross.numpy(), expected_cross)
    np.testing.assert_array_equal(hand.numpy(), expected_hand)


def test_the_windows_narrow_the_launches_before_each_range(cpu_only):
    """On the bonded lattice the launches before a range's own have work near its ends only:
    well under half of a range (they walked all of it before)."""
    sim = specimen(2)
    sim.run(20)
    solver = sim.solver
    n = sim.model.particle_count
    (a, b), (c, d) = split(n, 2)
    cross_from, handover_to = solver._cross_from.numpy(), solver._handover_to.numpy()
    assert a <= cross_from[b] <= b and c <= handover_to[c] <= d
    assert b - cross_from[b] < 0.25 * (b - a) and handover_to[c] - c < 0.25 * (d - c)
    assert cross_from[b] < b and handover_to[c] > c  # (pairs do cross the boundary)


@pytest.mark.parametrize("before, after", [(2, 3), (1, 2), (2, 1)])
def test_a_checkpoint_goes_on_at_another_thread_count_with_the_same_bits(cpu_only, tmp_path, before, after):
    """A bonded specimen under servo walls checkpointed after 60 steps at one thread count
    and resumed at another: after 60 more steps, the bits of 120 steps not stopped (the
    split gather's windows and wall lists are made anew from the loaded rows)."""
    reference = specimen(1)
    reference.run(120)
    first = specimen(before)
    first.run(60)
    path = first.save_checkpoint(tmp_path / "half.h5")
    resumed = mhwarp.Simulation.from_checkpoint(path, threads=after)
    resumed.run(60)
    assert_same(resumed, reference)


def test_contacts_carried_into_rows_that_grow_keep_the_bits_on_threads(cpu_only):
    """carry_contacts_from into a simulation of short rows (they grow on the first build):
    the same bits at 1, 2 and 3 threads."""
    runs = []
    for threads in (1, 2, 3):
        source = specimen(threads)
        source.run(40)
        target = specimen(threads, capacity=4)
        target.set_state(position=source.state().position, velocity=source.state().velocity)
        target.carry_contacts_from(source)
        target.run(40)
        runs.append(target)
    assert_same(runs[1], runs[0])
    assert_same(runs[2], runs[0])
