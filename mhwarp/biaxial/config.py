"""BiaxialConfig: every setting of a biaxial run (SI units), one field per entry of
mhwarp.biaxial.settings.SETTINGS, checked against its declared type and range, then
against what the stages cannot do. Errors name the field as ``section.key``."""

from __future__ import annotations

import dataclasses
import math
import numbers
import warnings

import numpy as np

from ..engine.timestep import lattice_max_frequency
from ..errors import SceneError
from ..physics.bonds import bond_area_factor
from ..physics.hydrate import HydrateState
from ..physics.laws import BOUND_OVERLAP, ContactLaw
from .settings import BY_NAME, CONTACT_SETTINGS, SETTINGS
from .specimen import gradation_table
from .stages import check_stage_list, stages_of

MIN_GRAINS_PER_LAYER = 3      # the height of one generation layer, in largest diameters
MAX_DISKS = 120_000_000       # neighbour slots are indexed i * capacity + k in int32
MIN_DT_FRACTION = 1e-6       # of dt_crit: below, a stage is a million times slower for nothing
MAX_SHEAR_STEPS = 1e12       # as generation_max_steps and consolidation_max_steps at most
MAX_INTERVALS = 1_000_000    # records, frames or checkpoints over the final strain


def short(value, limit=80):
    """repr of a value cut to ``limit`` characters (error messages never echo megabytes)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"


class SettingWarning(UserWarning):
    """A setting that is accepted but has no effect as given."""


def clip(text, limit=80):
    """A name cut to ``limit`` characters."""
    text = str(text)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"


def check_setting(setting, value):
    """``value`` of ``setting`` checked against its type and range; returns it (ints as
    floats where a float is declared)."""
    where = f"{setting.section}.{setting.name}"
    si = setting.unit in ("m", "N/m", "Pa", "kg/m^3", "1/s", "degC")  # named in messages; the rest are counts
    unit = f" {setting.unit}" if si else ""
    if value is None:
        if setting.optional:
            return None
        raise SceneError(where, "is required", f"give a value ({setting.meaning})")
    kind = setting.kind
    if kind in ("int", "float"):
        if not isinstance(value, numbers.Real) or isinstance(value, bool) or (kind == "int" and
                                                                            not isinstance(value, numbers.Integral)):
            low = "" if setting.low is None else f" >= {setting.low:g}"
            what = f"an integer{low}" if kind == "int" else "a number"
            raise SceneError(where, f"{short(value)} is not {what}", f"give {what}{unit}")
        if not math.isfinite(value):
            raise SceneError(where, f"{value!r} is not finite", f"give a finite number{unit}")
        below = setting.low is not None and (value < setting.low or (setting.low_open and value == setting.low))
        above = setting.high is not None and (value > setting.high or (setting.high_open and value == setting.high))
        if below or above:
            if kind == "int" and below and not setting.low_open:
                raise SceneError(where, f"{value} is not an integer >= {setting.low:g}",
                                 f"give an integer >= {setting.low:g}{unit}")
            if below and setting.low == 0.0 and setting.low_open and not (setting.low_reason or setting.high_reason):
                raise SceneError(where, f"{value!r} is not a positive number", f"give a positive number{unit}")
            reason = setting.low_reason if below else setting.high_reason
            text = f"{value!r} is outside {setting.range_text()}{unit}" + (f": {reason}" if reason else "")
            raise SceneError(where, text, f"give a value in {setting.range_text()}{unit}")
        return float(value) if kind == "float" else int(value)
    if kind == "str":
        if not isinstance(value, str) or value not in setting.choices:
            raise SceneError(where, f"{short(value)} is not one of {setting.choices}",
                       f"use one of {', '.join(repr(c) for c in setting.choices)}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise SceneError(where, f"{short(value)} is not true/false", "write true or false")
        return value
    if kind == "list":
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise SceneError(where, f"{short(value)} is not a list of names", 'give e.g. ["generate", "consolidate"]')
        return list(value)
    if kind == "table":
        if not isinstance(value, (list, tuple)):
            raise SceneError(where, f"{short(value)} is not a table", "give [[diameter_m, fraction_finer], ...]")
        return value
    raise AssertionError(kind)


class _Checks:
    """Methods of BiaxialConfig (its fields come from SETTINGS)."""

    def __post_init__(self):
        for setting in SETTINGS:
            setattr(self, setting.name, check_setting(setting, getattr(self, setting.name)))
        self._check_together()

    def _fail(self, name, message, fix):
        s = BY_NAME[name]
        raise SceneError(f"{s.section}.{name}", message, fix)

    def _check_together(self):
        """What the stages cannot do, refused before they run (settings taken together)."""
        if self.diameter_min > self.diameter_max:
            self._fail("diameter_min", f"{self.diameter_min} m exceeds diameter_max = {self.diameter_max} m",
                       "give diameter_min <= diameter_max")
        if self.bonding_saturation + self.pore_filling_saturation >= 1.0:
            self._fail("pore_filling_saturation", f"S_Hp = {self.pore_filling_saturation} with S_Hb = "
                       f"{self.bonding_saturation} gives S_H >= 1", "keep S_Hb + S_Hp < 1")
        # the ramp and the record interval below the final strain, told together (frames and checkpoints at or
        # past the end: the stage's own at its end only)
        short = [n for n in ("shear_ramp_strain", "record_every_strain") if getattr(self, n) >= self.final_axial_strain]
        if short:
            final = self.final_axial_strain
            self._fail(short[0], " and ".join(f"{n} = {getattr(self, n)!r}" for n in short) +
                       f" {'is' if len(short) == 1 else 'are'} not below final_axial_strain = {final} (the scene's, "
                       "or --final-strain)", "write in the scene's [shear] " +
                       ", ".join(f"{n} = {0.1 * final:g}" for n in short) + " (a tenth of the final strain)")
        check_stage_list(self.stages)
        if self.particle_count > MAX_DISKS:
            self._fail("particle_count", f"{self.particle_count:,} disks exceed the {MAX_DISKS:,} that the int32 "
                       "neighbour indices address", f"give at most {MAX_DISKS:,} disks")
        if self.gradation is not None:
            table = gradation_table(self.gradation)
            if table[-1, 0] > BY_NAME["diameter_max"].high:
                self._fail("gradation", f"its largest diameter {table[-1, 0]:g} m is above "
                           f"{BY_NAME['diameter_max'].high:g} m", "give diameters in metres, at most 1 m")
        # every check below reads the sizes the scene implies (its gradation, when given)
        d_small, d_large, d_mean, _ = self.grain_sizes()
        if self.bond_gap_tolerance > 0.5 * d_small:
            self._fail("bond_gap_tolerance", f"{self.bond_gap_tolerance:g} m is more than half the smallest "
                       f"diameter ({0.5 * d_small:g} m): pairs that far apart are not cemented contacts "
                       "(their bonds would cross other grains)", f"give a gap of at most {0.5 * d_small:g} m")
        # a contact must not overlap by more than a few % of a radius at the confining stress
        law = self.contact
        overlap = law.normal.overlap_at(self.confining_stress * d_large)
        if overlap > BOUND_OVERLAP * 0.5 * d_small:
            stiffness = next(p for p in law.normal.PARAMETERS if p.wall == "stiffness")
            self._fail(stiffness.key, f"{getattr(law.normal, stiffness.field):g} {stiffness.unit} lets disks overlap "
                       f"by about {overlap:.3g} m at {self.confining_stress:g} Pa, more than "
                       f"{100 * BOUND_OVERLAP:g} % of the smallest radius",
                       f"give a stiffer contact (the default: {stiffness.default:g} {stiffness.unit}) or a lower "
                       "confining stress")
        # each generation layer must be a few grains thick, or it cannot be compacted; height
        # and width from the area directly (width * aspect_ratio overflows for a tiny ratio)
        area = self.particle_count * math.pi * self.grain_sizes()[3] * (1.0 + self.target_void_ratio)
        width, height = math.sqrt(area / self.aspect_ratio), math.sqrt(area * self.aspect_ratio)
        per_layer = height / d_large / self.layers
        if per_layer < MIN_GRAINS_PER_LAYER:
            self._fail("layers", f"{self.layers} layers of a specimen {height:.3g} m tall are "
                       f"{per_layer:.1f} grains thick", f"give fewer layers (at least {MIN_GRAINS_PER_LAYER} "
                       "grains each) or a taller specimen (specimen.aspect_ratio)")
        if not math.isfinite(width) or width / d_large < 2.0:
            self._fail("aspect_ratio", f"{self.aspect_ratio} with {self.particle_count} disks makes a specimen "
                       f"{width / d_large:.2g} grains wide", "give an aspect ratio (height/width) that "
                       "leaves at least two grains across")
        inertial = self.inertial_number(d_mean)
        if inertial > self.max_inertial_number:
            self._fail("strain_rate", f"{self.strain_rate} 1/s gives an inertial number {inertial:.2e} above "
                       f"max_inertial_number = {self.max_inertial_number}",
                       "lower the strain rate (or raise max_inertial_number knowingly)")
        self._warn_unused_contact_settings()
        # the hydrate regressions must give a positive modulus and strengths
        try:
            self.hydrate
        except ValueError as error:
            raise SceneError("bonds.pore_pressure, bonds.temperature, bonds.hydrate_density", str(error),
                       "give a hydrate state where the regressions of the hydrate's E, q_c and q_t are "
                       "positive (e.g. 8 MPa, 5 degC, 900 kg/m^3)") from None
        self._check_derived()

    def _warn_unused_contact_settings(self):
        """A warning for [contact] keys given away from their defaults that the law leaves
        out: of another variant than the role's chosen one, or of a role switched off."""
        unused = {}
        for s in CONTACT_SETTINGS:
            if "role" not in s or s["switch"] or getattr(self, s["name"]) == s["default"]:
                continue
            role = s["role"]
            switch = next((t["name"] for t in CONTACT_SETTINGS if t.get("switch") and t["role"] == role), None)
            if s["model"] != getattr(self, f"{role}_model", s["model"]):
                why = f'contact.{role}_model = "{s["model"]}"'
            elif switch is not None and not getattr(self, switch):
                why = f"contact.{switch} > 0"
            else:
                continue
            unused.setdefault(why, []).append(s["name"])
        for why, names in unused.items():
            warnings.warn(f"contact.{' and '.join(names)} act only with {why}: ignored", SettingWarning,
                          stacklevel=4)

    def grain_sizes(self):
        """(smallest, largest, mean diameter [m], mean squared radius [m^2]) of the disks the
        scene makes: of ``gradation`` when given (its classes that hold disks, by number, as
        mhwarp.biaxial.specimen.sample_diameters draws them), else uniform in [diameter_min,
        diameter_max]."""
        if self.gradation is None:
            a, b = self.diameter_min, self.diameter_max
            return a, b, 0.5 * (a + b), (a * a + a * b + b * b) / 12.0
        table = gradation_table(self.gradation)
        d, finer = table[:, 0], table[:, 1]
        share = np.diff(finer)
        middle = 0.5 * (d[1:] + d[:-1])
        number = share / middle**2
        number = number / number.sum()
        held = np.flatnonzero(share > 0)
        a, b = d[:-1], d[1:]
        mean = float(np.sum(number * middle))
        mean_r2 = float(np.sum(number * (a * a + a * b + b * b) / 12.0))
        return float(d[held[0]]), float(d[held[-1] + 1]), mean, mean_r2

    def critical_dt_estimate(self, bonded=None):
        """Critical step [s] of the lightest disk in a triangular lattice with this scene's
        springs (mhwarp.engine.timestep), with bond springs of beta = 1 when ``bonded``
        (default: a stage that forms bonds is run at S_Hb > 0): the step the stages take fractions of,
        known before any disk exists."""
        if bonded is None:
            bonded = any(stage.forms_bonds for stage in stages_of(self.stages)) and self.bonding_saturation > 0
        radius = 0.5 * self.grain_sizes()[0]
        mass = self.grain_density * math.pi * radius**2
        bond = self.hydrate.young_modulus / float(bond_area_factor(1.0)) if bonded else 0.0
        law = self.contact
        normal, shear, rolling = law.springs(radius)  # as engine.timestep.pair_springs takes them
        omega = lattice_max_frequency(mass, radius, normal + bond, shear + 2.0 / 3.0 * bond,
                                      bond * (radius**2) / 12.0 + rolling)
        zeta = law.largest_damping_ratio
        return 2.0 * (math.sqrt(1.0 + zeta * zeta) - zeta) / omega

    def shear_steps_estimate(self):
        """(steps, dt [s]) of the shear stage, from the critical step estimate."""
        dt = self.shear_dt_fraction * self.critical_dt_estimate()
        per_step = self.strain_rate * dt  # axial strain of a step at speed (0 where it underflows)
        steps = (self.final_axial_strain + 0.5 * self.shear_ramp_strain) / per_step if per_step > 0 else math.inf
        return steps, dt

    def _check_derived(self):
        """What the settings imply (time steps, step counts, intervals) is refused now, not
        as a ZeroDivision, an overflow or a NaN inside a stage."""
        for name in ("generation_dt_fraction", "consolidation_dt_fraction", "shear_dt_fraction"):
            fraction = getattr(self, name)
            if fraction < MIN_DT_FRACTION:
                self._fail(name, f"{fraction!r} of dt_crit is below {MIN_DT_FRACTION:g}: the stage would take "
                           f"over {1 / MIN_DT_FRACTION:,.0f} times the steps of a stable step for the same motion",
                           "give a fraction of dt_crit in [1e-06, 1], e.g. 0.8")
        if not any(stage.loads_specimen for stage in stages_of(self.stages)):
            return
        steps, dt = self.shear_steps_estimate()
        if not math.isfinite(steps) or steps > MAX_SHEAR_STEPS:
            self._fail("strain_rate", f"{self.strain_rate!r} 1/s at dt = {dt:.3g} s makes the shear to "
                       f"{self.final_axial_strain} about {steps:.3g} steps, more than {MAX_SHEAR_STEPS:.0e}",
                       "raise shear.strain_rate (the default: 0.05 1/s) or shear.shear_dt_fraction")
        for name in ("record_every_strain", "frame_every_strain", "checkpoint_every_strain"):
            count = self.final_axial_strain / getattr(self, name)
            if not count <= MAX_INTERVALS:
                self._fail(name, f"{getattr(self, name)!r} makes {count:.3g} intervals in the final strain "
                           f"{self.final_axial_strain}, more than {MAX_INTERVALS:,}",
                           f"give an interval of at least {self.final_axial_strain / MAX_INTERVALS:.3g}")

    def inertial_number(self, mean_diameter):
        """I = strain rate x mean diameter [m] x sqrt(grain density / confining stress)."""
        return self.strain_rate * mean_diameter * math.sqrt(self.grain_density / self.confining_stress)

    @property
    def hydrate(self) -> HydrateState:
        return HydrateState(self.pore_pressure, self.temperature, self.hydrate_density)

    @property
    def contact(self):
        """The contact law of the shear stage (ContactLaw): the [contact] settings' sub-models
        (by default the paper's linear law), with rolling resistance when rolling_coefficient > 0."""
        return self.contact_with_friction(self.friction)

    def contact_with_friction(self, friction):
        """The law of the [contact] settings (ContactLaw.from_settings) with Coulomb ``friction``."""
        values = {s["name"]: getattr(self, s["name"]) for s in CONTACT_SETTINGS}
        values["friction"] = friction
        return ContactLaw.from_settings(values)

    def to_dict(self):
        return dataclasses.asdict(self)


def _default(setting):
    value = setting.default
    if isinstance(value, list):
        return dataclasses.field(default_factory=lambda: list(value))
    return dataclasses.field(default=value, metadata={"setting": setting})


BiaxialConfig = dataclasses.make_dataclass(
    "BiaxialConfig", [(s.name, object, _default(s)) for s in SETTINGS], bases=(_Checks,),
    namespace={"__doc__": "Everything a biaxial run needs (SI units), one field per setting of "
               "mhwarp.biaxial.settings.SETTINGS. Defaults: the paper's test at S_Hb = 24 % and 1 MPa.",
               "__module__": __name__})
