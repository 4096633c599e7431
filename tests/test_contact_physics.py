"""Unbonded contact law against closed forms, with tolerances derived from dt."""

import numpy as np
import pytest

import mhwarp
from conftest import random_disks

R = 0.00375
RHO = 2650.0
MASS = RHO * np.pi * R**2
KN, KS, MU = 3.0e8, 2.0e8, 0.5


def test_head_on_collision_duration_and_restitution(device):
    v0 = 0.5
    scene = mhwarp.Scene(position=[[-R - 1e-4, 0.0], [R + 1e-4, 0.0]], radius=[R, R], density=RHO,
                         velocity=[[v0, 0.0], [-v0, 0.0]], precision="float64")
    dt_crit, _ = mhwarp.critical_time_step(scene)
    dt = 0.01 * dt_crit
    sim = mhwarp.Simulation(scene, dt=dt, device=device)
    reduced = MASS / 2.0
    omega = np.sqrt(KN / reduced)
    duration = np.pi / omega
    in_contact, steps = 0, 0
    while steps < 20 * duration / dt:
        sim.run(1)
        steps += 1
        x = sim.state().position
        if 2 * R - (x[1, 0] - x[0, 0]) > 0:
            in_contact += 1
        elif in_contact:
            break
    v = sim.state().velocity
    # entry and exit each fall somewhere inside a step; velocity Verlet shifts the
    # oscillator's frequency by (omega dt)^2 / 24 relative
    assert abs(in_contact * dt - duration) <= 2 * dt + duration * (omega * dt) ** 2 / 24
    restitution = (v[1, 0] - v[0, 0]) / (2 * v0)  # separation over approach speed
    # the force switching on and off inside a step perturbs the energy by O((omega dt)^2)
    assert abs(restitution - 1.0) <= (omega * dt) ** 2
    np.testing.assert_allclose(v[:, 1], 0.0, atol=1e-12)
    assert abs(v[0, 0] + v[1, 0]) < 1e-12  # momentum


def test_slip_to_roll_on_frictional_wall(device):
    g, v0 = 9.81, 1.0
    overlap = MASS * g / KN  # start at rest on the wall in the normal direction
    scene = mhwarp.Scene(position=[[0.0, R - overlap]], radius=[R], density=RHO,
                         velocity=[[v0, 0.0]], gravity=(0.0, -g), precision="float64")
    scene.contact = mhwarp.LinearContact(KN, KS, MU)
    scene.walls = mhwarp.Walls(normal=[[0.0, 1.0]], position=[0.0], stiffness=KN, friction=MU)
    dt = 2.0e-6
    sim = mhwarp.Simulation(scene, dt=dt, device=device)
    t_roll = v0 / (3 * MU * g)           # slip v0 - 3 mu g t vanishes
    sample = 50
    times, speed, slip = [], [], []
    while sim.time < 1.6 * t_roll:
        sim.run(sample)
        st = sim.state()
        times.append(sim.time)
        speed.append(st.velocity[0, 0])
        slip.append(st.velocity[0, 0] + st.angular_velocity[0] * R)
    times, speed, slip = map(np.asarray, (times, speed, slip))
    # tangential spring of the rolling disk: effective mass m/3, period 2 pi sqrt(m/(3 k_s))
    spring_period = 2 * np.pi * np.sqrt(MASS / (3 * KS))
    rolling_from = times[np.argmax(np.abs(slip) < 1e-3 * v0)]
    assert abs(rolling_from - t_roll) <= sample * dt + spring_period
    # while slipping: v = v0 - mu g t
    slipping = times < 0.9 * t_roll
    np.testing.assert_allclose(speed[slipping], v0 - MU * g * times[slipping], rtol=0, atol=1e-4 * v0)
    # rolling: 2/3 v0, up to the oscillation of the stuck tangential spring, whose
    # velocity amplitude is at most mu m g / sqrt(k_s m/3)
    amplitude = MU * MASS * g / np.sqrt(KS * MASS / 3)
    rolling = times > 1.1 * t_roll
    assert np.all(np.abs(speed[rolling] - 2.0 / 3.0 * v0) <= amplitude + 1e-6)


@pytest.mark.parametrize("precision", ["float64", "float32"])
def test_frictionless_gas_conserves_energy(device, precision):
    rng = np.random.default_rng(7)
    count, box = 100, 0.12
    position, radius = random_disks(rng, count, box, 0.003, 0.0045)
    scene = mhwarp.Scene(position=position, radius=radius, precision=precision,
                         velocity=rng.normal(0.0, 1.0, size=(count, 2)))
    scene.contact = mhwarp.LinearContact(KN, KS, friction=0.0)
    scene.walls = mhwarp.Walls.box(0.0, box, 0.0, box, stiffness=KN)
    dt_crit, _ = mhwarp.critical_time_step(scene)
    fraction = 0.05
    sim = mhwarp.Simulation(scene, dt=fraction * dt_crit, device=device)
    e0 = sim.kinetic_energy() + sim.potential_energy()
    energies = []
    for _ in range(100):
        sim.run(1000)
        energies.append(sim.kinetic_energy() + sim.potential_energy())
    # Velocity Verlet keeps a shadow energy within O((omega dt)^2) of the true one per
    # contact, omega dt = 2 sqrt(2) dt/dt_crit for a pair of the lightest disks; contacts
    # switching on inside a step add errors of the same order that do not accumulate
    # systematically. Kinetic energy is sampled between collisions mostly, so the bound
    # (omega dt)^2 holds on the total; float32 adds ~1e-7 per step in random walk.
    omega_dt = 2 * np.sqrt(2) * fraction
    bound = omega_dt**2 + (0.0 if precision == "float64" else 100 * np.sqrt(1e5) * 1.2e-7)
    drift = np.max(np.abs(np.asarray(energies) - e0)) / e0
    assert drift < bound, (drift, bound)
    assert sim.rebuild_count > 10


def test_sticking_contact_keeps_history_across_rebuilds(device):
    # three disks in a row pressed by a servo-free overlap, middle one pushed sideways slowly
    position = np.array([[0.0, 0.0], [2 * R - 2e-6, 0.0], [4 * R - 4e-6, 0.0]])
    velocity = np.array([[0.0, 0.0], [0.0, 1e-3], [0.0, 0.0]])
    scene = mhwarp.Scene(position=position, radius=[R, R, R], velocity=velocity, precision="float64")
    dt = 1e-7

    def run(forced):
        sim = mhwarp.Simulation(scene, dt=dt, device=device, rebuild="always" if forced else "skin")
        for _ in range(10):
            sim.run(10)
            if forced:
                before = sim.contact_state()
                sim.rebuild_neighbors()
                after = sim.contact_state()
                assert np.array_equal(before.pairs, after.pairs)
                assert np.array_equal(before.shear_force, after.shear_force)
        return sim

    forced, plain = run(True), run(False)
    assert forced.rebuild_count >= 100 > plain.rebuild_count
    cs = forced.contact_state()
    assert len(cs.pairs) == 2
    # a sticking contact: |F_s| well below mu F_n and equal to what no rebuild gives
    assert np.all(np.abs(cs.shear_force) > 0) and np.all(np.abs(cs.shear_force) < MU * cs.normal_force)
    assert np.array_equal(cs.shear_force, plain.contact_state().shear_force)
    assert np.array_equal(forced.state().position, plain.state().position)
