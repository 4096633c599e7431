"""Warp's CPU compile options against the CPU step: particle-steps per second of the dense
24,000-disk packing of benchmarks/common.py (unbonded and bonded, one thread, mixed
precision) with each option set, every option in its own process (the options are part of
Warp's module cache key), the options alternated ``--rounds`` times, fastest kept; and
whether the state after the same steps is bitwise that of Warp's defaults.

    python benchmarks/cpu_compile_options.py --rounds 3

Options: Warp's default (-O2, -march=native and its raised inlining thresholds), -O3,
-O1, and LLVM's default inlining thresholds (``cpu_compiler_flags = "-march=native"``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import subprocess
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import device_name, write_results  # noqa: E402

OPTIONS = {"default": {}, "-O3": {"optimization_level": 3}, "-O1": {"optimization_level": 1},
           "LLVM inlining": {"cpu_compiler_flags": "-march=native"}}


def measure(name, count, steps):
    import warp as wp
    wp.config.log_level = wp.LOG_WARNING
    for key, value in OPTIONS[name].items():
        setattr(wp.config, key, value)
    from common import dense_packing, time_steps

    import mhwarp
    row = {}
    for bonded in (False, True):
        scene = dense_packing(count, bonded=bonded, speed=0.002 if bonded else 0.05)
        sim = mhwarp.Simulation(scene, device="cpu", threads=1)
        sim.run(100)  # compiled and captured
        seconds = time_steps(sim.run, steps, "cpu", repeats=1)
        state = sim.state()
        digest = hashlib.sha1(state.position.tobytes() + state.velocity.tobytes() + state.force.tobytes())
        row[str(bonded)] = {"rate": count * steps / seconds, "digest": digest.hexdigest()}
    return row


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--particles", type=int, default=24000)
    parser.add_argument("--steps", type=int, default=400)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--out", default=None)
    parser.add_argument("--one", default=None, help=argparse.SUPPRESS)  # (a child process: one option)
    args = parser.parse_args(argv)
    if args.one:
        print(json.dumps(measure(args.one, args.particles, args.steps)))
        return
    runs = {name: [] for name in OPTIONS}
    for _ in range(args.rounds):
        for name in OPTIONS:
            done = subprocess.run([sys.executable, __file__, f"--one={name}", "--particles", str(args.particles),
                                   "--steps", str(args.steps)], check=True, capture_output=True, text=True)
            runs[name].append(json.loads(done.stdout.strip().splitlines()[-1]))
            print(name, runs[name][-1], flush=True)
    reference = runs["default"][0]
    rows = []
    for name, results in runs.items():
        for bonded in ("False", "True"):
            rates = [r[bonded]["rate"] for r in results]
            rows.append({"option": name, "bonded": bonded == "True", "rate": max(rates), "rates": rates,
                         "ratio": max(rates) / max(r[bonded]["rate"] for r in runs["default"]),
                         "bitwise_equal": all(r[bonded]["digest"] == reference[bonded]["digest"] for r in results)})
    columns = [("option", "option", "{}"), ("bonded", "bonded", "{}"), ("particle-steps/s", "rate", "{:.3e}"),
               ("against the default", "ratio", "{:.2f}"), ("bitwise equal", "bitwise_equal", "{}")]
    note = (f"{args.particles:,} disks, {args.steps} steps a timing, one thread, fastest of {args.rounds} rounds "
            "alternated, each option in a fresh process; 'bitwise equal': position, velocity and force after the "
            "same steps equal Warp's defaults'.")
    print(write_results("cpu-compile-options", rows, columns, {"title": "Warp's CPU compile options",
                                                                "device": device_name("cpu"), "note": note},
                        args.out))


if __name__ == "__main__":
    main()
