"""The HDF5 results file of a run (``run.h5`` of a Simulation, ``results.h5`` of the
biaxial pipeline), an H5MD 1.1 file; h5py is imported only when one is written or read.

Layout (H5MD 1.1, https://www.nongnu.org/h5md/h5md.html; non-H5MD groups are allowed by it):

    /                       format = "mhwarp-results", format_version = 2, status
    /h5md                   version = [1, 1]
         author             name (the user, from $MHWARP_AUTHOR, else the login name)
         creator            name = "mhwarp", version
    /particles/all          the disks, when the caller gives snapshots of them
         box                dimension = 2, boundary = ["none", "none"] (walls, not periodic)
             edges          {step, time, value [T, 2]}: width and height of the wall box [m]
         position           {step, time, value [T, N, 2]} [m]
         velocity           {step, time, value [T, N, 2]} [m/s]
         angle              {step, time, value [T, N]} [rad]
         angular_velocity   {step, time, value [T, N]} [rad/s]
         radius, mass       [N] time-independent [m], [kg/m]
    /observables/<name>     {step, time, value [T, ...]}, ``unit`` on value and time
    /connectivity/bonds     [B, 2] disk indices of the bonds (particles_group: /particles/all)
    /parameters             the resolved scene and run settings: attributes, ``json``, and
                            one scalar dataset per setting with its ``unit``
    /provenance             mhwarp, Warp, numpy, h5py and Python versions, git commit, date,
                            command line, host, device, seed
    /breaks                 one row per broken bond in the order they broke: bond, i, j,
                            step, time [s], x, y [m] (where it broke), mode (and axial_strain
                            in a biaxial run); mode_names, units

All step and time datasets of /particles/all are one pair, hard-linked. The file is
built under a temporary name and renamed on each flush, so a crash leaves the last
flushed version intact.
"""

from __future__ import annotations

import csv
import datetime
import getpass
import json
import os
import platform
import shlex
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import warp as wp

from ..kernels import BREAK_MODE_NAMES
from ..physics.laws import contact_parameter_units
from ..version import __version__
from .files import atomic_file
from .measures import broken_in_order

FORMAT_VERSION = 2
H5MD_VERSION = (1, 1)
PARTICLE_UNITS = {"position": "m", "velocity": "m/s", "angle": "rad", "angular_velocity": "rad/s"}
# units of the parameters of a plain Simulation (a biaxial run takes them from its settings table)
PARAMETER_UNITS = {"dt": "s", "critical_dt": "s", "skin": "m", "radius_min": "m", "radius_max": "m",
                   "density": "kg/m^3", **contact_parameter_units(), "local_damping": "1", "gravity": "m/s^2",
                   "wall_stiffness": "N/m", "particle_count": "disks", "wall_count": "walls", "bond_count": "bonds",
                   "bond_beta": "1", "bond_thickness_factor": "1", "hydrate_pore_pressure": "Pa",
                   "hydrate_temperature": "degC",
                   "hydrate_density": "kg/m^3", "hydrate_young_modulus": "Pa", "hydrate_compressive_strength": "Pa",
                   "hydrate_tensile_strength": "Pa"}

_GIT = None


def git_commit():
    """(commit, dirty) of the git checkout mhwarp runs from, or ('unknown', None)."""
    global _GIT
    if _GIT is None:
        here = Path(__file__).resolve().parent
        try:
            commit = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True,
                                    timeout=5)
            status = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                                    capture_output=True, text=True, timeout=5)
            ok = commit.returncode == 0 and status.returncode == 0
            _GIT = (commit.stdout.strip(), bool(status.stdout.strip())) if ok else ("unknown", None)
        except (OSError, subprocess.SubprocessError):
            _GIT = ("unknown", None)
    return _GIT


def author_name():
    name = os.environ.get("MHWARP_AUTHOR")
    if name:
        return name
    try:
        return getpass.getuser()
    except (KeyError, OSError):
        return "unknown"


def provenance(device=None, seed=None, **extra):
    """Where a file comes from: versions, git commit, date (UTC), command line, host,
    device, seed, and ``extra``."""
    import h5py  # lazy: h5py takes 0.2 s to import

    commit, dirty = git_commit()
    record = {"mhwarp": __version__, "git_commit": commit, "git_dirty": "unknown" if dirty is None else dirty,
              "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
              "command_line": shlex.join(sys.argv), "python": platform.python_version(),
              "warp": wp.config.version, "numpy": np.__version__, "h5py": h5py.__version__,
              "host": platform.node(), "device": device, "seed": seed}
    record.update(extra)
    return record


def box_edges(normal, position):
    """(width, height) of a box of four walls with normals +x, -x, +y, -y (wall w is the
    line {x: n.x = position}), or None for other walls."""
    normal = np.asarray(normal, dtype=np.float64).reshape(-1, 2)
    sides = {}
    for n, c in zip(normal, np.asarray(position, dtype=np.float64)):
        for key, axis in (((1, 0), "x0"), ((-1, 0), "x1"), ((0, 1), "y0"), ((0, -1), "y1")):
            if np.allclose(n, key):
                sides[axis] = c if axis.endswith("0") else -c
    if len(sides) != 4 or len(normal) != 4:
        return None
    return np.array([sides["x1"] - sides["x0"], sides["y1"] - sides["y0"]])


def snapshot(sim):
    """The disks, bonds and box of ``sim`` now, for Results.set_particles and set_breaks."""
    state = sim.state()
    frame = {"step": int(sim.step_count), "time": float(sim.time), "position": state.position,
             "velocity": state.velocity, "angle": state.angle, "angular_velocity": state.angular_velocity}
    if sim.model.wall_count:
        edges = box_edges(sim.scene.walls.normal, sim.wall_state().position)
        if edges is not None:
            frame["edges"] = edges
    return SimpleNamespace(frame=frame, bonds=sim.bond_state() if sim.model.bond_count else None,
                           radius=np.asarray(sim.scene.radius), mass=np.asarray(sim.scene.mass))


def strain_at_steps(steps, records, start_step):
    """The axial strain at ``steps`` (NaN where < 0: intact bonds), interpolated in the
    records of a biaxial shear (``step``, ``axial_strain``) that started at ``start_step``
    (strain 0; 0 before it)."""
    record_steps = np.concatenate([[start_step], np.asarray(records.get("step", []), dtype=np.float64)])
    record_strain = np.concatenate([[0.0], np.asarray(records.get("axial_strain", []), dtype=np.float64)])
    steps = np.asarray(steps)
    return np.where(steps < 0, np.nan, np.interp(steps, record_steps, record_strain))


def read_particle_frame(path, index=0):
    """Frame ``index`` of /particles/all of a results file (dict as in snapshot().frame),
    or None when the file or the frame is missing."""
    import h5py  # lazy: h5py takes 0.2 s to import

    try:
        with h5py.File(path, "r") as f:
            group = f.get("particles/all")
            if group is None or "position" not in group or len(group["position/step"]) <= index:
                return None
            frame = {"step": int(group["position/step"][index]), "time": float(group["position/time"][index])}
            for name in PARTICLE_UNITS:
                if name in group:
                    frame[name] = group[name]["value"][index]
            edges = group.get("box/edges")
            if isinstance(edges, h5py.Group) and len(edges["value"]) > index:
                frame["edges"] = edges["value"][index]  # kept on resume (a frame without it drops the box)
            return frame
    except OSError:
        return None


def _fixed_string(text):
    return np.bytes_(str(text).encode())


class Results:
    """The H5MD results file of a run (see the module's description).

    ``parameters``: the resolved scene and settings (``units``: name -> unit);
    ``provenance``: as made by provenance(). Records are added with ``record``, the disks
    with ``set_particles``, the bonds with ``set_breaks``; ``flush`` writes the file.
    """

    def __init__(self, path, parameters: dict, provenance: dict, resume=False, units=None, author=None):
        self.path = Path(path)
        self.parameters = parameters
        self.provenance = provenance
        self.units = dict(PARAMETER_UNITS, **(units or {}))
        self.author = author or author_name()
        self.series: dict[str, dict] = {}
        self.breaks = None
        self.break_strain = None
        self.particles = None
        self.status = "running"
        if resume and self.path.exists():
            self.series = read_series(self.path)

    def record(self, name, step, time, value, unit):
        entry = self.series.setdefault(name, {"step": [], "time": [], "value": [], "unit": unit})
        entry["step"].append(int(step))
        entry["time"].append(float(time))
        entry["value"].append(np.asarray(value, dtype=np.float64))

    def set_breaks(self, bonds, break_strain=None):
        """The bonds (pairs, intact, break_step, break_time, break_position, break_mode);
        ``break_strain``: the axial strain at each bond's break (B,), or None."""
        self.breaks = bonds
        self.break_strain = break_strain

    def set_particles(self, frames, radius, mass=None):
        """Snapshots of the disks: dicts with step, time, position, velocity, angle,
        angular_velocity and optionally edges (width, height of the box), in step order."""
        self.particles = {"frames": [f for f in frames if f is not None], "radius": radius, "mass": mass}

    def flush(self, status=None):
        import h5py  # lazy: h5py takes 0.2 s to import

        if status is not None:
            self.status = status
        with atomic_file(self.path) as tmp:
            with h5py.File(tmp, "w") as f:
                f.attrs["format"] = "mhwarp-results"
                f.attrs["format_version"] = FORMAT_VERSION
                f.attrs["status"] = self.status
                h5md = f.create_group("h5md")
                h5md.attrs["version"] = np.array(H5MD_VERSION, dtype=np.int32)
                h5md.create_group("author").attrs["name"] = _fixed_string(self.author)
                creator = h5md.create_group("creator")
                creator.attrs["name"] = _fixed_string("mhwarp")
                creator.attrs["version"] = _fixed_string(__version__)
                self._write_parameters(f)
                prov = f.create_group("provenance")
                for key, value in self.provenance.items():
                    prov.attrs[key] = str(value)
                if self.particles and self.particles["frames"]:
                    self._write_particles(f)
                obs = f.create_group("observables")
                for name, entry in self.series.items():
                    g = obs.create_group(name)
                    g.create_dataset("step", data=np.asarray(entry["step"], dtype=np.int64))
                    g.create_dataset("time", data=np.asarray(entry["time"]))
                    g.create_dataset("value", data=np.asarray(entry["value"]))
                    g["value"].attrs["unit"] = entry["unit"]
                    g["time"].attrs["unit"] = "s"
                if self.breaks is not None:
                    self._write_breaks(f)
        if self.series:
            write_csv(self.series, self.path.with_suffix(".csv"))

    def _write_parameters(self, f):
        params = f.create_group("parameters")
        params.attrs["json"] = json.dumps(self.parameters, default=_json_default)
        params.attrs["units"] = json.dumps({k: self.units[k] for k in self.parameters if k in self.units})
        for key, value in self.parameters.items():
            if isinstance(value, (int, float, str, bool)):
                params.attrs[key] = value
            if isinstance(value, (bool, int, float, np.integer, np.floating)) and key not in params:
                d = params.create_dataset(key, data=value)
                if key in self.units:
                    d.attrs["unit"] = self.units[key]

    def _write_particles(self, f):
        frames = self.particles["frames"]
        group = f.create_group("particles/all")
        box = group.create_group("box")
        box.attrs["dimension"] = np.int32(2)
        box.attrs["boundary"] = np.array([b"none", b"none"], dtype="S4")
        position = group.create_group("position")
        step = position.create_dataset("step", data=np.array([fr["step"] for fr in frames], dtype=np.int64))
        time = position.create_dataset("time", data=np.array([fr["time"] for fr in frames], dtype=np.float64))
        time.attrs["unit"] = "s"
        elements = {name: box if name == "edges" else group for name in (*PARTICLE_UNITS, "edges")}
        for name, parent in elements.items():
            if not all(name in fr for fr in frames):
                continue
            g = position if name == "position" else parent.create_group(name)
            if name != "position":
                g["step"], g["time"] = step, time  # hard links: one time axis for the group
            g.create_dataset("value", data=np.stack([np.asarray(fr[name]) for fr in frames]))
            g["value"].attrs["unit"] = PARTICLE_UNITS.get(name, "m")
        group.create_dataset("radius", data=np.asarray(self.particles["radius"], dtype=np.float64)).attrs["unit"] = "m"
        if self.particles["mass"] is not None:
            group.create_dataset("mass", data=np.asarray(self.particles["mass"], dtype=np.float64)).attrs["unit"] = \
                "kg/m"

    def _write_breaks(self, f):
        b = self.breaks
        if "particles/all" in f and len(b.pairs):
            bonds = f.create_group("connectivity").create_dataset("bonds", data=np.asarray(b.pairs, dtype=np.int64))
            bonds.attrs["particles_group"] = f["particles/all"].ref
        order = broken_in_order(b)
        fields = [("bond", "i8"), ("i", "i8"), ("j", "i8"), ("step", "i8"), ("time", "f8"), ("x", "f8"),
                  ("y", "f8"), ("mode", "i4")]
        if self.break_strain is not None:
            fields.append(("axial_strain", "f8"))
        table = np.zeros(len(order), dtype=fields)
        table["bond"] = order
        table["i"], table["j"] = b.pairs[order, 0], b.pairs[order, 1]
        table["step"] = b.break_step[order]
        table["time"] = b.break_time[order]
        table["x"], table["y"] = b.break_position[order, 0], b.break_position[order, 1]
        table["mode"] = b.break_mode[order]
        if self.break_strain is not None:
            table["axial_strain"] = np.asarray(self.break_strain)[order]
        d = f.create_dataset("breaks", data=table)
        d.attrs["mode_names"] = json.dumps(dict(enumerate(BREAK_MODE_NAMES)))
        d.attrs["units"] = "time s, x m, y m" + (", axial_strain 1" if self.break_strain is not None else "")


def write_csv(series, path):
    """The records (``series``: name -> {step, time, value, unit}, as Results keeps them) as
    CSV: a header row of "name [unit]", then one row per recorded step, in step order:
    ``step``, ``time [s]``, the strains and stresses, then every other observable in
    alphabetical order (a vector one column per component, ``name_0`` ...); an observable
    not recorded at a step is left empty there."""
    steps = sorted({int(s) for entry in series.values() for s in entry["step"]})
    row_of = {step: k for k, step in enumerate(steps)}
    times = np.full(len(steps), np.nan)
    columns, header = [], ["step", "time [s]"]
    first = ("axial_strain", "lateral_strain", "volumetric_strain", "sigma1", "sigma3", "q", "p")
    names = [n for n in first if n in series] + sorted(n for n in series if n not in first)
    for name in names:
        entry = series[name]
        values = np.asarray(entry["value"], dtype=np.float64)
        values = values.reshape(len(values), -1)
        rows = [row_of[int(s)] for s in entry["step"]]
        times[rows] = entry["time"]
        for component in range(values.shape[1]):
            column = np.full(len(steps), np.nan)
            column[rows] = values[:, component]
            columns.append(column)
            header.append(f"{name if values.shape[1] == 1 else f'{name}_{component}'} [{entry['unit']}]")
    with atomic_file(path) as tmp:
        with open(tmp, "w", newline="") as f:
            writer = csv.writer(f)
            writer.writerow(header)
            for k, step in enumerate(steps):
                writer.writerow([step, repr(float(times[k]))]
                                + ["" if np.isnan(c[k]) else repr(float(c[k])) for c in columns])
    return path


def export_csv(results_path, csv_path=None):
    """The records of a results file (results.h5, run.h5) as CSV beside it (or at
    ``csv_path``): for files written before mhwarp wrote the CSV itself."""
    results_path = Path(results_path)
    return write_csv(read_series(results_path), Path(csv_path) if csv_path else results_path.with_suffix(".csv"))


def read_series(path):
    """The observables of a results file, as Results keeps them."""
    import h5py  # lazy: h5py takes 0.2 s to import

    series = {}
    with h5py.File(path, "r") as f:
        for name, g in f.get("observables", {}).items():
            series[name] = {"step": g["step"][()].tolist(), "time": g["time"][()].tolist(),
                            "value": list(g["value"][()]), "unit": g["value"].attrs["unit"]}
    return series


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, (np.integer, np.floating, np.bool_)):
        return value.item()
    return str(value)
