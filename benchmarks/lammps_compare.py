"""mhwarp against LAMMPS (Debian package `lammps`, serial `lmp`) on the same 2D packing,
side by side on this CPU: pair_style gran/hooke/history (linear normal spring, incremental
tangential spring with Coulomb cap, no damping), frictionless granular walls on the four
sides, velocity Verlet (fix nve/sphere disc), the same dt and neighbour skin.

    python benchmarks/lammps_compare.py --sizes 6000 24000
"""

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import warp as wp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import dense_packing, device_name, time_steps, write_results  # noqa: E402

import mhwarp  # noqa: E402

LAMMPS_INPUT = """\
units si
dimension 2
boundary f f p
atom_style sphere
comm_modify vel yes
read_data packing.data
# 2D disks: mass = density * pi r^2 and the moment of inertia of a disc
set group all density/disc {density:g}
pair_style gran/hooke/history {kn:g} {kt:g} 0.0 0.0 {mu:g} 0
pair_coeff * *
neighbor {skin:g} bin
neigh_modify delay 0 every 1 check yes
fix walls all wall/gran hooke/history {kn:g} {kt:g} 0.0 0.0 0.0 0 xplane {xlo:.9g} {xhi:.9g}
fix walls2 all wall/gran hooke/history {kn:g} {kt:g} 0.0 0.0 0.0 0 yplane {ylo:.9g} {yhi:.9g}
fix integrate all nve/sphere disc
fix plane all enforce2d
timestep {dt:.9g}
thermo_style custom step ke
thermo {steps}
run {warm}
run {steps}
"""


def write_data(path, scene, box):
    n = scene.count
    xlo, xhi, ylo, yhi = box
    lines = ["LAMMPS data file from mhwarp", "", f"{n} atoms", "1 atom types", "",
             f"{xlo - 0.01:.9g} {xhi + 0.01:.9g} xlo xhi", f"{ylo - 0.01:.9g} {yhi + 0.01:.9g} ylo yhi",
             "-0.5 0.5 zlo zhi", "", "Atoms # sphere", ""]
    for i in range(n):
        lines.append(f"{i + 1} 1 {2 * scene.radius[i]:.9g} {scene.density[i]:.9g} "
                     f"{scene.position[i, 0]:.9g} {scene.position[i, 1]:.9g} 0")
    lines += ["", "Velocities", ""]
    for i in range(n):
        lines.append(f"{i + 1} {scene.velocity[i, 0]:.9g} {scene.velocity[i, 1]:.9g} 0 0 0 0")
    Path(path).write_text("\n".join(lines) + "\n")


def run_lammps(scene, dt, skin, steps, warm, ranks=1):
    """(loop seconds, kinetic energy, version) of LAMMPS on ``ranks`` MPI ranks (mpirun when
    more than one: its spatial decomposition of the box)."""
    lmp = shutil.which("lmp")
    if lmp is None:
        raise SystemExit("LAMMPS is not installed: apt-get install lammps")
    command = [lmp]
    if ranks > 1:
        mpirun = shutil.which("mpirun")
        if mpirun is None:
            raise SystemExit("mpirun is not installed (Debian's lammps brings Open MPI's)")
        # (as root, Open MPI asks for these; --bind-to core keeps one rank a core)
        command = [mpirun, "--allow-run-as-root", "--oversubscribe", "-np", str(ranks), "--bind-to", "core", lmp]
    box = scene.walls.box_bounds()
    c = scene.contact
    with tempfile.TemporaryDirectory() as work:
        write_data(Path(work) / "packing.data", scene, box)
        (Path(work) / "in.bench").write_text(LAMMPS_INPUT.format(
            kn=c.normal.stiffness, kt=c.tangential.stiffness, mu=c.tangential.friction, skin=skin, dt=dt,
            steps=steps, warm=warm,
            density=float(scene.density[0]),
            xlo=box[0], xhi=box[1], ylo=box[2], yhi=box[3]))
        result = subprocess.run(command + ["-in", "in.bench", "-log", "log.lammps"], cwd=work, capture_output=True,
                                text=True)
        if result.returncode != 0:
            raise RuntimeError(f"LAMMPS failed:\n{result.stdout[-2000:]}\n{result.stderr[-2000:]}")
        loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", result.stdout)
        ke = re.findall(r"^\s+(\d+)\s+([0-9.eE+-]+)\s*$", result.stdout, flags=re.M)
        version = re.search(r"LAMMPS \(([^)]*)\)", result.stdout)
    seconds = float(loops[-1][0])
    return seconds, float(ke[-1][1]), version.group(1) if version else "unknown"


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=int, nargs="+", default=[6000, 24000])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--out", default=None)
    parser.add_argument("--precision", nargs="+", default=["float64", "mixed"],
                        help="mhwarp's precisions (LAMMPS is double precision throughout)")
    parser.add_argument("--name", default="lammps-cpu")
    args = parser.parse_args(argv)
    if args.repeats < 1 or args.steps < 1:
        parser.error("--repeats and --steps must be at least 1")
    wp.config.log_level = wp.LOG_WARNING
    rows = []
    for count in args.sizes:
        for precision in args.precision:
            scene = dense_packing(count, precision=precision)
            # this machine's speed drifts by tens of percent: alternate the two codes and keep
            # the median of each
            ours, theirs = [], []
            for _ in range(args.repeats):
                sim = mhwarp.Simulation(scene, device="cpu")
                sim.run(100)
                ours.append(time_steps(sim.run, args.steps, "cpu", repeats=1))
                ke_mhwarp = sim.kinetic_energy()
                lmp_seconds, ke_lammps, version = run_lammps(scene, sim.dt, sim.skin, args.steps, 100)
                theirs.append(lmp_seconds)
            seconds, lmp_seconds = float(np.median(ours)), float(np.median(theirs))
            rows.append({"particles": count, "precision": precision, "steps": args.steps,
                         "mhwarp_particle_steps_per_s": count * args.steps / seconds,
                         "lammps_particle_steps_per_s": count * args.steps / lmp_seconds,
                         "ratio": lmp_seconds / seconds, "ratio_best": min(theirs) / min(ours),
                         "mhwarp_seconds": ours, "lammps_seconds": theirs, "kinetic_energy_mhwarp": ke_mhwarp,
                         "kinetic_energy_lammps": ke_lammps, "lammps_version": version})
            print(rows[-1], flush=True)
    columns = [("N", "particles", "{:,}"), ("mhwarp precision", "precision", "{}"), ("steps", "steps", "{}"),
               ("mhwarp particle-steps/s", "mhwarp_particle_steps_per_s", "{:.3e}"),
               ("LAMMPS particle-steps/s", "lammps_particle_steps_per_s", "{:.3e}"),
               ("mhwarp / LAMMPS (medians)", "ratio", "{:.2f}"), ("best / best", "ratio_best", "{:.2f}"),
               ("KE mhwarp [J/m]", "kinetic_energy_mhwarp", "{:.4e}"),
               ("KE LAMMPS [J]", "kinetic_energy_lammps", "{:.4e}")]
    note = (f"Both on one core of this machine, alternated {args.repeats} times in one script (medians, and the "
            "ratio of the fastest runs: the machine's noise only slows a run down); "
            f"LAMMPS {rows[0]['lammps_version']} "
            "serial (Debian package), gran/hooke/history, same packing, dt, skin and stiffnesses; kinetic "
            "energies after the run as a check that both simulate the same system.")
    print(write_results(args.name, rows, columns, {"title": "mhwarp against LAMMPS on the CPU",
                        "device": device_name("cpu"), "note": note}, args.out))


if __name__ == "__main__":
    main()
