"""Batched ensembles: the time of a step of M specimens batched (mhwarp.batch) against a
step of one of them alone, in the same process, under a shear's wall control (lateral
walls servo-held, so the wall forces are summed every step; top and bottom driven).

The issue's target: the paper's 12-run matrix in less than twice the time of one run.
The shear is about 92 % of a run's steps at the defaults, so a batch of 12 whose step
costs under about 2 single steps meets it for the shear; printed as "x single".

    python benchmarks/batch_throughput.py --device cuda:0 --particles 6000 --members 1 4 12
"""

from __future__ import annotations

import argparse

import warp as wp
from common import dense_packing, device_name, time_steps, write_results

import mhwarp
from mhwarp.batch import Batch


def sheared(scene, device):
    sim = mhwarp.Simulation(scene, device=device)
    sim.set_wall_servo(0, 1.0e5)
    sim.set_wall_servo(1, 1.0e5)
    sim.set_wall_velocity(2, 0.001)
    sim.set_wall_velocity(3, 0.001)
    return sim


def measure(count, members, device, precision, steps):
    scenes = [dense_packing(count, seed=k, precision=precision, bonded=True, speed=0.002) for k in range(members)]
    alone = sheared(scenes[0], device)
    alone.run(2 * alone.graph_steps)  # compile, capture
    single = time_steps(alone.run, steps, device)
    sims = [sheared(s, device) for s in scenes]
    batch = Batch(sims)
    batch.sim.set_dt(alone.dt)  # the same dt as the specimen alone
    intact_before = int(batch.sim.bond_state().intact.sum())
    batch.run(2 * batch.sim.graph_steps)
    seconds = time_steps(batch.run, steps, device)
    intact = int(batch.sim.bond_state().intact.sum())
    broken = (intact_before - intact) / max(intact_before, 1)
    return {"particles": count, "members": members, "precision": precision, "steps": steps,
            "single_steps_per_s": steps / single, "batch_steps_per_s": steps / seconds,
            "batch_particle_steps_per_s": members * count * steps / seconds,
            "times_single": seconds / single, "runs_per_single_time": members * single / seconds,
            "bonds_broken_timed": broken, "counts": broken < 0.01}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--particles", type=int, default=6000)
    parser.add_argument("--members", type=int, nargs="+", default=[1, 4, 12])
    parser.add_argument("--precision", default="mixed")
    parser.add_argument("--steps", type=int, default=None, help="timed steps (default 2,000 on a GPU, 200 on a CPU)")
    parser.add_argument("--out", default=None)
    parser.add_argument("--name", default=None)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    cuda = wp.get_device(args.device).is_cuda
    steps = args.steps or (2000 if cuda else 200)
    rows = []
    for members in args.members:
        row = measure(args.particles, members, args.device, args.precision, steps)
        rows.append(row)
        print(f"{members:>3} x {args.particles:,} {args.precision}: batch {row['batch_steps_per_s']:,.0f} steps/s, "
              f"alone {row['single_steps_per_s']:,.0f}: x{row['times_single']:.2f} single "
              f"({row['runs_per_single_time']:.1f} runs in the time of one), "
              f"{row['bonds_broken_timed']:.2%} of the bonds broke while timed", flush=True)
    target = [r for r in rows if r["members"] == 12]
    if target:
        r = target[0]
        print(f"target: 12 runs' shear in < 2 x one run's: measured x{r['times_single']:.2f} "
              f"({'met' if r['times_single'] < 2.0 and r['counts'] else 'not met'})")
    columns = [("N a member", "particles", "{:,}"), ("members", "members", "{}"), ("precision", "precision", "{}"),
               ("steps/s alone", "single_steps_per_s", "{:,.0f}"), ("steps/s batch", "batch_steps_per_s", "{:,.0f}"),
               ("batch step / single step", "times_single", "{:.2f}"),
               ("runs in the time of one", "runs_per_single_time", "{:.1f}"),
               ("particle-steps/s", "batch_particle_steps_per_s", "{:.3e}"),
               ("broken while timed", "bonds_broken_timed", "{:.4f}"), ("counts (<1 %)", "counts", "{}")]
    kind = "cuda" if cuda else "cpu"
    path = write_results(args.name or f"batch-{kind}", rows, columns,
                         {"title": "Batched ensembles: bonded dense packings under a shear's walls",
                          "device": device_name(args.device)}, args.out)
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
