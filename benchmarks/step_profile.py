"""Where the time of one step goes on a small specimen: per-kernel device time (events
around each launch, graphs off) against the wall time of a step replayed from the graph.

    python benchmarks/step_profile.py --device cuda:0 --particles 6000 --bonded
    python benchmarks/step_profile.py --device cpu --particles 24000 --steps 300 --name step-profile-cpu-24000

On the CPU (one thread) a kernel's time is the wall time of its launch.

On a GPU, a step of a small specimen costs the sum of its kernels' latencies plus the
gaps between dependent graph nodes; the difference between the two columns is those gaps.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections import defaultdict
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import dense_packing, device_name, time_steps, write_results  # noqa: E402

import mhwarp  # noqa: E402


def profile(count, device, bonded, steps, precision, servo=False):
    scene = dense_packing(count, bonded=bonded, speed=0.002 if bonded else 0.05, precision=precision)

    def make(**kwargs):
        sim = mhwarp.Simulation(scene, device=device, **kwargs)
        if servo:  # the shear's lateral walls: their force is reduced every step
            for wall in (0, 1):
                sim.set_wall_servo(wall, 1.0e6)
        return sim

    sim = make()
    sim.run(2 * sim.graph_steps)
    graph_seconds = time_steps(sim.run, steps, device)
    plain = make(use_graph=False, threads=1)
    plain.run(20)
    wp.synchronize_device(device)
    per_kernel = defaultdict(lambda: [0, 0.0])
    if wp.get_device(device).is_cuda:
        wp.timing_begin(cuda_filter=wp.TIMING_KERNEL)
        plain.run(steps)
        for r in wp.timing_end():
            name = r.name.removeprefix("forward kernel ")
            stem, _, tail = name.rpartition("_")
            if stem and all(ch in "0123456789abcdef" for ch in tail):
                name = stem  # drop the module hash
            per_kernel[name][0] += 1
            per_kernel[name][1] += r.elapsed * 1e-3  # ms -> s
    else:  # a CPU launch returns when its kernel is done: its wall time
        from mhwarp.engine import solver as solver_module
        launch = wp.launch

        def timed(kernel, *args, **kwargs):
            started = time.perf_counter()
            launch(kernel, *args, **kwargs)
            name = kernel.key.split("__locals__")[-1]
            per_kernel[name][0] += 1
            per_kernel[name][1] += time.perf_counter() - started

        solver_module.wp.launch = timed
        try:
            plain.run(steps)
        finally:
            solver_module.wp.launch = launch
    rows = [{"kernel": k, "launches_per_step": n / steps, "us_per_step": 1e6 * t / steps}
            for k, (n, t) in sorted(per_kernel.items(), key=lambda kv: -kv[1][1])]
    kernel_us = sum(r["us_per_step"] for r in rows)
    launches = sum(r["launches_per_step"] for r in rows)
    summary = {"kernel": "all kernels (sum)", "launches_per_step": launches, "us_per_step": kernel_us}
    graph = {"kernel": "graph replay, wall time per step", "launches_per_step": None,
             "us_per_step": 1e6 * graph_seconds / steps}
    return [summary, graph] + rows, steps / graph_seconds


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--particles", type=int, default=6000)
    parser.add_argument("--bonded", action="store_true")
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--precision", default="mixed", help="mixed (the default), float32 or float64")
    parser.add_argument("--servo", action="store_true", help="servo the two lateral walls, as the shear does")
    parser.add_argument("--out", default=None)
    parser.add_argument("--name", default=None, help="results name (default from the options)")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    rows, rate = profile(args.particles, args.device, args.bonded, args.steps, args.precision, args.servo)
    for r in rows:
        launches = "" if r["launches_per_step"] is None else f"{r['launches_per_step']:6.2f} launches/step"
        print(f"{r['kernel']:40s} {launches:20s} {r['us_per_step']:8.2f} us/step")
    print(f"{rate:.0f} steps/s from the graph")
    columns = [("kernel", "kernel", "{}"), ("launches per step", "launches_per_step", "{:.2f}"),
               ("us per step", "us_per_step", "{:.2f}")]
    bonded, servo = ("-bonded" if args.bonded else ""), ("-servo" if args.servo else "")
    name = args.name or f"step-profile-{args.particles}{bonded}{servo}-{args.precision}"
    what = (" (bonded)" if args.bonded else "") + (", lateral servo" if args.servo else "")
    print(write_results(name, rows, columns, {"title": f"Time of one step, {args.particles:,} disks{what}, "
                        f"{args.precision}: kernels against graph replay",
                        "device": device_name(args.device), "steps_per_s": rate,
                        "note": "Kernel times: steps launched one by one (separate integrator and wall kernels, "
                                "events around each launch on a GPU, the launch's wall time on the CPU, one thread). "
                                "Graph replay: the captured run, where the force "
                                "kernel (bonds, contacts, walls) and one fused kernel that ends a step and "
                                "starts the next make a step, with the rebuild branch."}, args.out))


if __name__ == "__main__":
    main()
