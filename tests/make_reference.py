"""Writes tests/data/reference_*.npz: CPU runs that the same scenes on other devices must
reproduce within rounding (the device machine has no Warp CPU compiler, so the CPU side
of the CPU/CUDA comparison is kept as data). Run on a CPU machine:

    python tests/make_reference.py
"""

from pathlib import Path

import numpy as np
import warp as wp

from reference_scenes import REFERENCE_STEPS, reference_scene

import mhwarp

wp.config.log_level = wp.LOG_WARNING
DATA = Path(__file__).resolve().parent / "data"


def main():
    DATA.mkdir(exist_ok=True)
    for name in ("gas", "lattice"):
        for precision in ("float32", "mixed", "float64"):
            sim = mhwarp.Simulation(reference_scene(name, precision), device="cpu")
            sim.run(REFERENCE_STEPS)
            st = sim.state()
            path = DATA / f"reference_{name}_{precision}.npz"
            np.savez(path, position=st.position, velocity=st.velocity,
                     angular_velocity=st.angular_velocity, intact=sim.bond_state().intact)
            print("wrote", path)


if __name__ == "__main__":
    main()
