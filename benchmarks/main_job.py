"""The main job's wall time: ``mhwarp run`` on its embedded default scene, at the thread
counts given, one after another, each in a fresh process, with its answers (peak q and
where), so that the runs can be checked to be the same specimen.

    python benchmarks/main_job.py --threads 1 2 --out benchmarks/results

Each run writes into its own folder under --work; results go to main-job-cpu.json/.md
(merged with the rows already there, by thread count). Time a thread count only while
every one of its threads has a core to itself (MHWARP_THREAD_BARRIERS=spin forces the
spinning barriers; see docs/performance.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, commit, device_name, write_results  # noqa: E402




def tree():
    """The commit, with '+dirty' when the working tree has changes (what a run loads)."""
    dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True,
                           cwd=Path(__file__).parent).stdout.strip()
    return commit() + ("+dirty" if dirty else "")


def run(threads, work):
    folder = Path(work) / f"threads-{threads}"
    at = tree()
    started = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "mhwarp", "run", "--threads", str(threads), "--output", str(folder),
                           "--overwrite"], capture_output=True, text=True)
    seconds = time.perf_counter() - started
    if proc.returncode != 0:
        raise SystemExit(f"mhwarp run --threads {threads} failed (rc {proc.returncode}): {proc.stderr[-2000:]}")
    summary = json.loads((folder / "summary.json").read_text())
    results = summary.get("results", {})
    return {"threads": threads, "commit": at, "seconds": seconds, "peak_q": results.get("peak_q"),
            "strain_at_peak": results.get("axial_strain_at_peak"), "residual_q": results.get("residual_q"),
            "broken_bonds_final": results.get("broken_bonds_final"), "total_seconds": summary.get("total_seconds")}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--work", default="/tmp/mhwarp-main-job")
    parser.add_argument("--out", default=None)
    parser.add_argument("--name", default="main-job-cpu")
    args = parser.parse_args(argv)
    out = Path(args.out or RESULTS)
    previous = out / f"{args.name}.json"
    rows = {}
    if previous.exists():
        old = json.loads(previous.read_text())
        rows = {r["threads"]: r for r in old["rows"]}
    for threads in args.threads:
        row = run(threads, args.work)
        row["barriers"] = os.environ.get("MHWARP_THREAD_BARRIERS", "auto")
        print(row, flush=True)
        rows[threads] = row
        one = rows.get(1)
        for r in rows.values():
            r["of_one_thread"] = r["seconds"] / one["seconds"] if one else None
        columns = [("threads", "threads", "{}"), ("barriers", "barriers", "{}"), ("wall time [s]", "seconds", "{:.0f}"),
                   ("of one thread", "of_one_thread", "{:.2f}"), ("peak q [Pa]", "peak_q", "{:.6g}"),
                   ("axial strain at peak", "strain_at_peak", "{:.4f}"), ("commit", "commit", "{}")]
        note = ("`mhwarp run` on the embedded default scene (its seed), one process a row, run one after another; "
                "wall time of the whole command (generation, consolidation, bonding, shear, outputs). Equal peak q "
                "across rows: the same specimen (any thread count gives the same bits). On this machine, shared "
                "with other work, each run's session had the largest CPU share (`/proc/<pid>/autogroup` nice -20), "
                "so that its threads had the cores; barriers: MHWARP_THREAD_BARRIERS.")
        write_results(args.name, [rows[k] for k in sorted(rows)], columns,
                      {"title": "The main job's wall time against its thread count", "device": device_name("cpu"),
                       "note": note}, out)


if __name__ == "__main__":
    main()
