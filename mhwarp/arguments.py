"""What a Simulation is given, checked, and what a results file says of its scene.

``check_arguments`` refuses a Simulation's arguments as the command line refuses a scene
file's values (a wrong type is named, not coerced); ``check_time_step`` the time step it
is made with or changed to (Simulation.set_dt); ``scene_parameters`` is the resolved scene
as plain values, the parameters of a results file (mhwarp.io.writers.ResultsWriter, through
Simulation.scene_parameters).
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import SceneError
from .physics.bonds import Bonds
from .scene import Scene

__all__ = ["check_arguments", "check_time_step", "scene_parameters"]


def scene_parameters(scene, contact=None):
    """The resolved scene as plain values for a results file."""
    c = scene.contact if contact is None else contact
    params = {"particle_count": scene.count, "precision": scene.precision,
              "radius_min": float(scene.radius.min()), "radius_max": float(scene.radius.max()),
              "density": float(np.mean(scene.density)), **c.scene_values(), "local_damping": scene.local_damping,
              "gravity": scene.gravity.tolist()}
    if scene.walls is not None:
        params["wall_count"] = scene.walls.count
        params["wall_stiffness"] = scene.walls.stiffness.tolist()
    if getattr(scene, "members", None) is not None:
        params["members"] = len(scene.members) - 1
    if scene.bonds is not None and not isinstance(scene.bonds, Bonds):  # a batch's (mhwarp.batch.MemberBonds)
        params["bond_count"] = len(scene.bonds.pairs)
    elif scene.bonds is not None:
        b = scene.bonds
        params.update(bond_count=len(b.pairs), bond_beta=b.beta, bond_thickness=str(b.thickness),
                      bond_thickness_factor=b.thickness_factor,
                      bond_rolling_length=b.rolling_length, bond_calibration=b.calibration.name,
                      hydrate_pore_pressure=b.hydrate.pore_pressure, hydrate_temperature=b.hydrate.temperature,
                      hydrate_density=b.hydrate.density, hydrate_young_modulus=b.hydrate.young_modulus,
                      hydrate_compressive_strength=b.hydrate.compressive_strength,
                      hydrate_tensile_strength=b.hydrate.tensile_strength)
    return params


def check_time_step(name, value):
    """A time step [s]: a positive finite real number (not bool, not text)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not (0.0 < float(value) < math.inf):
        raise SceneError(name, f"{str(value)[:40]!r} is not a positive number of seconds",
                         "give a time step in s, e.g. 1e-8, or None for half the critical step")
    return float(value)


def check_arguments(scene, **arguments):
    """The arguments of a Simulation, refused as the command line refuses a scene file's
    values: a wrong type is named, not coerced (dt="1e-8", graph_steps=1.5, use_graph="no")."""
    if not isinstance(scene, Scene):
        raise SceneError("scene", f"is a {type(scene).__name__}, not an mhwarp.Scene", "give mhwarp.Scene(...)")
    a = arguments
    if a["dt"] is not None:
        check_time_step("dt", a["dt"])
    for name in ("skin", "max_initial_overlap"):
        value = a[name]
        if value is None:
            continue
        if isinstance(value, bool) or not isinstance(value, numbers.Real) or not 0.0 <= float(value) < math.inf:
            raise SceneError(name, f"{str(value)[:40]!r} is not a number >= 0", "give a number >= 0 or None for "
                             "the default")
    for name in ("graph_steps", "neighbor_capacity", "cell_capacity"):
        value = a[name]
        if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 1:
            raise SceneError(name, f"{str(value)[:40]!r} is not a whole number >= 1", "give an int >= 1")
    for name in ("allow_unstable", "use_graph", "specialize"):
        if not isinstance(a[name], (bool, np.bool_)):
            raise SceneError(name, f"{str(a[name])[:40]!r} is not True or False", "give True or False")
    if a["rebuild"] not in ("skin", "always"):
        raise SceneError("rebuild", f"{str(a['rebuild'])[:40]!r} is not 'skin' or 'always'", "give 'skin' "
                         "(default) or 'always'")
    seed = a["seed"]
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0):
        raise SceneError("seed", f"{str(seed)[:40]!r} is not an integer >= 0", "give an int >= 0 or None")
    if a["parameters"] is not None and not isinstance(a["parameters"], dict):
        raise SceneError("parameters", f"is a {type(a['parameters']).__name__}, not a dict", "give a dict or None")
    if scene.walls is not None:  # each wall's stiffness in the range of the normal law's parameter it stands for
        parameter = scene.contact.wall_stiffness_parameter
        for w, stiffness in enumerate(scene.walls.stiffness):
            try:
                parameter.check(stiffness)
            except SceneError as refused:
                raise SceneError(f"walls.stiffness[{w}]", refused.problem,
                                 f"give a stiffness of the {parameter.key} range, in {parameter.unit}") from None
