"""TOML scene files for the biaxial pipeline, validated on load: an unknown section or
key, a wrong type or an impossible value is refused before any work starts, with the
field, the expected type and unit, and the fix."""

from __future__ import annotations

import dataclasses
import math
import tomllib
from pathlib import Path

import numpy as np

from .biaxial import BiaxialConfig
from .bonds import G_MAX
from .errors import SceneError

# section -> {key: unit}
SECTIONS = {
    "specimen": {"particle_count": "disks", "diameter_min": "m", "diameter_max": "m", "gradation": "[[m, fraction]]",
                 "grain_density": "kg/m^3", "aspect_ratio": "height/width", "target_void_ratio": "planar void ratio",
                 "void_ratio_tolerance": "planar void ratio", "layers": "layers", "under_compaction": "fraction",
                 "generation_void_ratio": "planar void ratio", "generation_strain_rate": "1/s",
                 "generation_stress": "Pa", "generation_stress_height": "m",
                 "generation_dt_fraction": "of dt_crit",
                 "generation_local_damping": "Cundall alpha", "generation_friction": "coefficient",
                 "generation_max_steps": "steps", "generation_relax_steps": "steps"},
    "contact": {"normal_stiffness": "N/m", "shear_stiffness": "N/m", "friction": "coefficient",
                "local_damping": "Cundall alpha", "precision": "'mixed', 'float32' or 'float64'"},
    "consolidation": {"confining_stress": "Pa", "consolidation_friction": "coefficient",
                      "consolidation_lock_margin": "planar void ratio", "consolidation_attempts": "attempts",
                      "consolidation_dt_fraction": "of dt_crit", "consolidation_local_damping": "Cundall alpha",
                      "stress_tolerance": "relative",
                      "unbalanced_force_tolerance": "ratio", "consolidation_max_steps": "steps"},
    "bonds": {"bonding_saturation": "S_Hb fraction", "pore_filling_saturation": "S_Hp fraction",
              "pore_pressure": "Pa", "temperature": "degC", "hydrate_density": "kg/m^3",
              "rolling_length": "'width' or 'common_radius'", "bond_gap_tolerance": "m",
              "bond_formation": "'parallel' or 'takeover'"},
    "shear": {"strain_rate": "1/s", "shear_ramp_strain": "strain", "final_axial_strain": "strain",
              "shear_dt_fraction": "of dt_crit",
              "shear_local_damping": "Cundall alpha",
              "max_inertial_number": "inertial number", "record_every_strain": "strain",
              "checkpoint_every_strain": "strain", "frame_every_strain": "strain"},
    "run": {"seed": "integer", "output_vtk": "true or false"},
}

DEFAULT_SCENE = """\
# mhwarp default scene: the biaxial test of the source paper (Sections 3 and 4) at
# S_Hb = 24 % and 1 MPa effective confinement. SI units; every key: docs/scene-file.md.
[specimen]
particle_count = 6000          # disks
diameter_min = 0.006           # m (docs/physics.md: diameters 6-9 mm)
diameter_max = 0.009           # m
grain_density = 2650.0         # kg/m^3
aspect_ratio = 2.0             # height / width (40 x 80 cm)
target_void_ratio = 0.21       # planar void ratio after consolidation
layers = 5                     # multi-layer under-compaction

[contact]
normal_stiffness = 3.0e8       # N/m (K'_n)
shear_stiffness = 2.0e8        # N/m (K'_s)
friction = 0.5
local_damping = 0.7            # Cundall alpha, quasi-static stages
precision = "mixed"            # float64 positions, float32 forces

[consolidation]
confining_stress = 1.0e6       # Pa

[bonds]
bonding_saturation = 0.24      # S_Hb
pore_filling_saturation = 0.26 # S_Hp
pore_pressure = 8.0e6          # Pa
temperature = 5.0              # degC
hydrate_density = 900.0        # kg/m^3

[shear]
strain_rate = 0.05             # 1/s (docs/numerics.md: how it was chosen)
final_axial_strain = 0.15

[run]
seed = 20261214
"""

_TYPES = {f.name: f.type for f in dataclasses.fields(BiaxialConfig)}


def _check_type(section, key, value):
    expected = _TYPES[key]
    unit = SECTIONS[section][key]
    where = f"{section}.{key}"
    if expected in ("int", int):
        if not isinstance(value, int) or isinstance(value, bool):
            raise SceneError(where, f"{value!r} is not an integer", f"give an integer ({unit})")
    elif expected in ("float", float, "float | None"):
        if not isinstance(value, (int, float)) or isinstance(value, bool):
            raise SceneError(where, f"{value!r} is not a number", f"give a number in {unit}")
        if not math.isfinite(value):
            raise SceneError(where, f"{value!r} is not finite", f"give a finite number in {unit}")
        return float(value)
    elif expected in ("bool", bool):
        if not isinstance(value, bool):
            raise SceneError(where, f"{value!r} is not true/false", "write true or false")
    elif expected in ("str", str):
        if not isinstance(value, str):
            raise SceneError(where, f"{value!r} is not a string", f"give {unit}")
    elif key == "gradation":
        if not isinstance(value, list):
            raise SceneError(where, f"{value!r} is not a table", "give [[diameter_m, fraction_finer], ...]")
    return value


def config_from_toml(text: str, source="scene", **overrides) -> BiaxialConfig:
    """Parse and validate a TOML scene; ``overrides`` replace fields after parsing."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as error:
        raise SceneError(source, f"is not valid TOML ({error})", "fix the syntax at the position given") from None
    except RecursionError:
        raise SceneError(source, "nests tables or arrays too deeply to read",
                         "a scene file has flat [section] tables of keys") from None
    values = {}
    for section, table in data.items():
        if section not in SECTIONS:
            raise SceneError(section, "is not a section of a biaxial scene",
                             f"use one of [{'], ['.join(SECTIONS)}]")
        if not isinstance(table, dict):
            raise SceneError(section, "is a value, not a section", f"write it as [{section}] with keys under it")
        for key, value in table.items():
            if key not in SECTIONS[section]:
                raise SceneError(f"{section}.{key}", "is not a known key",
                                 f"use one of {', '.join(SECTIONS[section])}")
            values[key] = _check_type(section, key, value)
    values.update({k: v for k, v in overrides.items() if v is not None})
    try:
        config = BiaxialConfig(**values)
    except SceneError as error:
        section = next((name for name, keys in SECTIONS.items() if error.field in keys), None)
        if section is None:
            raise
        message = str(error).split(": ", 1)[1]
        raise SceneError(f"{section}.{error.field}", *message.split(". Fix: ", 1)) from None
    check_reachable(config)
    return config


def load_scene(path=None, **overrides) -> BiaxialConfig:
    """The config of a TOML scene file, or of the embedded default scene when path is None."""
    if path is None:
        return config_from_toml(DEFAULT_SCENE, "default scene", **overrides)
    path = Path(path)
    if not path.exists():
        raise SceneError(str(path), "does not exist", "give the path of a .toml scene file")
    if path.is_dir():
        raise SceneError(str(path), "is a folder", "give the path of a .toml scene file")
    try:
        text = path.read_text(encoding="utf-8")
    except (UnicodeDecodeError, OSError) as error:
        raise SceneError(str(path), f"cannot be read as UTF-8 text ({type(error).__name__})",
                         "give a TOML scene file (see `mhwarp default`)") from None
    if not text.strip():
        raise SceneError(str(path), "is empty", "write at least one [section] with its keys, or leave the scene "
                         "out to run the default scene")
    return config_from_toml(text, str(path), **overrides)


def check_reachable(config: BiaxialConfig):
    """Refuse a bonding saturation that beta <= 2 cannot reach even if every disk had six
    bonded contacts (the exact check runs again at bonding)."""
    if config.bonding_saturation == 0.0:
        return
    d = np.linspace(config.diameter_min, config.diameter_max, 64)
    mean_r2 = float(np.mean((d / 2) ** 2))
    e = config.target_void_ratio
    solid = config.particle_count * math.pi * mean_r2
    area = solid * (1 + e)
    bonds = 3 * config.particle_count
    maximum = (1 + e) / (e * area) * bonds * mean_r2 * G_MAX
    if config.bonding_saturation > maximum:
        raise SceneError("bonds.bonding_saturation", f"S_Hb = {config.bonding_saturation} needs beta > 2: even six "
                         f"bonds per disk reach only S_Hb = {maximum:.3f} at void ratio {e}",
                         f"give S_Hb below {maximum:.3f}")
