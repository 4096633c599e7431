"""One run on every core of the CPU: particle-steps per second at 1 thread and at all the
threads this process may use, side by side in one process, with LAMMPS serial and on as
many MPI ranks as threads (unbonded: the physics both codes have), and a check that the
threaded state is bitwise that of one thread.

    python benchmarks/threads.py --sizes 6000 24000 100000

Each row alternates the runs (1 thread, all threads, LAMMPS 1 rank, LAMMPS all ranks)
``--repeats`` times and keeps the fastest and the median of each: this machine's noise only
slows a run down.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import dense_packing, device_name, time_steps, write_results  # noqa: E402
from lammps_compare import run_lammps  # noqa: E402

import mhwarp  # noqa: E402
from mhwarp.engine.threads import available_cores  # noqa: E402


def sync_costs(threads, barriers=5000):
    """Microseconds a barrier of the graphs' replay (kernels/sync.py) at ``threads`` threads
    and one more (more threads than cores: a spinning thread waits for its partner's slice),
    against a hand-over through the pool's locks (Workers.run of empty calls)."""
    import functools
    import time

    from mhwarp.engine.threads import Workers
    from mhwarp.kernels import sync

    def spin(count, repeats):
        arrivals = wp.zeros(count * sync.SLOT, dtype=wp.int64, device="cpu")
        spins = wp.zeros(count * sync.SLOT, dtype=wp.int64, device="cpu")
        abort = wp.zeros(1, dtype=wp.int64, device="cpu")
        graphs = []
        for k in range(count):
            with wp.ScopedCapture(device="cpu", force_module_load=True) as capture:
                for _ in range(repeats):
                    wp.launch(sync.spin_barrier, dim=1, inputs=[arrivals, spins, abort, k, count], device="cpu")
            graphs.append(capture.graph)
        pool = Workers(count - 1)
        pool.run([functools.partial(wp.capture_launch, g) for g in graphs])  # warm
        started = time.perf_counter()
        pool.run([functools.partial(wp.capture_launch, g) for g in graphs])
        return (time.perf_counter() - started) / repeats * 1e6

    pool = Workers(threads - 1)
    calls = [lambda: None] * threads
    for _ in range(200):
        pool.run(calls)
    started = time.perf_counter()
    for _ in range(barriers):
        pool.run(calls)
    handover = (time.perf_counter() - started) / barriers * 1e6
    return {"threads": threads, "barrier_us": spin(threads, barriers), "lock_handover_us": handover,
            "oversubscribed_barrier_us": spin(threads + 1, 100), "oversubscribed_threads": threads + 1}


def default_steps(count):
    """About 2e7 particle-steps a timing (a few seconds on one core)."""
    return int(max(100, min(4000, 2.0e7 / count)))


def measure(count, bonded, threads, steps, repeats, lammps, lammps_after=False):
    scene = dense_packing(count, bonded=bonded, speed=0.002 if bonded else 0.05)
    sims = {t: mhwarp.Simulation(scene, device="cpu", threads=t) for t in (1, threads)}
    for sim in sims.values():
        sim.run(100)  # warm-up: compiled, recorded or captured
    seconds = {t: [] for t in sims}
    lmp = {1: [], threads: []}
    version = None
    def lammps_runs():
        nonlocal version
        for ranks in lmp:
            elapsed, _, version = run_lammps(scene, sims[1].dt, sims[1].skin, steps, 100, ranks=ranks)
            lmp[ranks].append(elapsed)

    for _ in range(repeats):
        for t, sim in sims.items():
            seconds[t].append(time_steps(sim.run, steps, "cpu", repeats=1))
        if lammps and not bonded and not lammps_after:
            lammps_runs()
    if lammps and not bonded and lammps_after:
        for _ in range(repeats):
            lammps_runs()
    one, many = sims[1].state(), sims[threads].state()
    same = all(np.array_equal(getattr(one, k), getattr(many, k)) for k in
               ("position", "velocity", "angle", "angular_velocity", "force", "torque"))
    same = same and np.array_equal(sims[1].wall_state().force, sims[threads].wall_state().force)
    rate = {t: count * steps / min(v) for t, v in seconds.items()}
    row = {"particles": count, "bonded": bonded, "threads": threads, "steps": steps,
           "steps_done": sims[1].step_count, "bitwise_equal": bool(same),
           "rate_1": rate[1], "rate_n": rate[threads], "speedup": rate[threads] / rate[1],
           "speedup_median": float(np.median(seconds[1]) / np.median(seconds[threads])),
           "seconds_1": seconds[1], "seconds_n": seconds[threads]}
    if bonded:
        row["bonds_broken"] = int(np.sum(~sims[1].bond_state().intact))
    if lmp[1]:
        row.update(lammps_rate_1=count * steps / min(lmp[1]), lammps_rate_n=count * steps / min(lmp[threads]),
                   lammps_seconds_1=lmp[1], lammps_seconds_n=lmp[threads], lammps_version=version)
        row["ratio_1"] = row["rate_1"] / row["lammps_rate_1"]
        row["ratio_n"] = row["rate_n"] / row["lammps_rate_n"]
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[6000, 24000, 100000])
    parser.add_argument("--threads", type=int, default=None, help="the many-thread count (default: every core)")
    parser.add_argument("--steps", type=int, default=None, help="steps a timing (default: about 2e7 / N)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--unbonded-only", action="store_true")
    parser.add_argument("--no-lammps", action="store_true")
    parser.add_argument("--lammps-after", action="store_true",
                        help="time LAMMPS after all of mhwarp's repeats of a row, not between them (on this machine "
                             "mhwarp's two-thread runs right after an mpirun were slower)")
    parser.add_argument("--name", default="threads-cpu")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    threads = args.threads or available_cores()
    if threads < 2:
        parser.error("this process may use one core: nothing to compare")
    costs = sync_costs(threads)
    print(costs, flush=True)
    rows = []
    for count in args.sizes:
        for bonded in (False,) if args.unbonded_only else (False, True):
            row = measure(count, bonded, threads, args.steps or default_steps(count), args.repeats,
                          not args.no_lammps, args.lammps_after)
            print({k: v for k, v in row.items() if not k.endswith("seconds_1") and not k.endswith("seconds_n")},
                  flush=True)
            rows.append(row)
    columns = [("N", "particles", "{:,}"), ("bonded", "bonded", "{}"), ("steps", "steps", "{}"),
               ("1 thread", "rate_1", "{:.3e}"), (f"{threads} threads", "rate_n", "{:.3e}"),
               ("speedup (best)", "speedup", "{:.2f}"), ("speedup (median)", "speedup_median", "{:.2f}"),
               ("bitwise equal", "bitwise_equal", "{}"),
               ("LAMMPS 1 rank", "lammps_rate_1", "{:.3e}"), (f"LAMMPS {threads} ranks", "lammps_rate_n", "{:.3e}"),
               ("mhwarp / LAMMPS, 1 core", "ratio_1", "{:.2f}"),
               (f"mhwarp / LAMMPS, {threads} cores", "ratio_n", "{:.2f}")]
    version = next((r["lammps_version"] for r in rows if r.get("lammps_version")), None)
    note = (f"Particle-steps per second (fastest of {args.repeats}, alternated in one process"
            + ("; LAMMPS after mhwarp's repeats of each row" if args.lammps_after else "") + "), mixed precision, "
            "the dense packing of benchmarks/common.py (bonded: 3 bonds a disk). mhwarp at 1 thread (the captured "
            f"graph) and {threads} threads (mhwarp.engine.threads); 'bitwise equal': the two states after the "
            "same steps. LAMMPS " + (f"{version} (Debian) gran/hooke/history, serial and `mpirun -np {threads}`, "
                                      "unbonded rows only (it has no hydrate bond); same packing, dt, skin and "
                                      "stiffnesses as benchmarks/lammps_compare.py." if version else "not run."))
    note += (f" Synchronisation (this machine, {threads} threads): a spinning barrier of the replayed graphs "
             f"{costs['barrier_us']:.2f} us, a hand-over through the pool's locks {costs['lock_handover_us']:.1f} us, "
             f"a spinning barrier of {costs['oversubscribed_threads']} threads (more than the cores) "
             f"{costs['oversubscribed_barrier_us']:.0f} us.")
    print(write_results(args.name, rows, columns, {"title": "One run on every core: threads against one thread "
                                                            "and against LAMMPS", "device": device_name("cpu"),
                                                   "threads": threads, "sync": costs, "note": note}, args.out))


if __name__ == "__main__":
    main()
