"""The unbonded specimen's friction angle against the rolling-resistance coefficient mu_r,
at the defaults (0.05 /s, mixed, 0.8 dt_crit; docs/numerics.md says which are converged), and the
mu_r that reaches a target angle (30 degrees, as the paper proposes).

    python benchmarks/rolling_calibration.py --device cuda:0 --out /tmp/roll --jobs 4
    python benchmarks/rolling_calibration.py --report --out /tmp/roll

Each value runs the stages generate, consolidate, shear (no bonds) at one confining stress;
the unbonded sand has no cohesion, so the friction angle of a run is
phi = asin((sigma1 - sigma3) / (sigma1 + sigma3)) at its peak (and at 15 % for the residual
angle). Each run's summary is cached as JSON under --out: a later call goes on where the
last one stopped. The report writes rolling-calibration-<device>.{md,json,png} into
--results with the card, commit and date.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import RESULTS, commit, device_name  # noqa: E402

VALUES = [0.0, 0.05, 0.1, 0.2, 0.3, 0.5]


def run_one(value, out, device, pressure, overrides):
    import warp as wp

    from mhwarp.biaxial import Pipeline, load_scene

    wp.config.log_level = wp.LOG_WARNING
    config = load_scene(None, bonding_saturation=0.0, rolling_coefficient=value, confining_stress=pressure,
                        stages=["generate", "consolidate", "shear"], output_vtk=False, **overrides)
    folder = Path(out) / f"mu_r-{value:g}-p{pressure:g}"
    started = time.perf_counter()
    summary = Pipeline(config, folder, device=device, log=None).run(overwrite=True)
    summary["wall_seconds"] = time.perf_counter() - started
    summary["particle_count"], summary["strain_rate"] = config.particle_count, config.strain_rate
    return value, summary


def angles(summary):
    r = summary["results"]
    s1, s3 = r["sigma1_at_peak"], r["sigma3_at_peak"]
    peak = math.degrees(math.asin((s1 - s3) / (s1 + s3)))
    return peak


def residual_angle(folder):
    """phi from the mean q and p over the last 10 % of the axial strain (results.h5)."""
    import h5py

    with h5py.File(folder / "results.h5", "r") as f:
        eps = f["observables/axial_strain/value"][()]
        s1 = f["observables/sigma1/value"][()]
        s3 = f["observables/sigma3/value"][()]
    late = eps >= eps[0] + 0.9 * (eps[-1] - eps[0])
    return math.degrees(math.asin(np.mean((s1 - s3)[late]) / np.mean((s1 + s3)[late]))), eps, s1, s3


def report(out, results, device, pressure, target):
    rows = []
    for path in sorted(Path(out).glob(f"mu_r-*-p{pressure:g}/summary.json")):
        summary = json.loads(path.read_text())
        value = summary["mu_r"]
        residual, eps, s1, s3 = residual_angle(path.parent)
        result = summary["results"]
        rows.append({"mu_r": value, "phi_peak": angles(summary), "phi_residual": residual,
                     "peak_q": result["peak_q"], "strain_at_peak": result["axial_strain_at_peak"],
                     "void_ratio": summary["consolidation"]["void_ratio"], "seconds": summary.get("wall_seconds"),
                     "particle_count": summary.get("particle_count"), "strain_rate": summary.get("strain_rate"),
                     "curve": {"eps": eps.tolist(), "q": (s1 - s3).tolist()}})
    rows.sort(key=lambda r: r["mu_r"])
    if not rows:
        raise SystemExit(f"no runs under {out}")
    mu = np.array([r["mu_r"] for r in rows])
    phi = np.array([r["phi_peak"] for r in rows])
    chosen = None
    if phi.min() <= target <= phi.max() and np.all(np.diff(phi) > 0):
        chosen = float(np.interp(target, phi, mu))
    card = device_name(device)
    stamp = time.strftime("%Y-%m-%d", time.gmtime())
    lines = [f"# Friction angle against rolling resistance ({card}, commit {commit()}, {stamp})", "",
             f"Unbonded specimen of the default scene ({rows[0]['particle_count']:,} disks, strain rate "
             f"{rows[0]['strain_rate']:g} /s), sigma3 = {pressure / 1e6:g} MPa, stages generate, consolidate, shear; "
             "phi = asin((s1 - s3)/(s1 + s3)) "
             "(no cohesion). Command: `python benchmarks/rolling_calibration.py --device ... --out ...`.", "",
             "| mu_r | phi at peak [deg] | phi residual [deg] | peak q [MPa] | strain at peak | void ratio | run [s] |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['mu_r']:g} | {r['phi_peak']:.2f} | {r['phi_residual']:.2f} | {r['peak_q'] / 1e6:.3f} | "
                     f"{r['strain_at_peak']:.2%} | {r['void_ratio']:.4f} | {r['seconds'] or float('nan'):.0f} |")
    lines.append("")
    lines.append(f"mu_r for phi = {target:g} deg (linear interpolation of the peak angles): "
                 + (f"**{chosen:.3f}**" if chosen is not None else "not bracketed by the runs (or not monotonic)"))
    name = f"rolling-calibration-{'cuda' if 'cpu' not in device else 'cpu'}"
    results.mkdir(parents=True, exist_ok=True)
    (results / f"{name}.md").write_text("\n".join(lines) + "\n")
    (results / f"{name}.json").write_text(json.dumps({"card": card, "commit": commit(), "date": stamp,
                                                      "pressure": pressure, "target": target, "chosen": chosen,
                                                      "rows": rows}, indent=1))
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
        a.plot(mu, phi, "o-", label="peak")
        a.plot(mu, [r["phi_residual"] for r in rows], "s--", label="residual (last 10 %)")
        a.axhline(target, color="grey", lw=0.8)
        if chosen is not None:
            a.axvline(chosen, color="grey", lw=0.8, ls=":")
        a.set_xlabel("rolling coefficient mu_r")
        a.set_ylabel("friction angle [deg]")
        a.legend()
        for r in rows:
            b.plot(np.asarray(r["curve"]["eps"]) * 100, np.asarray(r["curve"]["q"]) / 1e6,
                   label=f"mu_r = {r['mu_r']:g}")
        b.set_xlabel("axial strain [%]")
        b.set_ylabel("q [MPa]")
        b.legend(fontsize=8)
        fig.suptitle(f"unbonded, sigma3 = {pressure / 1e6:g} MPa ({card}, {commit()})")
        fig.tight_layout()
        fig.savefig(results / f"{name}.png", dpi=110)
    except ImportError:
        pass
    print("\n".join(lines))


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default="/tmp/rolling-calibration")
    parser.add_argument("--results", type=Path, default=RESULTS)
    parser.add_argument("--values", type=float, nargs="+", default=VALUES)
    parser.add_argument("--pressure", type=float, default=1.0e6)
    parser.add_argument("--target", type=float, default=30.0)
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--particles", type=int, default=None)
    parser.add_argument("--strain-rate", type=float, default=None)
    parser.add_argument("--final-strain", type=float, default=None)
    parser.add_argument("--report", action="store_true")
    args = parser.parse_args()
    if args.report:
        report(args.out, args.results, args.device, args.pressure, args.target)
        return
    overrides = {k: v for k, v in (("particle_count", args.particles), ("strain_rate", args.strain_rate),
                                   ("final_axial_strain", args.final_strain)) if v is not None}
    def done(value):
        path = Path(args.out) / f"mu_r-{value:g}-p{args.pressure:g}" / "summary.json"
        return path.exists() and "mu_r" in json.loads(path.read_text())

    todo = [v for v in args.values if not done(v)]
    print(f"{len(todo)} runs to do: {todo}", flush=True)
    with ProcessPoolExecutor(max_workers=max(1, args.jobs), mp_context=get_context("spawn")) as pool:
        futures = [pool.submit(run_one, v, args.out, args.device, args.pressure, overrides) for v in todo]
        for future in as_completed(futures):
            value, summary = future.result()
            folder = Path(args.out) / f"mu_r-{value:g}-p{args.pressure:g}"
            summary["mu_r"] = value
            (folder / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
            print(f"mu_r = {value:g}: phi {angles(summary):.2f} deg, peak q {summary['results']['peak_q'] / 1e6:.3f} "
                  f"MPa, {summary['wall_seconds']:.0f} s", flush=True)
    report(args.out, args.results, args.device, args.pressure, args.target)


if __name__ == "__main__":
    main()
