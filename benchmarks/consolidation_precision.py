"""Why tall specimens did not come to force balance: the consolidation of narrow, tall
columns in `mixed` (float64 positions) and `float32` precision.

    python benchmarks/consolidation_precision.py --columns 12000:16 24000:32

Each column (disks:aspect ratio, the default grading and generation) is generated once
(its checkpoint in <out>/column-N-A/checkpoints/generate.h5; ``--resume`` reuses it), then
consolidated from the same generated state in each precision: servo walls at the
confining stress, friction 0.1 until the void ratio reaches the target plus
0.003, then the shearing friction, until the wall stresses are within stress_tolerance and
the unbalanced-force ratio below its tolerance (or ``--max-steps``). The unbalanced-force
ratio and the kinetic energy are recorded every 1,000 steps after the friction is raised;
the table gives the steps to balance, in steps and in wave transits of the column's
height, and the last ratio. In float32 a position metres from the origin is rounded to
a few tenths of a micrometre, a few percent of the contact overlaps at 1 MPa.
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import device_name, write_results  # noqa: E402

from mhwarp.biaxial import STAGES, Pipeline  # noqa: E402
from mhwarp.biaxial.schema import load_scene  # noqa: E402
from mhwarp.biaxial.specimen import void_ratio  # noqa: E402
from mhwarp.biaxial.stages import Consolidate, box_dimensions, compression_wave_speed, wall_stresses  # noqa: E402
from mhwarp.simulation import Simulation  # noqa: E402


def column(count, aspect, device, out, resume):
    config = load_scene(None, particle_count=count, aspect_ratio=aspect)
    pipeline = Pipeline(config, Path(out) / f"column-{count}-{aspect:g}", device=device)
    path = pipeline.output_dir / "checkpoints" / "generate.h5"
    if resume and path.exists():
        return config, Simulation.from_checkpoint(path, device=device)
    sim = STAGES[0].run(pipeline, None)
    pipeline.checkpoint(sim, "generate", finished=True)
    return config, sim


def consolidate(config, generated, precision, device, max_steps, log, alpha=None):
    c = config
    scene = generated.scene_now()
    scene.contact = c.contact_with_friction(0.1)
    scene.local_damping = Consolidate.damping(c, generated) if alpha is None else alpha
    scene.precision = precision
    sim = Simulation(scene, device=device)
    sim.carry_contacts_from(generated)
    sim.set_dt(c.consolidation_dt_fraction * sim.critical_dt)
    for wall in range(4):
        sim.set_wall_servo(wall, c.confining_stress)
    height = box_dimensions(sim)[1]
    transit = height / compression_wave_speed(sim.scene) / sim.dt
    radius = sim.scene.radius
    lock = c.target_void_ratio + 0.003
    raised, steps, history = None, 0, []
    e = void_ratio(radius, np.prod(box_dimensions(sim)))
    ratio, error, balanced = float("nan"), float("nan"), False
    while steps < max_steps:
        if raised is None and e <= lock:
            raised = steps
            sim.set_friction(c.friction)
        chunk = 100 if raised is None else 1000
        sim.run(chunk)
        steps += chunk
        e = void_ratio(radius, np.prod(box_dimensions(sim)))
        lateral, axial = wall_stresses(sim)
        error = max(abs(lateral / c.confining_stress - 1), abs(axial / c.confining_stress - 1))
        if raised is not None:
            ratio = sim.unbalanced_force_ratio()
            history.append((steps, ratio, sim.kinetic_energy(), error))
            print(f"  {precision} step {steps}: void ratio {e:.4f}, stress error {error:.3%}, "
                  f"unbalanced force ratio {ratio:.2e}", file=log, flush=True)
            if error < c.stress_tolerance and ratio < c.unbalanced_force_tolerance:
                balanced = True
                break
    after = steps - (raised or 0)
    return {"particles": int(radius.size), "aspect_ratio": c.aspect_ratio, "height": height, "precision": precision,
            "local_damping": scene.local_damping,
            "balanced": balanced, "steps_after_raise": after if balanced else None,
            "transits_after_raise": after / transit if balanced else None, "steps_per_transit": transit,
            "last_ratio": ratio, "lowest_ratio": min((h[1] for h in history), default=None),
            "void_ratio": e, "history": history}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--columns", nargs="+", default=["12000:16", "24000:32"], help="disks:aspect ratio")
    parser.add_argument("--precision", nargs="+", default=["mixed", "float32"])
    parser.add_argument("--max-steps", type=int, default=40000)
    parser.add_argument("--out", default="/tmp")
    parser.add_argument("--results", default=None)
    parser.add_argument("--resume", action="store_true", help="reuse the generated columns' checkpoints")
    parser.add_argument("--alpha", type=float, default=None, help="local damping (default: the stage's choice)")
    parser.add_argument("--name", default=None, help="result file name")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    rows = []
    for spec in args.columns:
        count, aspect = spec.split(":")
        config, generated = column(int(count), float(aspect), args.device, args.out, args.resume)
        for precision in args.precision:
            started = time.perf_counter()
            row = consolidate(config, generated, precision, args.device, args.max_steps, sys.stdout, args.alpha)
            row["seconds"] = time.perf_counter() - started
            rows.append(row)
    columns = [("N", "particles", "{:,}"), ("aspect", "aspect_ratio", "{:g}"), ("height [m]", "height", "{:.2f}"),
               ("precision", "precision", "{}"), ("alpha", "local_damping", "{:g}"), ("balanced", "balanced", "{}"),
               ("steps to balance", "steps_after_raise", "{:,}"), ("wave transits", "transits_after_raise", "{:.1f}"),
               ("last unbalanced ratio", "last_ratio", "{:.2e}"), ("lowest", "lowest_ratio", "{:.2e}")]
    kind = "cpu" if args.device == "cpu" else "cuda"
    print(write_results(args.name or f"consolidation-precision-{kind}",
                        rows, columns, {"title": "Consolidation of tall columns: mixed against float32 positions "
                                        "(steps after the shearing friction is raised)",
                                        "device": device_name(args.device)}, args.results))


if __name__ == "__main__":
    main()
