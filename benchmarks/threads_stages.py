"""Where the threaded step's time goes: the force evaluation and the fused integrator
replayed as captured graphs at one thread and at all threads (spinning barriers), and each
launch of the threaded force evaluation (the split half-pair gather: cross, hand-over,
range; the wall sums in disk order) alone, on the dense packing of benchmarks/common.py.

    python benchmarks/threads_stages.py --sizes 24000 --bonded-too
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import dense_packing, device_name, write_results  # noqa: E402

import mhwarp  # noqa: E402
from mhwarp.engine.threads import available_cores  # noqa: E402

REPEATS = 50  # launches a graph


def fastest(call, tries=5):
    call()
    best = float("inf")
    for _ in range(tries):
        started = time.perf_counter()
        call()
        best = min(best, time.perf_counter() - started)
    return best


def measure(count, bonded, threads):
    scene = dense_packing(count, bonded=bonded, speed=0.002 if bonded else 0.05)
    one = mhwarp.Simulation(scene, device="cpu", threads=1)
    many = mhwarp.Simulation(scene, device="cpu", threads=threads)
    for sim in (one, many):
        sim.run(100)
    pool = many.solver._pool
    pool.mode = "spin"

    def graph_of(body):
        with wp.ScopedCapture(device="cpu", force_module_load=True) as capture:
            for _ in range(REPEATS):
                body()
        return capture.graph

    def threaded(body):
        graphs = pool._capture_graphs(lambda: [body() for _ in range(REPEATS)])
        return lambda: pool.pool.run([functools.partial(wp.capture_launch, g) for g in graphs])

    parts = {"force evaluation": lambda s: s.forces(s.control.dt),
             "fused integrator": lambda s: s._launch(s._k_fused, s.model.particle_count,
                                                     s._kick_drift_inputs() + s._wall_inputs(), ranged=True)}
    rows = []
    for name, body in parts.items():
        graph = graph_of(lambda: body(one.solver))
        t1 = fastest(lambda: wp.capture_launch(graph)) / REPEATS
        tn = fastest(threaded(lambda: body(many.solver))) / REPEATS
        rows.append({"particles": count, "bonded": bonded, "part": name, "us_1": 1e6 * t1, "us_n": 1e6 * tn,
                     "speedup": t1 / tn})
    launches = []
    solver = many.solver
    solver._launch, keep = (lambda kernel, dim, inputs, ranged=False, reports=False, bounded=False:
                            launches.append((kernel, dim, inputs, ranged, reports, bounded))), solver._launch
    try:
        solver.forces(solver.control.dt)
    finally:
        solver._launch = keep
    names = {0: "cross (pairs into a later range)", 1: "hand-over", 2: "range (one-pass kernel)",
             3: "wall sums in disk order"}
    for k, launch in enumerate(launches):
        tn = fastest(threaded(lambda: pool.launch(*launch))) / REPEATS
        rows.append({"particles": count, "bonded": bonded, "part": f"  {names.get(k, launch[0].key)}",
                     "us_1": None, "us_n": 1e6 * tn, "speedup": None})
    return rows


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[24000])
    parser.add_argument("--bonded-too", action="store_true")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    threads = available_cores()
    rows = []
    for count in args.sizes:
        for bonded in (False, True) if args.bonded_too else (False,):
            for row in measure(count, bonded, threads):
                print(row, flush=True)
                rows.append(row)
    columns = [("N", "particles", "{:,}"), ("bonded", "bonded", "{}"), ("part", "part", "{}"),
               ("1 thread [us]", "us_1", "{:.1f}"), (f"{threads} threads [us]", "us_n", "{:.1f}"),
               ("speedup", "speedup", "{:.2f}")]
    note = (f"Microseconds a call, fastest of 5 replays of a graph of {REPEATS} calls (spinning barriers forced), "
            "mixed precision; indented rows: each launch of the threaded force evaluation alone.")
    print(write_results("threads-stages-cpu", rows, columns, {"title": "Where the threaded step's time goes",
                                                               "device": device_name("cpu"), "threads": threads,
                                                               "note": note}, args.out))


if __name__ == "__main__":
    main()
