"""TOML scene files for the biaxial pipeline, validated on load against the settings table
(mhwarp.biaxial.settings): an unknown section or key, a wrong type or an impossible value
is refused before any work starts, with the field, what is wrong and the fix. Also makes
the default scene (`mhwarp default`) and the reference tables of docs/scene-file.md
(``python -m mhwarp.biaxial.schema --markdown``)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path


from ..errors import SceneError
from ..physics.bonds import G_MAX
from .config import BiaxialConfig, clip
from .settings import SECTIONS

SECTION_TITLES = {"specimen": "size, grading, generation", "contact": "unbonded contacts, damping, precision",
                  "consolidation": "isotropic consolidation", "bonds": "the hydrate and its bonds",
                  "shear": "the biaxial shear", "run": "stages, seed, outputs"}



# keys of earlier versions: what to do instead
REMOVED = {"consolidation.consolidation_lock_margin": "delete the line: the consolidation now lowers the friction "
           "until the balanced void ratio is on target (consolidation_friction is its first friction)"}

def _toml_value(value):
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, float):
        if 1e-3 <= abs(value) < 1e5 or value == 0.0:
            return repr(value)
        mantissa, exponent = f"{value:.6e}".split("e")
        return f"{float(mantissa)!r}e{int(exponent)}"
    return str(value)


def default_scene_text():
    """The default scene as a commented TOML file: every setting, with unit and meaning
    (a setting that is unset by default is shown commented out)."""
    lines = ["# mhwarp default scene: the biaxial test of the source paper (Sections 3 and 4) at",
             "# S_Hb = 24 % and 1 MPa effective confinement. SI units; every key: docs/scene-file.md."]
    for section, settings in SECTIONS.items():
        lines.append(f"\n[{section}]")
        for s in settings.values():
            unit = f" [{s.unit}]" if s.unit else ""
            comment = f"# {s.meaning.split(';')[0]}{unit}"
            if s.default is None:
                lines.append(f"# {s.name} =  {comment[2:]}; unset: {s.unset}".replace("`", ""))
            else:
                lines.append(f"{s.name} = {_toml_value(s.default)}  {comment}".replace("`", ""))
    return "\n".join(lines) + "\n"


DEFAULT_SCENE = default_scene_text()


def reference_markdown():
    """The reference tables of docs/scene-file.md, one per section."""
    out = []
    for section, settings in SECTIONS.items():
        out.append(f"## `[{section}]`: {SECTION_TITLES[section]}\n")
        out.append("| key | unit | default | range | meaning |")
        out.append("|---|---|---|---|---|")
        for s in settings.values():
            default = f"unset ({s.unset})" if s.default is None else f"`{_toml_value(s.default)}`"
            out.append(f"| `{s.name}` | {s.unit} | {default} | {s.range_text()} | {s.meaning} |")
        out.append("")
    return "\n".join(out)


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
            raise SceneError(clip(section), "is not a section of a biaxial scene",
                             f"use one of [{'], ['.join(SECTIONS)}]")
        if not isinstance(table, dict):
            raise SceneError(section, "is a value, not a section", f"write it as [{section}] with keys under it")
        for key, value in table.items():
            if key not in SECTIONS[section]:
                if f"{section}.{key}" in REMOVED:
                    raise SceneError(f"{section}.{key}", "was removed", REMOVED[f"{section}.{key}"])
                elsewhere = [name for name, keys in SECTIONS.items() if key in keys]
                raise SceneError(f"{section}.{clip(key)}", "is not a known key",
                                 f"move it to [{elsewhere[0]}]" if elsewhere
                                 else f"use one of {', '.join(SECTIONS[section])}")
            values[key] = value
    values.update({k: v for k, v in overrides.items() if v is not None})
    config = BiaxialConfig(**values)
    check_reachable(config)
    return config


MAX_SCENE_BYTES = 64 * 2**20  # a scene is a few kB; a table of a gradation a few MB at most


def load_scene(path=None, **overrides) -> BiaxialConfig:
    """The config of a TOML scene file, or of the embedded default scene when path is None."""
    if path is None:
        return config_from_toml(DEFAULT_SCENE, "default scene", **overrides)
    path = Path(path)
    if not path.exists():
        raise SceneError(str(path), "does not exist", "give the path of a .toml scene file")
    if path.is_dir():
        raise SceneError(str(path), "is a folder", "give the path of a .toml scene file")
    if not path.is_file():  # a FIFO would block the read, a device (/dev/zero) never end it
        raise SceneError(str(path), "is not a regular file (a pipe or a device)", "give the path of a .toml scene "
                         "file; to read a scene from a pipe, write it to a file first")
    try:
        with open(path, "rb") as f:
            data = f.read(MAX_SCENE_BYTES + 1)
        if len(data) > MAX_SCENE_BYTES:
            raise SceneError(str(path), f"is larger than {MAX_SCENE_BYTES // 2**20} MB, not a scene file",
                             "give a TOML scene file (see `mhwarp default`)")
        text = data.decode("utf-8")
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
    mean_r2 = config.grain_sizes()[3]  # of the disks the scene makes (its gradation, when given)
    e = config.target_void_ratio
    solid = config.particle_count * math.pi * mean_r2
    area = solid * (1 + e)
    bonds = 3 * config.particle_count
    maximum = (1 + e) / (e * area) * bonds * mean_r2 * G_MAX
    if config.bonding_saturation > maximum:
        raise SceneError("bonds.bonding_saturation", f"S_Hb = {config.bonding_saturation} needs beta > 2: even six "
                         f"bonds per disk reach only S_Hb = {maximum:.3f} at void ratio {e}",
                         f"give S_Hb below {maximum:.3f}")


if __name__ == "__main__":
    import sys
    print(reference_markdown() if "--markdown" in sys.argv else DEFAULT_SCENE, end="")
