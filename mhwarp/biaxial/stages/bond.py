"""Bond: hydrate bonds at the contacts of the consolidated specimen, one beta for the
specimen from S_Hb (mhwarp.physics.bonds)."""

from __future__ import annotations

import numpy as np

from ...geometry import pairs_within
from ...physics.bonds import Bonds, beta_for_saturation, bonding_saturation
from ...simulation import Simulation
from ..specimen import void_ratio
from .base import Stage, box_dimensions


class Bond(Stage):
    """Hydrate bonds at the contacts (and at the gaps up to ``bond_gap_tolerance``), one
    beta for the specimen from S_Hb; the shearing contact law from here on."""

    name = "bond"
    needs = ("consolidated",)
    provides = ("bonds",)
    report = "bonding"
    forms_bonds = True

    def run(self, pipeline, sim, resume=None):
        c = pipeline.config
        width, height = box_dimensions(sim)
        area = width * height
        e = void_ratio(sim.scene.radius, area)
        contacts = sim.contact_state()
        if c.bonding_saturation == 0.0 or len(contacts.pairs) == 0:
            pipeline.summary[self.report] = {"bond_count": 0, "beta": 0.0}
            self.log(pipeline, "S_Hb = 0: no bonds")
            scene = sim.scene_now()
            scene.contact = c.contact  # the shearing friction from here on
            nxt = Simulation(scene, device=pipeline.device, threads=pipeline.threads)
            nxt.carry_contacts_from(sim)
            nxt.set_dt(c.consolidation_dt_fraction * nxt.critical_dt)
            return nxt
        pairs = contacts.pairs
        r = sim.scene.radius
        gap_pairs = 0
        if c.bond_gap_tolerance > 0.0:
            near = pairs_within(sim.state().position, r, c.bond_gap_tolerance)
            gap_pairs = len(near) - len(pairs)
            pairs = near
        rbar = 2 * r[pairs[:, 0]] * r[pairs[:, 1]] / (r[pairs[:, 0]] + r[pairs[:, 1]])
        beta = beta_for_saturation(c.bonding_saturation, rbar, area, e)
        if c.bond_formation == "parallel":
            # stress-free: the contact keeps its force, the bond carries what comes after
            initial = {}
        else:
            # the bond takes the contact over, starting at the contact's forces
            initial = {"initial_normal_force": contacts.normal_force, "initial_shear_force": contacts.shear_force}
        if initial and gap_pairs:
            # pairs across a gap start at zero force: the contacts' forces, aligned on the pairs
            key = contacts.pairs[:, 0] * len(r) + contacts.pairs[:, 1]
            where = np.searchsorted(key, pairs[:, 0] * len(r) + pairs[:, 1])
            where = np.minimum(where, len(key) - 1)
            found = key[where] == pairs[:, 0] * len(r) + pairs[:, 1]
            initial = {name: np.where(found, values[where], 0.0) for name, values in initial.items()}
        bonds = Bonds(pairs=pairs, beta=beta, hydrate=c.hydrate, rolling_length=c.rolling_length,
                      formation=c.bond_formation, thickness_factor=c.bond_thickness_factor, **initial)
        scene = sim.scene_now(bonds=bonds)
        scene.contact = c.contact  # the shearing friction from here on
        nxt = Simulation(scene, device=pipeline.device, threads=pipeline.threads)
        nxt.carry_contacts_from(sim)
        nxt.set_dt(c.shear_dt_fraction * nxt.critical_dt)
        props = nxt.model.bond_properties
        report = {"bond_count": len(pairs), "bonds_across_gaps": gap_pairs, "beta": beta, "void_ratio": e, "area": area,
                  "saturation_check": bonding_saturation(beta, rbar, area, e),
                  "bond_normal_stiffness_mean": float(props.normal_stiffness.mean()),
                  "tensile_strength_mean": float(props.tensile_strength.mean()),
                  "compressive_strength_mean": float(props.compressive_strength.mean()),
                  "young_modulus": c.hydrate.young_modulus, "dt": nxt.dt, "critical_dt": nxt.critical_dt,
                  "coordination_bonds": 2 * len(pairs) / len(r)}
        pipeline.summary[self.report] = report
        self.log(pipeline, f"{len(pairs)} bonds, beta = {beta:.4f} for S_Hb = {c.bonding_saturation}, "
                 f"dt = {nxt.dt:.3g} s ({nxt.dt / nxt.critical_dt:.2f} dt_crit)")
        return nxt

