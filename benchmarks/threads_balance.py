"""Whether the threads of one run wait for each other: runs of steps at one thread and at
all threads alternated, each threaded run with how long each thread spun at the replayed
graphs' barriers (kernels/sync.py counts the spins of each thread; at about 1.2 ns a spin on
this machine the counts are read as seconds of waiting, with that spin time measured here
on an idle barrier). A thread that waits most of a run was given half the work by a split
that its partner's core could not keep up with (a core shared with other work).

    python benchmarks/threads_balance.py --particles 24000 --runs 8
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import dense_packing, device_name, time_steps, write_results  # noqa: E402

import mhwarp  # noqa: E402
from mhwarp.engine.threads import available_cores  # noqa: E402
from mhwarp.kernels import sync  # noqa: E402


def spin_seconds(threads, spins=20_000_000):
    """Seconds a spin of the barrier's wait loop: one thread spinning alone on a partner
    that never comes, until ``abort`` is set from the host after a while."""
    import threading
    arrivals = wp.zeros(threads * sync.SLOT, dtype=wp.int64, device="cpu")
    counts = wp.zeros(threads * sync.SLOT, dtype=wp.int64, device="cpu")
    abort = wp.zeros(1, dtype=wp.int64, device="cpu")
    wp.launch(sync.spin_barrier, 1, [arrivals, counts, wp.ones(1, dtype=wp.int64, device="cpu"), 0, threads],
              device="cpu")  # compiled
    counts.zero_()
    arrivals.zero_()
    timer = threading.Timer(0.5, lambda: abort.fill_(1))
    started = time.perf_counter()
    timer.start()
    wp.launch(sync.spin_barrier, 1, [arrivals, counts, abort, 0, threads], device="cpu")
    elapsed = time.perf_counter() - started
    return elapsed / max(1, int(counts.numpy()[0]))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--particles", type=int, default=24000)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--runs", type=int, default=8)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    threads = available_cores()
    per_spin = spin_seconds(threads)
    scene = dense_packing(args.particles, speed=0.05)
    one = mhwarp.Simulation(scene, device="cpu", threads=1)
    many = mhwarp.Simulation(scene, device="cpu", threads=threads)
    for sim in (one, many):
        sim.run(100)
    pool = many.solver._pool
    rows = []
    for k in range(args.runs):
        t1 = time_steps(one.run, args.steps, "cpu", repeats=1)
        before = pool.spins.numpy()[::sync.SLOT][:threads].copy()
        spun, singled = pool.spun, pool.singled
        tn = time_steps(many.run, args.steps, "cpu", repeats=1)
        waits = (pool.spins.numpy()[::sync.SLOT][:threads] - before) * per_spin
        rows.append({"run": k + 1, "seconds_1": t1, "seconds_n": tn, "speedup": t1 / tn,
                     "wait_s": [float(w) for w in waits], "wait_fraction": [float(w / tn) for w in waits],
                     "spun": pool.spun - spun, "singled": pool.singled - singled})
        print(rows[-1], flush=True)
    for r in rows:
        r["waits"] = " / ".join(f"{f:.0%}" for f in r["wait_fraction"])
    columns = [("run", "run", "{}"), ("1 thread [s]", "seconds_1", "{:.3f}"),
               (f"{threads} threads [s]", "seconds_n", "{:.3f}"), ("speedup", "speedup", "{:.2f}"),
               ("each thread's wait at barriers (of the run)", "waits", "{}"),
               ("chunks spun / one thread's graph", "spun", "{}")]
    note = (f"{args.particles:,} unbonded disks (benchmarks/common.py), {args.steps} steps a run, 1 thread and "
            f"{threads} alternated; a spin of the barrier's loop took {per_spin * 1e9:.2f} ns here. Median speedup "
            f"{np.median([r['speedup'] for r in rows]):.2f}, best {max(r['speedup'] for r in rows):.2f}.")
    print(write_results("threads-balance-cpu", rows, columns, {"title": "Whether the threads of one run wait for "
                                                                        "each other", "device": device_name("cpu"),
                                                                "threads": threads, "spin_seconds": per_spin,
                                                                "note": note}, args.out))


if __name__ == "__main__":
    main()
