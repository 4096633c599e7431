"""Checkpoints: the full device state of a Simulation in one HDF5 file, written atomically
(temporary file, then rename), so that a run killed while writing keeps its previous
checkpoint. Loading refuses truncated, corrupt or wrong-version files with a clear error.

What is saved is the Simulation's state dict (Simulation.state_dict: each owner's own)
and the scene it was made from; nothing here reads or sets an owner's fields. Layout:
attributes ``format`` = "mhwarp-checkpoint", ``format_version``, ``settings`` (JSON: the
run's settings and step, the writers' state dicts, and each owner's plain values under its
name: ``control``, ``state``, ``solver``); ``/scene`` (the host scene: disks, laws, walls,
bond configuration); ``/model``, ``/state``, ``/control``: each owner's arrays by name;
``/extra``: caller data (stage).
"""

from __future__ import annotations

import json
import zlib
from pathlib import Path

import numpy as np

from ..engine.state_dict import StateDictError
from ..kernels import BREAK_MODE_NAMES, STATUS_SIZE
from ..physics.bonds import Bonds, Calibration
from ..physics.hydrate import HydrateState
from ..physics.laws import ContactLaw
from ..scene import Scene, Walls
from ..version import __version__
from .files import atomic_file

FORMAT = "mhwarp-checkpoint"
FORMAT_VERSION = 8  # 2: float64 positions in 'mixed', wall ramps, bond formation; 3: CRC-32s;
# 4: the engine split (control group, contact law sub-models and their history slots, accumulated time);
# 5: bonds inside the force gather (bond power laws instead of per-bond properties, no bond_force);
# 6: a dataset's CRC-32 covers its dtype and shape too (the same bytes read as another type or shape fail);
# 7: the attribute CRC-32 covers the layout (each dataset's path, dtype, shape and CRC-32: no swapped,
#    moved, added or dropped dataset passes)
# 8: the owners' state dicts: settings.state (capacities) and settings.solver, every trigger's state
#    (Increment, AnyOf), the bonds' rest lengths of a scene that keeps them (/scene/bonds/rest_length)
READ_VERSIONS = (4, 5, 6, 7, 8)
STATUS_SLOTS_4 = 9  # version 4's status array, with a retired last slot
OWNERS = ("model", "state", "control", "solver")  # Simulation.OWNERS (no import of the facade here)
MAX_CELL_CAPACITY = 4096


class CheckpointError(RuntimeError):
    """A checkpoint cannot be used: missing, truncated, corrupt or of another version."""


def _split(values):
    """(numpy arrays, plain values) of an owner's state dict."""
    arrays = {k: v for k, v in values.items() if isinstance(v, np.ndarray)}
    return arrays, {k: v for k, v in values.items() if k not in arrays}


def save(sim, path, extra=None):
    import h5py  # lazy: h5py takes 0.2 s to import

    if sim.model.batched:
        raise ValueError("a batch (mhwarp.batch) has no checkpoint of its own: checkpoint its members' "
                         "specimens before batching them, and batch them again from there")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    state = sim.state_dict()
    with atomic_file(path) as tmp:
        scene = sim.scene
        with h5py.File(tmp, "w") as f:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["mhwarp_version"] = __version__
            settings = dict(state["settings"], step_count=state["step_count"], writers=state["writers"])
            for group in OWNERS:
                arrays, values = _split(state[group])
                if values:
                    settings[group] = values
                gg = f.create_group(group)
                for name, array in arrays.items():
                    gg.create_dataset(name, data=array)
            f.attrs["settings"] = json.dumps(settings)
            f.attrs["complete"] = False
            g = f.create_group("scene")
            for name in ("position", "radius", "density", "velocity", "angular_velocity", "angle",
                         "gravity", "external_force", "external_torque"):
                g.create_dataset(name, data=getattr(scene, name))
            g.attrs["precision"] = scene.precision
            g.attrs["local_damping"] = scene.local_damping  # the scene's; the one in force: settings.control
            g.attrs["has_external_load"] = scene.has_external_load
            g.attrs["contact"] = json.dumps(scene.contact.to_dict())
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
                if b.rest_length is not None:
                    bg.create_dataset("rest_length", data=b.rest_length)
                h, cal = b.hydrate, b.calibration
                bg.attrs["config"] = json.dumps({
                    "beta": b.beta, "thickness": b.thickness, "rolling_length": b.rolling_length,
                    "formation": b.formation, "thickness_factor": b.thickness_factor,
                    "hydrate": [h.pore_pressure, h.temperature, h.density],
                    "calibration": [cal.name, cal.shear_factor, cal.shear_slope, cal.shear_exponent,
                                    cal.rolling_factor, cal.rolling_slope, cal.rolling_exponent]})
            f.create_group("extra").attrs["json"] = json.dumps(extra or {})
            f.visititems(_stamp_checksum)
            f.attrs["complete"] = True
            f.attrs["attrs_crc32"] = _attrs_checksum(f)
    return path


def _checksum(data, version=FORMAT_VERSION):
    """CRC-32 of a dataset: its dtype, shape and bytes (before version 6: the bytes alone)."""
    data = np.ascontiguousarray(data)
    crc = 0 if version < 6 else zlib.crc32(f"{data.dtype.str}{data.shape}".encode())
    return zlib.crc32(data.tobytes(), crc) & 0xFFFFFFFF


def _attrs_checksum(f):
    """CRC-32 of every attribute of the file (settings, scene, extra) but this one, and
    (version 7) of the layout: each dataset's path, dtype, shape and stamped CRC-32."""
    import h5py  # lazy: h5py takes 0.2 s to import

    parts = []
    layout = int(f.attrs.get("format_version", FORMAT_VERSION)) >= 7

    def collect(name, obj):
        if isinstance(obj, (h5py.Group, h5py.File)):
            parts.append((name, sorted((k, str(v)) for k, v in obj.attrs.items() if k != "attrs_crc32")))
        elif layout and isinstance(obj, h5py.Dataset):
            parts.append((name, [obj.dtype.str, list(obj.shape), str(obj.attrs.get("crc32"))]))

    collect("/", f)
    f.visititems(collect)
    return zlib.crc32(json.dumps(parts).encode()) & 0xFFFFFFFF


def _stamp_checksum(name, obj):
    import h5py  # lazy: h5py takes 0.2 s to import
    if isinstance(obj, h5py.Dataset):
        obj.attrs["crc32"] = _checksum(obj[()])


def verify_checksums(f, path):
    """Every dataset's CRC-32 against the one stamped when it was written, and the CRC-32
    of every attribute (settings, scene, /extra): before anything of the file is used."""
    import h5py  # lazy: h5py takes 0.2 s to import

    bad = []
    version = int(f.attrs["format_version"])

    def check(name, obj):
        if isinstance(obj, h5py.Dataset):
            data = obj[()]
            # a file of an earlier version carries its version's CRCs, or today's where a
            # dataset was written anew (a layout converted by hand)
            accepted = {_checksum(data, version), _checksum(data)}
            if "crc32" not in obj.attrs or int(obj.attrs["crc32"]) not in accepted:
                bad.append(name)

    f.visititems(check)
    stamped = f.attrs.get("attrs_crc32")
    if stamped is None or int(stamped) != _attrs_checksum(f):
        bad.append("the attributes (settings, scene, extra)")
    if bad:
        raise CheckpointError(f"checkpoint {path} is corrupt: {len(bad)} dataset(s) fail their checksum "
                              f"({', '.join(bad[:4])}{', ...' if len(bad) > 4 else ''})")


def check_indices(data, path, particle_count, bond_count, wall_count):
    """Refuse indices that would send a kernel outside its arrays (a crafted checkpoint with
    valid checksums), and flags outside their values."""
    def fail(what):
        raise CheckpointError(f"checkpoint {path} is inconsistent: {what}")

    state, model = data["state"], data["model"]
    n = particle_count
    for index_name, count_name in (("neighbor_index", "neighbor_count"), ("previous_index", "previous_count")):
        count = state[count_name]
        capacity = len(state[index_name]) // max(n, 1)
        if len(count) != n or np.any(count < 0) or np.any(count > capacity):
            fail(f"/state/{count_name} outside [0, {capacity}]")
        rows = state[index_name].reshape(n, capacity)
        used = np.arange(capacity)[None, :] < count[:, None]
        j = rows[used]
        if np.any(j < 0) or np.any(j >= n) or np.any(j == np.repeat(np.arange(n), count)):
            fail(f"/state/{index_name} names a disk outside [0, {n}) or the disk itself")
    if bond_count:
        a, b = model["bond_a"], model["bond_b"]
        if np.any(a < 0) or np.any(b >= n) or np.any(a >= b):
            fail(f"/model/bond_a, bond_b are not pairs a < b of disks in [0, {n})")
        offset = model["bond_offset"]
        if len(offset) != n + 1 or offset[0] != 0 or offset[-1] != 2 * bond_count or np.any(np.diff(offset) < 0):
            fail("/model/bond_offset is not the bond adjacency of the disks")
        if np.any((model["bond_id"] < 0) | (model["bond_id"] >= bond_count)) or \
                np.any((model["bond_partner"] < 0) | (model["bond_partner"] >= n)):
            fail("/model/bond_id or bond_partner out of range")
        if "neighbor_bond" in state and len(state["neighbor_bond"]):
            slot_bond = state["neighbor_bond"]
            if np.any((slot_bond < -1) | (slot_bond >= bond_count)):
                fail("/state/neighbor_bond names a bond that does not exist")
            # a listed pair names its own bond (the force kernel looks its ends up by it)
            capacity = len(state["neighbor_index"]) // max(n, 1)
            used = np.arange(capacity)[None, :] < state["neighbor_count"][:, None]
            rows = np.broadcast_to(np.arange(n)[:, None], used.shape)[used]
            j, named = state["neighbor_index"].reshape(n, capacity)[used], slot_bond.reshape(n, capacity)[used]
            bonded = named >= 0
            if np.any((a[named[bonded]] != np.minimum(rows[bonded], j[bonded]))
                      | (b[named[bonded]] != np.maximum(rows[bonded], j[bonded]))):
                fail("/state/neighbor_bond names a bond of another pair")
        if np.any((state["bond_intact"] != 0) & (state["bond_intact"] != 1)):
            fail("/state/bond_intact holds values other than 0 and 1")
        last = len(BREAK_MODE_NAMES) - 1
        if np.any((state["bond_break_mode"] < 0) | (state["bond_break_mode"] > last)):
            fail(f"/state/bond_break_mode outside the break modes 0-{last}")
    if wall_count:
        if np.any((data["control"]["wall_mode"] != 0) & (data["control"]["wall_mode"] != 1)):
            fail("/control/wall_mode holds values other than 0 (driven) and 1 (servo)")
        pairs = model["wall_length_walls"]
        if np.any((pairs < -1) | (pairs >= wall_count)):
            fail("/model/wall_length_walls names a wall that does not exist")
    for group in (state, model, data["control"]):
        for name, values in group.items():
            if values.dtype.kind == "f" and not np.all(np.isfinite(values[~np.isnan(values)] if "break" in name
                                                                   else values)):
                fail(f"{name} holds non-finite values")


def _open(path):
    import h5py  # lazy: h5py takes 0.2 s to import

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
        if version not in READ_VERSIONS:
            raise CheckpointError(f"checkpoint {path} has format version {version}; this mhwarp reads "
                                  f"versions {READ_VERSIONS} (version 4 came with the engine split of 2026-12-15): "
                                  "run the stage again from its scene, or resume with the mhwarp commit that wrote it")
        if not bool(f.attrs.get("complete", False)):
            raise CheckpointError(f"checkpoint {path} is incomplete (its write was interrupted)")
        for group in ("scene", "model", "state", "control", "extra"):
            if group not in f:
                raise CheckpointError(f"checkpoint {path} lacks /{group}: truncated or corrupt")
    except CheckpointError:
        f.close()
        raise
    return f


def read_extra(path):
    """The /extra dict of checkpoint ``path``, read after its checksums are verified (a
    flipped bit is 'corrupt', not a JSON error); refused unless it is a JSON object."""
    path = Path(path)
    f = _open(path)
    try:
        try:
            verify_checksums(f, path)
            extra = json.loads(f["extra"].attrs["json"])
        except CheckpointError:
            raise
        except (OSError, RuntimeError, ValueError, KeyError, TypeError) as error:
            raise CheckpointError(f"checkpoint {path} is corrupt: {error}") from None
    finally:
        f.close()
    if not isinstance(extra, dict):
        raise CheckpointError(f"checkpoint {path} is inconsistent: /extra is not a JSON object")
    return extra


def load(path, simulation_class, device=None, precision=None, half_pairs=None, threads=None):
    """(Simulation, extra dict) restored from ``path``; bitwise the saved state, or with
    ``precision`` the saved state rounded to (or widened into) another precision. The file
    is read into a Simulation.state_dict (an older version's converted to today's), its
    indices and values checked, and handed to ``simulation_class.from_state_dict``."""
    Simulation = simulation_class  # given by Simulation.from_checkpoint: no import back up
    path = Path(path)
    f = _open(path)
    version = int(f.attrs["format_version"])
    try:
        try:
            verify_checksums(f, path)
        except CheckpointError:
            raise
        except (OSError, RuntimeError, ValueError) as error:  # unreadable bytes inside the file
            raise CheckpointError(f"checkpoint {path} is corrupt: {error}") from None
        try:
            g = f["scene"]
            scene = Scene(position=g["position"][()], radius=g["radius"][()], density=g["density"][()],
                          velocity=g["velocity"][()], angular_velocity=g["angular_velocity"][()],
                          angle=g["angle"][()], precision=precision or str(g.attrs["precision"]),
                          gravity=tuple(g["gravity"][()]), local_damping=float(g.attrs["local_damping"]),
                          external_force=g["external_force"][()] if g.attrs["has_external_load"] else None,
                          external_torque=g["external_torque"][()] if g.attrs["has_external_load"] else None)
            scene.contact = ContactLaw.from_dict(json.loads(g.attrs["contact"]))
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
                bg = g["bonds"]
                config = json.loads(bg.attrs["config"])
                scene.bonds = Bonds(pairs=bg["pairs"][()], beta=config["beta"],
                                    hydrate=HydrateState(*config["hydrate"]), thickness=config["thickness"],
                                    calibration=Calibration(*config["calibration"]),
                                    rolling_length=config["rolling_length"], formation=config["formation"],
                                    initial_normal_force=bg["initial_normal_force"][()],
                                    initial_shear_force=bg["initial_shear_force"][()],
                                    rest_length=bg["rest_length"][()] if "rest_length" in bg else None,
                                    thickness_factor=float(config.get("thickness_factor", 1.0)))
            settings = json.loads(f.attrs["settings"])
            state = read_state(f, settings, version, scene.count)
            cell_capacity = state["state"]["cell_capacity"]
            if isinstance(cell_capacity, bool) or not isinstance(cell_capacity, int) or \
                    not 1 <= cell_capacity <= MAX_CELL_CAPACITY:
                raise CheckpointError(f"checkpoint {path}: cell_capacity {cell_capacity} outside "
                                      f"[1, {MAX_CELL_CAPACITY}]")
            check_indices({group: _split(state[group])[0] for group in ("model", "state", "control")}, path,
                          scene.count, len(scene.bonds.pairs) if scene.bonds is not None else 0,
                          scene.walls.count if scene.walls is not None else 0)
            # outputs go next to this checkpoint, wherever it was copied to
            output_dir = None if settings.get("output_dir") is None else path.resolve().parent
            try:
                sim = Simulation.from_state_dict(state, scene, device=device, half_pairs=half_pairs, threads=threads,
                                                 output_dir=output_dir)
            except StateDictError as error:
                raise CheckpointError(f"checkpoint {path} is inconsistent: {error}. Fix: resume it with the mhwarp "
                                      "commit that wrote it, or from an earlier checkpoint of the run") from None
            extra = json.loads(f["extra"].attrs["json"])
            if not isinstance(extra, dict):
                raise CheckpointError(f"checkpoint {path} is inconsistent: /extra is not a JSON object")
        except CheckpointError:
            raise
        except (KeyError, OSError, ValueError, TypeError, RuntimeError, AttributeError, IndexError) as error:
            raise CheckpointError(f"checkpoint {path} is truncated or corrupt: {error}") from None
    finally:
        f.close()
    return sim, extra


def read_state(f, settings, version, particle_count):
    """The Simulation.state_dict that file ``f`` (of format ``version``, its ``settings``
    attribute parsed) holds: each owner's arrays and plain values; an older version's
    entries converted to today's (version 4's status slot; before version 8 the cell
    capacity and the solver's word on the saved wall sums, which were made current before
    saving, as today)."""
    state = {"settings": settings, "step_count": settings.get("step_count"), "writers": settings.get("writers", [])}
    for group in OWNERS:
        arrays = {name: f[group][name][()] for name in f[group]} if group in f else {}
        state[group] = dict(arrays, **settings.get(group, {}))
    if version < 8:
        if "cell_capacity" not in state["state"]:
            state["state"]["cell_capacity"] = settings["cell_capacity"]
        state["solver"].setdefault("wall_force_current", True)
    if version == 4 and len(state["state"].get("status", [])) == STATUS_SLOTS_4:
        state["state"]["status"] = state["state"]["status"][:STATUS_SIZE]  # its retired last slot
    if "neighbor_index" in state["state"]:
        state["state"].setdefault("capacity", int(len(state["state"]["neighbor_index"]) // max(particle_count, 1)))
    return state
