"""Scene description: disks, contact law, walls, bonds, damping (host-side, numpy).

All quantities SI and 2D (per metre of out-of-plane thickness): positions and radii [m],
density [kg/m^3], masses [kg/m], stiffnesses [N/m per m of length, i.e. N/m as in
PFC2D], stresses [Pa]. Every field is validated when set; errors name the field and the fix.
"""

from __future__ import annotations

import copy
import numbers

import numpy as np

from .errors import SceneError
from .physics.laws import ContactLaw, LinearContact  # noqa: F401  (the scene's contact law)

# float32: everything in float32; mixed: positions (disks, walls, bond rest lengths) in
# float64, forces and the rest of the state in float32; float64: everything in float64
PRECISIONS = ("float32", "mixed", "float64")


KIND_NAMES = {"b": "true/false", "c": "complex", "U": "text", "S": "text", "O": "non-numeric", "M": "date",
              "m": "time-span", "V": "structured"}


def _real_values(name, value):
    """``value`` as a numpy array of real numbers (ints or floats), refused when it holds
    booleans, complex numbers, text or objects (numpy would silently cast them: True as 1,
    "1e-3" as 0.001, 1+2j dropping its imaginary part)."""
    try:
        raw = np.asarray(value)
    except (TypeError, ValueError) as error:
        raise SceneError(name, f"cannot be read as numbers ({error})", "give an array of numbers") from None
    if raw.dtype.kind not in "iuf":
        what = KIND_NAMES.get(raw.dtype.kind, raw.dtype.kind)
        raise SceneError(name, f"holds {what} values, not real numbers", "give real numbers (floats or ints)")
    return raw


def _real(name, value, unit=""):
    """A real number (int or float, not bool, not text), finite, as a float."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise SceneError(name, f"{str(value)[:40]!r} is not a number", f"give a number{' in ' + unit if unit else ''}")
    value = float(value)
    if not np.isfinite(value):
        raise SceneError(name, f"{value!r} is not finite", "give a finite number")
    return value


def _finite_array(name, value, shape_tail, dtype=np.float64):
    try:
        array = _real_values(name, value).astype(dtype)
    except (TypeError, ValueError, OverflowError) as error:
        if isinstance(error, SceneError):
            raise
        raise SceneError(name, f"cannot be read as numbers ({error})", "give an array of numbers") from None
    if array.ndim != 1 + len(shape_tail) or array.shape[1:] != shape_tail:
        expected = "(N" + "".join(f", {s}" for s in shape_tail) + ")"
        raise SceneError(name, f"has shape {array.shape}, expected {expected}", f"give an array of shape {expected}")
    if not np.all(np.isfinite(array)):
        bad = int(np.argwhere((~np.isfinite(array.reshape(len(array), -1))).any(axis=1))[0, 0])
        raise SceneError(name, f"entry {bad} is not finite", "give finite values")
    return array


def _positive(name, value, unit, allow_zero=False):
    value = _real(name, value, unit)
    if value < 0.0 or (value == 0.0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise SceneError(name, f"{value:g} {unit} is not {bound}", f"give a value {bound} in {unit}")
    return value


def _broadcast(name, value, count):
    """A scalar or (count,) array of real numbers as (count,)."""
    raw = _real_values(name, value)
    try:
        return np.broadcast_to(raw, (count,))
    except ValueError:
        raise SceneError(name, f"has shape {raw.shape}, expected one value or ({count},)",
                         f"give one value or one per entry ({count})") from None


BOX_NORMALS = ((1.0, 0.0), (-1.0, 0.0), (0.0, 1.0), (0.0, -1.0))  # Walls.box: left, right, bottom, top


class Walls:
    """Rigid walls, each the line ``{x : n . x = position}`` with inward unit normal n.

    A disk of radius r touching wall w meets it through the scene's contact law, with
    ``stiffness[w]`` as the normal law's stiffness (the linear law:
    ``stiffness[w] * (r - (n . x - position))`` [N/m] along n; another normal law: its own
    stiffness parameter, in its unit; None: the default of the scene's normal law, taken
    when a Simulation is made, 3e8 N/m meanwhile) and, with ``friction[w] > 0``,
    the tangential law of the contact's shear stiffness capped at ``friction[w] * F_n``. Each wall is either driven at a
    speed along its normal [m/s] or servo-controlled toward a target stress [Pa] over its
    length, the gap between two opposite walls (``length_walls``) or a fixed length [m].
    """

    def __init__(self, normal, position, stiffness=None, friction=0.0):
        normal = _finite_array("walls.normal", normal, (2,))
        lengths = np.linalg.norm(normal, axis=1)
        if np.any(lengths == 0.0):
            raise SceneError("walls.normal", "a normal is zero", "give unit inward normals")
        self.normal = normal / lengths[:, None]
        count = len(self.normal)
        self.position = _finite_array("walls.position", _broadcast("walls.position", position, count), ())
        # None: the normal law's default, taken by Simulation (with_stiffness); 3e8 N/m till then
        self._stiffness = self._checked_stiffness(3.0e8 if stiffness is None else stiffness, count)
        self.stiffness_default = stiffness is None
        # a default is not edited in place (Simulation would replace the edit): set walls.stiffness instead
        self._stiffness.flags.writeable = not self.stiffness_default
        self.friction = np.array([_positive("walls.friction", f, "(dimensionless)", allow_zero=True)
                                  for f in _broadcast("walls.friction", friction, count).astype(float)])
        self.velocity = np.zeros(count)
        # a speed ramp under way (Simulation.set_wall_velocity): speed aimed at [m/s],
        # progress (1: at speed) and its rate [1/s]
        self.target_velocity = np.zeros(count)
        self.ramp = np.ones(count)
        self.ramp_rate = np.zeros(count)
        self.mode = np.zeros(count, dtype=np.int32)
        self.target_stress = np.zeros(count)
        self.length_walls = -np.ones((count, 2), dtype=np.int32)
        self.fixed_length = np.ones(count)
        self.servo_relaxation = 0.5
        self.servo_max_speed = 1.0

    @property
    def count(self) -> int:
        return len(self.normal)

    @classmethod
    def box(cls, xmin, xmax, ymin, ymax, stiffness=None, friction=0.0) -> "Walls":
        """Four walls: 0 left, 1 right, 2 bottom, 3 top, lengths from the opposite pair."""
        if not (xmax > xmin and ymax > ymin):
            raise SceneError("walls.box", f"x [{xmin}, {xmax}], y [{ymin}, {ymax}] is empty",
                             "give xmin < xmax and ymin < ymax [m]")
        walls = cls(normal=BOX_NORMALS,
                    position=[xmin, -xmax, ymin, -ymax], stiffness=stiffness, friction=friction)
        walls.length_walls[:] = [[2, 3], [2, 3], [0, 1], [0, 1]]
        return walls

    @property
    def stiffness(self):
        """Each wall's normal-law stiffness (N/m for the linear law)."""
        return self._stiffness

    @stiffness.setter
    def stiffness(self, value):  # a stiffness set is given: no longer the law's default
        self._stiffness = self._checked_stiffness(value, self.count)
        self.stiffness_default = False

    @staticmethod
    def _checked_stiffness(value, count):
        return np.array([_positive("walls.stiffness", s, "N/m, or the normal law's unit")
                         for s in _broadcast("walls.stiffness", value, count).astype(float)])

    def with_stiffness(self, stiffness):
        """A copy whose stiffness left at None is ``stiffness`` (the normal law's default)."""
        if not self.stiffness_default:
            return self
        walls = copy.copy(self)
        walls.stiffness = np.full(self.count, float(stiffness))
        return walls

    def set_velocity(self, wall, speed):
        """Drive ``wall`` at ``speed`` [m/s] along its inward normal."""
        self.mode[wall] = 0
        self.velocity[wall] = self.target_velocity[wall] = float(speed)
        self.ramp[wall], self.ramp_rate[wall] = 1.0, 0.0

    def set_servo(self, wall, stress, relaxation=None, max_speed=None):
        """Servo ``wall`` toward the compressive ``stress`` [Pa] (PFC-style gain)."""
        self.mode[wall] = 1
        self.target_stress[wall] = _positive("walls.target_stress", stress, "Pa", allow_zero=True)
        if relaxation is not None:
            if not 0.0 < relaxation <= 1.0:
                raise SceneError("walls.servo_relaxation", f"{relaxation} is outside (0, 1]",
                                 "give a fraction of the stress error closed per step, e.g. 0.5")
            self.servo_relaxation = float(relaxation)
        if max_speed is not None:
            self.servo_max_speed = _positive("walls.servo_max_speed", max_speed, "m/s")

    def box_bounds(self):
        """(xmin, xmax, ymin, ymax) of a box made by :meth:`box`."""
        p = self.position
        return p[0], -p[1], p[2], -p[3]


class Scene:
    """Disks and the laws between them.

    position: (N, 2) [m]; radius: (N,) [m]; density: grain density [kg/m^3] (scalar or
    (N,)); velocity (N, 2) [m/s]; angular_velocity (N,) [rad/s]; angle (N,) [rad];
    precision: 'mixed' (default: float64 positions, float32 forces and state), 'float32'
    or 'float64'; gravity: (2,) [m/s^2];
    local_damping: Cundall's alpha (0: off, 0.7 PFC's quasi-static default);
    external_force (N, 2) [N/m] and external_torque (N,) [N m/m]: constant loads on the
    disks (changeable during a run with Simulation.set_external_load).
    Attributes set after construction: ``contact`` (LinearContact), ``walls`` (Walls or
    None), ``bonds`` (mhwarp.Bonds or None).
    """

    def __init__(self, position, radius, density=2650.0, velocity=None, angular_velocity=None,
                 angle=None, precision="mixed", gravity=(0.0, 0.0), local_damping=0.0,
                 external_force=None, external_torque=None):
        self.position = _finite_array("position", position, (2,))
        count = len(self.position)
        if count == 0:
            raise SceneError("position", "holds no disk", "give at least one disk")
        self.radius = _finite_array("radius", radius, ())
        if len(self.radius) != count:
            raise SceneError("radius", f"has {len(self.radius)} entries for {count} disks",
                             "give one radius [m] per disk")
        if np.any(self.radius <= 0.0):
            bad = int(np.argmax(self.radius <= 0.0))
            raise SceneError("radius", f"disk {bad} has radius {self.radius[bad]:g} m <= 0",
                             "give positive radii in metres")
        density = _broadcast("density", density, count).astype(np.float64)
        if not np.all(np.isfinite(density)) or np.any(density <= 0.0):
            raise SceneError("density", "a density is not positive", "give the grain density in kg/m^3, e.g. 2650")
        self.density = density
        # what the disks imply: a mass and inertia that float64 holds (a radius of 1e-200 m
        # gives a mass of 0, one of 1e200 m an infinite one)
        inertia = 0.5 * density * np.pi * self.radius**4
        bad = ~(np.isfinite(inertia) & (inertia > 0.0))
        if np.any(bad):
            k = int(np.argmax(bad))
            raise SceneError("radius", f"disk {k} (radius {self.radius[k]:g} m, density {density[k]:g} kg/m^3) has a "
                             "mass or moment of inertia of 0 or infinity in float64", "give radii in metres, e.g. "
                             "0.003, and densities in kg/m^3, e.g. 2650")
        self.velocity = np.zeros((count, 2)) if velocity is None else _finite_array("velocity", velocity, (2,))
        self.angular_velocity = (np.zeros(count) if angular_velocity is None
                                 else _finite_array("angular_velocity", angular_velocity, ()))
        self.angle = np.zeros(count) if angle is None else _finite_array("angle", angle, ())
        for name in ("velocity", "angular_velocity", "angle"):
            if len(getattr(self, name)) != count:
                raise SceneError(name, f"has {len(getattr(self, name))} entries for {count} disks",
                                 "give one entry per disk")
        if not isinstance(precision, str) or precision not in PRECISIONS:
            raise SceneError("precision", f"{precision!r} is not one of {PRECISIONS}",
                             "use 'mixed' (default), 'float32' or 'float64'")
        self.precision = precision
        self.gravity = _finite_array("gravity", [gravity], (2,))[0]
        if not 0.0 <= _real("local_damping", local_damping) < 1.0:
            raise SceneError("local_damping", f"{local_damping} is outside [0, 1)",
                             "give Cundall's alpha, 0 (off) to 0.7 (PFC's quasi-static default)")
        self.local_damping = float(local_damping)
        self.has_external_load = external_force is not None or external_torque is not None
        self.external_force = (np.zeros((count, 2)) if external_force is None
                               else _finite_array("external_force", external_force, (2,)))
        self.external_torque = (np.zeros(count) if external_torque is None
                                else _finite_array("external_torque", external_torque, ()))
        for name in ("external_force", "external_torque"):
            if len(getattr(self, name)) != count:
                raise SceneError(name, f"has {len(getattr(self, name))} entries for {count} disks",
                                 "give one entry per disk")
        self.contact = LinearContact()
        self.walls: Walls | None = None
        self.bonds = None

    @property
    def count(self) -> int:
        return len(self.radius)

    @property
    def mass(self):
        """Disk masses rho pi R^2 [kg/m]."""
        return self.density * np.pi * self.radius**2

    @property
    def inertia(self):
        """Disk moments of inertia m R^2 / 2 [kg m]."""
        return 0.5 * self.mass * self.radius**2

    def box_area(self):
        """Area of the wall box [m^2]."""
        if self.walls is None or self.walls.count != 4:
            raise SceneError("walls", "no wall box to take the specimen area from",
                             "give area= explicitly or set scene.walls = Walls.box(...)")
        xmin, xmax, ymin, ymax = self.walls.box_bounds()
        return (xmax - xmin) * (ymax - ymin)
