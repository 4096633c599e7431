"""The unbonded contact law as sub-models (docs/physics.md), after LAMMPS's granular model:
a normal law, a tangential law and, optionally, a rolling-resistance law, composed into the
force kernel (mhwarp.kernels.forces.make_particle_forces) for disk pairs and walls alike.

A sub-model is declared once, here, as a frozen dataclass: its ``role``, its ``model`` name
(the scene key ``contact.<role>_model`` picks it where a role has several), its
``PARAMETERS`` (field, scene and output key, unit, range, default, meaning, and what a wall
puts in its place), ``KERNELS`` (the name of each kernel function it compiles to, in
kernels/contact_laws.py, with the order in which that function reads the parameters), its
``history`` values per contact, and the host-side quantities the engine needs of it
(force, energy and stiffness: the stable time step, the servo gain, the observers).
Everything else (the kernel parameter arrays of pairs and walls, the history layout, the
scene-file settings, the batch's shared keys, the results' parameters and units) is made
by iterating ``ContactLaw``'s table of roles and ``SUBMODEL_CLASSES``.

Adding a variant of a role: its ``@wp.func`` and one ``FUNCS`` entry in
kernels/contact_laws.py, its dataclass here and its entry in ``SUBMODEL_CLASSES``. The
bond law is the fourth sub-model: it lives on the bonds (mhwarp.physics.bonds), with its
own per-bond history, and acts beside the contact of its pair.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

import numpy as np

from ..errors import SceneError

ROLES = ("normal", "tangential", "rolling")   # the kernel's order; rolling is optional
OPTIONAL_ROLES = ("rolling",)
# a non-linear normal law's stiffness bound (stable step, servo gain) is its tangent
# stiffness at this overlap, a fraction of the radius: the biaxial scene refuses a
# confining stress that overlaps its smallest disks by more than 5 % of their radius
BOUND_OVERLAP = 0.05


@dataclass(frozen=True)
class Parameter:
    """One parameter of a sub-model: dataclass ``field``; ``key`` under [contact] in a scene
    file and, as ``contact_<key>``, in a results file; SI ``unit`` ('1': dimensionless);
    ``default`` (None: ``unset`` says what stands for it); the range low..high (inclusive
    unless open); ``wall``: what a wall contact takes instead of the pair's value
    ('stiffness' or 'friction': that of the wall, Walls.stiffness / Walls.friction; 'zero';
    None: the pair's); ``scene_file``: a biaxial scene sets it (else the API only)."""

    field: str
    key: str
    unit: str
    default: float | None
    meaning: str
    low: float = 0.0
    high: float | None = None
    low_open: bool = False
    high_open: bool = False
    wall: str | None = None
    scene_file: bool = True
    unset: str = ""

    def check(self, value):
        """``value`` as a float within the range, else a SceneError naming ``contact.<key>``
        (bools and strings are refused)."""
        where = f"contact.{self.key}"
        unit = "(dimensionless)" if self.unit == "1" else self.unit
        if isinstance(value, bool) or not isinstance(value, numbers.Real):
            raise SceneError(where, f"{value!r} is not a number", f"give a number in {unit}")
        number = float(value)
        low_ok = number > self.low if self.low_open else number >= self.low
        high_ok = self.high is None or (number < self.high if self.high_open else number <= self.high)
        if not (math.isfinite(number) and low_ok and high_ok):
            bound = (f"> {self.low:g}" if self.low_open else f">= {self.low:g}") + (
                "" if self.high is None else f" and {'<' if self.high_open else '<='} {self.high:g}")
            raise SceneError(where, f"{number:g} {unit} is not {bound}", f"give a value {bound} {unit}")
        return number


class SubModel:
    """What every sub-model dataclass shares (its declaration is the subclass's)."""

    role = ""
    model = ""
    summary = ""           # the law in one line, for the scene-file reference
    PARAMETERS = ()
    KERNELS = {}           # kernel function name -> the parameter fields in the order it reads them
    history = 0            # history values per contact
    damping_ratio = 0.0    # of a viscous term (the stable step): none unless a field says so

    def __post_init__(self):
        for p in self.PARAMETERS:  # frozen: the checked float replaces the value given
            value = getattr(self, p.field)
            if value is not None or p.default is not None:
                object.__setattr__(self, p.field, p.check(value))

    @property
    def kernel_name(self):
        """The kernel function this sub-model compiles to (the first of KERNELS)."""
        return next(iter(self.KERNELS))

    @property
    def kernel_parameters(self):
        return self.KERNELS[self.kernel_name]

    def value(self, field, law):
        """The value the kernel gets for ``field`` under ``law`` (a default resolved)."""
        return float(getattr(self, field))

    def at_wall(self, stiffness, friction):
        """This sub-model at a disk-wall contact: each parameter declared with ``wall``
        takes the wall's stiffness, friction or zero."""
        taken = {"stiffness": stiffness, "friction": friction, "zero": 0.0}
        changes = {p.field: float(taken[p.wall]) for p in self.PARAMETERS if p.wall is not None}
        return dataclasses.replace(self, **changes) if changes else self


@dataclass(frozen=True)
class LinearNormal(SubModel):
    """Eq. 3a: normal spring K'_n ``stiffness`` [N/m], F_n = K'_n u_n; optional viscous
    dashpot of ``damping_ratio`` zeta of the pair's normal oscillator (0: none, compiled
    out; walls carry none)."""

    stiffness: float = 3.0e8
    damping_ratio: float = 0.0
    role = "normal"
    model = "linear"
    summary = "`linear`: F_n = K'_n u_n (Eq. 3a)"
    PARAMETERS = (
        Parameter("stiffness", "normal_stiffness", "N/m", 3.0e8, "normal spring `K'_n` of disk contacts",
                  high=1.0e13, low_open=True, wall="stiffness"),
        Parameter("damping_ratio", "damping_ratio", "1", 0.0, "viscous damping ratio `zeta` of the normal dashpot "
                  "`2 zeta sqrt(m* K'_n)`", wall="zero", scene_file=False),
    )
    KERNELS = {"linear": ("stiffness",), "linear_dashpot": ("stiffness", "damping_ratio")}

    @property
    def kernel_name(self):
        return "linear_dashpot" if self.damping_ratio > 0.0 else "linear"

    def force(self, overlap):
        """The spring's normal force [N/m] at ``overlap`` [m] (> 0)."""
        return self.stiffness * overlap

    def energy(self, overlap):
        """Elastic energy [J/m] at ``overlap`` [m]: K'_n u^2 / 2."""
        return 0.5 * self.stiffness * np.square(overlap)

    def stiffness_bound(self, radius):
        """The largest tangent stiffness dF_n/du [N/m] a contact of disks of ``radius`` [m] reaches."""
        return self.stiffness

    def overlap_at(self, force):
        """The overlap [m] that carries ``force`` [N/m]."""
        return force / self.stiffness


@dataclass(frozen=True)
class HertzNormal(SubModel):
    """Hertz-type normal spring F_n = k_h u_n^(3/2) of ``stiffness`` k_h [N/m^1.5] (the
    power law of two spheres, used as a stiffening law for disks: its tangent stiffness
    3/2 k_h u^(1/2) grows with the overlap); no dashpot."""

    stiffness: float = 6.0e10
    role = "normal"
    model = "hertz"
    summary = "`hertz`: F_n = k_h u_n^1.5"
    PARAMETERS = (
        Parameter("stiffness", "hertz_stiffness", "N/m^1.5", 6.0e10, "`k_h` of the Hertz-type normal law "
                  "`F_n = k_h u_n^1.5`", high=1.0e16, low_open=True, wall="stiffness"),
    )
    KERNELS = {"hertz": ("stiffness",)}

    def force(self, overlap):
        return self.stiffness * overlap * np.sqrt(overlap)

    def energy(self, overlap):
        """k_h u^(5/2) * 2/5 [J/m]."""
        return 0.4 * self.stiffness * np.power(overlap, 2.5)

    def stiffness_bound(self, radius):
        """3/2 k_h sqrt(u) at u = BOUND_OVERLAP * ``radius``."""
        return 1.5 * self.stiffness * math.sqrt(BOUND_OVERLAP * radius)

    def overlap_at(self, force):
        return (force / self.stiffness) ** (2.0 / 3.0)


@dataclass(frozen=True)
class CoulombTangential(SubModel):
    """Eq. 3b: incremental tangential spring K'_s ``stiffness`` [N/m] capped by Coulomb
    ``friction`` mu (|F_s| <= mu F_n); its history is F_s."""

    stiffness: float = 2.0e8
    friction: float = 0.5
    role = "tangential"
    model = "coulomb"
    summary = "`coulomb`: incremental spring `K'_s` capped at `mu F_n` (Eq. 3b)"
    PARAMETERS = (
        Parameter("stiffness", "shear_stiffness", "N/m", 2.0e8, "tangential spring `K'_s`", high=1.0e13),
        Parameter("friction", "friction", "1", 0.5, "Coulomb friction `mu`", high=10.0, wall="friction"),
    )
    KERNELS = {"coulomb": ("stiffness", "friction")}
    history = 1

    def energy(self, force):
        """Elastic energy [J/m] of tangential forces ``force`` [N/m]: F_s^2 / (2 K'_s) (0 without a spring)."""
        return 0.5 * np.square(force) / self.stiffness if self.stiffness > 0 else np.zeros_like(force)


@dataclass(frozen=True)
class RollingResistance(SubModel):
    """Elastic-plastic rolling spring with a dashpot at unbonded contacts (type C of Ai et
    al. 2011; docs/physics.md "Rolling resistance"). Per contact of rolling radius
    Rbar = R_a R_b / (R_a + R_b) (Rbar = R on a wall): rolling stiffness
    k_r = ``stiffness`` Rbar^2 [N m/rad per m], dashpot ratio eta = ``damping_ratio`` of the
    pair's rolling oscillator; the moment (spring plus dashpot) is capped at mu_r Rbar F_n
    with mu_r = ``coefficient``. ``stiffness`` None: the tangential stiffness K'_s. A
    frictionless wall turns no disk."""

    coefficient: float = 0.1
    stiffness: float | None = None
    damping_ratio: float = 0.0
    role = "rolling"
    model = "elastic_plastic"
    summary = "elastic-plastic spring and dashpot, capped at `mu_r Rbar F_n`"
    switch = "coefficient"  # a scene file leaves the role out with 0
    PARAMETERS = (
        Parameter("coefficient", "rolling_coefficient", "1", 0.1, "rolling resistance `mu_r` at unbonded contacts: "
                  "the rolling moment is capped at `mu_r Rbar F_n`", high=10.0, low_open=True),
        Parameter("stiffness", "rolling_stiffness", "N/m", None, "`k_roll` of the rolling spring `k_r = k_roll "
                  "Rbar^2` [N m/rad per m]", high=1.0e13, low_open=True, unset="`shear_stiffness`"),
        Parameter("damping_ratio", "rolling_damping_ratio", "1", 0.0, "viscous damping ratio `eta_r` of the rolling "
                  "dashpot, off at full mobilisation", high=1.0),
    )
    KERNELS = {"elastic_plastic": ("stiffness", "coefficient", "damping_ratio")}
    history = 1

    def value(self, field, law):
        if field == "stiffness":
            return self.stiffness_factor(law)
        return super().value(field, law)

    def stiffness_factor(self, law):
        """k_roll [N/m] under ``law`` (its tangential stiffness when unset)."""
        return float(law.tangential.stiffness if self.stiffness is None else self.stiffness)

    def stiffness_at(self, rbar, law):
        """k_r = k_roll Rbar^2 [N m/rad per m] at rolling radius ``rbar`` [m]."""
        return self.stiffness_factor(law) * rbar**2

    def energy(self, moment, rbar, law):
        """Elastic energy [J/m] of spring moments ``moment`` [N m/m]: M^2 / (2 k_r) (0 if k_r = 0)."""
        if self.stiffness_factor(law) == 0.0:
            return np.zeros_like(np.asarray(moment, dtype=float))
        return 0.5 * np.square(moment) / self.stiffness_at(rbar, law)


# every sub-model, by class name (a checkpoint names the class of each); the first of a
# role is its default
SUBMODEL_CLASSES = {c.__name__: c for c in (LinearNormal, HertzNormal, CoulombTangential, RollingResistance)}


def role_classes(role):
    return [c for c in SUBMODEL_CLASSES.values() if c.role == role]


@dataclass(frozen=True)
class ContactLaw:
    """The unbonded contact law: a table of roles (``normal``, ``tangential``, optional
    ``rolling``) to sub-models. Paper values by default (no rolling resistance)."""

    normal: SubModel = LinearNormal()
    tangential: SubModel = CoulombTangential()
    rolling: SubModel | None = None

    def __post_init__(self):
        for role in ROLES:
            law = getattr(self, role)
            if law is None and role not in OPTIONAL_ROLES:
                raise SceneError(f"contact.{role}", "is missing", f"give a {role} sub-model")
            if law is not None and getattr(law, "role", None) != role:
                raise SceneError(f"contact.{role}", f"{law!r} is not a {role} sub-model",
                                 f"give one of {', '.join(c.__name__ for c in role_classes(role))}")

    def items(self):
        """(role, sub-model) in kernel order (ROLES), those present only."""
        return [(role, getattr(self, role)) for role in ROLES if getattr(self, role) is not None]

    def submodels(self):
        return [law for _, law in self.items()]

    @property
    def kernel_kinds(self):
        """((role, kernel name), ...): which kernel functions the law compiles."""
        return tuple((role, law.kernel_name) for role, law in self.items())

    @property
    def kernel_layout(self):
        """((role, kernel name, parameter count, history count), ...): the key of the force
        kernel this law compiles (kernels.contact_laws.compose lays it out)."""
        return tuple((role, law.kernel_name, len(law.kernel_parameters), law.history) for role, law in self.items())

    @property
    def history_slots(self):
        """History values per contact (tangential force, rolling moment, ...), at pairs and walls."""
        return sum(law.history for law in self.submodels())

    def history_slot(self, role):
        """The first history value of ``role`` in a contact's history."""
        slot = 0
        for name, law in self.items():
            if name == role:
                return slot
            slot += law.history
        raise KeyError(role)

    def parameter_values(self, layout=None):
        """The kernel parameter array, in the order kernels.contact_laws.compose lays out;
        ``layout``: the law whose kernel functions read it (default this one)."""
        layout = self if layout is None else layout
        values = []
        for role, law in self.items():
            for field in getattr(layout, role).kernel_parameters:
                values.append(law.value(field, self))
        return values

    def at_wall(self, stiffness, friction):
        """This law at a disk-wall contact of a wall of ``stiffness`` (the normal law's
        stiffness parameter) and ``friction``."""
        return ContactLaw(*(None if law is None else law.at_wall(stiffness, friction)
                            for law in (self.normal, self.tangential, self.rolling)))

    def wall_parameter_values(self, walls):
        """One parameter row per wall of ``walls`` (Walls or None), laid out as
        parameter_values: the rows the force kernel's wall contacts read."""
        if walls is None:
            return []
        values = []
        for stiffness, friction in zip(walls.stiffness, walls.friction):
            values.extend(self.at_wall(float(stiffness), float(friction)).parameter_values(layout=self))
        return values

    @property
    def wall_stiffness_parameter(self):
        """The normal sub-model's Parameter a wall's stiffness stands for (unit, default)."""
        return next(p for p in self.normal.PARAMETERS if p.wall == "stiffness")

    def wall_stiffness_bounds(self, stiffness, radius):
        """Tangent normal stiffness [N/m] of one disk of ``radius`` [m] on walls of
        ``stiffness`` (their normal-law parameter): the servo's and the stable step's."""
        return np.array([self.normal.at_wall(float(k), 0.0).stiffness_bound(radius) for k in stiffness])

    @property
    def wall_stiffness(self):
        """The normal law's value of the parameter a wall sets: walls made with it meet the
        disks as the disks meet each other."""
        field = next(p.field for p in self.normal.PARAMETERS if p.wall == "stiffness")
        return getattr(self.normal, field)

    def springs(self, radius):
        """(normal [N/m], tangential [N/m], rolling stiffness [N m/rad per m] at Rbar =
        ``radius``): the stiffest springs one contact of disks of ``radius`` [m] carries."""
        rolling = 0.0 if self.rolling is None else self.rolling.stiffness_at(radius, self)
        return self.normal.stiffness_bound(radius), self.tangential.stiffness, rolling

    @property
    def largest_damping_ratio(self):
        """The largest viscous damping ratio of the sub-models (the stable step's)."""
        return max(law.damping_ratio for law in self.submodels())

    def scene_values(self):
        """{"contact_<key>": value} of every parameter of the sub-models present (a results
        file's parameters; defaults resolved)."""
        return {f"contact_{p.key}": law.value(p.field, self) for law in self.submodels() for p in law.PARAMETERS}

    def to_dict(self):
        """Each sub-model as {"model": class name, field: value, ...} (checkpoints)."""
        def one(law):
            return None if law is None else dict(dataclasses.asdict(law), model=type(law).__name__)
        return {role: one(getattr(self, role)) for role in ROLES}

    @classmethod
    def from_dict(cls, data):
        def one(entry):
            if entry is None:
                return None
            entry = dict(entry)
            return SUBMODEL_CLASSES[entry.pop("model")](**entry)
        return cls(*(one(data.get(role)) for role in ROLES))

    @classmethod
    def from_settings(cls, values):
        """The law a scene file's [contact] values ({key: value}, as contact_settings
        declares them) give: each role's ``<role>_model`` (where it has several), its
        parameters by key, an optional role left out where its switch is 0."""
        laws = []
        for role in ROLES:
            classes = role_classes(role)
            chosen = classes[0]
            if len(classes) > 1:
                chosen = next(c for c in classes if c.model == values.get(f"{role}_model", classes[0].model))
            given = {p.field: values[p.key] for p in chosen.PARAMETERS if p.scene_file and p.key in values}
            switch = getattr(chosen, "switch", None)
            if role in OPTIONAL_ROLES and (switch is None or not given.get(switch)):
                laws.append(None)
                continue
            laws.append(chosen(**given))
        return cls(*laws)


def contact_settings():
    """The [contact] keys of a scene file, declared by the sub-models: per role with several
    variants its ``<role>_model`` choice, then every variant's scene-file parameters.
    Dicts of Setting's fields (mhwarp.biaxial.settings), with ``wall``."""
    out = []
    for role in ROLES:
        classes = role_classes(role)
        if len(classes) > 1:
            out.append(dict(name=f"{role}_model", kind="str", default=classes[0].model, unit="",
                            meaning=f"the {role} contact law: " + "; ".join(c.summary for c in classes),
                            choices=tuple(c.model for c in classes), wall=None))
        for c in classes:
            switch = getattr(c, "switch", None)
            for p in c.PARAMETERS:
                if not p.scene_file:
                    continue
                meaning = p.meaning + (f" (`{role}_model = \"{c.model}\"`)" if len(classes) > 1 else "")
                off = p.field == switch
                if off:
                    meaning += f" (0: no {role} law, none compiled in)"
                out.append(dict(name=p.key, kind="float", default=0.0 if off else p.default, unit=p.unit,
                                meaning=meaning, low=p.low, high=p.high, low_open=p.low_open and not off,
                                high_open=p.high_open, optional=p.default is None, unset=p.unset, wall=p.wall,
                                role=role, model=c.model, switch=off))
    return out


def contact_parameter_units():
    """{"contact_<key>": unit} of every sub-model's parameters (results files)."""
    return {f"contact_{p.key}": p.unit for c in SUBMODEL_CLASSES.values() for p in c.PARAMETERS}


def LinearContact(normal_stiffness=3.0e8, shear_stiffness=2.0e8, friction=0.5, damping_ratio=0.0, rolling=None):
    """The paper's linear contact (Eq. 3) as a ContactLaw: K'_n [N/m], K'_s [N/m], mu,
    normal damping ratio zeta; ``rolling``: a RollingResistance, or a coefficient mu_r."""
    if rolling is not None and not isinstance(rolling, RollingResistance):
        rolling = RollingResistance(coefficient=rolling)  # a coefficient mu_r (checked there)
    return ContactLaw(LinearNormal(normal_stiffness, damping_ratio), CoulombTangential(shear_stiffness, friction),
                      rolling)
