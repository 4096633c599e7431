"""Shared pieces of the benchmarks: a dense polydisperse packing of any size, the naive
baseline step, timing, and the results writer."""

from __future__ import annotations

import datetime
import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import warp as wp

import mhwarp

RESULTS = Path(__file__).resolve().parent / "results"


def lattice_pairs(count, columns):
    """The nearest-neighbour pairs of the triangular lattice of dense_packing (index arithmetic)."""
    k = np.arange(count)
    row, col = k // columns, k % columns
    pairs = [np.stack([k, k + 1], axis=1)[(col + 1 < columns) & (k + 1 < count)]]
    for offset in (0, 1):
        # upper-row neighbours: columns (c-1, c) above an even row, (c, c+1) above an odd one
        up = (row + 1) * columns + col - (row % 2 == 0) + offset
        ok = (up < count) & (col - (row % 2 == 0) + offset >= 0) & (col - (row % 2 == 0) + offset < columns)
        pairs.append(np.stack([k[ok], up[ok]], axis=1))
    return np.concatenate(pairs)


def dense_packing(count, seed=0, precision="float32", radius_min=0.003, radius_max=0.0045, speed=0.05,
                  bonded=False):
    """``count`` disks (diameters 6-9 mm by default) on a triangular lattice of pitch
    2 r_max with radii drawn uniformly: a dense, jammed-like packing (about one in three
    neighbours touching) in a wall box, with small random velocities. ``bonded``: hydrate
    bonds (beta 1, the paper's hydrate) between all lattice neighbours, about 3 per disk."""
    rng = np.random.default_rng(seed)
    pitch = 2.0 * radius_max * 0.995
    columns = int(np.ceil(np.sqrt(count * 2 / np.sqrt(3))))
    k = np.arange(count)
    row, col = k // columns, k % columns
    x = (col + 0.5 * (row % 2)) * pitch + radius_max
    y = row * pitch * np.sqrt(3) / 2 + radius_max
    position = np.stack([x, y], axis=1)
    radius = rng.uniform(radius_min, radius_max, size=count)
    scene = mhwarp.Scene(position=position, radius=radius, precision=precision,
                         velocity=rng.normal(0.0, speed, size=(count, 2)))
    scene.walls = mhwarp.Walls.box(0.0, x.max() + radius_max, 0.0, y.max() + radius_max)
    if bonded:
        scene.bonds = mhwarp.Bonds(pairs=lattice_pairs(count, columns), beta=1.0,
                                   hydrate=mhwarp.HydrateState(8.0e6, 5.0, 900.0))
    return scene


def synchronize(device):
    wp.synchronize_device(device)


def time_steps(run, steps, device, repeats=3):
    """Median wall time [s] of ``run(steps)`` over ``repeats``, synchronized."""
    times = []
    for _ in range(repeats):
        synchronize(device)
        start = time.perf_counter()
        run(steps)
        synchronize(device)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def cpu_model():
    """The CPU's model name (Linux), or 'unknown CPU'."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return "unknown CPU"


def device_name(device):
    d = wp.get_device(device)
    return d.name if d.is_cuda else f"CPU ({os.cpu_count()} cores visible; {cpu_model()})"


def commit():
    """The commit measured: MHWARP_COMMIT when set (a device copy may carry a stale .git), else git's."""
    if os.environ.get("MHWARP_COMMIT"):
        return os.environ["MHWARP_COMMIT"]
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).parent, check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def write_results(name, rows, columns, meta, out_dir=None):
    """Write ``name``.json and ``name``.md (a table naming card, date and commit)."""
    out = Path(out_dir or RESULTS)
    out.mkdir(parents=True, exist_ok=True)
    meta = dict(meta, date=datetime.date.today().isoformat(), commit=commit())
    driver = ""
    version = None if str(meta.get("device", "CPU")).startswith("CPU") else wp.get_cuda_driver_version()
    if version:  # e.g. 12080 for 12.8
        meta["cuda_driver"] = f"{version // 1000}.{version % 1000 // 10}"
        driver = f"; CUDA driver {meta['cuda_driver']}"
    (out / f"{name}.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    lines = [f"# {meta.get('title', name)}", "",
             f"Device: {meta['device']}{driver}; date {meta['date']}; commit {meta['commit']}.", ""]
    if meta.get("note"):
        lines += [meta["note"], ""]
    lines.append("| " + " | ".join(header for header, _, _ in columns) + " |")
    lines.append("|" + "---|" * len(columns))
    for row in rows:
        lines.append("| " + " | ".join(fmt.format(row[key]) if row.get(key) is not None else "-"
                                      for _, key, fmt in columns) + " |")
    (out / f"{name}.md").write_text("\n".join(lines) + "\n")
    return out / f"{name}.md"
