"""Which modelling choice decides each of the paper's findings that the defaults do not
reproduce (issue 28, item 3): the paper's campaign on small specimens once per alternative,
every other setting at the defaults, judged by the rows of benchmarks/findings.py.

    python benchmarks/choices.py --run defaults takeover --particles 1500 --seeds 2 --workers 2
    python benchmarks/choices.py --run takeover --device cuda:0 --batched      # on a GPU
    python benchmarks/choices.py --report --particles 1500                     # table and figure

An alternative is one change of the scene (ALTERNATIVES below). Every alternative runs the
same seeds, and a seed's specimen is generated and consolidated the same way whatever the
alternative (same code, same seed: the same bits), so alternatives are compared specimen by
specimen: the report gives per-seed differences from the defaults, their mean and standard
error. Runs go to --out (outside the repository: checkpoints are large) through
`mhwarp campaign --resume` (or, --batched, one batch an alternative); each finished run's
summary.json and results.h5 are kept under benchmarks/results/choices-<N>/<alternative>/ and
brought back at the next call, so an interrupted study goes on where it stopped.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, commit  # noqa: E402
from findings import provenance_lines, rows_of, run_records  # noqa: E402
from merge_campaigns import summarize_in_place  # noqa: E402

from mhwarp.biaxial.settings import BY_NAME  # noqa: E402

DEFAULT_SEED = BY_NAME["seed"].default

# name -> (scene lines, what it changes). The paper is silent or ambiguous on each.
ALTERNATIVES = {
    "defaults": ("", "the defaults (parallel, stress-free bonds; ell = B; alpha = 0.7)"),
    "takeover": ('[bonds]\nbond_formation = "takeover"\n',
                 "bonds take their contacts over, starting at the contacts' forces"),
    "ell-common-radius": ('[bonds]\nrolling_length = "common_radius"\n',
                          "the rolling strength's length ell = Rbar instead of the bond width B"),
    "thickness-4": ("[bonds]\nbond_thickness_factor = 4.0\n",
                    "bond thickness t = 4 A_b / B: the bond stiffnesses a quarter of the defaults' (t = A_b / B)"),
    "thickness-16": ("[bonds]\nbond_thickness_factor = 16.0\n",
                     "bond thickness t = 16 A_b / B: the bond stiffnesses a sixteenth of the defaults'"),
    "rolling-0.151-thickness-4": ("[contact]\nrolling_coefficient = 0.151\n[bonds]\nbond_thickness_factor = 4.0\n",
                                  "mu_r = 0.151 and bond thickness t = 4 A_b / B together"),
    "damping-0.35": ("[shear]\nshear_local_damping = 0.35\n", "Cundall alpha 0.35 while shearing (0.7 by default)"),
    "rate-0.025": ("[shear]\nstrain_rate = 0.025\n", "half the shear strain rate (0.05 /s by default)"),
    "rolling-0.151": ("[contact]\nrolling_coefficient = 0.151\n",
                      "rolling resistance mu_r = 0.151 (the Mohr-Coulomb calibration to 30 deg; none by default)"),
    "rolling-0.151-damped": ("[contact]\nrolling_coefficient = 0.151\nrolling_damping_ratio = 0.3\n",
                             "mu_r = 0.151 with rolling damping eta_r = 0.3 (0 by default: contacts rock)"),
}
KEYS = ("peak_q", "axial_strain_at_peak", "q_10_to_15", "max_dilatancy")


def keep_folder(args):
    return Path(args.results) / f"choices-{args.particles}"


def stem_and_seed(name, seed):
    """'S24_p1MPa_seed20261215' -> ('S24_p1MPa', 20261215); a name without a seed is of ``seed``."""
    stem, _, own = name.partition("_seed")
    return stem, int(own) if own else seed


def kept_name(stem, seed):
    """A run's name among the kept ones: the scene's default seed's runs by their campaign
    names (S24_p1MPa), every other seed's with it (S24_p1MPa_seed20261215), whichever
    --seeds and --first-seed ran them, so that one specimen is kept once."""
    return stem if seed == DEFAULT_SEED else f"{stem}_seed{seed}"


def runs_in(folder):
    """Run folders (a copy cut short, <name>.partial, is not one)."""
    return [run for run in sorted(folder.glob("S*")) if not run.name.endswith(".partial")]


def bring_back(kept, out, seeds):
    """Finished runs kept in the repository into the campaign folder of ``seeds`` (where
    --resume keeps them), under the names the campaign gives them (with the seed if several)."""
    for run in runs_in(kept):
        stem, seed = stem_and_seed(run.name, DEFAULT_SEED)
        if seed not in seeds:
            continue  # a run of other seeds
        target = out / (f"{stem}_seed{seed}" if len(seeds) > 1 else stem)
        if (run / "summary.json").exists() and not (target / "summary.json").exists():
            target.mkdir(parents=True, exist_ok=True)
            shutil.copy(run / "results.h5", target / "results.h5.partial")
            (target / "results.h5.partial").rename(target / "results.h5")
            shutil.copy(run / "summary.json", target / "summary.json")


def keep_finished(out, kept, first_seed):
    for run in runs_in(out):
        name = kept_name(*stem_and_seed(run.name, first_seed))
        if (run / "summary.json").exists() and not (kept / name / "summary.json").exists():
            partial = kept / f"{name}.partial"
            shutil.rmtree(partial, ignore_errors=True)
            partial.mkdir(parents=True)
            for file in ("results.h5", "summary.json"):
                shutil.copy(run / file, partial / file)
            shutil.rmtree(kept / name, ignore_errors=True)
            partial.rename(kept / name)
    # the alternative's tables from every run kept so far (a campaign command may have run only some)
    summarize_in_place(kept)


def run(args):
    mhwarp = shutil.which("mhwarp") or str(Path(sys.executable).parent / "mhwarp")
    for name in args.run:
        if name not in ALTERNATIVES:
            raise SystemExit(f"--run: no alternative {name!r} (have: {', '.join(ALTERNATIVES)})")
        first = DEFAULT_SEED if args.first_seed is None else args.first_seed
        seeds = list(range(first, first + args.seeds))
        out = Path(args.out) / f"n{args.particles}" / (name if first == DEFAULT_SEED else f"{name}-seed{first}")
        kept = keep_folder(args) / name
        out.mkdir(parents=True, exist_ok=True)
        kept.mkdir(parents=True, exist_ok=True)
        if not args.batched:  # a batch runs whole in one call (--resume is for one process a run)
            bring_back(kept, out, seeds)
        scene = out.parent / f"{out.name}.toml"
        seed = f"seed = {first}\n"
        scene.write_text("[run]\noutput_vtk = false\n" + seed + ALTERNATIVES[name][0])
        command = [mhwarp, "campaign", str(scene), "--overwrite" if args.batched else "--resume", "--output",
                   str(out), "--particles", str(args.particles), "--seeds", str(args.seeds), "--device", args.device,
                   "--pressures", *args.pressures, "--saturations", *args.saturations]
        command += ["--final-strain", str(args.final_strain)] if args.final_strain else []
        command += ["--batched"] if args.batched else ["--workers", str(args.workers), "--threads", "1"]
        print(" ".join(command), flush=True)
        process = subprocess.Popen(command)
        try:
            while process.poll() is None:
                try:
                    process.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    keep_finished(out, kept, first)
        finally:
            if process.poll() is None:
                process.terminate()
                process.wait()
            keep_finished(out, kept, first)
        print(f"{name}: campaign rc={process.returncode}", flush=True)


def load(folder):
    with h5py.File(folder / "campaign.h5", "r") as f:
        runs, strength = f["runs"][()], f["strength"][()]
    return runs[runs["ok"] == 1], strength


def paired(base, alt, key):
    """Per-seed differences alt - base of ``key`` for every (S_Hb, sigma3, seed) both have."""
    index = {(float(r["S_Hb"]), float(r["sigma3"]), int(r["seed"])): r for r in base}
    out = {}
    for r in alt:
        k = (float(r["S_Hb"]), float(r["sigma3"]), int(r["seed"]))
        if k in index:
            out.setdefault(k[:2], []).append(float(r[key]) - float(index[k][key]))
    return out


def verdict(row, runs, fitted):
    """yes / no, or what the runs cannot tell: a strength trend needs two groups fitted over
    several pressures, the residuals' coincidence several saturations, the dilation's rise an
    unbonded group."""
    number = row["finding"].split()[0]
    if number in ("5", "6") and fitted < 2:
        return "not measured (fewer than two S_Hb groups at several pressures: no Mohr-Coulomb trend)"
    if number == "3" and len({float(s) for s in runs["S_Hb"]}) < 2:
        return "not measured (one saturation: nothing to coincide with)"
    if number == "4" and not np.any(runs["S_Hb"] == 0):
        return "not measured (no unbonded group to compare with)"
    return "yes" if row["reproduced"] else "no"


def borrowed_of(info):
    return f" {info['note']}" if info.get("note") else ""


def report(args):
    root = keep_folder(args)
    found = {name: load(root / name) for name in ALTERNATIVES if (root / name / "campaign.h5").exists()}
    if "defaults" not in found:
        raise SystemExit(f"no finished defaults campaign under {root} (run --run defaults first)")
    table, meta = {}, {"commit": commit(), "particles": args.particles, "alternatives": {}}
    base_runs = found["defaults"][0]
    for name, (runs, strength) in found.items():
        own, borrowed = runs, ""
        if name != "defaults" and ALTERNATIVES[name][0].startswith("[bonds]") and not np.any(runs["S_Hb"] == 0):
            # a change of the bonds does not act on a specimen without bonds: its S_Hb = 0 runs are the defaults'
            unbonded = base_runs[(base_runs["S_Hb"] == 0) & np.isin(base_runs["sigma3"], runs["sigma3"])]
            runs = np.concatenate([unbonded, runs])
            base_strength = found["defaults"][1]
            strength = np.concatenate([base_strength[base_strength["S_Hb"] == 0], strength])
            borrowed = " S_Hb = 0 from the defaults (no bonds: a change of the bonds does not act there)."
        strength = strength[np.isfinite(strength["friction_angle"])]  # groups of one pressure are not fitted
        records = run_records(root / name, own)
        if borrowed:
            records.update(run_records(root / "defaults", runs[:len(runs) - len(own)]))
        rows = rows_of(runs, strength, records=records)
        seeds = sorted({int(s) for s in own["seed"]})
        meta["alternatives"][name] = {"change": ALTERNATIVES[name][1], "runs": int(len(own)), "seeds": seeds,
                                      "note": borrowed.strip()}
        entry = {"rows": rows, "verdicts": [verdict(r, runs, len(strength)) for r in rows],
                 "runs": {n: c for n, c in run_records(root / name, own).items()}}
        entry["provenance"] = provenance_lines(own, entry["runs"])
        if name != "defaults":
            base = found["defaults"][0]
            entry["paired"] = {}
            for key in KEYS:
                d = paired(base, own, key)
                entry["paired"][key] = {f"{s:g}@{p / 1e6:g}": {"mean": float(np.mean(v)), "n": len(v),
                                                               "se": float(np.std(v, ddof=1) / math.sqrt(len(v)))
                                                               if len(v) > 1 else None}
                                        for (s, p), v in sorted(d.items())}
        table[name] = entry
    out = Path(args.results) / f"choices-{args.particles}.json"
    out.write_text(json.dumps({"meta": meta, "table": table}, indent=1, default=str))
    lines = [f"# Modelling choices against the paper's findings ({args.particles} disks)", "",
             f"`python benchmarks/choices.py --report --particles {args.particles}`; report commit {meta['commit']}; "
             "each alternative's runs (seed, commit, date, device; +dirty: uncommitted changes beside the commit) "
             "below its tables, from their results.h5. Runs of one seed are the same specimen up to the change "
             "whatever the commit: the engine's reference runs are bitwise equal across these commits "
             "(benchmarks/bits.py).", ""]
    for name, entry in table.items():
        info = meta["alternatives"][name]
        seeds = ", ".join(map(str, info["seeds"]))
        lines += [f"## {name}: {info['change']}", "",
                  f"{info['runs']} runs of its own, seeds {seeds}.{borrowed_of(info)}", "",
                  "| finding | measured | reproduced |", "|---|---|---|"]
        lines += [f"| {r['finding']} | {r['measured']} | {v} |" for r, v in zip(entry["rows"], entry["verdicts"])]
        if "paired" in entry:
            lines += ["", "Change from the defaults, specimen by specimen (mean +- SE over seeds):", "",
                      "| S_Hb @ sigma3 [MPa] | " + " | ".join(KEYS) + " |", "|---|" + "---|" * len(KEYS)]
            for group in entry["paired"][KEYS[0]]:
                cells = []
                for key in KEYS:
                    c = entry["paired"][key].get(group)
                    scale = 1e-6 if key in ("peak_q", "q_10_to_15") else (100 if key == "axial_strain_at_peak" else 1)
                    cells.append("-" if c is None else f"{c['mean'] * scale:+.3f}" +
                                 (f" +- {c['se'] * scale:.3f}" if c["se"] is not None else " (one)"))
                lines.append(f"| {group} | " + " | ".join(cells) + " |")
        lines += ["", "Its runs:", ""] + entry["provenance"] + [""]
    (Path(args.results) / f"choices-{args.particles}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", nargs="+", metavar="ALTERNATIVE", help=f"of {', '.join(ALTERNATIVES)}")
    parser.add_argument("--report", action="store_true")
    parser.add_argument("--particles", type=int, default=1500)
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--first-seed", type=int, default=None,
                        help="the first seed (default the scene's); runs of other seeds than the scene's are kept as "
                        "<run>_seed<N>")
    parser.add_argument("--pressures", nargs="+", default=["5e5", "1e6", "2e6"])
    parser.add_argument("--saturations", nargs="+", default=["0", "0.15", "0.24", "0.41"])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--batched", action="store_true", help="one batch per alternative (a GPU)")
    parser.add_argument("--out", default="/tmp/mhwarp-choices")
    parser.add_argument("--final-strain", type=float, help="only to try the script on short runs")
    parser.add_argument("--results", default=str(RESULTS), help="where the kept runs and the report go")
    args = parser.parse_args(argv)
    if not args.run and not args.report:
        parser.error("give --run ALTERNATIVE... or --report")
    if args.run:
        run(args)
    if args.report:
        report(args)


if __name__ == "__main__":
    main()
