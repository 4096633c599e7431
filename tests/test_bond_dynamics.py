"""Bond kernels: failure in each mode under quasi-static load ramps, the unbonded law after
failure, vibration of a bonded chain against its eigenfrequencies, energy of a lattice."""

import numpy as np
import pytest

import mhwarp
from mhwarp.physics.bonds import envelope
from mhwarp.kernels import BREAK_COMPRESSION, BREAK_ROLLING, BREAK_SHEAR, BREAK_TENSION

R = 0.00375
H = mhwarp.HydrateState(8.0e6, 5.0, 900.0)
PROPS = mhwarp.bond_properties(R, R, 1.0, H)
RT, RC = PROPS.tensile_strength[0], PROPS.compressive_strength[0]
RSB0, RRB0 = (v[0] for v in envelope(0.0, PROPS))


def ellipse(fn, fs, m):
    rsb, rrb = envelope(fn, PROPS)
    with np.errstate(divide="ignore"):
        return (fs / rsb) ** 2 + (m / rrb) ** 2


def bonded_pair(device, heavy_anchor=True, formation="takeover"):
    """Disk 0 (anchored by a huge density) and disk 1 touching along +x, bonded with beta 1
    (by default the bond alone carries the pair: these tests check the bond's own law)."""
    density = np.array([2650.0e8 if heavy_anchor else 2650.0, 2650.0])
    scene = mhwarp.Scene(position=[[0.0, 0.0], [2 * R, 0.0]], radius=[R, R], density=density,
                         precision="float64", local_damping=0.7,
                         external_force=np.zeros((2, 2)), external_torque=np.zeros(2))
    scene.bonds = mhwarp.Bonds(pairs=[(0, 1)], beta=1.0, hydrate=H, formation=formation)
    return mhwarp.Simulation(scene, device=device)


def apply(sim, fn, fs, m):
    """External load on disk 1 that the bond balances with (F_n, F_s, M) in equilibrium:
    the bond puts fn n + fs t and torque -R fs - m on disk 1 (n = +x, t = +y)."""
    sim.set_external_load(force=[[0.0, 0.0], [-fn, -fs]], torque=[0.0, R * fs + m])


def ramp_until_break(sim, start, end, steps, settle=600):
    """Ramp the bond load linearly from ``start`` to ``end`` (F_n, F_s, M) after holding
    ``start``; return the bond records of the last intact step and of the break step."""
    start, end = np.asarray(start, float), np.asarray(end, float)
    apply(sim, *start)
    sim.run(settle)
    previous = sim.bond_state()
    assert previous.intact[0], "broke while the hold was applied"
    for k in range(1, steps + 1):
        apply(sim, *(start + (end - start) * k / steps))
        sim.run(1)
        current = sim.bond_state()
        if not current.intact[0]:
            return previous, current, k
        previous = current
    raise AssertionError("the bond did not break")


def step_change(previous, current):
    return np.abs(np.array([current.normal_force[0] - previous.normal_force[0],
                            current.shear_force[0] - previous.shear_force[0],
                            current.moment[0] - previous.moment[0]]))


def test_tension_break_at_minus_rt(device):
    sim = bonded_pair(device)
    previous, broken, _ = ramp_until_break(sim, (0, 0, 0), (-1.2 * RT, 0, 0), 3000)
    assert broken.break_mode[0] == BREAK_TENSION
    fn, delta = broken.normal_force[0], step_change(previous, broken)[0]
    assert previous.normal_force[0] > -RT >= fn >= -RT - delta
    assert delta < 2e-3 * RT  # the quasi-static ramp moves the force by ~ 0.04 % a step
    assert broken.break_step[0] == sim.step_count and broken.break_time[0] == pytest.approx(sim.time)
    stretch = -fn / PROPS.normal_stiffness[0]  # the break is recorded mid-bond, from the anchor
    x = sim.state().position
    n = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
    np.testing.assert_allclose(broken.break_position[0], x[0] + (R + stretch / 2) * n, rtol=0, atol=1e-12)
    sim.run(200)
    assert not sim.bond_state().intact[0]
    assert len(sim.contact_state().pairs) == 0  # pulled apart: no contact after failure


def test_compression_break_at_rc_then_unbonded_contact(device):
    sim = bonded_pair(device)
    previous, broken, _ = ramp_until_break(sim, (0, 0, 0), (1.2 * RC, 0, 0), 3000)
    assert broken.break_mode[0] == BREAK_COMPRESSION
    fn, delta = broken.normal_force[0], step_change(previous, broken)[0]
    assert previous.normal_force[0] < RC <= fn <= RC + delta
    # the overlapping pair now follows Eq. 3 from no tangential history
    contacts = sim.contact_state()
    assert contacts.pairs.tolist() == [[0, 1]]
    assert contacts.shear_force[0] == 0.0
    x = sim.state().position
    overlap = 2 * R - np.linalg.norm(x[1] - x[0])
    assert contacts.normal_force[0] == pytest.approx(3.0e8 * overlap)


@pytest.mark.parametrize("mode", ["shear", "rolling"])
def test_shear_and_rolling_break_under_held_normal_load(device, mode):
    sim = bonded_pair(device)
    hold = 0.3 * RC
    end = (hold, 1.2 * envelope(hold, PROPS)[0][0], 0) if mode == "shear" else \
          (hold, 0, 1.2 * envelope(hold, PROPS)[1][0])
    previous, broken, _ = ramp_until_break(sim, (hold, 0, 0), end, 3000)
    assert broken.break_mode[0] == (BREAK_SHEAR if mode == "shear" else BREAK_ROLLING)
    fn, fs, m = broken.normal_force[0], broken.shear_force[0], broken.moment[0]
    assert fn == pytest.approx(hold, rel=2e-3)  # the normal load was held
    rsb, rrb = (v[0] for v in envelope(fn, PROPS))
    value, limit = (abs(fs), rsb) if mode == "shear" else (abs(m), rrb)
    delta = step_change(previous, broken)[1 if mode == "shear" else 2]
    assert limit - 2 * delta <= value <= limit + delta
    assert ellipse(previous.normal_force[0], previous.shear_force[0], previous.moment[0]) < 1.0
    assert ellipse(fn, fs, m) >= 1.0
    # after failure: an unbonded contact (the hold keeps it closed) within Coulomb's cap
    sim.run(50)
    contacts = sim.contact_state()
    assert contacts.pairs.tolist() == [[0, 1]]
    assert abs(contacts.shear_force[0]) <= 0.5 * contacts.normal_force[0] * (1 + 1e-12)
    apply(sim, 0.0, 0.0, 0.0)
    sim.run(500)
    assert not sim.bond_state().intact[0]  # never re-bonds


def test_combined_loading_breaks_on_the_ellipse(device):
    sim = bonded_pair(device)
    hold = 0.2 * RC
    rsb, rrb = (v[0] for v in envelope(hold, PROPS))
    previous, broken, _ = ramp_until_break(sim, (hold, 0, 0), (hold, 0.9 * rsb, 0.9 * rrb), 3000)
    fn, fs, m = broken.normal_force[0], broken.shear_force[0], broken.moment[0]
    e_prev = ellipse(previous.normal_force[0], previous.shear_force[0], previous.moment[0])
    e_break = ellipse(fn, fs, m)
    assert e_prev < 1.0 <= e_break
    assert e_break - 1.0 <= 1.5 * (e_break - e_prev)  # within one step's increment
    # both terms matter; the mode is the larger one
    rsb, rrb = (v[0] for v in envelope(fn, PROPS))
    shear_term, rolling_term = (fs / rsb) ** 2, (m / rrb) ** 2
    assert min(shear_term, rolling_term) > 0.3
    assert broken.break_mode[0] == (BREAK_SHEAR if shear_term >= rolling_term else BREAK_ROLLING)


def chain_matrices(count, radius, mass, inertia, p):
    """Linearised stiffness and mass of a straight bonded chain along x, DOFs (u_x, u_y,
    theta) per disk, from the bond law: F_n = K_n (d0 - d), shear slip u_yb - u_ya -
    R theta_a - R theta_b, moment K_m (theta_b - theta_a)."""
    kn, ks, km = p.normal_stiffness[0], p.shear_stiffness[0], p.rolling_stiffness[0]
    size = 3 * count
    stiffness = np.zeros((size, size))
    for a in range(count - 1):
        b = a + 1
        # normal: energy 1/2 kn (u_xb - u_xa)^2
        g = np.zeros(size)
        g[3 * b], g[3 * a] = 1, -1
        stiffness += kn * np.outer(g, g)
        # shear: energy 1/2 ks (u_yb - u_ya - R th_a - R th_b)^2
        g = np.zeros(size)
        g[3 * b + 1], g[3 * a + 1], g[3 * a + 2], g[3 * b + 2] = 1, -1, -radius, -radius
        stiffness += ks * np.outer(g, g)
        # bending: energy 1/2 km (th_b - th_a)^2
        g = np.zeros(size)
        g[3 * b + 2], g[3 * a + 2] = 1, -1
        stiffness += km * np.outer(g, g)
    masses = np.tile([mass, mass, inertia], count)
    return stiffness, masses


def measured_frequency(signal, dt):
    """Angular frequency from the mean spacing of interpolated upward zero crossings."""
    s = signal - signal.mean()
    up = np.nonzero((s[:-1] < 0) & (s[1:] >= 0))[0]
    times = (up + s[up] / (s[up] - s[up + 1])) * dt
    return 2 * np.pi / np.mean(np.diff(times)), len(times)


def test_bonded_chain_vibrates_at_its_eigenfrequencies(device):
    count = 5
    position = np.stack([2 * R * np.arange(count), np.zeros(count)], axis=1)
    scene = mhwarp.Scene(position=position, radius=np.full(count, R), precision="float64")
    scene.bonds = mhwarp.Bonds(pairs=[(i, i + 1) for i in range(count - 1)], beta=1.0, hydrate=H,
                               formation="takeover")
    mass, inertia = scene.mass[0], scene.inertia[0]
    stiffness, masses = chain_matrices(count, R, mass, inertia, PROPS)
    scale = 1.0 / np.sqrt(masses)
    omega2, modes = np.linalg.eigh(stiffness * scale[:, None] * scale[None, :])
    elastic = np.nonzero(omega2 > 1e-6 * omega2.max())[0]
    assert len(elastic) == 3 * count - 3
    dt_crit, _ = mhwarp.critical_time_step(scene)
    dt = 0.08 * dt_crit
    # lowest and highest axial and transverse modes
    axial = [k for k in elastic if np.abs(modes[0::3, k]).max() > 0.5]
    transverse = [k for k in elastic if k not in axial]
    for k in (axial[0], axial[-1], transverse[0], transverse[-1]):
        omega = np.sqrt(omega2[k])
        shape = modes[:, k] * scale                      # physical mode shape
        amplitude = 1e-3 * RT / PROPS.normal_stiffness[0] / np.abs(shape[0::3][:2]).max() \
            if k in axial else 1e-9 / np.abs(shape).max()
        velocity = amplitude * omega * shape             # start at rest position with the mode's velocity
        sim = mhwarp.Simulation(scene, dt=dt, device=device)
        sim.set_state(velocity=velocity.reshape(count, 3)[:, :2],
                      angular_velocity=velocity.reshape(count, 3)[:, 2])
        period_steps = int(2 * np.pi / omega / dt)
        samples = []
        for _ in range(4 * period_steps // 5 + 1):
            sim.run(5)
            st = sim.state()
            u = np.concatenate([st.position - position, st.angle[:, None]], axis=1).ravel()
            samples.append(np.dot(u * masses, shape))
        measured, crossings = measured_frequency(np.asarray(samples), 5 * dt)
        assert crossings >= 3
        # velocity Verlet shifts a frequency by about (omega dt)^2 / 24 relative
        print("mode", k, "omega", omega, "relative error", measured / omega - 1)
        assert measured == pytest.approx(omega, rel=5e-3), (k, measured / omega - 1)
        assert sim.bond_state().intact.all()


def test_undamped_bonded_lattice_conserves_energy(device):
    rng = np.random.default_rng(11)
    nx, ny = 6, 6
    gx, gy = np.meshgrid(np.arange(nx), np.arange(ny))
    position = np.stack([gx.ravel() * 2 * R, gy.ravel() * 2 * R], axis=1)
    scene = mhwarp.Scene(position=position, radius=np.full(nx * ny, R), precision="float64",
                         velocity=rng.normal(0.0, 0.02, size=(nx * ny, 2)),
                         angular_velocity=rng.normal(0.0, 2.0, size=nx * ny))
    scene.bonds = mhwarp.Bonds.at_contacts(scene, beta=1.0, hydrate=H, formation="takeover")
    assert len(scene.bonds.pairs) == 2 * nx * ny - nx - ny
    dt_crit, _ = mhwarp.critical_time_step(scene)
    fraction = 0.2
    sim = mhwarp.Simulation(scene, dt=fraction * dt_crit, device=device)
    e0 = sim.kinetic_energy() + sim.bond_energy()
    rises = []
    for _ in range(100):
        sim.run(137)  # samples spread over the modes' phases
        rises.append((sim.kinetic_energy() + sim.bond_energy() - e0) / e0)
    rises = np.asarray(rises)
    assert sim.bond_state().intact.all()
    # Linear springs: velocity Verlet conserves, mode by mode, H~ = H - 1/2 omega^2 x^2 (omega dt/2)^2,
    # so the true energy, starting all kinetic (x = 0: H = H~), rises by up to
    # sum_k E_k (omega_k dt)^2 / 4 = dt^2 E_el(v) / 4 and by half that on average over the phases,
    # E_el(v) the elastic energy of a displacement equal to the initial velocity field (the modes
    # keep their energies): relative to E = KE(v), dt^2 E_el(v) / (4 KE).
    v, w = scene.velocity, scene.angular_velocity
    a, b = scene.bonds.pairs[:, 0], scene.bonds.pairs[:, 1]
    n = (position[b] - position[a]) / (2 * R)
    t = np.stack([-n[:, 1], n[:, 0]], axis=1)
    props = sim.model.bond_properties
    dv = v[b] - v[a]
    elastic = 0.5 * np.sum(props.normal_stiffness * np.sum(dv * n, axis=1) ** 2
                           + props.shear_stiffness * (np.sum(dv * t, axis=1) - R * w[a] - R * w[b]) ** 2
                           + props.rolling_stiffness * (w[b] - w[a]) ** 2)
    bound = (fraction * dt_crit) ** 2 * elastic / (4 * e0)
    print("lattice: largest rise", rises.max() / bound, "mean rise", rises.mean() / bound, "of the bound")
    # every sample within [0, bound] (2 % for the slightly nonlinear small rotations), and the
    # mean rise over the phases is half the bound (measured: 0.506)
    assert rises.min() > -0.02 * bound and rises.max() < 1.02 * bound, (rises.min(), rises.max(), bound)
    assert rises.mean() == pytest.approx(0.5 * bound, rel=0.1)


def test_scene_without_bonds_compiles_no_bond_code(device):
    """Without bonds the force kernel is compiled without its bond loop (has_bonds False:
    a kernel of its own, not the bonded one) and no bond array is allocated."""
    scene = mhwarp.Scene(position=[[0.0, 0.0], [2 * R, 0.0]], radius=[R, R])
    sim = mhwarp.Simulation(scene, device=device)
    bonded = mhwarp.Scene(position=[[0.0, 0.0], [2 * R, 0.0]], radius=[R, R])
    bonded.bonds = mhwarp.Bonds.at_contacts(bonded, beta=0.5)
    other = mhwarp.Simulation(bonded, device=device)
    assert sim.features["bonds"] is False and other.features["bonds"] is True
    assert sim.solver._k_forces is not other.solver._k_forces
    assert sim.state_data.end_intact.size == 0 and sim.model.bond_power_laws.size == 0
    assert sim.model.bond_count == 0 and sim.state_data.neighbor_bond.size == 0


def test_bond_at_a_sliding_contact_drops_its_history(device):
    """A takeover bond formed at a contact with tangential history takes the contact's forces
    over; the contact's own history is cleared, so after a break it starts from zero."""
    scene = mhwarp.Scene(position=[[0.0, 0.0], [2 * R - 4e-6, 0.0]], radius=[R, R], precision="float64",
                         velocity=[[0.0, 0.0], [0.0, 2e-3]], density=[2650.0e8, 2650.0])
    sliding = mhwarp.Simulation(scene, dt=1e-7, device=device)
    sliding.run(200)
    contact = sliding.contact_state()
    assert contact.pairs.tolist() == [[0, 1]] and contact.shear_force[0] != 0.0
    bonds = mhwarp.Bonds(pairs=contact.pairs, beta=1.0, hydrate=H, initial_normal_force=contact.normal_force,
                         initial_shear_force=contact.shear_force, formation="takeover")
    bonded = mhwarp.Simulation(sliding.scene_now(bonds=bonds), dt=1e-7, device=device)
    bonded.carry_contacts_from(sliding)
    b = bonded.bond_state()
    assert b.normal_force[0] == pytest.approx(contact.normal_force[0], rel=1e-9)
    assert b.shear_force[0] == contact.shear_force[0]
    bonded.run(10)
    index, count, shear = bonded.neighbor_rows()
    assert count[0] == 1 and index[0, 0] == 1 and shear[0, 0] == 0.0
