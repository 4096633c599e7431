"""Run time against error on the main job's own observables, judged over ensembles of
specimens: the biaxial test's shear stage with one numerical choice changed at a time,
each run on K specimens (seeds), compared with the same specimens under the halved
(or the most converged) setting.

    python benchmarks/convergence.py --seeds 3 --runs rate=0.05 rate=0.025 --pressures 1e6 --jobs 2
    python benchmarks/convergence.py --report                        # table, verdicts, figure

Axes (values; the base run's value first):
  rate       shear strain rate [1/s]; compared with its half
  dt         shear_dt_fraction (of dt_crit, mhwarp.engine.timestep); compared with its half
  damping    Cundall alpha while shearing; compared with its half
  precision  'mixed', 'float32' against 'float64' (the bonded specimen converted at the shear
             start)
  size       disks in the specimen against the next larger size (specimens of their own:
             the size effect, not a numerical error; unpaired)
Each specimen (N, confining pressure, seed) is generated, consolidated and bonded once at
the defaults and checkpointed under --out; every run shears a copy of it, so runs of one
seed under two settings start from the same specimen and their difference is paired: the
change of the ensemble mean is the mean of the per-seed differences, its standard error
their standard deviation over sqrt(K). A run's result is cached as JSON (settings, seed,
commit, machine, seconds, observables, records) under --cache, kept in the repository
beside the results, so a later call goes on where the last one stopped.

Verdict (mhwarp.biaxial.ensemble.judge) for peak q (tolerance 2 %) and q at 10 %, at 15 %
and over 10-15 % (5 %), relative to the reference's ensemble mean, at every pressure measured both ways:
'converged' when |change| + 2 SE < tolerance, 'not converged' when |change| - 2 SE >
tolerance, else 'not resolved at K seeds' with the seeds that would resolve it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, commit, device_name  # noqa: E402

from mhwarp.biaxial import STAGES, Pipeline  # noqa: E402
from mhwarp.biaxial.analysis import BREAK_MODES as MODES, run_observables  # noqa: E402
from mhwarp.biaxial.ensemble import judge, mean_difference, mohr_coulomb_fit, spread  # noqa: E402
from mhwarp.campaign_summary import spread_text  # noqa: E402
from mhwarp.biaxial.schema import load_scene  # noqa: E402
from mhwarp.biaxial.settings import SETTINGS  # noqa: E402
from mhwarp.io.files import atomic_file  # noqa: E402
from mhwarp.simulation import Simulation  # noqa: E402

PRESSURES = [1.0e6, 2.0e6]
FIRST_SEED = next(s.default for s in SETTINGS if s.name == "seed")
BASE = {"rate": 0.05, "dt": 0.8, "precision": "mixed", "damping": 0.7, "size": 1500, "final": 0.15}
AXES = {"rate": [0.05, 0.1, 0.025], "dt": [0.8, 0.4], "precision": ["mixed", "float64", "float32"],
        "damping": [0.7, 0.35, 0.175], "size": [1500, 6000, 24000]}
TOLERANCE = {"peak_q": 0.02, "q_at_10": 0.05, "q_at_15": 0.05, "q_10_to_15": 0.05}
OTHER = ("strain_at_peak", "max_dilatancy", "broken_at_peak")
CACHE = RESULTS / "convergence-runs"


def specimen(out, count, pressure, seed, device, log):
    """The bonded checkpoint of (count, pressure, seed), made once at the defaults (the
    generated specimen shared by the pressures of its seed)."""
    folder = out / "specimens" / f"n{count}-p{pressure:g}-s{seed}"
    path = folder / "checkpoints" / "bond.h5"
    if path.exists():
        return path
    config = load_scene(None, particle_count=count, confining_stress=pressure, seed=seed, output_vtk=False)
    generated = out / "specimens" / f"n{count}-s{seed}-generate.h5"
    pipeline = Pipeline(config, folder, device=device, log=log)
    started = time.perf_counter()
    if generated.exists():
        sim = Simulation.from_checkpoint(generated, device=device)
        pipeline.summary = sim.checkpoint_extra["summary"]
    else:
        sim = STAGES[0].run(pipeline, None)
        generated.parent.mkdir(parents=True, exist_ok=True)
        sim.save_checkpoint(generated, extra={"summary": pipeline.summary})
    for stage in STAGES[1:3]:
        sim = stage.run(pipeline, sim)
    pipeline.summary["specimen_seconds"] = time.perf_counter() - started
    pipeline.checkpoint(sim, "bond")
    return path


def observables(records, ramp_strain):
    """The main job's observables of one shear record (mhwarp.biaxial.analysis.run_observables,
    and the bonds broken by mode at 1 % strain, the mean unbalanced force ratio once the walls
    are at speed, after half the ramp's strain)."""
    s = run_observables(records)
    eps = np.asarray(records["axial_strain"])
    one = int(np.argmin(np.abs(eps - 0.01)))
    row = {"peak_q": s["peak_q"], "strain_at_peak": s["axial_strain_at_peak"], "sigma1_at_peak":
           s["sigma1_at_peak"], "sigma3_at_peak": s["sigma3_at_peak"], "q_at_10": s["q_at_10"],
           "q_at_15": s["q_at_15"], "q_10_to_15": s["q_10_to_15"], "max_dilatancy": s["max_dilatancy"],
           "broken_at_peak": s["broken_at_peak"]}
    for mode in MODES:
        row[f"broken_{mode}_at_1"] = float(np.asarray(records.get(f"broken_{mode}", np.zeros(len(eps))))[one])
        row[f"broken_{mode}_at_peak"] = s[f"broken_{mode}_at_peak"]
    ratio = np.asarray(records["unbalanced_force_ratio"])
    row["unbalanced_force_ratio_mean"] = float(ratio[eps >= 0.5 * ramp_strain].mean())
    return row


def run_name(settings):
    """'base', or the settings that differ from BASE, e.g. 'rate-0.1_dt-0.4'."""
    diff = [f"{k}-{v}" for k, v in settings.items() if v != BASE[k]]
    return "_".join(diff) or "base"


def shear_run(out, cache, axis, value, pressure, seed, device, log):
    """One shear of the (size, pressure, seed) specimen with BASE but ``axis`` = ``value``."""
    settings = dict(BASE)
    settings[axis] = value
    name = f"{run_name(settings)}-p{pressure:g}-s{seed}"
    cached = cache / f"{name}.json"
    if cached.exists():
        return json.loads(cached.read_text())
    source = specimen(out, int(settings["size"]), pressure, seed, device, log)
    sim = Simulation.from_checkpoint(source, device=device, precision=settings["precision"])
    extra = sim.checkpoint_extra
    config = load_scene(None, particle_count=int(settings["size"]), confining_stress=pressure, seed=seed,
                        output_vtk=False, strain_rate=settings["rate"], shear_dt_fraction=settings["dt"],
                        shear_local_damping=settings["damping"], precision=settings["precision"],
                        final_axial_strain=settings["final"])
    folder = out / "shear" / name
    pipeline = Pipeline(config, folder, device=device, log=log)
    pipeline.summary = extra["summary"]
    started = time.perf_counter()
    STAGES[3].run(pipeline, sim)
    seconds = time.perf_counter() - started
    shear = pipeline.summary["shear"]
    row = {"axis": axis, "value": value, "pressure": pressure, "seed": seed, "settings": settings,
           "commit": commit(), "machine": device_name(device), "host": platform.node(),
           "date": time.strftime("%Y-%m-%d"), "seconds": seconds, "steps": shear["steps"], "dt": shear["dt"],
           "particles": int(settings["size"]), "particle_steps_per_s": shear["particle_steps_per_s"],
           "void_ratio": extra["summary"]["consolidation"]["void_ratio"],
           "bond_count": extra["summary"]["bonding"]["bond_count"],
           **observables(pipeline.records, config.shear_ramp_strain),
           "records": {k: pipeline.records[k] for k in ("axial_strain", "q", "volumetric_strain")}}
    cache.mkdir(parents=True, exist_ok=True)
    with atomic_file(cached) as tmp:
        tmp.write_text(json.dumps(row))
    print(f"{name}: {seconds:.1f} s, peak q {row['peak_q'] / 1e6:.4f} MPa at {row['strain_at_peak']:.2%}, "
          f"q(10%) {row['q_at_10'] / 1e6:.4f}, q(15%) {row['q_at_15'] / 1e6:.4f}", flush=True)
    return row


def comparisons(axis, values):
    """(value, reference, paired) pairs of one axis among the measured ``values``."""
    if axis in ("rate", "dt", "damping"):
        return [(v, v / 2, True) for v in values if v / 2 in values]
    if axis == "precision":
        return [(v, "float64", True) for v in values if v != "float64" and "float64" in values]
    ordered = sorted(values)
    return [(a, b, False) for a, b in zip(ordered, ordered[1:])]


def load_runs(cache):
    rows = [json.loads(p.read_text()) for p in sorted(Path(cache).glob("*.json"))]
    for r in rows:  # observables added since a run was cached, from its stored records
        if "q_10_to_15" not in r:
            r["q_10_to_15"] = run_observables({**r["records"], "sigma1": r["records"]["q"],
                                               "sigma3": np.zeros(len(r["records"]["q"]))})["q_10_to_15"]
    by = {}  # axis -> value -> pressure -> seed -> row; the base run belongs to every axis
    for r in rows:
        for axis in AXES:
            if all(v == BASE[k] for k, v in r["settings"].items() if k != axis):
                by.setdefault(axis, {}).setdefault(r["settings"][axis], {}).setdefault(
                    r["pressure"], {})[r["seed"]] = r
    return rows, by


def strength(runs_at):
    """Per-seed and pooled Mohr-Coulomb fits of {pressure: {seed: row}} (seeds with two or
    more pressures), and the secant angle per pressure."""
    pressures = sorted(runs_at)
    seeds = sorted({s for p in pressures for s in runs_at[p]})
    per_seed = {}
    for seed in seeds:
        have = [p for p in pressures if seed in runs_at[p]]
        if len(have) >= 2:
            try:
                per_seed[seed] = mohr_coulomb_fit([runs_at[p][seed]["sigma3_at_peak"] for p in have],
                                                  [runs_at[p][seed]["sigma1_at_peak"] for p in have])
            except ValueError:
                pass
    result = {"per_seed": per_seed, "cohesion": spread([f["cohesion"] for f in per_seed.values()]),
              "friction_angle": spread([f["friction_angle"] for f in per_seed.values()])}
    states = [(r["sigma3_at_peak"], r["sigma1_at_peak"]) for p in pressures for r in runs_at[p].values()]
    if len(pressures) >= 2:
        try:
            result["pooled"] = mohr_coulomb_fit(*zip(*states))
        except ValueError:
            pass
    result["secant"] = {f"{p:g}": spread([math.degrees(math.asin((r["sigma1_at_peak"] - r["sigma3_at_peak"]) /
                                                                (r["sigma1_at_peak"] + r["sigma3_at_peak"])))
                                         for r in runs_at[p].values()]) for p in pressures}
    return result


SEVERITY = {"converged": 0, "not resolved": 1, "not converged": 2}
# what a verdict is taken on: the peak and the residual as the mean q over 10-15 % (a point
# value past the peak moves with single stick-slip events, SEs of 10-20 %: docs/numerics.md)
JUDGED = ("peak_q", "q_10_to_15")


def report(cache, results_dir, device):
    rows, by = load_runs(cache)
    if not rows:
        raise SystemExit(f"no runs under {cache}")
    table, ensembles = [], []
    for axis, values in by.items():
        for value, runs in values.items():
            for pressure, seeds in sorted(runs.items()):
                entry = {"axis": axis, "value": value, "pressure": pressure, "seeds": sorted(seeds),
                         "seconds": spread([r["seconds"] for r in seeds.values()])["mean"]}
                for key in (*TOLERANCE, *OTHER):
                    entry[key] = spread([r[key] for r in seeds.values()])
                ensembles.append(entry)
        for value, reference, paired in comparisons(axis, list(values)):
            for pressure in sorted(set(values[value]) & set(values[reference])):
                a, b = values[value][pressure], values[reference][pressure]
                entry = {"axis": axis, "value": value, "reference": reference, "pressure": pressure,
                         "paired": paired, "seeds": sorted(set(a) & set(b)) if paired else
                         {"value": sorted(a), "reference": sorted(b)},
                         "seconds": spread([r["seconds"] for r in a.values()])["mean"],
                         "reference_seconds": spread([r["seconds"] for r in b.values()])["mean"],
                         "particle_steps": spread([r["steps"] * r["particles"] for r in a.values()])["mean"]}
                worst, needed = "converged", None
                for key, tol in TOLERANCE.items():
                    d = mean_difference({s: r[key] for s, r in a.items()}, {s: r[key] for s, r in b.items()},
                                        paired)
                    rel, se = d["delta"] / d["reference_mean"], d["se"] / abs(d["reference_mean"])
                    verdict, seeds = judge(rel, se, tol, d["n"])
                    entry[key] = {"change": rel, "se": se, "n": d["n"], "tolerance": tol, "verdict": verdict,
                                  "seeds_needed": seeds}
                    if key not in JUDGED:
                        continue  # (a point value past the peak: shown, not judged)
                    if SEVERITY[verdict] > SEVERITY[worst]:
                        worst = verdict
                    if verdict == "not resolved" and seeds is not None:
                        needed = max(needed or 0, seeds)
                for key in OTHER:
                    d = mean_difference({s: r[key] for s, r in a.items()}, {s: r[key] for s, r in b.items()},
                                        paired)
                    entry[key] = {"change": d["delta"], "se": d["se"], "n": d["n"]}
                entry["verdict"] = worst if worst != "not resolved" else f"not resolved at {entry_n(entry)} seeds"
                entry["seeds_needed"] = needed
                table.append(entry)
    strengths = []
    for axis, values in by.items():
        for value, runs in values.items():
            if len(runs) >= 2 and (axis == "rate" or value != BASE[axis]):
                strengths.append({"axis": axis, "value": value, **strength(runs)})
    meta = {"title": "Convergence of the biaxial shear stage over ensembles of specimens", "device": device,
            "date": time.strftime("%Y-%m-%d"), "commit": commit(), "base": BASE, "tolerance": TOLERANCE,
            "machines": sorted({r.get("machine", "?") for r in rows}),
            "commits": sorted({r.get("commit", "?") for r in rows}),
            "seeds": sorted({r["seed"] for r in rows}),
            "note": "Changes are relative to the reference's ensemble mean, paired by seed where both runs shear "
                    "the same specimen (SE: standard deviation of the per-seed differences over sqrt(n)), else the "
                    "difference of two means (SE: root sum of squares of the two SEMs). Verdict: converged when "
                    "|change| + 2 SE < tolerance, not converged when |change| - 2 SE > tolerance, else not "
                    "resolved, with the seeds that would resolve it at the same SE per seed; a comparison's verdict "
                    "and seeds are taken on peak q and q over 10-15 % (q at 10 % and at 15 % are shown, not "
                    "judged)."}
    results_dir.mkdir(parents=True, exist_ok=True)
    kind = "cuda" if "CPU" not in device else "cpu"
    doc = {"meta": meta, "comparisons": table, "ensembles": ensembles, "strength": strengths}
    with atomic_file(results_dir / f"convergence-{kind}.json") as tmp:
        tmp.write_text(json.dumps(doc, indent=1, default=str))
    lines = [f"# {meta['title']}", "", f"Machines: {'; '.join(meta['machines'])}. Report date {meta['date']}, "
             f"commit {meta['commit']}; runs at commits {', '.join(meta['commits'])}; seeds "
             f"{', '.join(map(str, meta['seeds']))}.", "", meta["note"], "", f"Base: {BASE}.", "",
             "## Halving (or the reference setting): change of the ensemble mean +- SE", "",
             "| axis | value | reference | sigma3 [MPa] | seeds | shear s/run | peak q | q(10%) | q(15%) | "
             "q(10-15%) | strain at peak [abs] | verdict | seeds to resolve |", "|" + "---|" * 13]
    for e in table:
        n = len(e["seeds"]) if e["paired"] else f"{len(e['seeds']['value'])}/{len(e['seeds']['reference'])}"
        cells = [f"{e[k]['change']:+.2%} +- {e[k]['se']:.2%}" for k in TOLERANCE]
        lines.append(f"| {e['axis']} | {e['value']} | {e['reference']} | {e['pressure'] / 1e6:g} | {n} | "
                     f"{e['seconds']:.0f} | {' | '.join(cells)} | {e['strain_at_peak']['change']:+.2%} +- "
                     f"{e['strain_at_peak']['se']:.2%} | {e['verdict']} | {e['seeds_needed'] or '-'} |")
    lines += ["", "## Verdict per observable (tolerance; seeds that would resolve an open one)", "",
              "| axis | value | reference | sigma3 [MPa] | "
              + " | ".join(f"{k} ({TOLERANCE[k]:.0%})" for k in TOLERANCE) + " |", "|" + "---|" * (4 + len(TOLERANCE))]
    for e in table:
        cells = [e[k]["verdict"] + (f" ({e[k]['seeds_needed']})" if e[k]["verdict"] == "not resolved"
                                    and e[k]["seeds_needed"] else "") for k in TOLERANCE]
        lines.append(f"| {e['axis']} | {e['value']} | {e['reference']} | {e['pressure'] / 1e6:g} | "
                     + " | ".join(cells) + " |")
    lines += ["", "## Ensembles: mean +- standard deviation [min, max] over the seeds", "",
              "| axis | value | sigma3 [MPa] | seeds | peak q [MPa] | strain at peak | q(10%) [MPa] | q(15%) [MPa] | "
              "q(10-15%) [MPa] | max dilatancy |", "|" + "---|" * 10]
    for e in ensembles:
        if e["axis"] != "rate" and e["value"] == BASE[e["axis"]]:
            continue  # the base ensemble, listed once (with the rates)
        lines.append(f"| {e['axis']} | {e['value']} | {e['pressure'] / 1e6:g} | {len(e['seeds'])} | "
                     f"{spread_text(e['peak_q'], 1e-6)} | {spread_text(e['strain_at_peak'], 100, '.2f')} % | "
                     f"{spread_text(e['q_at_10'], 1e-6)} | {spread_text(e['q_at_15'], 1e-6)} | "
                     f"{spread_text(e['q_10_to_15'], 1e-6)} | "
                     f"{spread_text(e['max_dilatancy'], 1, '.3f')} |")
    if strengths:
        lines += ["", "## Mohr-Coulomb over the pressures", "",
                  "| axis | value | c per seed [MPa] | phi per seed [deg] | pooled c +- SE [MPa] | pooled phi +- SE "
                  "[deg] | secant phi per pressure [deg] |", "|" + "---|" * 7]
        for s in strengths:
            pooled = s.get("pooled")
            lines.append(f"| {s['axis']} | {s['value']} | {spread_text(s['cohesion'], 1e-6)} | "
                         f"{spread_text(s['friction_angle'], 1, '.2f')} "
                         f"| {pooled['cohesion'] / 1e6:.3f} +- {pooled['se_cohesion'] / 1e6:.3f} | "
                         f"{pooled['friction_angle']:.2f} +- {pooled['se_friction_angle']:.2f} | "
                         + ", ".join(f"{p} Pa: {spread_text(v, 1, '.2f')}" for p, v in s["secant"].items()) + " |"
                         if pooled else f"| {s['axis']} | {s['value']} | - | - | - | - | - |")
    with atomic_file(results_dir / f"convergence-{kind}.md") as tmp:
        tmp.write_text("\n".join(lines) + "\n")
    figure(table, by, results_dir / f"convergence-{kind}.png", meta)
    print("\n".join(lines))


def entry_n(entry):
    return len(entry["seeds"]) if entry["paired"] else min(len(v) for v in entry["seeds"].values())


def figure(table, by, path, meta):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5))
    # one row per comparison: the signed change of peak q and of q over 10-15 % in units of
    # their tolerances, with 2 SE bars (the point values at 10 % and 15 % are in the table:
    # their SEs of 10-20 % would swamp the axis)
    shown = {"peak_q": ("o", "peak q"), "q_10_to_15": ("s", "q over 10-15 %")}
    labels = []
    for row, e in enumerate(table):
        seeds = (f"{entry_n(e)} seeds" if e["paired"] else
                 f"{len(e['seeds']['value'])} / {len(e['seeds']['reference'])} specimens")
        labels.append(f"{e['axis']} {e['value']} vs {e['reference']}, {e['pressure'] / 1e6:g} MPa ({seeds})")
        for k, (key, (marker, name)) in enumerate(shown.items()):
            change, se = e[key]["change"] / TOLERANCE[key], e[key]["se"] / TOLERANCE[key]
            ax.errorbar(change, row + (k - 0.5) * 0.25, xerr=2 * se if math.isfinite(se) else None, fmt=marker,
                        color=f"C{k}", capsize=3, label=name if row == 0 else None)
    ax.axvline(-1.0, color="r", ls="--", lw=0.8, label="tolerance (2 % peak, 5 % residual)")
    ax.axvline(1.0, color="r", ls="--", lw=0.8)
    ax.axvline(0.0, color="k", lw=0.5)
    ax.set_yticks(range(len(labels)))
    ax.set_yticklabels(labels, fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel("change of the ensemble mean / tolerance (bars: 2 SE; paired by seed, the size unpaired)")
    ax.set_title(f"halving each setting; runs at {', '.join(meta['commits'])}", fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    rates = by.get("rate", {})
    for i, rate in enumerate(sorted(rates, reverse=True)):
        seeds = rates[rate].get(1.0e6, {})
        if not seeds:
            continue
        grid = np.linspace(0.0, 0.15, 151)
        curves = np.array([np.interp(grid, r["records"]["axial_strain"], r["records"]["q"]) for r in seeds.values()])
        mean = curves.mean(axis=0) / 1e6
        ax2.plot(100 * grid, mean, color=f"C{i}", lw=1.2, label=f"{rate} /s, mean of {len(seeds)}")
        if len(curves) > 1:
            std = curves.std(axis=0, ddof=1) / 1e6
            ax2.fill_between(100 * grid, mean - std, mean + std, color=f"C{i}", alpha=0.2, lw=0)
    ax2.set_xlabel("axial strain [%]")
    ax2.set_ylabel("q [MPa] (band: +- 1 std over seeds)")
    ax2.set_title("q at 1 MPa against the strain rate")
    ax2.legend(fontsize=8)
    fig.tight_layout()
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def parse(item, flag):
    axis, _, text = item.partition("=")
    if axis not in AXES or not text:
        raise SystemExit(f"{flag} {item!r}: give AXIS=VALUE with AXIS one of {', '.join(AXES)}")
    return axis, type(AXES[axis][0])(text)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default="/tmp/mhwarp-convergence", help="work area: specimens and shear folders")
    parser.add_argument("--cache", default=str(CACHE), help="finished runs, one JSON each (kept in the repository)")
    parser.add_argument("--results", default=str(RESULTS), help="where the table and figure go")
    parser.add_argument("--runs", nargs="+", default=None, metavar="AXIS=VALUE",
                        help="these runs, in this order (default: every value of every axis)")
    parser.add_argument("--pressures", type=float, nargs="+", default=PRESSURES)
    parser.add_argument("--seeds", type=int, default=3, help="specimens (seeds) per setting and pressure")
    parser.add_argument("--first-seed", type=int, default=FIRST_SEED, help="seeds are FIRST, FIRST+1, ...")
    parser.add_argument("--jobs", type=int, default=1, help="runs at once, each in its own process")
    parser.add_argument("--final-strain", type=float, default=BASE["final"],
                        help="axial strain the shears stop at (not the default: a smoke test, named so in the cache)")
    parser.add_argument("--report", action="store_true", help="only write the table and figure")
    parser.add_argument("--no-report", action="store_true", help="only run")
    parser.add_argument("--quiet", action="store_true", help="no stage logs")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    out, cache = Path(args.out), Path(args.cache)
    BASE["final"] = args.final_strain
    if not args.report:
        plan = ([parse(item, "--runs") for item in args.runs] if args.runs else
                [(axis, v) for axis in AXES for v in AXES[axis]])
        seeds = [args.first_seed + k for k in range(args.seeds)]
        jobs = [(axis, value, p, s) for axis, value in plan for p in args.pressures for s in seeds]
        run_jobs(jobs, args, out, cache)
    if not args.no_report:
        report(cache, Path(args.results), device_name(args.device))


def run_jobs(jobs, args, out, cache):
    """Every (axis, value, pressure, seed) of ``jobs`` not cached yet, ``args.jobs`` at a time
    (one process each): the specimens first (each (size, seed) generated once, then one
    process per pressure), then the shears in the order given."""
    import signal
    import subprocess
    from concurrent.futures import ThreadPoolExecutor

    log = None if args.quiet else sys.stderr
    todo = [j for j in jobs if not (cache / f"{run_name(dict(BASE, **{j[0]: j[1]}))}-p{j[2]:g}-s{j[3]}.json").exists()]
    if args.jobs <= 1:
        for axis, value, pressure, seed in todo:
            shear_run(out, cache, axis, value, pressure, seed, args.device, log)
        return
    children = set()

    def stop(signum, frame):  # a time limit ends the children too (no run is left half-way on)
        for child in list(children):
            child.kill()
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, stop)

    def call(command, what):
        child = subprocess.Popen([sys.executable, __file__, *command], stdout=subprocess.PIPE,
                                 stderr=subprocess.PIPE, text=True)
        children.add(child)
        stdout, stderr = child.communicate()
        children.discard(child)
        sys.stdout.write(stdout)
        if child.returncode:
            sys.stdout.write(f"FAILED {what}:\n{stderr[-2000:]}\n")
        sys.stdout.flush()

    common = ["--device", args.device, "--out", str(out), "--cache", str(cache), "--quiet",
              "--final-strain", str(args.final_strain)]
    sizes = {}
    for axis, value, pressure, seed in todo:
        size = value if axis == "size" else BASE["size"]
        sizes.setdefault((size, seed), set()).add(pressure)
    with ThreadPoolExecutor(args.jobs) as pool:
        list(pool.map(lambda key: call([*common, "--make-specimen", str(key[0]), str(min(sizes[key])), str(key[1])],
                                       f"specimen {key}"), sizes))
        specimens = [(size, p, seed) for (size, seed), ps in sizes.items() for p in sorted(ps)]
        list(pool.map(lambda k: call([*common, "--make-specimen", *map(str, k)], f"specimen {k}"), specimens))
        list(pool.map(lambda j: call([*common, "--no-report", "--seeds", "1", "--first-seed", str(j[3]),
                                      "--pressures", str(j[2]), "--runs", f"{j[0]}={j[1]}"], str(j)), todo))


if __name__ == "__main__":
    if len(sys.argv) > 1 and "--make-specimen" in sys.argv:  # a child of run_jobs
        i = sys.argv.index("--make-specimen")
        count, pressure, seed = int(sys.argv[i + 1]), float(sys.argv[i + 2]), int(sys.argv[i + 3])
        out = Path(sys.argv[sys.argv.index("--out") + 1])
        wp.config.log_level = wp.LOG_WARNING
        specimen(out, count, pressure, seed, sys.argv[sys.argv.index("--device") + 1], None)
        sys.exit(0)
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
