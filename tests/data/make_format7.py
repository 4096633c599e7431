"""Writes tests/data/checkpoint-format7.h5 and checkpoint-format7-after50.npy with the code
of commit 3823715 (checkpoint format 7), for test_state_dict's resume of a real format-7
file: the bonded box of test_outputs, servo on its top wall, a checkpoint after 50 steps,
and the positions 50 steps later in that code.

    git worktree add /tmp/old 3823715 && python3 -m venv /tmp/v-old && (cd /tmp/old && /tmp/v-old/bin/pip install -e .)
    cd /tmp && /tmp/v-old/bin/python /path/to/tests/data/make_format7.py /tmp/old /path/to/tests/data
"""

import sys
from pathlib import Path

import numpy as np

old, out = Path(sys.argv[1]), Path(sys.argv[2])
sys.path.insert(0, str(old / "tests"))
import mhwarp  # noqa: E402
from mhwarp.io.checkpoint import FORMAT_VERSION  # noqa: E402
from mhwarp.io.writers import standard_writers  # noqa: E402
from test_outputs import bonded_box_scene  # noqa: E402

assert FORMAT_VERSION == 7, FORMAT_VERSION
sim = mhwarp.Simulation(bonded_box_scene(speed=0.2), dt=1.0e-7, device="cpu", output_dir="/tmp/format7-run",
                        writers=standard_writers(25))
sim.set_wall_servo(3, 2.0e4)
sim.run(50)
sim.save_checkpoint(out / "checkpoint-format7.h5")
sim.run(50)
np.save(out / "checkpoint-format7-after50.npy", sim.state().position)
