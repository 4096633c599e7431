"""The CPU step of several checkouts side by side: benchmarks/throughput.py of each tree,
run by that tree's own Python (a virtual environment with the tree installed), one tree
after another in rounds, so that every tree meets the same load of the machine; the median
over rounds of each tree's particle-steps per second and its ratio to the first tree.

    python benchmarks/side_by_side.py before=/work/v-old/bin/python:/work/w-old \
        after=.venv/bin/python:. --sizes 6000 --rounds 3 --name side-by-side-cpu

Each tree's throughput.py runs the same dense packing (bonded and unbonded rows), one
thread, no naive baseline. Results: <name>.json and <name>.md under --out, with each
tree's commit.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import write_results  # noqa: E402


def tree_commit(tree):
    out = subprocess.run(["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    dirty = subprocess.run(["git", "-C", str(tree), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True).stdout.strip()
    return out.stdout.strip() + ("+dirty" if dirty else "") if out.returncode == 0 else "unknown"


def one(python, tree, size, bonded, steps, scratch):
    name = f"t{size}{'b' if bonded else 'u'}"
    command = [python, str(Path(tree) / "benchmarks" / "throughput.py"), "--device", "cpu", "--sizes", str(size),
               "--no-baseline", "--out", str(scratch), "--name", name] + (["--bonded"] if bonded else [])
    command += ["--steps", str(steps)] if steps else []
    result = Path(scratch) / f"{name}.json"
    result.unlink(missing_ok=True)  # (never the rate of the tree before)
    done = subprocess.run(command, capture_output=True, text=True, cwd=tempfile.gettempdir())
    if done.returncode != 0 or not result.exists():
        raise SystemExit(f"{tree}: throughput.py failed (rc {done.returncode}):\n{done.stderr[-2000:]}")
    return json.loads(result.read_text())["rows"][0]["particle_steps_per_s"]


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("trees", nargs="+", metavar="LABEL=PYTHON:TREE")
    parser.add_argument("--sizes", type=int, nargs="+", default=[6000])
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--name", default="side-by-side-cpu")
    parser.add_argument("--out", default=None)
    parser.add_argument("--note", default="")
    args = parser.parse_args(argv)
    trees = []
    for spec in args.trees:
        label, _, rest = spec.partition("=")
        python, _, tree = rest.partition(":")
        if not (label and python and tree):
            parser.error(f"{spec!r}: give LABEL=PYTHON:TREE")
        trees.append((label, python, Path(tree).resolve()))
    rates = {}
    with tempfile.TemporaryDirectory() as scratch:
        for round_ in range(args.rounds):
            for size in args.sizes:
                for bonded in (False, True):
                    for label, python, tree in trees:
                        rate = one(python, tree, size, bonded, args.steps, scratch)
                        rates.setdefault((size, bonded, label), []).append(rate)
                        print(f"round {round_ + 1} {size} {'bonded' if bonded else 'unbonded'} {label}: "
                              f"{rate / 1e6:.2f} M particle-steps/s", flush=True)
    rows, first = [], trees[0][0]
    for size in args.sizes:
        for bonded in (False, True):
            base = statistics.median(rates[(size, bonded, first)])
            for label, _, tree in trees:
                values = rates[(size, bonded, label)]
                rows.append({"particles": size, "specimen": "bonded" if bonded else "unbonded", "tree": label,
                             "commit": tree_commit(tree), "median": statistics.median(values),
                             "min": min(values), "max": max(values), "of_first": statistics.median(values) / base,
                             "rounds": len(values)})
    columns = [("disks", "particles", "{}"), ("specimen", "specimen", "{}"), ("tree", "tree", "{}"),
               ("commit", "commit", "{}"), ("median [M particle-steps/s]", "median", "{:.3g}"),
               ("min", "min", "{:.3g}"), ("max", "max", "{:.3g}"), (f"of {first}", "of_first", "{:.3f}"),
               ("rounds", "rounds", "{}")]
    meta = {"title": "The CPU step of several checkouts, side by side", "device": "CPU",
            "trees": {label: {"python": python, "tree": str(tree), "commit": tree_commit(tree)}
                      for label, python, tree in trees},
            "note": ("benchmarks/side_by_side.py: each tree's benchmarks/throughput.py (dense packing, one thread, "
                     "no baseline) in turn, rounds of every tree; median over rounds. " + args.note).strip()}
    for row in rows:
        row["median"] /= 1e6
        row["min"] /= 1e6
        row["max"] /= 1e6
    print(write_results(args.name, rows, columns, meta, args.out).read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())
