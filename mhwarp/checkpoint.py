"""Checkpoints: the full device state of a Simulation in one HDF5 file, written atomically
(temporary file, then rename), so that a run killed while writing keeps its previous
checkpoint. Loading refuses truncated, corrupt or wrong-version files with a clear error.

Layout: attributes ``format`` = "mhwarp-checkpoint", ``format_version``, run settings;
``/scene`` (the host scene: disks, laws, walls, bond configuration, JSON extras);
``/model`` and ``/state``: every device array by name; ``/extra``: caller data (stage).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import warp as wp

FORMAT = "mhwarp-checkpoint"
FORMAT_VERSION = 2  # 2: float64 positions in 'mixed', wall ramps, bond formation


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used: missing, truncated, corrupt or of another version."""


def device_arrays(obj):
    return {name: value for name, value in vars(obj).items() if isinstance(value, wp.array)}


# Scratch arrays: rebuilt before use, not part of the state.
SCRATCH = {"cell_count", "cell_particles"}


def save(sim, path, extra=None):
    import h5py

    from .output import atomic_path, replace_atomically

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = atomic_path(path)
    scene = sim.scene
    with h5py.File(tmp, "w") as f:
        f.attrs["format"] = FORMAT
        f.attrs["format_version"] = FORMAT_VERSION
        from . import __version__
        f.attrs["mhwarp_version"] = __version__
        settings = dict(sim.settings, step_count=sim.step_count)
        f.attrs["settings"] = json.dumps(settings)
        f.attrs["complete"] = False
        g = f.create_group("scene")
        for name in ("position", "radius", "density", "velocity", "angular_velocity", "angle",
                     "gravity", "external_force", "external_torque"):
            g.create_dataset(name, data=getattr(scene, name))
        g.attrs["precision"] = scene.precision
        g.attrs["local_damping"] = sim.local_damping  # as set for the current stage
        g.attrs["has_external_load"] = scene.has_external_load
        c = scene.contact
        g.attrs["contact"] = json.dumps([c.normal_stiffness, c.shear_stiffness, c.friction, c.damping_ratio])
        if scene.walls is not None:
            w = g.create_group("walls")
            for name in ("normal", "position", "stiffness", "friction", "velocity", "mode", "target_stress",
                         "length_walls", "fixed_length", "target_velocity", "ramp", "ramp_rate"):
                w.create_dataset(name, data=getattr(scene.walls, name))
            w.attrs["servo"] = json.dumps([scene.walls.servo_relaxation, scene.walls.servo_max_speed])
        if scene.bonds is not None:
            b = scene.bonds
            bg = g.create_group("bonds")
            bg.create_dataset("pairs", data=b.pairs)
            bg.create_dataset("initial_normal_force", data=b.initial_normal_force)
            bg.create_dataset("initial_shear_force", data=b.initial_shear_force)
            h, cal = b.hydrate, b.calibration
            bg.attrs["config"] = json.dumps({
                "beta": b.beta, "thickness": b.thickness, "rolling_length": b.rolling_length,
                "formation": b.formation,
                "hydrate": [h.pore_pressure, h.temperature, h.density],
                "calibration": [cal.name, cal.shear_factor, cal.shear_slope, cal.shear_exponent,
                                cal.rolling_factor, cal.rolling_slope, cal.rolling_exponent]})
        for group, obj in (("model", sim.model), ("state", sim.state_data)):
            gg = f.create_group(group)
            for name, array in device_arrays(obj).items():
                if name not in SCRATCH:
                    gg.create_dataset(name, data=array.numpy())
        f.create_group("extra").attrs["json"] = json.dumps(extra or {})
        f.attrs["complete"] = True
    replace_atomically(tmp, path)
    return path


def symmetrize_history(index, count, shear):
    """Copy each pair's tangential history from its lower disk's row into the higher disk's
    row (the CPU's half-pair kernel keeps it in the lower row only; GPUs read both)."""
    capacity = index.shape[1]
    n = len(count)
    rows = np.repeat(np.arange(n), count)
    cols = np.concatenate([np.arange(c) for c in count]) if n else np.zeros(0, int)
    j = index[rows, cols]
    lower = j > rows
    i_low, k_low, j_high = rows[lower], cols[lower], j[lower]
    # slot of i in row j: rows are sorted, so search each higher row for its partner
    key = j_high.astype(np.int64) * n + i_low
    flat_keys = rows.astype(np.int64) * n + j
    order = np.argsort(flat_keys)
    found = order[np.searchsorted(flat_keys[order], key)]
    shear = shear.copy()
    shear[j_high, cols[found]] = shear[i_low, k_low]
    assert capacity == shear.shape[1]
    return shear


def _open(path):
    import h5py

    path = Path(path)
    if not path.exists():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        f = h5py.File(path, "r")
    except OSError as error:
        raise CheckpointError(f"checkpoint {path} is not a readable HDF5 file (truncated or corrupt?): "
                              f"{error}") from None
    try:
        if f.attrs.get("format") != FORMAT:
            raise CheckpointError(f"{path} is not an mhwarp checkpoint (format = {f.attrs.get('format')!r})")
        version = int(f.attrs.get("format_version", -1))
        if version != FORMAT_VERSION:
            raise CheckpointError(f"checkpoint {path} has format version {version}; this mhwarp reads "
                                  f"version {FORMAT_VERSION}: resume it with the mhwarp that wrote it")
        if not bool(f.attrs.get("complete", False)):
            raise CheckpointError(f"checkpoint {path} is incomplete (its write was interrupted)")
        for group in ("scene", "model", "state", "extra"):
            if group not in f:
                raise CheckpointError(f"checkpoint {path} lacks /{group}: truncated or corrupt")
    except CheckpointError:
        f.close()
        raise
    return f


def load(path, device=None, precision=None):
    """(Simulation, extra dict) restored from ``path``; bitwise the saved state, or with
    ``precision`` the saved state rounded to (or widened into) another precision."""
    from .bonds import Bonds, Calibration
    from .hydrate import HydrateState
    from .scene import LinearContact, Scene, Walls
    from .simulation import Simulation

    f = _open(path)
    try:
        try:
            g = f["scene"]
            scene = Scene(position=g["position"][()], radius=g["radius"][()], density=g["density"][()],
                          velocity=g["velocity"][()], angular_velocity=g["angular_velocity"][()],
                          angle=g["angle"][()], precision=precision or str(g.attrs["precision"]),
                          gravity=tuple(g["gravity"][()]), local_damping=float(g.attrs["local_damping"]),
                          external_force=g["external_force"][()] if g.attrs["has_external_load"] else None,
                          external_torque=g["external_torque"][()] if g.attrs["has_external_load"] else None)
            scene.contact = LinearContact(*json.loads(g.attrs["contact"]))
            if "walls" in g:
                w = g["walls"]
                walls = Walls(normal=w["normal"][()], position=w["position"][()], stiffness=w["stiffness"][()],
                              friction=w["friction"][()])
                for name in ("velocity", "mode", "target_stress", "length_walls", "fixed_length", "target_velocity",
                             "ramp", "ramp_rate"):
                    setattr(walls, name, w[name][()])
                walls.servo_relaxation, walls.servo_max_speed = json.loads(w.attrs["servo"])
                scene.walls = walls
            if "bonds" in g:
                config = json.loads(g["bonds"].attrs["config"])
                scene.bonds = Bonds(pairs=g["bonds"]["pairs"][()], beta=config["beta"],
                                    hydrate=HydrateState(*config["hydrate"]), thickness=config["thickness"],
                                    calibration=Calibration(*config["calibration"]),
                                    rolling_length=config["rolling_length"], formation=config["formation"],
                                    initial_normal_force=g["bonds"]["initial_normal_force"][()],
                                    initial_shear_force=g["bonds"]["initial_shear_force"][()])
            settings = json.loads(f.attrs["settings"])
            sim = Simulation(scene, dt=settings["dt"], device=device or settings["device"], skin=settings["skin"],
                             rebuild=settings["rebuild"], allow_unstable=True, graph_steps=settings["graph_steps"],
                             neighbor_capacity=int(f["state"]["neighbor_index"].shape[0] // scene.count),
                             output_dir=settings["output_dir"], output_every=settings["output_every"],
                             vtk_format=settings["vtk_format"], checkpoint_every=settings["checkpoint_every"],
                             seed=settings["seed"], parameters=settings["parameters"], _resume=True)
            state = sim.state_data
            state.allocate_cells(sim.model, state.grid_dim, int(settings["cell_capacity"]))
            for group, obj in (("model", sim.model), ("state", state)):
                arrays = device_arrays(obj)
                for name, array in arrays.items():
                    if name in SCRATCH:
                        continue
                    if name not in f[group]:
                        raise CheckpointError(f"checkpoint {path} lacks /{group}/{name}: truncated or corrupt")
                    data = f[group][name][()]
                    if name == "neighbor_shear" and sim.device.is_cuda:
                        capacity = state.capacity
                        data = symmetrize_history(f["state"]["neighbor_index"][()].reshape(-1, capacity),
                                                  f["state"]["neighbor_count"][()],
                                                  data.reshape(-1, capacity)).ravel()
                    if name in ("reaction_force", "reaction_torque") and data.shape[0] != array.shape[0]:
                        continue  # CPU-only accumulators (always zero between launches)
                    if data.shape[0] != array.shape[0]:
                        raise CheckpointError(f"checkpoint {path}: /{group}/{name} has {data.shape[0]} rows, "
                                              f"expected {array.shape[0]}")
                    array.assign(wp.array(data, dtype=array.dtype, device=sim.device))
            sim.step_count = int(settings["step_count"])
            sim._refresh_wall_modes()
            extra = json.loads(f["extra"].attrs["json"])
        except (KeyError, OSError, ValueError) as error:
            raise CheckpointError(f"checkpoint {path} is truncated or corrupt: {error}") from None
    finally:
        f.close()
    return sim, extra
