"""Run time against error (CPU by default):

(i) a bonded chain vibrating in its highest transverse mode, against the eigenfrequency of
    its linearised stiffness and mass matrices: error of the measured frequency;
(ii) a bonded specimen compressed by a wall (a small biaxial-like test), against float64
    at a tenth of the time step: relative L2 error of the wall-force history.

Swept: dt/dt_crit, precision, neighbour skin and rebuild policy. Writes
benchmarks/results/accuracy-<device>.{json,md} and a plot of error against run time.

    python benchmarks/accuracy.py --device cpu
"""

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests"))
from common import RESULTS, dense_packing, device_name, synchronize, write_results  # noqa: E402
from test_bond_dynamics import H, PROPS, R, chain_matrices, measured_frequency  # noqa: E402

import mhwarp  # noqa: E402


def chain_case(device, fraction, precision):
    count = 5
    position = np.stack([2 * R * np.arange(count), np.zeros(count)], axis=1)
    scene = mhwarp.Scene(position=position, radius=np.full(count, R), precision=precision)
    scene.bonds = mhwarp.Bonds(pairs=[(i, i + 1) for i in range(count - 1)], beta=1.0, hydrate=H)
    stiffness, masses = chain_matrices(count, R, scene.mass[0], scene.inertia[0], PROPS)
    scale = 1 / np.sqrt(masses)
    omega2, modes = np.linalg.eigh(stiffness * scale[:, None] * scale[None, :])
    k = int(np.argmax(omega2))
    omega = np.sqrt(omega2[k])
    shape = modes[:, k] * scale
    velocity = 1e-9 / np.abs(shape).max() * omega * shape
    dt = fraction * mhwarp.critical_time_step(scene)[0]
    sim = mhwarp.Simulation(scene, dt=dt, device=device)
    sim.set_state(velocity=velocity.reshape(count, 3)[:, :2], angular_velocity=velocity.reshape(count, 3)[:, 2])
    periods = 20
    steps = int(periods * 2 * np.pi / omega / dt)
    every = max(1, int(2 * np.pi / omega / dt / 40))
    samples = []
    synchronize(device)
    started = time.perf_counter()
    for _ in range(steps // every):
        sim.run(every)
        st = sim.state()
        u = np.concatenate([st.position - position, st.angle[:, None]], axis=1).ravel()
        samples.append(np.dot(u * masses, shape))
    seconds = time.perf_counter() - started
    measured, _ = measured_frequency(np.asarray(samples), every * dt)
    return {"case": "chain", "dt_fraction": fraction, "precision": precision, "skin": None, "rebuild": "skin",
            "error": abs(measured / omega - 1), "seconds_per_period": seconds / periods}


def compression_case(device, fraction, precision, skin_factor, rebuild, count=600, strain=0.004):
    scene = dense_packing(count, precision=precision, bonded=True, speed=0.0)
    height = -scene.walls.position[3] - scene.walls.position[2]
    scene.walls.set_velocity(3, 0.5)  # top wall down at 0.5 m/s
    scene.local_damping = 0.0
    dt_crit = mhwarp.critical_time_step(scene)[0]
    dt = fraction * dt_crit
    sim = mhwarp.Simulation(scene, dt=dt, device=device, skin=skin_factor * scene.radius.mean(), rebuild=rebuild)
    duration = strain * height / 0.5
    samples = 40
    record = duration / samples
    forces, times = [], []
    synchronize(device)
    started = time.perf_counter()
    for k in range(1, samples + 1):
        sim.run(int(round(k * record / dt)) - sim.step_count)
        forces.append(sim.wall_state().force[3])
        times.append(sim.time)
    seconds = time.perf_counter() - started
    return {"case": "compression", "dt_fraction": fraction, "precision": precision, "skin": skin_factor,
            "rebuild": rebuild, "forces": np.asarray(forces), "seconds": seconds,
            "broken": int((~sim.bond_state().intact).sum())}


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    rows = []
    for precision in ("float64", "float32"):
        for fraction in (0.02, 0.05, 0.1, 0.2, 0.4, 0.6):
            rows.append(chain_case(args.device, fraction, precision))
            print(rows[-1], flush=True)
    reference = compression_case(args.device, 0.02, "float64", 0.25, "skin")
    ref = reference["forces"]
    variants = [(f, p, 0.25, "skin") for p in ("float64", "float32") for f in (0.05, 0.1, 0.2, 0.3, 0.4)]
    variants += [(0.2, "float32", s, "skin") for s in (0.1, 0.5, 1.0)] + [(0.2, "float32", 0.25, "always")]
    for fraction, precision, skin, rebuild in variants:
        row = compression_case(args.device, fraction, precision, skin, rebuild)
        row["error"] = float(np.linalg.norm(row.pop("forces") - ref) / np.linalg.norm(ref))
        rows.append(row)
        print(row, flush=True)
    out = Path(args.out or RESULTS)
    columns = [("case", "case", "{}"), ("dt/dt_crit", "dt_fraction", "{:g}"), ("precision", "precision", "{}"),
               ("skin / r_mean", "skin", "{}"), ("rebuild", "rebuild", "{}"), ("error", "error", "{:.2e}"),
               ("s per period", "seconds_per_period", "{:.3g}"), ("run time [s]", "seconds", "{:.3g}"),
               ("bonds broken", "broken", "{}")]
    kind = "cuda" if wp.get_device(args.device).is_cuda else "cpu"
    note = ("chain: highest transverse mode of a 5-disk bonded chain over 20 periods, error of the frequency "
            "against numpy eig. compression: 600-disk bonded packing, top wall at 0.5 m/s to 0.4 % strain, "
            f"error = relative L2 of the wall force against float64 at dt = 0.02 dt_crit ({reference['broken']} "
            "bonds broken in the reference).")
    print(write_results(f"accuracy-{kind}", rows, columns, {"title": "Run time against error",
                        "device": device_name(args.device), "note": note}, out))
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, case, key in ((axes[0], "chain", "seconds_per_period"), (axes[1], "compression", "seconds")):
        for precision, marker in (("float64", "o"), ("float32", "s")):
            sel = [r for r in rows if r["case"] == case and r["precision"] == precision and r["rebuild"] == "skin"
                   and (r["skin"] in (None, 0.25))]
            ax.loglog([r[key] for r in sel], [max(r["error"], 1e-12) for r in sel], marker + "-", label=precision)
            for r in sel:
                ax.annotate(f"{r['dt_fraction']:g}", (r[key], max(r["error"], 1e-12)), fontsize=7)
        if case == "compression":
            other = [r for r in rows if r["case"] == case and (r["skin"] != 0.25 or r["rebuild"] != "skin")]
            ax.loglog([r[key] for r in other], [r["error"] for r in other], "x", label="float32, other skin/rebuild")
        ax.set_xlabel("run time [s]" + (" per period" if case == "chain" else ""))
        ax.set_ylabel("relative error")
        ax.set_title(f"{case} (labels: dt/dt_crit)")
        ax.legend()
        ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    fig.savefig(out / f"accuracy-{kind}.png", dpi=120)


if __name__ == "__main__":
    main()
