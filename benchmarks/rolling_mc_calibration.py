"""The rolling-resistance coefficient mu_r calibrated as the source paper proposes: on the
unbonded specimen's Mohr-Coulomb friction angle over several confining pressures, with
replicate specimens, against a target angle (30 degrees, the laboratory tests').

    python benchmarks/rolling_mc_calibration.py --run --values 0.15 0.25 0 --out /tmp/mu_r
    python benchmarks/rolling_mc_calibration.py --out /tmp/mu_r      # the report alone

Each mu_r is one campaign (``mhwarp campaign``: S_Hb = 0, the pressures, K seeds, the
scene's other settings at their defaults), its folder ``<out>/out-<mu_r>``; a value whose
campaign finished is not run again, and every finished run's peak state is kept under
results/rolling-mc-runs (with its commit and seed), which the report reads as well. The report fits, per mu_r,

- the pooled Mohr-Coulomb line through every peak state (ordinary least squares of
  t = (s1 - s3)/2 on s = (s1 + s3)/2; standard errors from its residuals, which hold the
  seed scatter: mhwarp.biaxial.ensemble.mohr_coulomb_fit), and
- each seed's own fit over the pressures (mean +- standard deviation over the seeds),

beside the secant angle asin(q / (s1 + s3)) per pressure (the angle an earlier calibration
fitted, with c forced to 0). The mu_r that gives the target is interpolated linearly in
phi between the two values that bracket it; its standard error carries the pooled phi's
through the slope (first order). Writes rolling-mc-calibration-<device>.{md,json,png} into
--results with machine, commits, date and seeds.

Convention: the rolling limit is mu_r Rbar F_n with Rbar = Ra Rb / (Ra + Rb) (docs/physics.md),
half of the common mu_r R F_n for equal disks: a mu_r here is twice that of codes whose
lever arm is the radius.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, commit  # noqa: E402

from mhwarp.biaxial.ensemble import mohr_coulomb_fit, secant_angle, spread  # noqa: E402


def campaign_folder(out, value):
    return Path(out) / f"out-{value:g}"


def run_campaign(out, value, args):
    folder = campaign_folder(out, value)
    if (folder / "campaign.h5").exists():
        return
    scene = Path(out) / f"mu_r-{value:g}.toml"
    scene.parent.mkdir(parents=True, exist_ok=True)
    scene.write_text(f"[contact]\nrolling_coefficient = {value!r}\n\n[run]\noutput_vtk = false\n")
    command = [sys.executable, "-m", "mhwarp.cli", "campaign", str(scene), "--saturations", "0", "--pressures",
               *[f"{p:g}" for p in args.pressures], "--seeds", str(args.seeds), "--particles", str(args.particles),
               "--final-strain", str(args.final_strain), "--workers", str(args.workers), "--threads", "1",
               "--device", args.device, "--output", str(folder)] + (["--resume"] if folder.exists() else [])
    print("running", " ".join(command), flush=True)
    subprocess.run(command, check=True)


def load(folder, run_commit=None):
    """{pressure: {seed: peak state}} of a campaign folder's finished runs (pressure and
    seed from each run's results.h5, the commit from its provenance, else ``run_commit``)."""
    import h5py
    runs = {}
    for path in sorted(Path(folder).glob("S*/summary.json")):
        r = json.loads(path.read_text())["results"]
        with h5py.File(path.parent / "results.h5", "r") as f:
            pressure = float(f["parameters"].attrs["confining_stress"])
            seed = int(f["provenance"].attrs["seed"])
            made = str(f["provenance"].attrs.get("git_commit", "unknown"))
            settings = json.loads(f["parameters"].attrs["json"])
        runs.setdefault(pressure, {})[seed] = {"sigma1": r["sigma1_at_peak"], "sigma3": r["sigma3_at_peak"],
                                               "peak_q": r["peak_q"], "strain_at_peak": r["axial_strain_at_peak"],
                                               "commit": run_commit if made == "unknown" and run_commit else made,
                                               "particles": int(settings["particle_count"]),
                                               "final_strain": float(settings["final_axial_strain"])}
    return runs


def fit(runs):
    pressures = sorted(runs)
    states = [(x["sigma3"], x["sigma1"]) for p in pressures for x in runs[p].values()]
    pooled = mohr_coulomb_fit(*zip(*states))
    seeds = sorted({s for p in pressures for s in runs[p]})
    per_seed = []
    for seed in seeds:
        have = [runs[p][seed] for p in pressures if seed in runs[p]]
        if len(have) >= 2:
            per_seed.append(mohr_coulomb_fit([x["sigma3"] for x in have], [x["sigma1"] for x in have]))
    secant = {f"{p:g}": spread([secant_angle(x["sigma3"], x["sigma1"]) for x in runs[p].values()])
              for p in pressures}
    return {"pooled": pooled, "seeds": seeds, "points": len(states),
            "cohesion_per_seed": spread([f["cohesion"] for f in per_seed]),
            "phi_per_seed": spread([f["friction_angle"] for f in per_seed]), "secant": secant,
            "peak_q": {f"{p:g}": spread([x["peak_q"] for x in runs[p].values()]) for p in pressures},
            "strain_at_peak": {f"{p:g}": spread([x["strain_at_peak"] for x in runs[p].values()]) for p in pressures}}


def interpolate(rows, target):
    """mu_r where the pooled phi reaches ``target`` (linear between the bracketing values),
    with its first-order standard error; None where no two values bracket it."""
    rows = sorted(rows, key=lambda r: r["mu_r"])
    for a, b in zip(rows, rows[1:]):
        pa, pb = a["pooled"]["friction_angle"], b["pooled"]["friction_angle"]
        if (pa - target) * (pb - target) <= 0 and pa != pb:
            slope = (pb - pa) / (b["mu_r"] - a["mu_r"])
            w = (target - pa) / (pb - pa)
            value = a["mu_r"] + (target - pa) / slope
            se_phi = math.hypot((1 - w) * a["pooled"]["se_friction_angle"], w * b["pooled"]["se_friction_angle"])
            return {"mu_r": value, "se": se_phi / abs(slope), "between": [a["mu_r"], b["mu_r"]],
                    "slope_deg_per_unit": slope}
    return None


def cached(results_dir, value, runs):
    """Merge ``runs`` with the records kept under results/rolling-mc-runs (one JSON a run,
    committed, so a later session goes on from them) and store the new ones there."""
    cache = results_dir / "rolling-mc-runs"
    cache.mkdir(parents=True, exist_ok=True)
    for pressure, seeds in runs.items():
        for seed, x in seeds.items():
            path = cache / f"mu_r-{value:g}-p{pressure:g}-s{seed}.json"
            if not path.exists():
                path.write_text(json.dumps({"mu_r": value, "pressure": pressure, "seed": seed, **x}, indent=1))
    merged = {}
    for path in sorted(cache.glob(f"mu_r-{value:g}-p*-s*.json")):
        x = json.loads(path.read_text())
        merged.setdefault(x["pressure"], {})[x["seed"]] = x
    kinds = {(x["particles"], x["final_strain"]) for v in merged.values() for x in v.values()}
    if len(kinds) > 1:
        raise SystemExit(f"mu_r {value:g}: the kept runs under {cache} are of several sizes or final strains "
                         f"{sorted(kinds)}: keep one kind there")
    return merged


def report(out, values, results_dir, device, target, run_commit=None):
    rows = []
    for value in values:
        runs = cached(results_dir, value, load(campaign_folder(out, value), run_commit))
        if len(runs) < 2:
            print(f"mu_r {value:g}: {sum(len(v) for v in runs.values())} runs finished, too few for a fit")
            continue
        rows.append({"mu_r": value, **fit(runs),
                     "commits": sorted({x["commit"] for v in runs.values() for x in v.values()})})
    if not rows:
        raise SystemExit(f"no finished campaign under {out}")
    chosen = interpolate(rows, target)
    meta = {"title": "Rolling resistance calibrated on the unbonded specimen's Mohr-Coulomb angle",
            "device": device, "date": time.strftime("%Y-%m-%d"), "commit": commit(), "target_deg": target,
            "run_commits": sorted({c for r in rows for c in r["commits"]}),
            "seeds": sorted({s for r in rows for s in r["seeds"]}),
            "convention": "rolling limit mu_r Rbar F_n, Rbar = Ra Rb / (Ra + Rb): half the lever arm of mu_r R F_n "
                          "for equal disks"}
    doc = {"meta": meta, "rows": rows, "chosen": chosen}
    results_dir.mkdir(parents=True, exist_ok=True)
    kind = "cpu" if "CPU" in device else "cuda"
    (results_dir / f"rolling-mc-calibration-{kind}.json").write_text(json.dumps(doc, indent=1, default=str))
    pressures = sorted({p for r in rows for p in r["secant"]}, key=float)
    lines = [f"# {meta['title']}", "", f"Device: {device}. Report {meta['date']}, commit "
             f"{meta['commit']}; runs at {', '.join(meta['run_commits'])}; seeds {', '.join(map(str, meta['seeds']))}.",
             "", "Unbonded specimens (S_Hb = 0), every other setting at the scene defaults except the ones named "
             "in the campaign command (particles, final strain). Pooled: the Mohr-Coulomb line through every peak "
             "state, SE from its residuals; per seed: each seed's fit over the pressures, mean +- std [min, max]; "
             "secant: asin(q / (s1 + s3)) at the peak. Convention: " + meta["convention"] + ".", "",
             "| mu_r | points | pooled c [MPa] | pooled phi [deg] | c per seed [MPa] | phi per seed [deg] | "
             + " | ".join(f"secant phi at {float(p) / 1e6:g} MPa [deg]" for p in pressures) + " |",
             "|" + "---|" * (6 + len(pressures))]
    for r in rows:
        p = r["pooled"]
        lines.append(f"| {r['mu_r']:g} | {r['points']} | {p['cohesion'] / 1e6:.3f} +- {p['se_cohesion'] / 1e6:.3f} | "
                     f"{p['friction_angle']:.2f} +- {p['se_friction_angle']:.2f} | "
                     f"{r['cohesion_per_seed']['mean'] / 1e6:.3f} +- {r['cohesion_per_seed']['std'] / 1e6:.3f} | "
                     f"{r['phi_per_seed']['mean']:.2f} +- {r['phi_per_seed']['std']:.2f} | "
                     + " | ".join(f"{r['secant'][q]['mean']:.2f} +- {r['secant'][q]['std']:.2f}" if q in r["secant"]
                                  else "-" for q in pressures) + " |")
    lines.append("")
    if chosen:
        lines.append(f"mu_r for a pooled phi of {target:g} deg: **{chosen['mu_r']:.3f} +- {chosen['se']:.3f}** "
                     f"(linear between {chosen['between'][0]:g} and {chosen['between'][1]:g}; "
                     f"{chosen['slope_deg_per_unit']:.1f} deg per unit of mu_r).")
    else:
        lines.append(f"No two values bracket a pooled phi of {target:g} deg.")
    (results_dir / f"rolling-mc-calibration-{kind}.md").write_text("\n".join(lines) + "\n")
    figure(rows, chosen, target, results_dir / f"rolling-mc-calibration-{kind}.png", meta)
    print("\n".join(lines))


def figure(rows, chosen, target, path, meta):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    mu = np.array([r["mu_r"] for r in rows])
    phi = np.array([r["pooled"]["friction_angle"] for r in rows])
    se = np.array([r["pooled"]["se_friction_angle"] for r in rows])
    order = np.argsort(mu)
    ax.errorbar(mu[order], phi[order], yerr=2 * se[order], marker="o", capsize=3,
                label="Mohr-Coulomb phi (pooled, 2 SE)")
    for k, p in enumerate(sorted({q for r in rows for q in r["secant"]}, key=float)):
        sec = [(r["mu_r"], r["secant"][p]["mean"]) for r in rows if p in r["secant"]]
        sec.sort()
        ax.plot(*zip(*sec), ls=":", marker=".", color=f"C{k + 1}", label=f"secant at {float(p) / 1e6:g} MPa")
    ax.axhline(target, color="k", lw=0.8, ls="--")
    if chosen:
        ax.axvspan(chosen["mu_r"] - 2 * chosen["se"], chosen["mu_r"] + 2 * chosen["se"], color="0.85")
    ax.set_xlabel("rolling coefficient mu_r (lever arm Rbar = RaRb/(Ra+Rb))")
    ax.set_ylabel("friction angle [deg]")
    ax.set_title(f"unbonded specimens, {len(meta['seeds'])} seeds; runs at {', '.join(meta['run_commits'])}",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--values", type=float, nargs="+", default=[0.0, 0.15, 0.25])
    parser.add_argument("--pressures", type=float, nargs="+", default=[5e5, 1e6, 2e6])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--particles", type=int, default=1000)
    parser.add_argument("--final-strain", type=float, default=0.06)
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--target", type=float, default=30.0)
    parser.add_argument("--out", default="/tmp/mu_r")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--run", action="store_true", help="run the campaigns not yet finished first")
    parser.add_argument("--run-commit", default=None,
                        help="the commit the runs were made at, where their provenance says 'unknown' (an install "
                             "outside a git checkout)")
    args = parser.parse_args(argv)
    if args.run:
        for value in args.values:
            run_campaign(args.out, value, args)
    from common import device_name
    report(args.out, args.values, args.results, device_name(args.device), args.target, args.run_commit)


if __name__ == "__main__":
    main()
