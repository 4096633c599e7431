"""The card's copy bandwidth, against which the throughput tables' bytes per particle-step
are read: device-to-device copies of a large array (read + write counted), median of
repeats, timed with events.

    python benchmarks/bandwidth.py --device cuda:0
    python benchmarks/bandwidth.py --device cuda:0 --throughput benchmarks/results/throughput-cuda.json

With ``--throughput``, every row of that file gets ``bytes_per_particle_step``: the bytes a
particle-step would move if it ran at this copy bandwidth, an upper bound on what the step
moves (a step also waits on latency and atomics).
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import device_name, write_results  # noqa: E402


def copy_bandwidth(device, megabytes=1024, repeats=20):
    """Bytes per second moved by wp.copy (read + write) between two device arrays."""
    n = megabytes * (1 << 20) // 4
    a = wp.zeros(n, dtype=wp.float32, device=device)
    b = wp.zeros(n, dtype=wp.float32, device=device)
    wp.copy(b, a)
    stream = wp.get_stream(device)
    times = []
    for _ in range(repeats):
        start, end = wp.Event(device, enable_timing=True), wp.Event(device, enable_timing=True)
        stream.record_event(start)
        wp.copy(b, a, stream=stream)
        stream.record_event(end)
        wp.synchronize_device(device)
        times.append(wp.get_event_elapsed_time(start, end) * 1e-3)
    return 2 * 4 * n / float(np.median(times))


def annotate(paths, bandwidth):
    """Add to each throughput result file the bytes per particle-step at ``bandwidth``."""
    for name in paths:
        if not Path(name).exists():
            print(f"{name}: not there (its benchmark did not finish), skipped")
            continue
        data = json.loads(Path(name).read_text())
        for row in data["rows"]:
            row["bytes_per_particle_step"] = bandwidth / row["particle_steps_per_s"]
            print(f"{Path(name).stem}: {row['particles']:,} {row['precision']}: "
                  f"{row['bytes_per_particle_step']:.0f} B per particle-step at copy bandwidth")
        data["meta"]["copy_bandwidth_bytes_per_s"] = bandwidth
        Path(name).write_text(json.dumps(data, indent=2))
        with open(Path(name).with_suffix(".md"), "a") as md:
            moved = "; ".join(f"{r['particles']:,} {r['precision']}: {r['bytes_per_particle_step']:.0f} B"
                              for r in data["rows"])
            md.write(f"\nAt the card's copy bandwidth ({bandwidth:.3e} B/s, benchmarks/bandwidth.py) a particle-step "
                     f"moves at most: {moved}.\n")



def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--throughput", nargs="*", default=[], help="throughput result files (.json) to annotate")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    try:
        cuda = wp.get_device(args.device).is_cuda
    except (ValueError, RuntimeError):
        cuda = False
    if not cuda:
        parser.error(f"--device {args.device}: copy bandwidth is measured on a CUDA device that is here "
                     f"(have: {', '.join(str(d) for d in wp.get_devices())})")
    bandwidth = copy_bandwidth(args.device)
    print(f"copy bandwidth {bandwidth / 1e9:.0f} GB/s (read + write)")
    rows = [{"what": "wp.copy of 1 GiB, read + write", "bytes_per_s": bandwidth}]
    print(write_results("bandwidth-cuda", rows, [("what", "what", "{}"), ("bytes/s", "bytes_per_s", "{:.3e}")],
                        {"title": "Copy bandwidth of the card", "device": device_name(args.device)}, args.out))
    annotate(args.throughput, bandwidth)

if __name__ == "__main__":
    main()
