"""Fingerprints of the engine's arithmetic: SHA-256 of every number a set of runs produces, to
show that a change of the code's structure left every bit of the results where it was.

    python benchmarks/bits.py --save benchmarks/results/bits-cpu.json   # on the commit before
    python benchmarks/bits.py --check benchmarks/results/bits-cpu.json  # on the commit after

The runs: the stored reference scenes of tests/reference_scenes.py (a gas of 200 disks in a
box with wall friction, a bonded lattice of 64; float32, mixed and float64, 300 steps each),
and the biaxial test of a 150-disk specimen through its four stages to 0.3 % axial strain:
the defaults on one and on two threads, and with rolling resistance (mu_r = 0.15, eta_r =
0.2) in the takeover bond formation, in float64. Each run's numbers are hashed as their raw
bytes: a pipeline run by every dataset of its results.h5 but the scene's parameters, a
Simulation by its disks, contacts, walls and bonds. A check prints the runs that differ and
exits with 1 if any does.
"""

import argparse
import datetime
import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np
import warp as wp

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "tests"))
wp.config.log_level = wp.LOG_WARNING


def digest(arrays):
    """SHA-256 over (name, dtype, shape, bytes) of the arrays, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def simulation_arrays(sim):
    """Every observable number of a Simulation: disks, contacts, walls, bonds."""
    out = {}
    for group, observed in (("state", sim.state()), ("contacts", sim.contact_state()),
                            ("walls", sim.wall_state()), ("bonds", sim.bond_state())):
        for name, value in vars(observed).items():
            if isinstance(value, np.ndarray) or np.isscalar(value):
                out[f"{group}/{name}"] = np.asarray(value)
    out["step_count"] = np.asarray(sim.step_count)
    return out


def results_arrays(path):
    """Every dataset of a results file but the scene's parameters (inputs, not results)."""
    out = {}

    def visit(name, obj):
        if isinstance(obj, h5py.Dataset) and not name.startswith("parameters/") and obj.dtype.kind in "biuf":
            out[name] = obj[()]
    with h5py.File(path, "r") as f:
        f.visititems(visit)
    return out


def reference_runs():
    import mhwarp
    from reference_scenes import REFERENCE_STEPS, reference_scene
    for name in ("gas", "lattice"):
        for precision in ("float32", "mixed", "float64"):
            sim = mhwarp.Simulation(reference_scene(name, precision), device="cpu")
            sim.run(REFERENCE_STEPS)
            yield f"{name}-{precision}", digest(simulation_arrays(sim))


PIPELINE = dict(particle_count=150, layers=2, final_axial_strain=0.003, record_every_strain=0.0005,
                checkpoint_every_strain=0.002, frame_every_strain=0.002, output_vtk=False)
PIPELINES = {
    "biaxial-defaults-1thread": ({}, 1),
    "biaxial-defaults-2threads": ({}, 2),
    "biaxial-rolling-takeover-float64": (dict(rolling_coefficient=0.15, rolling_damping_ratio=0.2,
                                              bond_formation="takeover", precision="float64"), 1),
}


def pipeline_runs():
    from mhwarp.biaxial.pipeline import Pipeline
    from mhwarp.biaxial.schema import load_scene
    for name, (overrides, threads) in PIPELINES.items():
        with tempfile.TemporaryDirectory() as folder:
            Pipeline(load_scene(None, **PIPELINE, **overrides), folder, device="cpu", log=None,
                     threads=threads).run()
            yield name, digest(results_arrays(Path(folder) / "results.h5"))


def fingerprints():
    runs = {}
    for name, value in (*reference_runs(), *pipeline_runs()):
        runs[name] = value
        print(f"  {name}: {value[:16]}", flush=True)
    return runs


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    what = parser.add_mutually_exclusive_group(required=True)
    what.add_argument("--save", type=Path, help="write the fingerprints of this commit to this JSON file")
    what.add_argument("--check", type=Path, help="compare this commit's fingerprints with a saved JSON file")
    args = parser.parse_args()
    runs = fingerprints()
    if args.save:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True,
                                text=True).stdout.strip()
        record = {"command": "python benchmarks/bits.py --save", "commit": commit, "machine": "cpu",
                  "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
                  "warp": wp.config.version, "runs": runs}
        args.save.write_text(json.dumps(record, indent=1) + "\n")
        print(f"saved {len(runs)} fingerprints of {commit} to {args.save}")
        return 0
    saved = json.loads(args.check.read_text())
    differ = sorted(name for name in saved["runs"] if runs.get(name) != saved["runs"][name])
    for name in differ:
        print(f"DIFFERS: {name}")
    print(f"{len(saved['runs']) - len(differ)} of {len(saved['runs'])} runs bitwise equal to {saved['commit']}")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
