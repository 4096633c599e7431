"""Core benchmark: particle-steps per second of mhwarp on a dense 2D packing against the
naive baseline, in the same process. The naive baseline computes frictionless normal
springs from a grid query of all candidates every step (no neighbour list, no friction,
no history, no bonds): a like-for-like baseline for neither friction nor bonds, so its
ratio is printed as "naive contacts" for what it is. A bonded row counts only if fewer
than 1 % of its bonds break while it is timed (``bonds_broken_timed``).

    python benchmarks/throughput.py --device cpu --sizes 6000 24000
    python benchmarks/throughput.py --device cuda:0 --sizes 6000 100000 1000000 4000000
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from baseline import NaiveStepper  # noqa: E402
from common import dense_packing, device_name, time_steps, write_results  # noqa: E402

import mhwarp  # noqa: E402


def measure(count, device, precision, steps, baseline=True, bonded=False, generic=False):
    # bonded specimens move slowly enough that the bonds hold during the timing
    scene = dense_packing(count, precision=precision, bonded=bonded, speed=0.002 if bonded else 0.05)
    cuda = wp.get_device(device).is_cuda
    if cuda:
        wp.synchronize_device(device)
        before = wp.get_mempool_used_mem_current(device)
    sim = mhwarp.Simulation(scene, device=device)
    sim.run(2 * sim.graph_steps)  # warm-up: compile, capture
    builds = sim.rebuild_count
    intact_before = int(sim.bond_state().intact.sum()) if bonded else 0
    seconds = time_steps(sim.run, steps, device)
    row = {"particles": count, "precision": precision, "steps": steps, "bonds": sim.model.bond_count,
           "seconds": seconds, "particle_steps_per_s": count * steps / seconds,
           "rebuilds_per_100_steps": 100.0 * (sim.rebuild_count - builds) / (3 * steps),
           "neighbor_capacity": sim.neighbor_capacity}
    if cuda:
        wp.synchronize_device(device)
        row["device_bytes_per_disk"] = (wp.get_mempool_used_mem_current(device) - before) / count
    if bonded:
        intact = sim.bond_state().intact
        row["intact_fraction"] = float(intact.mean())
        # broken while timed (3 repeats of ``steps``), of the bonds intact when the timing began
        row["bonds_broken_timed"] = (intact_before - int(intact.sum())) / max(intact_before, 1)
        row["counts"] = row["bonds_broken_timed"] < 0.01
        row["steps_per_s"] = steps / seconds
    if generic:
        # the same scene with every optional term compiled in, same process
        generic_sim = mhwarp.Simulation(scene, device=device, specialize=False)
        generic_sim.run(2 * generic_sim.graph_steps)
        generic_seconds = time_steps(generic_sim.run, steps, device)
        row["generic_particle_steps_per_s"] = count * steps / generic_seconds
        row["specialization_gain"] = generic_seconds / seconds
        del generic_sim
    if baseline and precision != "mixed":  # the naive loop has one dtype: no mixed variant
        naive = NaiveStepper(sim)
        naive.run(2 * sim.graph_steps)
        naive_seconds = time_steps(naive.run, steps, device)
        row["baseline_particle_steps_per_s"] = count * steps / naive_seconds
        row["speedup"] = naive_seconds / seconds
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--sizes", type=int, nargs="+", default=[6000, 24000])
    parser.add_argument("--precision", nargs="+", default=["float32"])
    parser.add_argument("--steps", type=int, default=None, help="timed steps per size (default by size)")
    parser.add_argument("--out", default=None, help="results folder (default benchmarks/results)")
    parser.add_argument("--name", default=None)
    parser.add_argument("--no-baseline", action="store_true", help="skip the naive baseline")
    parser.add_argument("--bonded", action="store_true", help="bonded specimen (about 3 bonds per disk)")
    parser.add_argument("--generic", action="store_true", help="also time the unspecialised kernels")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    rows = []
    for precision in args.precision:
        for count in args.sizes:
            cpu_steps = max(200, int(2e7 // count) // 50 * 50)
            steps = args.steps or (200 if wp.get_device(args.device).is_cuda else cpu_steps)
            row = measure(count, args.device, precision, steps, baseline=not args.no_baseline,
                          bonded=args.bonded, generic=args.generic)
            rows.append(row)
            extra = (f" (naive contacts {row['baseline_particle_steps_per_s']:.3e}, x{row['speedup']:.2f})"
                     if "speedup" in row else "")
            if "specialization_gain" in row:
                extra += f" generic x{1 / row['specialization_gain']:.2f}"
            if "intact_fraction" in row:
                extra += (f" {row['steps_per_s']:.0f} steps/s, {row['bonds_broken_timed']:.2%} of the bonds broke "
                          f"while timed{'' if row['counts'] else ' (does not count: 1 % or more)'}")
            print(f"N={count:>11,} {precision}: {row['particle_steps_per_s']:.3e} particle-steps/s{extra}"
                  f" {row.get('device_bytes_per_disk') or 0:.0f} B/disk", flush=True)
    kind = "cuda" if wp.get_device(args.device).is_cuda else "cpu"
    columns = [("N", "particles", "{:,}"), ("precision", "precision", "{}"),
               ("particle-steps/s", "particle_steps_per_s", "{:.3e}"),
               ("naive contacts (frictionless, no list)", "baseline_particle_steps_per_s", "{:.3e}"),
               ("ratio to naive", "speedup", "{:.2f}"), ("rebuilds /100 steps", "rebuilds_per_100_steps", "{:.1f}"),
               ("slots/disk", "neighbor_capacity", "{}"), ("device bytes/disk", "device_bytes_per_disk", "{:.0f}")]
    if args.bonded:
        columns[4:4] = [("steps/s", "steps_per_s", "{:,.0f}"), ("bonds", "bonds", "{:,}"),
                        ("broken while timed", "bonds_broken_timed", "{:.4f}"), ("counts (<1 %)", "counts", "{}")]
    if args.generic:
        columns[4:4] = [("generic kernels", "generic_particle_steps_per_s", "{:.3e}"),
                        ("specialisation gain", "specialization_gain", "{:.2f}")]
    title = "Throughput: dense packing, " + ("bonded (3 bonds/disk)" if args.bonded else "unbonded")
    path = write_results(args.name or f"throughput-{kind}", rows, columns,
                         {"title": title, "device": device_name(args.device)}, args.out)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
