"""The unbonded contact law as sub-models (docs/physics.md): a normal law, a tangential law
and, optionally, a rolling-resistance law, composed into the force kernel by
``mhwarp.kernels.forces.make_particle_forces``. Each sub-model here is a frozen dataclass
whose field names are the parameter names of its kernel sub-model
(``mhwarp.kernels.contact_laws``); change one with ``dataclasses.replace``. The bond law
is the fourth sub-model: it lives on the bonds (mhwarp.physics.bonds), with its own
per-bond history, and acts beside the contact of its pair.

Adding a variant of a role: one ``@wp.func`` and one ``register`` in
kernels/contact_laws.py, one dataclass here with ``role`` and ``kernel_name``, and its
entry in ``SUBMODEL_CLASSES`` (docs/architecture.md counts what else a non-linear law
touches).
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass

from ..errors import SceneError
from ..kernels.contact_laws import ROLES, SUBMODELS, compose


def _check(field, value, unit, allow_zero=True, upper=None):
    """``value`` as a float within its bounds (bools and strings are refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SceneError(field, f"{value!r} is not a number", f"give a number in {unit}")
    number = float(value)
    low_ok = number >= 0.0 if allow_zero else number > 0.0
    if not math.isfinite(number) or not low_ok or (upper is not None and number > upper):
        bound = (">= 0" if allow_zero else "> 0") + ("" if upper is None else f" and <= {upper:g}")
        raise SceneError(field, f"{number:g} {unit} is not {bound}".replace("  ", " "),
                         f"give a value {bound} {unit}".rstrip())
    return number


@dataclass(frozen=True)
class LinearNormal:
    """Eq. 3a: normal spring K'_n ``stiffness`` [N/m]; optional viscous dashpot of
    ``damping_ratio`` zeta of the pair's normal oscillator (0: none, compiled out)."""

    stiffness: float = 3.0e8
    damping_ratio: float = 0.0
    role = "normal"

    def __post_init__(self):
        set_field = object.__setattr__  # frozen: the checked float replaces the value given
        set_field(self, "stiffness", _check("contact.normal_stiffness", self.stiffness, "N/m", allow_zero=False))
        set_field(self, "damping_ratio", _check("contact.damping_ratio", self.damping_ratio, "(dimensionless)"))

    @property
    def kernel_name(self):
        return "linear_dashpot" if self.damping_ratio > 0.0 else "linear"


@dataclass(frozen=True)
class CoulombTangential:
    """Eq. 3b: incremental tangential spring K'_s ``stiffness`` [N/m] capped by Coulomb
    ``friction`` mu (|F_s| <= mu F_n)."""

    stiffness: float = 2.0e8
    friction: float = 0.5
    role = "tangential"
    kernel_name = "coulomb"

    def __post_init__(self):
        object.__setattr__(self, "stiffness", _check("contact.shear_stiffness", self.stiffness, "N/m"))
        object.__setattr__(self, "friction", _check("contact.friction", self.friction, "(dimensionless)"))


@dataclass(frozen=True)
class RollingResistance:
    """Elastic-plastic rolling spring with a dashpot at unbonded contacts (type C of Ai et
    al. 2011; docs/physics.md "Rolling resistance"). Per contact of rolling radius
    Rbar = R_a R_b / (R_a + R_b) (Rbar = R on a wall): rolling stiffness
    k_r = ``stiffness`` Rbar^2 [N m/rad per m], dashpot ratio eta = ``damping_ratio`` of the
    pair's rolling oscillator; the moment (spring plus dashpot) is capped at mu_r Rbar F_n
    with mu_r = ``coefficient``. ``stiffness`` None: the tangential stiffness K'_s."""

    coefficient: float = 0.1
    stiffness: float | None = None
    damping_ratio: float = 0.0
    role = "rolling"
    kernel_name = "elastic_plastic"

    def __post_init__(self):
        object.__setattr__(self, "coefficient", _check("contact.rolling_coefficient", self.coefficient,
                                                        "(dimensionless)", allow_zero=False, upper=10.0))
        if self.stiffness is not None:
            object.__setattr__(self, "stiffness", _check("contact.rolling_stiffness", self.stiffness, "N/m",
                                                          allow_zero=False))
        object.__setattr__(self, "damping_ratio", _check("contact.rolling_damping_ratio", self.damping_ratio,
                                                          "(dimensionless)", upper=1.0))


@dataclass(frozen=True)
class ContactLaw:
    """The unbonded contact law: ``normal``, ``tangential`` and optional ``rolling``
    sub-models. Paper values by default (no rolling resistance)."""

    normal: LinearNormal = LinearNormal()
    tangential: CoulombTangential = CoulombTangential()
    rolling: RollingResistance | None = None

    def submodels(self):
        """The sub-models in kernel order (ROLES), those present only."""
        return [law for law in (self.normal, self.tangential, self.rolling) if law is not None]

    @property
    def kernel_kinds(self):
        """((role, kernel name), ...): the key of the force kernel this law compiles."""
        return tuple((law.role, law.kernel_name) for law in self.submodels())

    @property
    def history_slots(self):
        """History values per contact (tangential force, rolling moment, ...)."""
        return compose(self.kernel_kinds)[2]

    def parameter_values(self):
        """The kernel parameter array, in the order kernels.contact_laws.compose lays out."""
        values = []
        for law in self.submodels():
            for name in SUBMODELS[(law.role, law.kernel_name)].parameters:
                value = getattr(law, name)
                if value is None and law.role == "rolling" and name == "stiffness":
                    value = self.tangential.stiffness
                values.append(float(value))
        return values

    # conveniences read by the solver, the stable step and the observers
    @property
    def normal_stiffness(self):
        return self.normal.stiffness

    @property
    def shear_stiffness(self):
        return self.tangential.stiffness

    @property
    def friction(self):
        return self.tangential.friction

    @property
    def damping_ratio(self):
        return self.normal.damping_ratio

    @property
    def rolling_stiffness_factor(self):
        """k_roll [N/m] (k_r = k_roll Rbar^2), 0 without rolling resistance."""
        if self.rolling is None:
            return 0.0
        return self.tangential.stiffness if self.rolling.stiffness is None else self.rolling.stiffness

    def with_friction(self, friction):
        return dataclasses.replace(self, tangential=dataclasses.replace(self.tangential, friction=float(friction)))

    def to_dict(self):
        """Each sub-model as {"model": class name, field: value, ...} (checkpoints)."""
        def one(law):
            return None if law is None else dict(dataclasses.asdict(law), model=type(law).__name__)
        return {"normal": one(self.normal), "tangential": one(self.tangential), "rolling": one(self.rolling)}

    @classmethod
    def from_dict(cls, data):
        def one(entry):
            if entry is None:
                return None
            entry = dict(entry)
            return SUBMODEL_CLASSES[entry.pop("model")](**entry)
        return cls(one(data["normal"]), one(data["tangential"]), one(data.get("rolling")))


assert ROLES == ("normal", "tangential", "rolling")
# the host sub-models by name (a checkpoint names the class of each)
SUBMODEL_CLASSES = {c.__name__: c for c in (LinearNormal, CoulombTangential, RollingResistance)}


def LinearContact(normal_stiffness=3.0e8, shear_stiffness=2.0e8, friction=0.5, damping_ratio=0.0, rolling=None):
    """The paper's linear contact (Eq. 3) as a ContactLaw: K'_n [N/m], K'_s [N/m], mu,
    normal damping ratio zeta; ``rolling``: a RollingResistance, or a coefficient mu_r."""
    if rolling is not None and not isinstance(rolling, RollingResistance):
        rolling = RollingResistance(coefficient=rolling)  # a coefficient mu_r (checked there)
    return ContactLaw(LinearNormal(normal_stiffness, damping_ratio), CoulombTangential(shear_stiffness, friction),
                      rolling)
