"""One campaign from the finished runs of several (e.g. the matrix of one seed on a GPU and
more seeds at 1 MPa on the CPU): every run folder holding summary.json and results.h5 is
linked into OUTPUT under the name `mhwarp campaign --seeds K` gives it
(S24_p1MPa_seed20261215), and the campaign's own tables, campaign.h5 and figures are
written from them, so benchmarks/findings.py reads the union.

    python benchmarks/merge_campaigns.py benchmarks/results/paper-campaign-6000-h100 \
        benchmarks/results/paper-campaign-6000-s20261215 --output benchmarks/results/paper-campaign-6000-merged

A run's S_Hb, sigma3, S_Hp and seed are read from its results.h5 (the parameters it ran
with); two runs of the same (S_Hb, sigma3, seed) are refused (say which to keep). Every
other setting must agree between the runs (checked on the results files' parameters), or
the merge is refused naming the setting.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

import h5py
import numpy as np

from mhwarp.biaxial.settings import BY_NAME
from mhwarp.campaign import run_name, write_summary

# settings that name the run rather than the physics shared by the campaign
PER_RUN = {"bonding_saturation", "confining_stress", "seed", "seeds"}
# settings that only say where and how often things are written
OUTPUT_ONLY = {"output_vtk", "record_every_strain", "checkpoint_every_strain", "frame_every_strain"}


def parameters(path):
    """Every setting a run's results.h5 names: the ``json`` attribute of /parameters (text
    settings such as bond_formation live only there and in the attributes), else the
    attributes and datasets of older files."""
    with h5py.File(path, "r") as f:
        group = f["parameters"]
        if "json" in group.attrs:  # (its "summary" is the run's, not a setting)
            return {k: v for k, v in json.loads(group.attrs["json"]).items() if k != "summary"}
        found = {key: value for key, value in group.attrs.items() if key != "units"}
        found.update({key: (value[()].decode() if isinstance(value[()], bytes) else value[()])
                      for key, value in group.items()})
        return found


def same(a, b):
    try:
        return bool(np.array_equal(np.asarray(a), np.asarray(b)))
    except (TypeError, ValueError):
        return a == b


def setting(physics, key):
    """A run's ``key``, or the setting's default where the run's results file predates the
    setting (a file written before a setting existed ran with what its default does now)."""
    if key in physics:
        return physics[key]
    return BY_NAME[key].default if key in BY_NAME else None


def finished(folder):
    """The finished runs (summary.json and results.h5) directly under ``folder``."""
    return [d for d in sorted(Path(folder).iterdir()) if (d / "summary.json").exists() and (d / "results.h5").exists()]


def summarize_in_place(folder):
    """campaign.md, campaign.h5 and figures of ``folder`` written again from every finished run
    in it (each run under its own name), whichever campaign commands made them."""
    tasks, summaries, pore_filling = {}, {}, {}
    for run in finished(folder):
        p = parameters(run / "results.h5")
        tasks[run.name] = {"bonding_saturation": float(p["bonding_saturation"]),
                           "confining_stress": float(p["confining_stress"]), "seed": int(p["seed"])}
        summaries[run.name] = json.loads((run / "summary.json").read_text())
        pore_filling[run.name] = float(p["pore_filling_saturation"])
    if tasks:
        seconds = sum(s.get("total_seconds", 0.0) for s in summaries.values())
        write_summary(Path(folder), tasks, summaries, {}, seconds, pore_filling)
    return len(tasks)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("campaigns", nargs="+", help="folders of finished runs (each run a folder of its own)")
    parser.add_argument("--output", required=True)
    args = parser.parse_args(argv)
    out = Path(args.output)
    for c in map(Path, args.campaigns):
        if not c.is_dir():
            raise SystemExit(f"{c}: not a folder (give campaign folders, each holding run folders)")
        if out.resolve() == c.resolve() or out.resolve() in c.resolve().parents or c.resolve() in out.resolve().parents:
            raise SystemExit(f"--output {out}: it is, holds or lies in the campaign {c} (the output is written "
                             "afresh): name a new folder")
        if (c / "summary.json").exists():
            raise SystemExit(f"{c}: a run folder, not a campaign: give the folder that holds it")
    if len({Path(c).resolve() for c in args.campaigns}) != len(args.campaigns):
        raise SystemExit("a campaign folder is given twice: give each once")
    if out.exists() and any(out.iterdir()) and not (out / "sources.json").exists():
        raise SystemExit(f"--output {out}: a folder that is not an earlier merge holds files: name a new or empty one")
    runs, shared = {}, None
    for folder in map(Path, args.campaigns):
        found = finished(folder)
        if not found:
            raise SystemExit(f"{folder}: no finished run (a folder with summary.json and results.h5)")
        for run in found:
            p = parameters(run / "results.h5")
            physics = {k: v for k, v in p.items() if k not in PER_RUN | OUTPUT_ONLY}
            if shared is None:
                shared, first = physics, run
            for key in sorted(set(shared) | set(physics)):
                if not same(setting(shared, key), setting(physics, key)):
                    raise SystemExit(f"{run}: {key} = {setting(physics, key)!r}, but {first} ran with "
                                     f"{setting(shared, key)!r}: merge campaigns of the same settings only")
            key = (float(p["bonding_saturation"]), float(p["confining_stress"]), int(p["seed"]))
            if key in runs:
                raise SystemExit(f"{run} and {runs[key][0]} are both S_Hb {key[0]:g}, sigma3 {key[1]:g} Pa, "
                                 f"seed {key[2]}: give only one of their campaigns")
            runs[key] = (run, float(p["pore_filling_saturation"]))
    seeds = {k[2] for k in runs}
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    tasks, summaries, pore_filling = {}, {}, {}
    for (saturation, pressure, seed), (run, shp) in sorted(runs.items()):
        name = run_name(saturation, pressure, seed if len(seeds) > 1 else None)
        (out / name).mkdir()
        for file in ("results.h5", "summary.json"):  # links: the merged campaign holds no copies
            os.symlink(os.path.relpath(run / file, out / name), out / name / file)
        tasks[name] = {"bonding_saturation": saturation, "confining_stress": pressure, "seed": seed}
        summaries[name] = json.loads((run / "summary.json").read_text())
        pore_filling[name] = shp
    seconds = sum(s.get("total_seconds", 0.0) for s in summaries.values())
    table = write_summary(out, tasks, summaries, {}, seconds, pore_filling)
    (out / "sources.json").write_text(json.dumps({"campaigns": args.campaigns, "runs": {
        n: str(runs[(t["bonding_saturation"], t["confining_stress"], t["seed"])][0]) for n, t in tasks.items()}},
        indent=1) + "\n")
    print(table)
    print(f"merged {len(tasks)} runs of {len(args.campaigns)} campaigns into {out} (seeds {sorted(seeds)}); the "
          "'wall time' above is the sum of the runs' own seconds, on their machines")
    return 0


if __name__ == "__main__":
    sys.exit(main())
