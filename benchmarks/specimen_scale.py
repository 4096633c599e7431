"""How the cost of a biaxial specimen grows with its size: generation (multi-layer
under-compaction), consolidation to force balance at 1 MPa (the steps it takes, also in
wave transits of the specimen's height), and the cost of a bonded step at the
consolidated state, from which the shear to the scene's final strain is projected (its
step count does not depend on the size: a fixed strain rate and dt).

    python benchmarks/specimen_scale.py --device cpu --particles 6000 24000 100000
    python benchmarks/specimen_scale.py --device cuda:0 --particles 24000 100000 1000000
    python benchmarks/specimen_scale.py --report --name specimen-scale-cpu   # table and figure

The generated specimen is checkpointed in <out>/specimen-N/checkpoints/generate.h5 with its
generation time; ``--resume`` starts from that checkpoint (a run stopped by a time limit
during the consolidation does not generate again). Each size adds a row to
<results>/<name>.json at once; ``--report`` (also run at the end) writes the table, the
fitted exponents and a log-log figure of time against N.
"""

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import commit, device_name, write_results  # noqa: E402

from mhwarp.biaxial import STAGES, Pipeline  # noqa: E402
from mhwarp.biaxial.schema import load_scene  # noqa: E402
from mhwarp.biaxial.stages import box_dimensions, compression_wave_speed  # noqa: E402
from mhwarp.simulation import Simulation  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
COLUMNS = [("N", "particles", "{:,}"), ("generation [s]", "generation_seconds", "{:.1f}"),
           ("consolidation [s]", "consolidation_seconds", "{:.1f}"), ("steps", "steps", "{:,}"),
           ("wave transits", "transits", "{:.1f}"), ("levels", "levels", "{}"), ("starts", "starts", "{}"),
           ("void ratio", "void_ratio", "{:.4f}"), ("layer spread", "layer_spread", "{:.4f}"),
           ("unbalanced ratio", "unbalanced_force_ratio", "{:.1e}"),
           ("bonded step [ms]", "bonded_step_ms", "{:.2f}"),
           ("shear projected [s]", "shear_projected_seconds", "{:.0f}"),
           ("checkpoint [B/disk]", "checkpoint_bytes_per_disk", "{:.0f}"),
           ("width x height [m]", "box", "{}"), ("commit", "commit", "{}"), ("date", "date", "{}")]


def measure(count, device, out, resume, max_steps, bonded_steps):
    overrides = {"particle_count": count}
    if max_steps is not None:
        overrides["consolidation_max_steps"] = max_steps
    config = load_scene(None, **overrides)
    pipeline = Pipeline(config, Path(out) / f"specimen-{count}", device=device)
    generate_checkpoint = pipeline.output_dir / "checkpoints" / "generate.h5"
    if resume and generate_checkpoint.exists():
        sim = Simulation.from_checkpoint(generate_checkpoint, device=device)
        extra = sim.checkpoint_extra
        pipeline.summary = extra["summary"]
        print(f"resumed from {generate_checkpoint}", flush=True)
        if not extra.get("finished", True) and extra.get("progress"):  # stopped between two layers
            sim = STAGES[0].run(pipeline, sim, resume=extra["progress"])
            pipeline.checkpoint(sim, STAGES[0].name, finished=True)
    else:
        sim = STAGES[0].run(pipeline, None)
        pipeline.checkpoint(sim, STAGES[0].name, finished=True)
    generated = pipeline.summary["generation"]["seconds"]
    started = time.perf_counter()
    sim = STAGES[1].run(pipeline, sim)
    seconds = time.perf_counter() - started
    c = pipeline.summary["consolidation"]
    width, height = box_dimensions(sim)
    transit = height / compression_wave_speed(sim.scene) / sim.dt  # steps per wave transit
    saved = time.perf_counter()
    pipeline.checkpoint(sim, STAGES[1].name, finished=True)
    checkpoint_seconds = time.perf_counter() - saved
    size = (pipeline.output_dir / "checkpoints" / "consolidate.h5").stat().st_size
    row = {"particles": count, "generation_seconds": generated, "consolidation_seconds": seconds,
           "steps": c["steps"], "steps_per_transit": transit, "transits": c["steps"] / transit,
           "levels": len(c["levels"]), "starts": len(c["starts"]), "void_ratio": c["void_ratio"],
           "layer_spread": c["layer_spread"], "unbalanced_force_ratio": c["unbalanced_force_ratio"],
           "stress_error": c["stress_error"], "width": width, "height": height, "box": f"{width:.2f} x {height:.2f}",
           "checkpoint_bytes_per_disk": size / count, "checkpoint_seconds": checkpoint_seconds,
           "generation_layers": [layer.get("steps") for layer in pipeline.summary["generation"].get("layers", [])],
           "consolidation_levels": c["levels"], "device": device_name(device)}
    if bonded_steps:
        bonded = STAGES[2].run(pipeline, sim)  # the hydrate bonds; the servo walls stay
        bonded.run(2 * bonded.graph_steps)  # warm-up: compile, capture
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        bonded.run(bonded_steps)
        wp.synchronize_device(device)
        step = (time.perf_counter() - t0) / bonded_steps
        # the shear stage's own count: the final strain plus half the ramp at the strain rate
        shear_steps = (config.final_axial_strain + 0.5 * config.shear_ramp_strain) / (config.strain_rate * bonded.dt)
        row.update(bonded_step_ms=1e3 * step, bonds=int(bonded.model.bond_count), shear_steps=shear_steps,
                   shear_projected_seconds=shear_steps * step)
    return row


def fit(rows, key):
    """Exponent b and prefactor a of key = a N^b (least squares in log-log)."""
    n = np.array([r["particles"] for r in rows if r.get(key)], float)
    y = np.array([r[key] for r in rows if r.get(key)], float)
    if len(n) < 2:
        return None
    b, log_a = np.polyfit(np.log(n), np.log(y), 1)
    return float(b), float(np.exp(log_a))


def report(name, results_dir):
    path = Path(results_dir) / f"{name}.json"
    data = json.loads(path.read_text())
    rows = sorted(data["rows"], key=lambda r: r["particles"])
    meta = dict(data["meta"])
    quantities = [("generation_seconds", "generation"), ("consolidation_seconds", "consolidation"),
                  ("steps", "consolidation steps"), ("shear_projected_seconds", "shear (projected)")]
    fits = {label: fit(rows, key) for key, label in quantities}
    meta["fits"] = {label: value for label, value in fits.items() if value}
    meta["note"] = ("; ".join(f"{label} ~ N^{v[0]:.2f}" for label, v in meta["fits"].items())
                     + ". Consolidation steps in wave transits of the height: compression waves of the mean "
                     "disk's chain, one mean diameter per sqrt(m/K_n). The shear is projected from the timed "
                     "bonded step (records, frames and checkpoints left out) and the steps to the final strain "
                     "and half the ramp at the scene's strain rate; each row names its commit and date.")
    write_results(name, rows, COLUMNS, meta, results_dir)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4.2))
    n = np.array([r["particles"] for r in rows], float)
    for (key, label), marker in zip(quantities, "osD^"):
        if key == "steps":
            continue
        y = np.array([r.get(key) or np.nan for r in rows], float)
        if np.all(np.isnan(y)):
            continue
        b = fits[label]
        ax.loglog(n, y, marker + "-", label=label + (f" (N^{b[0]:.2f})" if b else ""))
    ax.set_xlabel("disks N")
    ax.set_ylabel("wall time [s]")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    h = np.array([r["height"] for r in rows])
    ax2.plot(h, [r["transits"] for r in rows], "o-", label="whole consolidation")
    first = [r["consolidation_levels"][0]["steps"] / r["steps_per_transit"] if r.get("consolidation_levels")
             else np.nan for r in rows]
    ax2.plot(h, first, "s--", label="first balance, from the generated specimen")
    for r in rows:
        ax2.annotate(f"{r['particles']:,}, {r['levels']} level(s)", (r["height"], r["transits"]), fontsize=7,
                     xytext=(3, 3), textcoords="offset points")
    ax2.legend(fontsize=8)
    ax2.set_xlabel("specimen height [m]")
    ax2.set_ylabel("consolidation steps in wave transits")
    ax2.set_ylim(bottom=0)
    ax2.grid(True, alpha=0.3)
    commits = ", ".join(sorted({r.get("commit", "?") for r in rows}))
    dates = ", ".join(sorted({r.get("date", "?") for r in rows}))
    fig.suptitle(f"{meta.get('device', '')}; commits {commits}; {dates}", fontsize=9)
    fig.tight_layout()
    fig.savefig(Path(results_dir) / f"{name}.png", dpi=120)
    print(f"wrote {Path(results_dir) / name}.md and .png")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--particles", type=int, nargs="+", default=[6000])
    parser.add_argument("--out", default="/tmp", help="folder of the specimens' run folders")
    parser.add_argument("--results", default=str(RESULTS), help="folder of the result files")
    parser.add_argument("--name", default=None, help="result file name (default specimen-scale-<cpu|cuda>)")
    parser.add_argument("--resume", action="store_true", help="start from the generated specimen's checkpoint")
    parser.add_argument("--consolidation-max-steps", type=int, default=None,
                        help="the scene's consolidation_max_steps (all starts together)")
    parser.add_argument("--bonded-steps", type=int, default=200,
                        help="bonded steps timed after the consolidation (0: none)")
    parser.add_argument("--report", action="store_true", help="only write the table and figure of <name>.json")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    kind = "cuda" if wp.get_device(args.device).is_cuda else "cpu"
    name = args.name or f"specimen-scale-{kind}"
    path = Path(args.results) / f"{name}.json"
    if not args.report:
        measured = commit()  # the code loaded now (HEAD may move while a size runs)
        for count in args.particles:
            row = measure(count, args.device, args.out, args.resume, args.consolidation_max_steps, args.bonded_steps)
            row.update(commit=measured, date=time.strftime("%Y-%m-%d"))
            print(json.dumps(row), flush=True)
            data = json.loads(path.read_text()) if path.exists() else {"meta": {}, "rows": []}
            data["rows"] = [r for r in data["rows"] if r["particles"] != count] + [row]
            data["meta"] = {"title": "Specimen cost against size: generation, consolidation to balance at 1 MPa, "
                            "bonded step", "device": device_name(args.device)}
            Path(args.results).mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(data, indent=1))
    report(name, args.results)


if __name__ == "__main__":
    main()
