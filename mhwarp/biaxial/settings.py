"""Every setting of a biaxial scene, declared once: section, type, default, unit, range and
meaning. From this table come the BiaxialConfig dataclass and its range checks
(config.py), the TOML reader and `mhwarp default` (schema.py), and the reference tables of
docs/scene-file.md (``python -m mhwarp.biaxial.schema --markdown``)."""

from __future__ import annotations

from dataclasses import dataclass, fields

from ..physics.bonds import THICKNESS_FACTOR_RANGE
from ..physics.laws import contact_settings


@dataclass(frozen=True)
class Setting:
    name: str
    section: str
    kind: str            # 'int', 'float', 'str', 'bool', 'table', 'list'
    default: object
    unit: str
    meaning: str
    low: float | None = None       # inclusive unless low_open
    high: float | None = None      # inclusive unless high_open
    low_open: bool = False
    high_open: bool = False
    choices: tuple | None = None
    optional: bool = False         # None allowed (left out of a TOML file)
    unset: str = ""                # what None means, for the reference
    low_reason: str = ""           # why values below the range are refused
    high_reason: str = ""          # why values above it are refused

    def range_text(self):
        if self.choices is not None:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        if self.low is None and self.high is None:
            return ""
        left = "(" if self.low_open else "["
        right = ")" if self.high_open else "]"
        low = "-inf" if self.low is None else f"{self.low:g}"
        high = "inf" if self.high is None else f"{self.high:g}"
        return f"{left}{low}, {high}{right}"


def S(name, section, kind, default, unit, meaning, **limits):
    return Setting(name, section, kind, default, unit, meaning, **limits)


SETTING_FIELDS = {f.name for f in fields(Setting)}


DT = dict(low=0.0, high=1.0, low_open=True)
ALPHA = dict(low=0.0, high=1.0, high_open=True)
STRAIN_STEP = dict(low=0.0, high=0.5, low_open=True)
DT = dict(DT, high_reason="above 1 of the critical step (the highest mode of a disk with six neighbours, rotation "
          "included) the step is unstable")
# the [contact] keys of the contact law, from its sub-models (mhwarp.physics.laws), with
# what they mean in a biaxial test
CONTACT_SETTINGS = contact_settings()
BIAXIAL_NOTES = {"friction": " of the shear stage (the consolidation ends with it, and starts from it unless "
                             "`consolidation_friction` is set)"}
for _c in CONTACT_SETTINGS:
    _c["meaning"] += BIAXIAL_NOTES.get(_c["name"], "") + (", also the walls' stiffness" if _c["wall"] == "stiffness"
                                                           else "")
# the keys of the contact law (a batch's members share them)
CONTACT_LAW_KEYS = tuple(c["name"] for c in CONTACT_SETTINGS)
VOID = dict(low_reason="below 0.1027, the void ratio of a hexagonal disk packing",
            high_reason="looser than any jammed disk packing (random loose packing: about 0.30)")

SETTINGS = (
    # [specimen]
    S("particle_count", "specimen", "int", 6000, "disks", "number of disks (at most 120,000,000 and what the "
      "memory holds: `mhwarp run` checks)", low=10),
    S("diameter_min", "specimen", "float", 0.006, "m", "smallest diameter of the uniform grading",
      low=0.0, high=1.0, low_open=True),
    S("diameter_max", "specimen", "float", 0.009, "m", "largest diameter of the uniform grading (at least "
      "`diameter_min`)", low=0.0, high=1.0, low_open=True),
    S("gradation", "specimen", "table", None, "[[m, fraction]]", "grading curve: rows `[diameter, cumulative "
      "fraction finer by solid area]`, diameters increasing, fractions ending at 1", optional=True,
      unset="uniform in [`diameter_min`, `diameter_max`]"),
    S("grain_density", "specimen", "float", 2650.0, "kg/m^3", "grain density `rho_s`", low=1.0, high=1.0e5),
    S("aspect_ratio", "specimen", "float", 2.0, "height/width", "specimen height over width (40 x 80 cm by "
      "default)", low=0.0, high=100.0, low_open=True),
    S("target_void_ratio", "specimen", "float", 0.21, "planar void ratio", "void ratio the consolidation brings "
      "the specimen to", low=0.1027, high=0.4, **VOID),
    S("void_ratio_tolerance", "specimen", "float", 0.01, "planar void ratio", "a consolidated specimen further "
      "than this from the target gives a warning; the closed loop aims at a quarter of it", low=0.0, high=0.1,
      low_open=True),
    S("layers", "specimen", "int", 5, "layers", "layers of the multi-layer under-compaction", low=1, high=1000),
    S("under_compaction", "specimen", "float", 0.1, "fraction", "the bottom layer's target void ratio is looser "
      "by this fraction, falling linearly to 0 at the top layer", low=0.0, high=0.5),
    S("generation_void_ratio", "specimen", "float", 0.225, "planar void ratio", "target void ratio of the layers "
      "(the consolidation densifies a little more); also sets the specimen width", low=0.1027, high=0.4, **VOID),
    S("generation_strain_rate", "specimen", "float", 7.5, "1/s", "speed limit of the pushing top wall per metre "
      "of loose layer height", low=0.0, high=1.0e3, low_open=True),
    S("generation_stress", "specimen", "float", 5.0e5, "Pa", "the most the top wall pushes a layer with, up to "
      "`generation_stress_height`", low=0.0, high=1.0e9, low_open=True),
    S("generation_stress_height", "specimen", "float", 0.3, "m", "loose layer height above which the pushing "
      "stress grows in proportion to the height", low=0.0, high=1.0e3, low_open=True),
    S("generation_dt_fraction", "specimen", "float", 0.8, "of dt_crit", "time step while generating", **DT),
    S("generation_local_damping", "specimen", "float", None, "Cundall alpha", "local damping while compacting",
      optional=True, unset="0.7 for layers up to 1 m loose height, 0.3 above", **ALPHA),
    S("generation_friction", "specimen", "float", 0.2, "coefficient", "disk-disk friction while the layers are "
      "compacted", low=0.0, high=10.0),
    S("generation_max_steps", "specimen", "int", 200_000, "steps", "most steps to compact one layer", low=1,
      high=1e12),
    S("generation_relax_steps", "specimen", "int", 2000, "steps", "steps after each layer with the top wall "
      "stopped", low=0, high=1e12),
    # [contact]: the contact law's keys, declared by its sub-models (CONTACT_SETTINGS)
    *(S(section="contact", **{k: v for k, v in c.items() if k in SETTING_FIELDS}) for c in CONTACT_SETTINGS),
    S("local_damping", "contact", "float", 0.7, "Cundall alpha", "local damping of the consolidation, kept while "
      "shearing unless `shear.shear_local_damping` is set", **ALPHA),
    S("precision", "contact", "str", "mixed", "", "`mixed`: float64 positions of disks, walls and bond rest "
      "lengths, float32 forces and the rest of the state; the others: everything in that type",
      choices=("mixed", "float32", "float64")),
    # [consolidation]
    S("confining_stress", "consolidation", "float", 1.0e6, "Pa", "isotropic stress of the consolidation, and "
      "lateral stress held while shearing", low=0.0, high=1.0e9, low_open=True),
    S("consolidation_friction", "consolidation", "float", None, "coefficient", "friction of the first balance of "
      "the consolidation; lowered from there toward the target void ratio (raised when a start again needs more)",
      optional=True, unset="`contact.friction`", low=0.0, high=10.0),
    S("consolidation_attempts", "consolidation", "int", 4, "starts", "most starts from the generated specimen "
      "(a start again follows a level that ended denser than the target)", low=1, high=100),
    S("consolidation_dt_fraction", "consolidation", "float", 0.8, "of dt_crit", "time step while consolidating",
      **DT),
    S("consolidation_local_damping", "consolidation", "float", None, "Cundall alpha", "local damping while "
      "consolidating", optional=True, unset="`contact.local_damping`, at most 0.3 for specimens over 2 m tall",
      **ALPHA),
    S("stress_tolerance", "consolidation", "float", 0.01, "relative", "largest relative error of the wall "
      "stresses to count as consolidated", low=0.0, high=0.5, low_open=True),
    S("unbalanced_force_tolerance", "consolidation", "float", 0.01, "ratio", "largest unbalanced-force ratio "
      "(mean resultant force on the disks over the mean contact force) to count as balanced; also the threshold "
      "of the shear stage's quasi-static warning", low=0.0, high=1.0, low_open=True),
    S("consolidation_max_steps", "consolidation", "int", 300_000, "steps", "most steps of the consolidation, all "
      "starts together", low=1, high=1e12),
    # [bonds]
    S("bonding_saturation", "bonds", "float", 0.24, "S_Hb fraction", "bonding hydrate saturation `S_Hb`; 0 gives "
      "an unbonded specimen; one `beta` for the specimen follows from it", low=0.0, high=1.0, high_open=True),
    S("pore_filling_saturation", "bonds", "float", 0.26, "S_Hp fraction", "pore-filling saturation `S_Hp`: bonds "
      "nothing, reported (`S_Hb + S_Hp < 1`)", low=0.0, high=1.0, high_open=True),
    S("pore_pressure", "bonds", "float", 8.0e6, "Pa", "pore (back) pressure `p_c` on the bonds, in the hydrate "
      "regressions", low=0.0, high=1.0e9, low_open=True),
    S("temperature", "bonds", "float", 5.0, "degC", "temperature `T` of the deposit", low=-273.15, high=1.0e3),
    S("hydrate_density", "bonds", "float", 900.0, "kg/m^3", "MH density `rho`", low=0.0, high=1.0e5,
      low_open=True),
    S("rolling_length", "bonds", "str", "width", "", "length `ell` of the bonds' rolling strength `R_rb`: the "
      "bond width `B` or the common radius `Rbar`", choices=("width", "common_radius")),
    S("bond_thickness_factor", "bonds", "float", 1.0, "1", "the bond thickness `t` as a multiple of `A_b / B` "
      "(the mean thickness of the bond area); the bond stiffnesses `K_n = B E / t` scale with its inverse",
      low=THICKNESS_FACTOR_RANGE[0], high=THICKNESS_FACTOR_RANGE[1],
      low_reason="below 0.01 the bonds are over 100 times stiffer than at `t = A_b / B` (the stable step ~ sqrt(f))",
      high_reason="above 100 the bonds carry next to nothing"),
    S("bond_gap_tolerance", "bonds", "float", 0.0, "m", "pairs whose gap is at most this are bonded too (0: the "
      "touching contacts only; at most half the smallest diameter)", low=0.0, high=1.0),
    S("bond_formation", "bonds", "str", "parallel", "", "`parallel`: stress-free bonds acting beside their "
      "contacts; `takeover`: the bond replaces the contact, starting at its forces",
      choices=("parallel", "takeover")),
    # [shear]
    S("strain_rate", "shear", "float", 0.05, "1/s", "axial strain rate of the top and bottom walls once at speed "
      "(how it was chosen: numerics.md)", low=0.0, high=1.0e3, low_open=True),
    S("shear_ramp_strain", "shear", "float", 0.002, "strain", "axial strain over which the driven walls reach "
      "their speed along a smoothstep, below `final_axial_strain`", low=0.0, high=0.5),
    S("final_axial_strain", "shear", "float", 0.15, "strain", "axial strain at which the shear stops",
      **STRAIN_STEP),
    S("shear_dt_fraction", "shear", "float", 0.8, "of dt_crit", "time step while shearing", **DT),
    S("shear_local_damping", "shear", "float", None, "Cundall alpha", "local damping while shearing",
      optional=True, unset="as consolidated", **ALPHA),
    S("max_inertial_number", "shear", "float", 1.0e-3, "inertial number", "a strain rate whose inertial number "
      "`rate * mean diameter * sqrt(rho_s / sigma3)` is above this is refused", low=0.0, high=1.0,
      low_open=True),
    S("record_every_strain", "shear", "float", 0.001, "strain", "axial strain between records of the "
      "observables, below the final strain", **STRAIN_STEP),
    S("checkpoint_every_strain", "shear", "float", 0.01, "strain", "axial strain between shear checkpoints (and "
      "rewrites of `results.h5`); at or above the final strain, none but the stage's own at its end", **STRAIN_STEP),
    S("frame_every_strain", "shear", "float", 0.005, "strain", "axial strain between VTK frames; at or above "
      "the final strain, none but the stage's own at its end", **STRAIN_STEP),
    # [run]
    S("stages", "run", "list", ["generate", "consolidate", "bond", "shear"], "", "the loading stages to run, in "
      "order (mhwarp.biaxial.stages), each after the stages it needs: a prefix of generate, consolidate, bond, "
      "shear, one without `bond` (an unbonded shear), or one with a stage of one's own where its needs allow"),
    S("seed", "run", "int", 20261214, "integer", "seed of the random diameters and the jitter of the loose "
      "layers: the same seed gives the same specimen", low=0, high=2**63 - 1),
    S("seeds", "run", "int", 1, "specimens", "replicate specimens of `mhwarp campaign` per (S_Hb, sigma3), of "
      "seeds `seed`, `seed` + 1, ...: every observable is reported as mean, standard deviation and range over "
      "them (`mhwarp run` makes one specimen, of `seed`)", low=1, high=1000),
    S("output_vtk", "run", "bool", True, "", "write the VTK frames of the shear stage"),
)

BY_NAME = {s.name: s for s in SETTINGS}
SECTIONS = {}
for _s in SETTINGS:
    SECTIONS.setdefault(_s.section, {})[_s.name] = _s
