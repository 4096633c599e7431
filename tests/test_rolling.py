"""Rolling resistance at unbonded contacts (mhwarp.physics.laws.RollingResistance): the
moment-rotation curve of one contact against the elastic-plastic spring, a disk rolling on
a wall against the closed form, the history carried through rebuilds and checkpoints, and
a scene without it compiling none of it."""

import numpy as np
import pytest

import mhwarp

R = 0.004
KN, KS = 3.0e8, 2.0e8


def test_moment_follows_the_spring_its_limit_and_unloading(device):
    """Two disks pressed together (overlap 1e-5 m), the upper one turned at a constant rate:
    M = -k_r theta (k_r = k_roll Rbar^2) up to mu_r Rbar F_n, held there, and on reversal
    unloading along k_r to the opposite limit. Disks so heavy that neither moves or slows
    (1e-7 over the run)."""
    overlap, mu_r, omega, dt = 1.0e-5, 0.1, 1.0, 1.0e-5
    scene = mhwarp.Scene(position=[[0.0, 0.0], [2 * R - overlap, 0.0]], radius=[R, R], density=1.0e13,
                         angular_velocity=[0.0, omega], precision="float64")
    scene.contact = mhwarp.LinearContact(KN, KS, friction=0.5, rolling=mu_r)
    sim = mhwarp.Simulation(scene, dt=dt, device=device)
    rbar = R / 2
    k_r = KS * rbar**2
    limit = mu_r * rbar * KN * overlap
    yield_steps = limit / (k_r * omega * dt)  # 75 steps
    moments, theta = [], []
    angle = 0.0
    for step in range(1, 151):
        sim.run(1)
        angle += omega * dt
        moments.append(sim.contact_state().rolling_moment[0])
        theta.append(angle)
    moments, theta = np.asarray(moments), np.asarray(theta)
    expected = np.maximum(-k_r * theta, -limit)
    assert 50 < yield_steps < 100  # the run covers loading and the plateau
    np.testing.assert_allclose(moments, expected, rtol=1e-5, atol=1e-9 * limit)
    # reverse: elastic unloading from -limit to +limit over 2 theta_y, then held at +limit
    sim.set_state(angular_velocity=[0.0, -omega])
    back = []
    for step in range(1, 201):
        sim.run(1)
        back.append(sim.contact_state().rolling_moment[0])
    steps = np.arange(1, 201)
    # (the normal force, and with it the limit, moved by 1e-6 as the disks drifted apart)
    np.testing.assert_allclose(back, np.minimum(-limit + k_r * omega * dt * steps, limit), rtol=1e-5,
                               atol=1e-5 * limit)
    # the moment acts on both disks, opposite (the tangential force's torques -R F_s cancel in
    # the difference of two equal disks)
    torque = sim.state().torque
    assert torque[1] - torque[0] == pytest.approx(2 * limit, rel=1e-5)  # F_n moved by 7e-6


def rolling_disk(device, mu_r, eta, v0=0.05):
    """One disk rolling without slip on the floor of a box, gravity down, resting on the
    floor at its static overlap."""
    density = 2650.0
    mass = density * np.pi * R**2
    g = 9.81
    overlap = mass * g / KN
    scene = mhwarp.Scene(position=[[0.0, R - overlap]], radius=[R], density=density, velocity=[[v0, 0.0]],
                         angular_velocity=[-v0 / R], gravity=(0.0, -g), precision="float64")
    scene.contact = mhwarp.LinearContact(KN, KS, friction=0.5,
                                         rolling=mhwarp.RollingResistance(mu_r, damping_ratio=eta))
    scene.walls = mhwarp.Walls.box(-1.0, 1.0, 0.0, 1.0, stiffness=KN, friction=0.5)
    return mhwarp.Simulation(scene, dt=0.5 * mhwarp.critical_time_step(scene)[0], device=device), mass * g


def test_a_rolling_disk_decelerates_as_the_closed_form_and_stops(device):
    """Saturated rolling moment mu_r R F_n on a disk (I = m R^2 / 2) rolling without slip:
    (m + I/R^2) dv/dt = -mu_r F_n, a = 2/3 mu_r g; it stops after v0/a, v0^2/(2a) on. The
    dissipated work mu_r F_n x matches the kinetic energy lost."""
    mu_r, v0 = 0.2, 0.05
    sim, weight = rolling_disk(device, mu_r, 0.3, v0)
    a = 2.0 / 3.0 * mu_r * 9.81
    stop = v0 / a
    e0 = sim.kinetic_energy()
    half = int(0.5 * stop / sim.dt)
    sim.run(half)
    t = sim.time
    st = sim.state()
    # the elastic spring reaches its limit within theta_y = mu_r R F_n / k_r ~ 3e-7 rad: no lag visible
    assert st.velocity[0, 0] == pytest.approx(v0 - a * t, rel=1e-3)
    x = st.position[0, 0]
    # no slip: the contact point moved by the tangential spring's deflection only, F_t / K_s
    # with F_t = I (a / R) / R = m a / 2 (4e-10 m), and its undamped vibration of the same size
    deflection = 0.5 * (weight / 9.81) * a / KS
    assert abs(x + R * st.angle[0]) < 5 * deflection
    assert x == pytest.approx(v0 * t - 0.5 * a * t**2, rel=1e-3)
    assert e0 - sim.kinetic_energy() == pytest.approx(mu_r * weight * x, rel=2e-3)
    sim.run(int(1.5 * stop / sim.dt))
    st = sim.state()
    assert st.position[0, 0] == pytest.approx(v0**2 / (2 * a), rel=2e-3)
    assert abs(st.velocity[0, 0]) < 1e-4 * v0  # at rest: the dashpot took the spring's rocking out


def test_without_rolling_damping_the_rest_is_a_small_rocking(device):
    """eta = 0: once stopped, the spring loaded to its limit rocks the disk elastically
    between the two limits, an angle of 2 theta_y = 2 mu_r R F_n / k_r peak to peak; the
    disk goes no further."""
    mu_r, v0 = 0.2, 0.05
    sim, weight = rolling_disk(device, mu_r, 0.0, v0)
    a = 2.0 / 3.0 * mu_r * 9.81
    sim.run(int(1.2 * v0 / a / sim.dt))
    angles = []
    for _ in range(400):
        sim.run(5)
        angles.append(sim.state().angle[0])
    theta_y = mu_r * R * weight / (KS * R**2)
    assert sim.state().position[0, 0] == pytest.approx(v0**2 / (2 * a), rel=2e-3)
    swing = np.ptp(angles)
    # the rolling spring against the disk's inertia about the contact point (3/2 m R^2),
    # with the tangential spring in series: within a fifth of 2 theta_y
    assert swing == pytest.approx(2 * theta_y, rel=0.2), (swing, theta_y)


def test_rolling_dashpot_damps_the_rolling_mode_at_its_ratio(device):
    """Two disks pressed together between two frictionless walls (held in balance), turning
    against each other (omega_b = -omega_a: no tangential slip) below the rolling limit: the
    relative rotation is a damped oscillator of ratio eta, successive extremes of the
    moment falling by exp(-pi eta / sqrt(1 - eta^2))."""
    eta, overlap = 0.1, 1.0e-5
    scene = mhwarp.Scene(position=[[0.0, 0.0], [2 * R - overlap, 0.0]], radius=[R, R],
                         angular_velocity=[-1.0, 1.0], precision="float64")
    scene.contact = mhwarp.LinearContact(KN, KS, friction=0.5,
                                         rolling=mhwarp.RollingResistance(5.0, damping_ratio=eta))
    scene.walls = mhwarp.Walls.box(-R + overlap, 3 * R - 2 * overlap, -1.0, 1.0, stiffness=KN)
    k_r = KS * (R / 2) ** 2
    inertia = float(scene.inertia[0])
    period = 2 * np.pi / np.sqrt(k_r / (inertia / 2))
    sim = mhwarp.Simulation(scene, dt=period / 400, device=device)
    moments = []
    for _ in range(1200):
        sim.run(1)
        moments.append(sim.contact_state().rolling_moment[0])
    m = np.asarray(moments)
    limit = 5.0 * (R / 2) * KN * overlap
    assert np.max(np.abs(m)) < 0.5 * limit  # elastic throughout
    extremes = m[1:-1][(np.abs(m[1:-1]) >= np.abs(m[:-2])) & (np.abs(m[1:-1]) >= np.abs(m[2:]))]
    ratios = np.abs(extremes[1:] / extremes[:-1])
    assert len(ratios) >= 4
    np.testing.assert_allclose(ratios[:4], np.exp(-np.pi * eta / np.sqrt(1 - eta**2)), rtol=0.03)


def packing(precision="float64", rolling=0.3, width=17 * R):
    rng = np.random.default_rng(5)
    gx, gy = np.meshgrid(np.arange(8), np.arange(8))
    position = np.stack([gx.ravel(), gy.ravel()], axis=1) * 1.98 * R + R + rng.normal(0, 0.01 * R, (64, 2))
    scene = mhwarp.Scene(position=position, radius=rng.uniform(0.95 * R, R, 64), gravity=(0.0, -9.81),
                         velocity=rng.normal(0.0, 0.05, (64, 2)), angular_velocity=rng.normal(0.0, 20.0, 64),
                         precision=precision)
    scene.contact = mhwarp.LinearContact(KN, KS, friction=0.5, rolling=rolling)
    scene.walls = mhwarp.Walls.box(-0.5 * R, width, 0.0, 40 * R, stiffness=KN, friction=0.3)
    return scene


def test_rolling_history_survives_rebuilds_and_checkpoints(device, tmp_path):
    """A settling packing with rolling resistance: rebuilding the list every step gives the
    run of skin-triggered rebuilds bit for bit, and a run resumed from a checkpoint the
    uninterrupted one."""
    runs = {}
    for policy in ("skin", "always"):
        scene = packing()
        scene.local_damping = 0.2
        sim = mhwarp.Simulation(scene, dt=5.0e-6, device=device, rebuild=policy)
        sim.run(20000)
        runs[policy] = sim
    a, b = runs["skin"], runs["always"]
    assert np.array_equal(a.state().position, b.state().position)
    assert np.count_nonzero(a.contact_state().rolling_moment) > 20
    np.testing.assert_array_equal(np.sort(a.contact_state().rolling_moment), np.sort(b.contact_state().rolling_moment))
    path = a.save_checkpoint(tmp_path / "roll.h5")
    a.run(2000)
    resumed = mhwarp.Simulation.from_checkpoint(path, device=device)
    assert resumed.contact.rolling is not None and resumed.model.history_slots == 2
    resumed.run(2000)
    assert np.array_equal(resumed.state().position, a.state().position)
    assert np.array_equal(resumed.state().angular_velocity, a.state().angular_velocity)


def test_rolling_resistance_shortens_the_runout_of_a_collapsing_column(device):
    """What the moment is for: a column of disks against one wall, free to spread over the
    floor, runs out less far with rolling resistance (rolling is how a column of frictional
    disks collapses). Measured (CPU): 63.7 R without, 60.0 R with mu_r = 0.3 after 0.2 s."""
    runout = {}
    for mu_r in (None, 0.3):
        scene = packing(rolling=mu_r, width=200 * R)
        sim = mhwarp.Simulation(scene, dt=5.0e-6, device=device)
        sim.set_local_damping(0.3)
        sim.run(40000)
        runout[mu_r] = float(np.max(sim.state().position[:, 0]))
    assert runout[0.3] < runout[None] - R


def test_a_scene_without_rolling_compiles_none(device):
    scene = packing(rolling=None)
    sim = mhwarp.Simulation(scene, device=device)
    assert "rolling" not in sim.features["contact_law"] and sim.model.history_slots == 1
    assert sim.state_data.wall_shear.shape[0] == 64 * 4
    rolled = mhwarp.Simulation(packing(rolling=0.2), device=device)
    assert rolled.features["contact_law"]["rolling"] == "elastic_plastic" and rolled.model.history_slots == 2
    # the stable step includes the rolling spring (k_roll R^2 on a wall)
    assert rolled.critical_dt < sim.critical_dt


def test_rolling_settings_are_checked():
    with pytest.raises(mhwarp.SceneError, match="contact.rolling_coefficient"):
        mhwarp.RollingResistance(-0.1)
    with pytest.raises(mhwarp.SceneError, match="contact.rolling_damping_ratio"):
        mhwarp.RollingResistance(0.1, damping_ratio=2.0)


def test_a_following_stage_carries_the_disk_wall_histories(device):
    """carry_contacts_from hands the disk-wall friction and rolling histories on (a new
    Simulation of the same disks continues them), as it does those between disks."""
    scene = packing()
    scene.local_damping = 0.2  # settled on the floor
    sim = mhwarp.Simulation(scene, dt=5.0e-6, device=device)
    sim.run(20000)
    nxt = mhwarp.Simulation(sim.scene_now(), dt=5.0e-6, device=device)
    nxt.carry_contacts_from(sim)
    held = sim.state_data.wall_shear.numpy()
    assert np.count_nonzero(held) > 10
    np.testing.assert_array_equal(nxt.state_data.wall_shear.numpy(), held)


def test_a_frictionless_wall_turns_no_disk_whatever_the_others(device):
    """A spinning disk resting under gravity on a frictionless floor keeps its spin, also
    when another wall of the box (which it never touches) has some friction: the walls'
    rolling moment is each wall's own (docs/physics.md: with wall friction)."""
    spins = []
    for top_friction in (0.0, 1e-30):
        scene = mhwarp.Scene(position=[[0.05, R]], radius=[R], angular_velocity=[30.0], gravity=(0.0, -9.81),
                             precision="float64")
        scene.contact = mhwarp.LinearContact(KN, KS, friction=0.5, rolling=0.2)
        scene.walls = mhwarp.Walls.box(0.0, 0.1, 0.0, 0.1, friction=[0.0, 0.0, 0.0, top_friction])
        sim = mhwarp.Simulation(scene, device=device)
        sim.run(2000)
        assert sim.wall_state().contacts[2] == 1  # on the floor
        spins.append(sim.state().angular_velocity[0])
    assert spins[0] == 30.0 and spins[1] == 30.0


def test_no_rolling_spring_stores_no_energy():
    """Under K'_s = 0 an unset rolling stiffness is 0 (k_roll = K'_s): no spring, so no
    energy (0, not 0/0), while a rolling spring of its own stores M^2 / (2 k_roll Rbar^2)."""
    law = mhwarp.LinearContact(shear_stiffness=0.0, rolling=0.1)
    moment, rbar = np.array([0.0, 2.0e-3]), np.array([1.0e-3, 1.0e-3])
    np.testing.assert_array_equal(law.rolling.energy(moment, rbar, law), [0.0, 0.0])
    own = mhwarp.LinearContact(shear_stiffness=0.0, rolling=mhwarp.RollingResistance(0.1, 1.0e8))
    np.testing.assert_allclose(own.rolling.energy(moment, rbar, own), [0.0, 0.5 * 4.0e-6 / (1.0e8 * 1.0e-6)])
