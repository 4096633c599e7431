"""How long the specimen generator (multi-layer under-compaction) and the consolidation take
for a large specimen.

    python benchmarks/specimen_scale.py --device cuda:0 --particles 1000000
"""

import argparse
import json
import sys
import time
from pathlib import Path

import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import device_name, write_results  # noqa: E402

from mhwarp.biaxial import STAGES, Pipeline  # noqa: E402
from mhwarp.scenefile import load_scene  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--particles", type=int, nargs="+", default=[6000])
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    rows = []
    for count in args.particles:
        config = load_scene(None, particle_count=count)
        pipeline = Pipeline(config, f"/tmp/specimen-{count}", device=args.device)
        started = time.perf_counter()
        sim = STAGES[0].run(pipeline, None)
        generated = time.perf_counter() - started
        sim = STAGES[1].run(pipeline, sim)
        total = time.perf_counter() - started
        c = pipeline.summary["consolidation"]
        rows.append({"particles": count, "generation_seconds": generated, "consolidation_seconds": total - generated,
                     "void_ratio": c["void_ratio"], "layer_spread": c["layer_spread"],
                     "width": c["width"], "height": c["height"], "steps": c["steps"]})
        print(json.dumps(rows[-1]), flush=True)
    columns = [("N", "particles", "{:,}"), ("generation [s]", "generation_seconds", "{:.1f}"),
               ("consolidation [s]", "consolidation_seconds", "{:.1f}"), ("void ratio", "void_ratio", "{:.4f}"),
               ("layer spread", "layer_spread", "{:.4f}"), ("width [m]", "width", "{:.3f}"),
               ("height [m]", "height", "{:.3f}")]
    kind = "cuda" if wp.get_device(args.device).is_cuda else "cpu"
    print(write_results(f"specimen-{kind}", rows, columns, {"title": "Specimen generation and consolidation "
                        "(multi-layer under-compaction, 1 MPa)", "device": device_name(args.device)}, args.out))


if __name__ == "__main__":
    main()
