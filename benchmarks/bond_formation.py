"""What a bond formed at a loaded contact starts with: the stress-free parallel bond (the
default) against the takeover bond that is handed its contact's force, on the same
consolidated specimen, sheared a little.

    python benchmarks/bond_formation.py --specimens /tmp/mhwarp-convergence --pressures 2e6

Uses the bonded specimens that benchmarks/convergence.py caches (n<N>-p<P>/checkpoints/
bond.h5, made with parallel bonds): the takeover variant hands each bond the force of its
contact at bonding (the contacts of a parallel-bonded pair are still there to read).
Reports the bonds that start at or above their compressive strength, and the bonds broken
by mode at 0.1 % and 0.2 % axial strain and at the end of a short shear.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, device_name, write_results  # noqa: E402

from mhwarp.biaxial import STAGES, Pipeline  # noqa: E402
from mhwarp.biaxial.schema import load_scene  # noqa: E402
from mhwarp.simulation import Simulation  # noqa: E402

MODES = ("tension", "compression", "shear", "rolling")


def takeover(sim):
    """The same bonds as a takeover bonds, starting at their contacts' forces."""
    bonds = sim.scene.bonds
    contacts = sim.contact_state()
    key = {(int(a), int(b)): k for k, (a, b) in enumerate(contacts.pairs)}
    fn = np.zeros(len(bonds.pairs))
    fs = np.zeros(len(bonds.pairs))
    for e, (a, b) in enumerate(bonds.pairs):
        k = key.get((int(a), int(b)))
        if k is not None:
            fn[e], fs[e] = contacts.normal_force[k], contacts.shear_force[k]
    new = dataclasses.replace(bonds, initial_normal_force=fn, initial_shear_force=fs, formation="takeover",
                              rest_length=None)  # (the takeover rest lengths come from the forces)
    nxt = Simulation(sim.scene_now(bonds=new), device=sim.device)
    nxt.carry_contacts_from(sim)
    return nxt, fn


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--specimens", default="/tmp/mhwarp-convergence")
    parser.add_argument("--particles", type=int, default=6000)
    parser.add_argument("--pressures", type=float, nargs="+", default=[1.0e6, 2.0e6])
    parser.add_argument("--final-strain", type=float, default=0.03)
    parser.add_argument("--rate", type=float, default=0.4, help="shear strain rate [1/s]")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    rows = []
    for pressure in args.pressures:
        path = Path(args.specimens) / "specimens" / f"n{args.particles}-p{pressure:g}" / "checkpoints" / "bond.h5"
        for formation in ("parallel", "takeover"):
            sim = Simulation.from_checkpoint(path, device=args.device)
            summary = sim.checkpoint_extra["summary"]
            strength = sim.model.bond_properties.compressive_strength
            start = np.zeros(len(strength))
            if formation == "takeover":
                sim, start = takeover(sim)
            config = load_scene(None, particle_count=args.particles, confining_stress=pressure, output_vtk=False,
                                final_axial_strain=args.final_strain, strain_rate=args.rate,
                                bond_formation=formation)
            pipeline = Pipeline(config, f"/tmp/bond-formation/{formation}-{pressure:g}", device=args.device, log=None)
            pipeline.summary = summary
            STAGES[3].run(pipeline, sim)
            rec = pipeline.records
            eps = np.asarray(rec["axial_strain"])
            row = {"pressure_MPa": pressure / 1e6, "formation": formation, "bonds": len(strength),
                   "at_or_above_rc": int(np.count_nonzero(start >= strength)),
                   "peak_q_MPa": float(np.max(rec["q"])) / 1e6,
                   "strain_at_peak": float(eps[int(np.argmax(rec["q"]))])}
            for at in (0.001, 0.002):
                k = int(np.argmin(np.abs(eps - at)))
                for mode in MODES:
                    row[f"{mode}_at_{at:g}"] = int(rec[f"broken_{mode}"][k])
            print(json.dumps(row), flush=True)
            rows.append(row)
    columns = [("sigma3 [MPa]", "pressure_MPa", "{:g}"), ("formation", "formation", "{}"), ("bonds", "bonds", "{}"),
               ("start >= R_c", "at_or_above_rc", "{}")]
    for at in ("0.001", "0.002"):
        columns += [(f"{m} at {float(at):.1%}", f"{m}_at_{at}", "{}") for m in MODES]
    columns += [("peak q [MPa]", "peak_q_MPa", "{:.3f}"), ("strain at peak", "strain_at_peak", "{:.2%}")]
    print(write_results("bond-formation-" + ("cuda" if wp.get_device(args.device).is_cuda else "cpu"), rows,
                        columns, {"title": "Bonds formed at loaded contacts: parallel (stress-free) against takeover",
                                  "device": device_name(args.device),
                                  "note": f"6,000-disk specimen, shear at {args.rate} /s to "
                                          f"{args.final_strain:.0%} (walls ramped over 0.2 %)."},
                        args.out or RESULTS))


if __name__ == "__main__":
    main()
