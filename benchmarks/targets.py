"""The speed targets beside their latest measurements, from the result files.

    python benchmarks/targets.py            # a markdown table on stdout
    python benchmarks/targets.py --write    # also benchmarks/results/targets.md

Each measurement names its file, card, commit and date. Of the rows that
qualify, the newest commit's are taken (the fastest among them). A measurement is *stale*
when a commit after it changed what it timed (``kernels/``, ``mhwarp/engine/``,
``mhwarp/physics/``): it describes older code. A bonded row counts only if fewer than 1 %
of its bonds broke while it was timed (``bonds_broken_timed``); for rows from before that
was recorded, the bonds broken by the end of the run (``1 - intact_fraction``) bound it
from above, and a row whose bound is 1 % or more is left out. Nothing here measures: run
the benchmark each row names to refresh it.
"""

from __future__ import annotations

import argparse
import json
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results"
TIMED = ["kernels", "mhwarp/engine", "mhwarp/physics"]  # what a measurement times (physics: @wp.func laws)


def git(*args):
    try:
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""


def stale(commit):
    """True when a commit after ``commit`` touched the timed code (None: unknown commit)."""
    if not commit or not git("cat-file", "-t", commit):
        return None
    return bool(git("log", "--format=%h", f"{commit}..HEAD", "--", *TIMED))


def rows(pattern):
    """(file name, meta, row) for every row of the result files matching ``pattern``."""
    for path in sorted(RESULTS.glob(pattern)):
        data = json.loads(path.read_text())
        if isinstance(data, dict) and "rows" in data:
            for row in data["rows"]:
                yield path.name, data.get("meta", {}), row


def commit_time(commit):
    """Seconds since the epoch of ``commit`` (0 when git does not know it)."""
    stamp = git("show", "-s", "--format=%ct", commit) if commit else ""
    return int(stamp) if stamp.isdigit() else 0


def best(candidates, key):
    """The fastest of the rows measured at the newest commit among ``candidates``."""
    candidates = [c for c in candidates if c[2].get(key) is not None]
    if not candidates:
        return None
    when = {id(c): (commit_time(c[2].get("commit") or c[1].get("commit")), c[1].get("date", "")) for c in candidates}
    newest = max(when.values())
    return max((c for c in candidates if when[id(c)] == newest), key=lambda c: c[2][key])


def describe(found, value, unit=""):
    if found is None:
        return "not measured", "-"
    name, meta, row = found
    commit = row.get("commit") or meta.get("commit", "?")
    flag = {True: ", stale", None: ", commit unknown", False: ""}[stale(commit)]
    return f"{value}{unit}", f"{meta.get('device', '?')}; {commit}, {meta.get('date', '?')}{flag} ({name})"


def gpu(pattern):
    return [c for c in rows(pattern) if "CPU" not in c[1].get("device", "CPU")]


def bonded_counts(row):
    """True if under 1 % of the bonds broke while timed, False if not or not known to."""
    if "bonds_broken_timed" in row:
        return row["bonds_broken_timed"] < 0.01
    if "intact_fraction" in row:  # broken by the end of the run: an upper bound
        return 1.0 - row["intact_fraction"] < 0.01
    return False


def table():
    out = []

    def add(target, found, value, unit="", verdict=""):
        measured, where = describe(found, value, unit)
        out.append((target, measured, verdict if found else "no measurement", where))

    # 1. 6,000-disk bonded specimen, default precision, one GPU
    small = [c for c in gpu("throughput-cuda*bonded*.json") if c[2]["particles"] == 6000]
    default = [c for c in small if c[2].get("precision") == "mixed"]
    found = best(default, "steps_per_s")
    if found:
        add(">= 1e5 steps/s, 6,000 disks bonded, default precision, one H100", found,
            f"{found[2]['steps_per_s']:,.0f}", " steps/s", "met" if found[2]["steps_per_s"] >= 1e5 else "missed")
    else:
        other = best(small, "steps_per_s")
        add(">= 1e5 steps/s, 6,000 disks bonded, default precision, one H100", other,
            "" if other is None else f"{other[2]['steps_per_s']:,.0f}", " steps/s in "
            + ("" if other is None else other[2].get("precision", "?")), "not in the default precision")
    # 2. large N, default precision
    for label, pattern, key_target, bonded in [("unbonded", "throughput-cuda*.json", 1e10, False),
                                               ("bonded", "throughput-cuda*bonded*.json", 6e9, True)]:
        large = [c for c in gpu(pattern) if c[2]["particles"] >= 4_000_000 and bool(c[2].get("bonds")) == bonded]
        default = [c for c in large if c[2].get("precision") == "mixed"]
        pool = default or large
        if bonded:
            pool = [c for c in pool if bonded_counts(c[2])]
        found = best(pool, "particle_steps_per_s")
        target = f">= {key_target:.0e} particle-steps/s {label}, N >= 4M, default precision, one H100"
        if found is None:
            add(target, None, "")
            continue
        r = found[2]
        verdict = "met" if r["particle_steps_per_s"] >= key_target else "missed"
        if r.get("precision") != "mixed":
            verdict = f"not in the default precision ({r.get('precision')})"
        if bonded and "bonds_broken_timed" not in r:
            verdict += f"; counts by its bonds intact at the end ({r['intact_fraction']:.4f})"
        add(target, found, f"{r['particle_steps_per_s']:.2e} at {r['particles']:,}", "", verdict)
    # 3. campaign: a batch of 12 against one specimen alone (benchmarks/batch_throughput.py)
    batches = [c for c in gpu("batch-cuda*.json") if c[2].get("members") == 12 and c[2].get("counts")]
    found = best(batches, "runs_per_single_time")
    target = "paper's 12-run matrix on one H100 in < 2x one run (batched ensembles)"
    if found is None:
        add(target, None, "")
    else:
        x = found[2]["times_single"]
        add(target, found, f"a step of 12 batched = {x:.2f} steps alone", "",
            "met (the shear)" if x < 2.0 else "missed")
    # 4. CPU against LAMMPS
    for precision, label in [("float64", "double"), ("mixed", "default (mixed)")]:
        cands = [c for c in rows("lammps-cpu*.json") if c[2].get("precision") == precision]
        for c in sorted(cands, key=lambda c: c[2]["particles"]):
            r = c[2]
            # met when the medians and the fastest runs both say so (this machine is noisy)
            ratios = [r["ratio"]] + ([r["ratio_best"]] if "ratio_best" in r else [])
            shown = " / ".join(f"{x:.2f}" for x in ratios)
            verdict = "met" if min(ratios) >= 1.0 else ("level within the noise" if max(ratios) >= 1.0 else "missed")
            add(f">= LAMMPS per core on the CPU, {label}, {r['particles']:,} disks", c, shown,
                " of LAMMPS (medians / fastest runs)" if len(ratios) > 1 else " of LAMMPS", verdict)
    # 5. the CUDA suite
    suites = sorted(RESULTS.glob("pytest-cuda-*.txt"), key=lambda p: commit_time(p.stem.split("-")[-1]))
    if suites:
        last = suites[-1]
        commit = last.stem.split("-")[-1]
        text = last.read_text().strip().splitlines()
        summary = text[-1] if text else "?"
        flag = {True: ", stale", None: "", False: ""}[stale(commit)]
        out.append(("one green CUDA suite (-rs) at one commit", summary.strip("= "),
                    "green" if "failed" not in summary else "not green", f"{commit}{flag} ({last.name})"))
    else:
        out.append(("one green CUDA suite (-rs) at one commit", "not run", "no measurement", "-"))
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--write", action="store_true", help="also write benchmarks/results/targets.md")
    args = parser.parse_args(argv)
    head = git("rev-parse", "--short", "HEAD")
    lines = [f"# Speed targets against measurements (table made at commit {head})", "",
             "| target | measured | verdict | card; commit, date (file) |", "|---|---|---|---|"]
    lines += [f"| {t} | {m} | {v} | {w} |" for t, m, v, w in table()]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.write:
        (RESULTS / "targets.md").write_text(text)


if __name__ == "__main__":
    main()
