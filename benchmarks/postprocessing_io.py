"""Bytes and write time of the VTK frames (docs/outputs.md), and the pictures of docs/img.

    python benchmarks/postprocessing_io.py sizes RUN_DIR [--frames 5] [--tiles 13]
    python benchmarks/postprocessing_io.py images RUN_DIR [--early RUN_DIR_3PC]

``sizes``: frames of the shear checkpoint of RUN_DIR (a `mhwarp run` folder, 6,000 disks
by default) written with mhwarp.io.vtk (.pvd series and VTKHDF) and with the writer of
commit 9dd0c6f (before issue 18), then the same frame tiled ``tiles`` x ``tiles`` times
(13 x 13 x 6,000 = 1,014,000 disks; every copy shifted by the specimen's size and its
values jittered by 1 % relative, so that no copy compresses against another) written
with the writer directly, no simulation. VTKHDF: the bytes that each frame after the first adds
to the file. Prints a markdown table and writes JSON next to this file
(results/postprocessing-io-cpu.json).
``images``: the PNGs of docs/img from RUN_DIR with pvpython (failure at 3 % and 15 %,
signed rotation, force chains, displacement at 15 %), the views' colours kept
exact when the picture is reduced to a palette.
"""

from __future__ import annotations

import argparse
import datetime
import importlib.util
import json
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np

HERE = Path(__file__).resolve().parent
OLD_COMMIT = "9dd0c6f"


def old_writer():
    """mhwarp.io.vtk as it was at OLD_COMMIT (before issue 18)."""
    source = subprocess.run(["git", "-C", str(HERE), "show", f"{OLD_COMMIT}:mhwarp/io/vtk.py"], capture_output=True,
                            text=True, check=True).stdout
    spec = importlib.util.spec_from_loader("mhwarp.io._vtk_before_18", loader=None)
    module = importlib.util.module_from_spec(spec)
    module.__package__ = "mhwarp.io"
    exec(compile(source, "vtk_before_18.py", "exec"), module.__dict__)
    return module


def frame_of(sim):
    walls = sim.wall_state()
    contacts = sim.contact_state()
    if not sim.model.has_rolling:
        contacts.rolling_moment = None
    return SimpleNamespace(step=sim.step_count, time=sim.time, state=sim.state(), radius=np.asarray(sim.scene.radius),
                           bonds=sim.bond_state(), contacts=contacts,
                           walls=SimpleNamespace(normal=np.asarray(sim.scene.walls.normal), position=walls.position,
                                                 force=walls.force, velocity=walls.velocity),
                           reference=(np.asarray(sim.scene.position), np.asarray(sim.scene.angle)),
                           fields={"axial_strain": 0.01, "q": 2.0e6, "sigma3": 1.0e6, "sigma1": 3.0e6})


def tiled(frame, tiles, rng):
    """``frame`` repeated tiles x tiles times side by side, values jittered."""
    n, count = len(frame.radius), tiles * tiles
    span = np.ptp(frame.state.position, axis=0) + 2 * frame.radius.max()
    shift = np.array([[i * span[0], j * span[1]] for i in range(tiles) for j in range(tiles)])

    def per_disk(values, offset=None):
        out = np.concatenate([values] * count)
        if offset is not None:
            out = out + np.repeat(offset, n, axis=0).reshape(out.shape)
        return out

    def jitter(values):  # every bit of the mantissa changed, as in another specimen
        values = np.asarray(values, dtype=np.float64)
        return values * (1.0 + 1e-2 * rng.standard_normal(values.shape))

    s = frame.state
    position = per_disk(s.position, shift) + 1e-9 * rng.standard_normal((n * count, 2))
    state = SimpleNamespace(position=position, velocity=jitter(per_disk(s.velocity)),
                            angle=jitter(per_disk(s.angle)), angular_velocity=jitter(per_disk(s.angular_velocity)))

    def pairs(p):
        return np.concatenate([p + k * n for k in range(count)])

    b = frame.bonds
    intact = per_disk(b.intact)  # steps of the copies a little apart, as breaks of another specimen
    break_step = np.where(intact, -1, per_disk(b.break_step) + rng.integers(0, 200, len(intact)))
    bonds = SimpleNamespace(pairs=pairs(b.pairs), intact=intact, break_step=break_step,
                            break_time=per_disk(b.break_time),
                            break_position=np.concatenate([b.break_position + shift[k] for k in range(count)]),
                            break_mode=per_disk(b.break_mode), normal_force=jitter(per_disk(b.normal_force)),
                            shear_force=jitter(per_disk(b.shear_force)), moment=jitter(per_disk(b.moment)))
    c = frame.contacts
    contacts = SimpleNamespace(pairs=pairs(c.pairs), normal_force=jitter(per_disk(c.normal_force)),
                               shear_force=jitter(per_disk(c.shear_force)), rolling_moment=None)
    lo, hi = position.min(axis=0), position.max(axis=0)
    walls = SimpleNamespace(normal=frame.walls.normal, position=np.array([lo[0], -hi[0], lo[1], -hi[1]]),
                            force=frame.walls.force, velocity=frame.walls.velocity)
    reference = (per_disk(frame.reference[0], shift), per_disk(frame.reference[1]))  # the start of the shear
    return SimpleNamespace(step=frame.step, time=frame.time, state=state, radius=jitter(per_disk(frame.radius)),
                           bonds=bonds, contacts=contacts, walls=walls, reference=reference, fields=frame.fields)


def series_total(per_series):
    """Bytes a frame adds to the run folder: breaks.vtp is one file, rewritten."""
    return sum(v for k, v in per_series.items() if k != "breaks.vtp")


def folder_bytes(folder, pattern="*"):
    return sum(p.stat().st_size for p in Path(folder).rglob(pattern) if p.is_file())


def measure(frame, frames, work, label):
    """Bytes and seconds per frame of the new .pvd series, VTKHDF, and the old writer."""
    from mhwarp.io.vtk import SERIES, VTKSeries

    n = len(frame.radius)
    out = {"disks": n, "bonds": len(frame.bonds.pairs), "intact_bonds": int(np.count_nonzero(frame.bonds.intact)),
           "contacts": len(frame.contacts.pairs), "frames": frames}
    b = frame.bonds  # an axial strain at each break, as a pipeline gives it
    strain = np.where(b.intact, np.nan, 0.15 * b.break_step / max(1, b.break_step.max()))
    args = lambda f, k: (f.step + k, f.time + k * 1e-3, f.state, f.radius, f.bonds, f.contacts, f.walls,  # noqa: E731
                         f.reference, f.fields, None, strain)
    for fmt in ("pvd", "vtkhdf"):
        folder = work / f"{label}-{fmt}"
        series = VTKSeries(folder, fmt)
        seconds, first = [], {}
        for k in range(frames):
            series.write(*args(frame, k))
            seconds.append(series.seconds)
            if k == 0:
                first = {name: folder_bytes(folder, f"{name}.vtkhdf") for name in SERIES}
        per_series = {"breaks.vtp": (folder / "breaks.vtp").stat().st_size}
        for name in SERIES:
            if fmt == "pvd":
                per_series[name] = folder_bytes(folder, f"{name}/*.vtp") / frames
            else:  # what a frame adds to the file (the first one also holds the file's tables)
                per_series[name] = (folder_bytes(folder, f"{name}.vtkhdf") - first[name]) / (frames - 1)
        out[fmt] = {"seconds_per_frame": seconds, "bytes_per_frame": per_series,
                    "bytes_per_disk_per_frame": {k: v / n for k, v in per_series.items()},
                    "total_bytes_per_disk_per_frame": series_total(per_series) / n}
        shutil.rmtree(folder)
    old = old_writer()
    folder = work / f"{label}-before"
    series = old.VTKSeries(folder)
    seconds = []
    for k in range(frames):
        started = time.perf_counter()
        series.write(frame.step + k, frame.time + k * 1e-3, frame.state, frame.radius, frame.bonds)
        seconds.append(time.perf_counter() - started)
    kept = frames
    per_series = {name: folder_bytes(folder, f"{name}/*.vtp") / kept for name in ("particles", "bonds")}
    per_series["breaks.vtp"] = (folder / "breaks.vtp").stat().st_size
    out["before"] = {"seconds_per_frame": seconds, "bytes_per_frame": per_series,
                     "total_bytes_per_disk_per_frame": series_total(per_series) / n}
    shutil.rmtree(folder)
    return out


def sizes(run_dir, frames, tiles):
    import mhwarp

    sim = mhwarp.Simulation.from_checkpoint(Path(run_dir) / "checkpoints" / "shear.h5", device="cpu")
    frame = frame_of(sim)
    rng = np.random.default_rng(18)
    commit = subprocess.run(["git", "-C", str(HERE), "rev-parse", "--short", "HEAD"], capture_output=True,
                            text=True).stdout.strip()
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor())
    import os
    result = {"commit": commit, "date": datetime.date.today().isoformat(), "machine": f"{cpu}, {os.cpu_count()} cores",
              "run": str(run_dir)}
    with tempfile.TemporaryDirectory(dir=Path(run_dir)) as tmp:
        work = Path(tmp)
        result["small"] = measure(frame, frames, work, "small")
        print(f"{len(frame.radius)} disks done", file=sys.stderr)
        big = tiled(frame, tiles, rng)
        del sim
        result["million"] = measure(big, frames, work, "million")
    (HERE / "results").mkdir(exist_ok=True)
    path = HERE / "results" / "postprocessing-io-cpu.json"
    path.write_text(json.dumps(result, indent=1))
    print(table(result))
    print(f"wrote {path}", file=sys.stderr)


def table(result):
    from mhwarp.io.vtk import SERIES

    lines = [f"{result['machine']}, commit {result['commit']}, {result['date']}", "",
             "| disks | format | particles | bonds | contacts | breaks | walls | B/disk/frame | breaks.vtp "
             "| s/frame (median, fastest; first, last) |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for key in ("small", "million"):
        r = result[key]
        for fmt in ("before", "pvd", "vtkhdf"):
            m = r[fmt]
            per = m.get("bytes_per_disk_per_frame", {k: v / r["disks"] for k, v in m["bytes_per_frame"].items()})
            cells = [f"{per[k]:.1f}" if k in per else "-" for k in (*SERIES, "breaks.vtp")]
            s = m["seconds_per_frame"]
            name = {"before": f"before ({OLD_COMMIT})", "pvd": ".pvd + .vtp", "vtkhdf": "VTKHDF"}[fmt]
            total = m["total_bytes_per_disk_per_frame"]
            lines.append(f"| {r['disks']:,} | {name} | " + " | ".join(cells[:-1]) + f" | {total:.1f} | {cells[-1]} | "
                         f"{np.median(s):.3f}, {min(s):.3f}; {s[0]:.3f}, {s[-1]:.3f} |")
    return "\n".join(lines)


def images(run_dir, early_dir=None):
    """The pictures of docs/outputs.md: the failure view (non-affine displacement, broken
    bonds) at 3 % (of ``early_dir`` where given: a run stopped early, the default job) and at
    the end (15 %), and the signed rotation, force chains and displacement at the end."""
    import pyvista as pv
    from PIL import Image

    from mhwarp import plotting, view as views
    from mhwarp.io.vtp import read_pvd

    out = HERE.parent / "docs" / "img"
    out.mkdir(parents=True, exist_ok=True)
    exact = plotting.MODE_COLOURS + plotting.DIVERGING + plotting.BEYOND + plotting.COMPRESSION + plotting.TENSION
    palette = [c for colour in exact for c in (int(colour[k:k + 2], 16) for k in (1, 3, 5))]
    def strains(run):
        folder = Path(run) / "vtk"
        return [float(pv.read(folder / f).field_data["axial_strain"][0]) for _, f in read_pvd(folder / "particles.pvd")]

    early_dir = early_dir or run_dir
    early = strains(early_dir)
    three = min(range(len(early)), key=lambda k: abs(early[k] - 0.03))
    for name, show, frame, run in (("pp-failure-3pc", "failure", three, early_dir),
                                   ("pp-failure-15pc", "failure", -1, run_dir),
                                   ("pp-rotation-15pc", "rotation", -1, run_dir),
                                   ("pp-force-chains-15pc", "force_chains", -1, run_dir),
                                   ("pp-displacement-15pc", "displacement", -1, run_dir)):
        raw = Path(tempfile.gettempdir()) / f"{name}.png"
        if views.view(run, screenshot=raw, frame=frame, show=show, renderer="paraview") != 0:
            raise SystemExit(f"pvpython could not draw {name}")
        picture = Image.open(raw).convert("RGB")
        adaptive = picture.quantize(colors=256 - len(exact), method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
        fixed = Image.new("P", (1, 1))
        colours = palette + adaptive.getpalette()[: 3 * (256 - len(exact))]
        fixed.putpalette(colours + [0] * (768 - len(colours)))
        picture.quantize(palette=fixed, dither=Image.Dither.NONE).save(out / f"{name}.png", optimize=True)
        print(f"wrote {out / name}.png ({run}, frame {frame}, axial strain {strains(run)[frame]:.2%})",
              file=sys.stderr)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", required=True)
    s = sub.add_parser("sizes")
    s.add_argument("run_dir")
    s.add_argument("--frames", type=int, default=5)
    s.add_argument("--tiles", type=int, default=13)
    i = sub.add_parser("images")
    i.add_argument("run_dir")
    i.add_argument("--early", help="the run folder of the 3 %% picture (default run_dir)")
    args = parser.parse_args()
    if args.command == "sizes":
        sizes(args.run_dir, args.frames, args.tiles)
    else:
        images(args.run_dir, args.early)


if __name__ == "__main__":
    main()
