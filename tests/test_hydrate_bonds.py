"""Hydrate properties, bond width from saturation, bond properties and the envelope
(Python side), against numbers worked out here from the formulas of docs/physics.md."""

import numpy as np
import pytest

import mhwarp
from mhwarp.physics.bonds import (CEMENT, Bonds, beta_for_saturation, bond_area_factor, bond_properties,
                          bonding_saturation, envelope)
from mhwarp.physics.hydrate import HydrateRangeWarning, HydrateState

PA = 0.1e6


def test_paper_hydrate_state():
    h = HydrateState(pore_pressure=8.0e6, temperature=5.0, density=900.0)
    pc, t, rho = 80.0, 5.0, 0.9
    e = PA * (3 * pc + 4950.50 * rho - 1.98 * t - 1821.78)
    qc = PA * (0.81 * pc - 2.08 * t + 184.16 * rho - 134.65)
    p_eff = 0.55 * pc + 1.15 * t - 100.09 * rho + 74.39
    qt = PA * (0.81 * p_eff - 2.08 * t + 184.16 * rho - 134.65)
    assert h.young_modulus == pytest.approx(e, rel=1e-14)
    assert h.compressive_strength == pytest.approx(qc, rel=1e-14)
    assert h.tensile_strength == pytest.approx(qt, rel=1e-14)
    # the worked example of docs/physics.md
    assert h.young_modulus == pytest.approx(286.377e6, rel=1e-6)
    assert h.compressive_strength == pytest.approx(8.5494e6, rel=1e-5)
    assert h.tensile_strength == pytest.approx(4.82818e6, rel=1e-6)


def test_impossible_hydrate_is_an_error_and_extrapolation_warns():
    with pytest.raises(ValueError, match="compressive_strength = .* <= 0"), pytest.warns(HydrateRangeWarning):
        HydrateState(pore_pressure=8.0e6, temperature=5.0, density=350.0)
    with pytest.warns(HydrateRangeWarning, match="temperature"):
        HydrateState(pore_pressure=8.0e6, temperature=15.0, density=900.0)


def test_worked_example_bond():
    h = HydrateState(8.0e6, 5.0, 900.0)
    p = bond_properties(0.00375, 0.00375, 1.0, h)
    expected = dict(width=3.75e-3, thickness=0.32541e-3, normal_stiffness=3.3002e9,
                    shear_stiffness=2.2001e9, rolling_stiffness=3867.4, tensile_strength=18.106e3,
                    compressive_strength=32.060e3)
    for name, value in expected.items():
        assert getattr(p, name)[0] == pytest.approx(value, rel=5e-5), name
    rsb, rrb = envelope(0.0, p)
    assert rsb[0] == pytest.approx(12.996e3, rel=1e-4)
    assert rrb[0] == pytest.approx(91.515, rel=1e-4)
    # K_n = E beta^2 / g(beta) is independent of size with the default thickness
    q = bond_properties(0.002, 0.006, 1.0, h)
    assert q.normal_stiffness[0] == pytest.approx(h.young_modulus / bond_area_factor(1.0), rel=1e-12)
    # ell = Rbar option and a given thickness
    r = bond_properties(0.00375, 0.00375, 0.5, h, thickness=1e-4, rolling_length="common_radius")
    assert r.normal_stiffness[0] == pytest.approx(0.5 * 0.00375 * h.young_modulus / 1e-4)
    assert r.rolling_coefficient[0] == pytest.approx(CEMENT.rolling_factor * CEMENT.rolling_slope * 0.00375)


@pytest.mark.parametrize("thickness, rolling_length", [(None, "width"), (1e-4, "common_radius")])
def test_power_laws_give_every_bond_its_properties(thickness, rolling_length):
    """What the device reads (c Rbar^p per property) is bond_properties for any pair of radii;
    the exponents are the model's: K_n size-free with the default thickness, ~Rbar with a
    given one, strengths ~Rbar, k_r ~Rbar^2 K_n."""
    from mhwarp.physics.bonds import KERNEL_PROPERTIES
    rng = np.random.default_rng(5)
    radius = rng.uniform(0.002, 0.006, size=40)
    bonds = Bonds(pairs=np.stack([np.arange(0, 40, 2), np.arange(1, 40, 2)], axis=1), beta=0.7,
                  hydrate=HydrateState(8.0e6, 5.0, 900.0), thickness=thickness, rolling_length=rolling_length)
    props = bonds.properties(radius)
    laws = bonds.power_laws()
    for (c, p), name in zip(laws, KERNEL_PROPERTIES):
        np.testing.assert_allclose(c * props.common_radius**p, getattr(props, name), rtol=1e-12, err_msg=name)
    powers = dict(zip(KERNEL_PROPERTIES, laws[:, 1]))
    q = 0 if thickness is None else 1
    assert powers == {"normal_stiffness": q, "shear_stiffness": q, "rolling_stiffness": q + 2,
                      "tensile_strength": 1, "compressive_strength": 1, "shear_coefficient": 0,
                      "shear_exponent": 0, "rolling_coefficient": 1, "rolling_exponent": 0}


def test_envelope_vanishes_at_the_strength_limits():
    p = bond_properties(0.003, 0.004, 0.8, HydrateState())
    rt, rc = p.tensile_strength[0], p.compressive_strength[0]
    fn = np.linspace(-rt, rc, 201)
    rsb, rrb = envelope(fn, p)
    assert rsb[0] == 0.0 and rsb[-1] == 0.0 and rrb[0] == 0.0 and rrb[-1] == 0.0
    assert np.all(rsb[1:-1] > 0.0) and np.all(rrb[1:-1] > 0.0)
    # outside the limits there is no strength at all
    assert np.all(np.concatenate(envelope(np.array([-2 * rt, 2 * rc]), p)) == 0.0)


def test_beta_round_trip_and_unreachable_saturation():
    rng = np.random.default_rng(1)
    rbar = rng.uniform(0.003, 0.0045, size=5000)
    area, e = 0.4 * 0.8, 0.21
    for saturation in (0.05, 0.15, 0.24, 0.41):
        beta = beta_for_saturation(saturation, rbar, area, e)
        assert 0.0 < beta < 2.0
        assert bonding_saturation(beta, rbar, area, e) == pytest.approx(saturation, rel=1e-9)
    assert beta_for_saturation(0.0, rbar, area, e) == 0.0
    maximum = bonding_saturation(2.0, rbar, area, e)
    with pytest.raises(ValueError, match="beta > 2") as error:
        beta_for_saturation(min(0.99, 1.5 * maximum), rbar[:200], area, e)
    assert "largest reachable" in str(error.value)


def test_bonds_at_contacts():
    # a row of touching disks plus one far away
    x = np.array([[0.0, 0.0], [0.008, 0.0], [0.016, 0.0], [0.1, 0.1]])
    scene = mhwarp.Scene(position=x, radius=[0.004, 0.004, 0.004, 0.004])
    bonds = Bonds.at_contacts(scene, beta=1.0)
    assert bonds.pairs.tolist() == [[0, 1], [1, 2]]
    scene.walls = mhwarp.Walls.box(-0.01, 0.12, -0.01, 0.12)
    bonds = Bonds.at_contacts(scene, saturation=0.001)
    solid = 4 * np.pi * 0.004**2
    area = 0.13 * 0.13
    assert bonding_saturation(bonds.beta, [0.004, 0.004], area, (area - solid) / solid) == pytest.approx(0.001)
    with pytest.raises(ValueError, match="itself"):
        Bonds(pairs=[(1, 1)], beta=1.0)


def test_the_thickness_factor_scales_the_bond_stiffnesses_alone():
    """bonds.bond_thickness_factor f: t = f A_b / B, so K_n = B E / t, K_s and k_r fall as
    1 / f while the strengths stay; the power laws the device reads follow; the scene key
    is read and checked."""
    from mhwarp.biaxial.schema import config_from_toml
    from mhwarp.physics.bonds import KERNEL_PROPERTIES
    rng = np.random.default_rng(3)
    radius = rng.uniform(0.003, 0.0045, size=20)
    pairs = np.stack([np.arange(0, 20, 2), np.arange(1, 20, 2)], axis=1)
    one, four = (Bonds(pairs=pairs, beta=0.7, thickness_factor=f).properties(radius) for f in (1.0, 4.0))
    np.testing.assert_allclose(four.thickness, 4.0 * one.thickness, rtol=1e-15)
    for name in ("normal_stiffness", "shear_stiffness", "rolling_stiffness"):
        np.testing.assert_allclose(getattr(four, name), getattr(one, name) / 4.0, rtol=1e-14, err_msg=name)
    for name in ("tensile_strength", "compressive_strength", "rolling_coefficient"):
        np.testing.assert_array_equal(getattr(four, name), getattr(one, name))
    bonds = Bonds(pairs=pairs, beta=0.7, thickness_factor=4.0)
    for (c, p), name in zip(bonds.power_laws(), KERNEL_PROPERTIES):
        np.testing.assert_allclose(c * four.common_radius**p, getattr(four, name), rtol=1e-12, err_msg=name)
    assert config_from_toml("[bonds]\nbond_thickness_factor = 4.0\n").bond_thickness_factor == 4.0
    with pytest.raises(mhwarp.SceneError, match="bonds.bond_thickness_factor"):
        config_from_toml("[bonds]\nbond_thickness_factor = 0.0\n")
    for bad in (-1.0, 0.0, 1e-300, 101.0, float("nan"), "4"):
        with pytest.raises(mhwarp.SceneError, match="Bonds.thickness_factor"):
            Bonds(pairs=pairs, beta=0.7, thickness_factor=bad)
    with pytest.raises(mhwarp.SceneError, match="bonds.bond_thickness_factor.*stiffer"):
        config_from_toml("[bonds]\nbond_thickness_factor = 1e-300\n")
    for bad in (float("nan"), -1e-3, 0.0, "x", [1e-4, -1e-4]):
        with pytest.raises(mhwarp.SceneError, match="Bonds.thickness"):
            Bonds(pairs=pairs[:2], beta=0.7, thickness=bad)
    with pytest.raises(mhwarp.SceneError, match="give one of them"):
        Bonds(pairs=pairs, beta=0.7, thickness=1e-4, thickness_factor=4.0)


def test_a_checkpoint_keeps_the_thickness_factor(tmp_path):
    scene = mhwarp.Scene(position=[[0.0, 0.0], [0.0075, 0.0]], radius=[0.00375, 0.00375])
    scene.bonds = Bonds(pairs=[[0, 1]], beta=0.7, thickness_factor=4.0)
    sim = mhwarp.Simulation(scene, device="cpu")
    sim.run(5)
    back = mhwarp.Simulation.from_checkpoint(sim.save_checkpoint(tmp_path / "c.h5"), device="cpu")
    assert back.scene.bonds.thickness_factor == 4.0
    np.testing.assert_array_equal(back.model.bond_properties.normal_stiffness,
                                  sim.model.bond_properties.normal_stiffness)
