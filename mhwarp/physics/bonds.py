"""Methane-hydrate bonds: width from saturation (Eqs. 6, 7), per-bond geometry, stiffness
and strength (Eqs. 1, 2, 9), and the strength envelope (Eqs. 4, 5, 12), following
docs/physics.md including its fixes:

- thickness ``t = A_b / B`` by default (the mean thickness of the bond area of Eq. 6);
- rolling stiffness ``K_m = K_n B^2 / 12``;
- rolling length ``ell = B`` in R_rb (``"common_radius"`` selects ``Rbar``);
- ``S_Hb = (1 + e_p) / (e_p A) * sum A_b`` (Eq. 7 with the missing 1/e_p).

Units: m, N/m, N m/m, Pa (2D quantities per metre of thickness).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import SceneError
from ..geometry import pairs_within
from .hydrate import HydrateState


@dataclass(frozen=True)
class Calibration:
    """Envelope parameters of Eq. 5 for one cementing material."""

    name: str
    shear_factor: float      # f_s
    shear_slope: float       # L_s
    shear_exponent: float    # n
    rolling_factor: float    # f_r
    rolling_slope: float     # L_r
    rolling_exponent: float  # m

    def __post_init__(self):
        for name in ("shear_factor", "shear_slope", "shear_exponent", "rolling_factor",
                     "rolling_slope", "rolling_exponent"):
            if not float(getattr(self, name)) > 0.0:
                raise ValueError(f"Calibration.{name} = {getattr(self, name)} must be positive")


# Eq. 12: the cement calibration of Jiang et al. (2012), used for MH.
CEMENT = Calibration("cement", 1.16, 0.498, 0.38, 1.13, 0.96, 0.38)


def bond_area_factor(beta):
    """g(beta) of Eq. 6: A_b = Rbar^2 g(beta), 0 <= beta <= 2 (dimensionless)."""
    beta = np.asarray(beta, dtype=np.float64)
    return 2.0 * beta - beta * np.sqrt(1.0 - beta**2 / 4.0) - 2.0 * np.arcsin(beta / 2.0)


BETA_MAX = 2.0
G_MAX = float(bond_area_factor(BETA_MAX))  # 4 - pi


def bonding_saturation(beta, common_radius, area, void_ratio):
    """S_Hb of the corrected Eq. 7 for bonds of common radii ``common_radius`` [m]."""
    rbar = np.asarray(common_radius, dtype=np.float64)
    total = float(np.sum(rbar**2 * bond_area_factor(beta)))
    return (1.0 + void_ratio) / (void_ratio * area) * total


def beta_for_saturation(saturation, common_radius, area, void_ratio, tolerance=1e-12):
    """One ``beta`` for the specimen from the bonding saturation S_Hb (corrected Eq. 7).

    saturation: S_Hb (fraction of the void area, 0 <= S_Hb < 1); common_radius: Rbar of
    every bond [m]; area: specimen area A [m^2]; void_ratio: planar void ratio e_p.
    Solves g(beta) = S_Hb e_p A / ((1 + e_p) sum Rbar^2) by bisection (g is increasing).
    """
    saturation = float(saturation)
    if not 0.0 <= saturation < 1.0:
        raise ValueError(f"saturation S_Hb = {saturation:g} must lie in [0, 1)")
    if not void_ratio > 0.0:
        raise ValueError(f"void_ratio = {void_ratio:g} must be positive")
    if not area > 0.0:
        raise ValueError(f"area = {area:g} m^2 must be positive")
    rbar = np.asarray(common_radius, dtype=np.float64)
    if saturation == 0.0:
        return 0.0
    if rbar.size == 0:
        raise ValueError(f"saturation S_Hb = {saturation:g} needs bonds, but no bonded pair was given")
    target = saturation * void_ratio * area / ((1.0 + void_ratio) * float(np.sum(rbar**2)))
    if target > G_MAX:
        maximum = bonding_saturation(BETA_MAX, rbar, area, void_ratio)
        raise ValueError(
            f"saturation S_Hb = {saturation:g} needs beta > 2 for these {rbar.size} bonds: the "
            f"largest reachable is S_Hb = {maximum:.4g} (beta = 2). Lower the saturation or "
            f"bond more contacts (a larger gap tolerance)")
    low, high = 0.0, BETA_MAX
    while high - low > tolerance:
        mid = 0.5 * (low + high)
        if bond_area_factor(mid) < target:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


@dataclass(frozen=True)
class BondProperties:
    """Per-bond parameters, arrays of shape (bond_count,)."""

    common_radius: np.ndarray         # Rbar [m], Eq. 1
    width: np.ndarray                 # B = beta Rbar [m]
    thickness: np.ndarray             # t [m]
    normal_stiffness: np.ndarray      # K_n = B E / t [N/m]
    shear_stiffness: np.ndarray       # K_s = 2/3 K_n [N/m]
    rolling_stiffness: np.ndarray     # K_m = K_n B^2 / 12 [N m/rad per m]
    tensile_strength: np.ndarray      # R_t = B q_t [N/m], Eq. 9a
    compressive_strength: np.ndarray  # R_c = B q_c [N/m], Eq. 9b
    shear_coefficient: np.ndarray     # f_s L_s (dimensionless)
    shear_exponent: np.ndarray        # n
    rolling_coefficient: np.ndarray   # f_r L_r ell [m]
    rolling_exponent: np.ndarray      # m


# bonds_thickness_factor f: K_n ~ 1 / f, so the stable step ~ sqrt(f); past these the bonds are a hundred times
# stiffer or softer than at t = A_b / B (a step 10 times smaller, or bonds that carry next to nothing)
THICKNESS_FACTOR_RANGE = (0.01, 100.0)


def check_thickness_factor(factor, thickness=None):
    """One-line refusals of a thickness factor outside THICKNESS_FACTOR_RANGE or not a
    number, of a thickness that is not a positive length, and of both given at once."""
    low, high = THICKNESS_FACTOR_RANGE
    if isinstance(factor, bool) or not isinstance(factor, (int, float, np.integer, np.floating)) \
            or not low <= factor <= high:
        raise SceneError("Bonds.thickness_factor", f"{factor!r} is not a number in [{low:g}, {high:g}]",
                         "give t as a multiple of A_b / B (1 by default; the bond stiffnesses scale with its inverse)")
    if thickness is None:
        return
    t = np.asarray(thickness, dtype=object)
    numeric = all(isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                  for v in t.reshape(-1))
    if not numeric or not np.all(np.isfinite(t.astype(float))) or np.any(t.astype(float) <= 0.0):
        raise SceneError("Bonds.thickness", f"{str(thickness)[:60]} is not a finite length > 0",
                         "give the bond thickness t in m (one, or one per pair), or None for thickness_factor A_b / B")
    if factor != 1.0:
        raise SceneError("Bonds.thickness", f"{str(thickness)[:60]} m is given with thickness_factor = {factor}",
                         "give one of them (the factor scales the default thickness A_b / B)")


def bond_properties(radius_1, radius_2, beta, hydrate: HydrateState, thickness=None,
                    calibration: Calibration = CEMENT, rolling_length: str = "width",
                    thickness_factor: float = 1.0) -> BondProperties:
    """Geometry, stiffness and strength of bonds between disks of radii ``radius_1`` and
    ``radius_2`` [m] (arrays or scalars) for one ``beta`` and hydrate state.

    thickness: bond thickness t [m]; default ``thickness_factor`` A_b / B (docs/physics.md
    fix; the factor 1 by default: K_n = B E / t scales with its inverse).
    rolling_length: ``"width"`` (ell = B, default) or ``"common_radius"`` (ell = Rbar).
    """
    r1 = np.atleast_1d(np.asarray(radius_1, dtype=np.float64))
    r2 = np.atleast_1d(np.asarray(radius_2, dtype=np.float64))
    if np.any(r1 <= 0.0) or np.any(r2 <= 0.0):
        raise ValueError("bond radii must be positive")
    beta = float(beta)
    if not 0.0 < beta <= BETA_MAX:
        raise ValueError(f"beta = {beta:g} must lie in (0, 2]")
    rbar = 2.0 * r1 * r2 / (r1 + r2)
    width = beta * rbar
    check_thickness_factor(thickness_factor, thickness)
    if thickness is None:
        t = thickness_factor * (rbar**2 * bond_area_factor(beta) / width)
    else:
        t = np.broadcast_to(np.asarray(thickness, dtype=np.float64), rbar.shape).copy()  # (checked above)
    kn = width * hydrate.young_modulus / t
    if rolling_length == "width":
        ell = width
    elif rolling_length == "common_radius":
        ell = rbar
    else:
        raise ValueError(f"rolling_length = {rolling_length!r}: use 'width' (ell = B) or "
                         f"'common_radius' (ell = Rbar)")
    ones = np.ones_like(rbar)
    return BondProperties(
        common_radius=rbar, width=width, thickness=t, normal_stiffness=kn,
        shear_stiffness=2.0 / 3.0 * kn, rolling_stiffness=kn * width**2 / 12.0,
        tensile_strength=width * hydrate.tensile_strength,
        compressive_strength=width * hydrate.compressive_strength,
        shear_coefficient=calibration.shear_factor * calibration.shear_slope * ones,
        shear_exponent=calibration.shear_exponent * ones,
        rolling_coefficient=calibration.rolling_factor * calibration.rolling_slope * ell,
        rolling_exponent=calibration.rolling_exponent * ones)


def envelope(normal_force, properties: BondProperties):
    """Shear and rolling strength (R_sb [N/m], R_rb [N m/m]) at normal force F_n [N/m]
    (compression positive), Eq. 5; zero outside -R_t < F_n < R_c."""
    fn = np.asarray(normal_force, dtype=np.float64)
    rt = properties.tensile_strength
    rc = properties.compressive_strength
    inside = (fn > -rt) & (fn < rc)
    s = np.where(inside, fn + rt, 1.0)
    ratio = np.where(inside, (rc - fn) / s, 1.0)
    rsb = np.where(inside, properties.shear_coefficient * s * ratio**properties.shear_exponent, 0.0)
    rrb = np.where(inside, properties.rolling_coefficient * s * ratio**properties.rolling_exponent, 0.0)
    return rsb, rrb


BOND_FORMATIONS = ("parallel", "takeover")


@dataclass
class Bonds:
    """Hydrate bonds of a scene: disk pairs, one ``beta`` and the hydrate state.

    pairs: (bond_count, 2) disk indices; beta: B / Rbar; thickness: t [m] or None for
    ``thickness_factor`` A_b / B (factor 1 by default); calibration: envelope record
    (CEMENT for MH); rolling_length: 'width' or 'common_radius'. The bonds form in the
    scene's initial configuration; their forces start at ``initial_normal_force`` and
    ``initial_shear_force`` [N/m] (default zero).
    formation: 'parallel' (default): the unbonded contact of a bonded pair keeps acting
    beside the intact bond, which carries only what happens after bonding and is tested
    for failure on its own forces (a stress-free bond, PFC's parallel-bond convention);
    'takeover': the intact bond replaces the contact, so a bond formed at a loaded contact
    should be given the contact's forces as its initial forces (nothing jumps).
    rest_length: each bond's rest length d0 [m] when the bonds formed before the scene's
    configuration (Simulation.scene_now of a simulation's own bonds); None (default): they
    form in it, d0 = d + F_n0 / K_n.
    """

    pairs: np.ndarray
    beta: float
    hydrate: HydrateState = field(default_factory=HydrateState)
    thickness: float | None = None
    calibration: Calibration = CEMENT
    rolling_length: str = "width"
    initial_normal_force: np.ndarray | None = None
    initial_shear_force: np.ndarray | None = None
    formation: str = "parallel"
    rest_length: np.ndarray | None = None
    thickness_factor: float = 1.0

    def __post_init__(self):
        check_thickness_factor(self.thickness_factor, self.thickness)
        if self.formation not in BOND_FORMATIONS:
            raise ValueError(f"Bonds.formation = {self.formation!r}: use one of {BOND_FORMATIONS}")
        pairs = np.asarray(self.pairs, dtype=np.int64).reshape(-1, 2)
        if np.any(pairs < 0):
            raise ValueError(f"Bonds.pairs: disk index {int(pairs.min())} is negative: give disk indices 0 ... N-1")
        if np.any(pairs[:, 0] == pairs[:, 1]):
            raise ValueError("Bonds.pairs: a disk cannot be bonded to itself")
        flipped = pairs[:, 0] > pairs[:, 1]
        pairs = np.sort(pairs, axis=1)
        if len(np.unique(pairs, axis=0)) != len(pairs):
            raise ValueError("Bonds.pairs: a pair is listed twice")
        self.pairs = pairs
        for name in ("initial_normal_force", "initial_shear_force"):
            value = getattr(self, name)
            value = np.zeros(len(pairs)) if value is None else np.asarray(value, dtype=np.float64).reshape(-1)
            if value.shape != (len(pairs),) or not np.all(np.isfinite(value)):
                raise ValueError(f"Bonds.{name}: give one finite force [N/m] per pair")
            setattr(self, name, value)
        # the shear force is defined on the second disk of the ordered pair
        self.initial_shear_force = np.where(flipped, -self.initial_shear_force, self.initial_shear_force)
        if self.rest_length is not None:
            rest = np.asarray(self.rest_length, dtype=np.float64).reshape(-1)
            if rest.shape != (len(pairs),) or not np.all(np.isfinite(rest) & (rest > 0.0)):
                raise ValueError("Bonds.rest_length: give one finite rest length > 0 [m] per pair, or None")
            self.rest_length = rest

    @classmethod
    def at_contacts(cls, scene, beta=None, saturation=None, gap_tolerance=None, area=None,
                    void_ratio=None, **kwargs) -> "Bonds":
        """Bonds at every pair of ``scene`` whose gap is at most ``gap_tolerance`` [m]
        (default 1e-3 of the mean radius), with ``beta`` given or from the bonding
        saturation ``saturation`` (S_Hb) over those pairs; ``area`` [m^2] and
        ``void_ratio`` default to the scene's wall box and its planar void ratio."""
        radius = scene.radius
        if gap_tolerance is None:
            gap_tolerance = 1e-3 * float(np.mean(radius))
        pairs = pairs_within(scene.position, radius, gap_tolerance)
        if (beta is None) == (saturation is None):
            raise ValueError("Bonds.at_contacts: give exactly one of beta or saturation")
        if beta is None:
            if area is None:
                area = scene.box_area()
            if void_ratio is None:
                solid = float(np.sum(np.pi * radius**2))
                void_ratio = (area - solid) / solid
            r1, r2 = radius[pairs[:, 0]], radius[pairs[:, 1]]
            beta = beta_for_saturation(saturation, 2 * r1 * r2 / (r1 + r2), area, void_ratio)
        return cls(pairs=pairs, beta=beta, **kwargs)

    def properties(self, radius) -> BondProperties:
        if len(self.pairs) and self.pairs.max() >= len(radius):
            raise SceneError("bonds.pairs", f"names disk {int(self.pairs.max())}, but the scene has "
                             f"{len(radius)} disks", "give disk indices 0 ... N-1 of this scene")
        return bond_properties(radius[self.pairs[:, 0]], radius[self.pairs[:, 1]], self.beta,
                               self.hydrate, self.thickness, self.calibration, self.rolling_length,
                               self.thickness_factor)

    def power_laws(self):
        """Every property the bond law reads (KERNEL_PROPERTIES) as c Rbar^p: a (9, 2) array
        of (c, p), read off bond_properties at Rbar = 1, 2 and 3 m. With one beta, hydrate
        state and thickness per scene each is a power of the common radius alone, so the
        device derives them from the two radii instead of reading them per bond."""
        one, two, three = (bond_properties(r, r, self.beta, self.hydrate, self.thickness, self.calibration,
                                           self.rolling_length, self.thickness_factor) for r in (1.0, 2.0, 3.0))
        laws = []
        for name in KERNEL_PROPERTIES:
            c, doubled, tripled = (float(getattr(props, name)[0]) for props in (one, two, three))
            p = round(np.log2(doubled / c)) if c != 0.0 and doubled / c > 0.0 else 0
            exponent = name.endswith("_exponent")  # read as is by the kernel
            if not (0 <= p <= (0 if exponent else 3)) or not np.isclose(doubled, c * 2.0**p, rtol=1e-12, atol=0.0) \
                    or not np.isclose(tripled, c * 3.0**p, rtol=1e-12, atol=0.0):
                raise ValueError(f"bond property {name} is not c Rbar^p with p in 0..3 ({c}, {doubled}, {tripled} "
                                 "at Rbar = 1, 2, 3 m): the device cannot derive it from the radii")
            laws.append((c, float(p)))
        return np.array(laws)


# what the bond law reads, in the order of the device's power laws (kernels/bonds.py)
KERNEL_PROPERTIES = ("normal_stiffness", "shear_stiffness", "rolling_stiffness", "tensile_strength",
                     "compressive_strength", "shear_coefficient", "shear_exponent", "rolling_coefficient",
                     "rolling_exponent")
