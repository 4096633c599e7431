"""The paper's biaxial test as a pipeline of loading stages: generate (multi-layer
under-compaction), consolidate (isotropic, servo walls), bond (hydrate bonds at the
contacts, beta from S_Hb), shear (top and bottom walls at a constant strain rate, lateral
walls servo-held at the confining stress). Each stage has its own damping, time step,
stop criterion and outputs, and leaves a checkpoint from which the pipeline can resume.

Sign conventions: stresses and strains compression positive; volumetric strain
eps_v = eps_a + eps_l > 0 is contraction, dilation is negative. SI units.
"""

from __future__ import annotations

import dataclasses
import json
import math
import numbers
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .checkpoint import CheckpointError
from .bonds import BOND_FORMATIONS, ROLLING_LENGTHS, Bonds, beta_for_saturation, bonding_saturation
from .errors import SceneError
from .hydrate import HydrateState
from .scene import PRECISIONS, LinearContact
from .simulation import Simulation
from .timestep import pair_springs
from .specimen import generate, gradation_table, layer_void_ratios, void_ratio

LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3
LOOSEST_VOID_RATIO = 0.4      # planar void ratio: looser disk packings do not jam
MIN_GRAINS_PER_LAYER = 3      # the height of one generation layer, in largest diameters


def _short(value, limit=80):
    """repr of a value cut to ``limit`` characters (error messages never echo megabytes)."""
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + f"... ({len(text)} characters)"


@dataclass
class BiaxialConfig:
    """Everything a biaxial run needs (SI units). Defaults: the paper's test at S_Hb = 24 %."""

    # specimen (Section 3 of the paper; diameters 6-9 mm per docs/physics.md)
    particle_count: int = 6000
    diameter_min: float = 0.006            # m
    diameter_max: float = 0.009            # m
    gradation: list | None = None          # [[diameter_m, cumulative fraction by area], ...]
    grain_density: float = 2650.0          # kg/m^3
    aspect_ratio: float = 2.0              # height / width (40 x 80 cm)
    target_void_ratio: float = 0.21        # planar void ratio after consolidation
    void_ratio_tolerance: float = 0.01
    layers: int = 5
    under_compaction: float = 0.1          # bottom layer looser by this fraction
    generation_void_ratio: float = 0.225   # layer target; consolidation densifies a little more
    generation_strain_rate: float = 7.5    # 1/s: top wall speed limit per metre of loose layer
    generation_stress: float = 5.0e5       # Pa: the most the top wall pushes a layer with...
    generation_stress_height: float = 0.3  # m: ...up to this loose height, in proportion above
    generation_dt_fraction: float = 0.8   # of dt_crit (mhwarp.timestep); at most 1
    generation_local_damping: float | None = None  # Cundall alpha while compacting (None: by layer height)
    generation_friction: float = 0.2       # disk-disk friction while the layers are compacted
    generation_max_steps: int = 200_000
    generation_relax_steps: int = 2000
    # contacts (Eq. 3, paper values)
    normal_stiffness: float = 3.0e8        # N/m
    shear_stiffness: float = 2.0e8         # N/m
    friction: float = 0.5
    local_damping: float = 0.7
    precision: str = "mixed"               # float64 positions, float32 forces (mhwarp.scene)
    # consolidation
    confining_stress: float = 1.0e6        # Pa
    consolidation_friction: float = 0.1    # friction while the specimen densifies toward the target
    consolidation_lock_margin: float = 0.003  # first try: shearing friction on at target + this
    consolidation_attempts: int = 4         # secant corrections of that threshold
    consolidation_dt_fraction: float = 0.8
    consolidation_local_damping: float | None = None  # Cundall alpha (None: local_damping, 0.3 over 2 m tall)
    stress_tolerance: float = 0.01         # relative
    unbalanced_force_tolerance: float = 0.01
    consolidation_max_steps: int = 300_000
    # bonds
    bonding_saturation: float = 0.24       # S_Hb
    pore_filling_saturation: float = 0.26  # S_Hp (bonds nothing; reported)
    pore_pressure: float = 8.0e6           # Pa
    temperature: float = 5.0               # degC
    hydrate_density: float = 900.0         # kg/m^3
    rolling_length: str = "width"
    bond_formation: str = "parallel"       # stress-free bonds beside their contacts, or "takeover"
    bond_gap_tolerance: float = 0.0        # m: bond pairs whose gap is at most this
    # shear
    strain_rate: float = 0.05              # 1/s, axial (docs/numerics.md: the rate ladder)
    shear_ramp_strain: float = 0.002       # the walls reach their speed over this axial strain
    final_axial_strain: float = 0.15
    shear_dt_fraction: float = 0.8
    shear_local_damping: float | None = None  # Cundall alpha while shearing (None: as consolidated)
    max_inertial_number: float = 1.0e-3
    record_every_strain: float = 0.001
    checkpoint_every_strain: float = 0.01
    frame_every_strain: float = 0.005
    # run
    seed: int = 20261214
    output_vtk: bool = True

    def __post_init__(self):
        def positive(name, unit):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or isinstance(value, bool) or not math.isfinite(value) or value <= 0:
                raise SceneError(name, f"{value!r} is not a positive number", f"give a positive number in {unit}")

        for name, unit in (("diameter_min", "m"), ("diameter_max", "m"), ("grain_density", "kg/m^3"),
                           ("aspect_ratio", "(height/width)"), ("target_void_ratio", "(dimensionless)"),
                           ("generation_void_ratio", "(dimensionless)"), ("normal_stiffness", "N/m"),
                           ("shear_stiffness", "N/m"), ("confining_stress", "Pa"), ("strain_rate", "1/s"),
                           ("final_axial_strain", "(dimensionless)"), ("generation_strain_rate", "1/s"),
                           ("generation_stress", "Pa"), ("generation_stress_height", "m"),
                           ("record_every_strain", "(dimensionless)"), ("checkpoint_every_strain", "(dimensionless)"),
                           ("pore_pressure", "Pa"), ("hydrate_density", "kg/m^3"),
                           ("frame_every_strain", "(dimensionless)"), ("stress_tolerance", "(relative)"),
                           ("unbalanced_force_tolerance", "(ratio)"), ("void_ratio_tolerance", "(dimensionless)"),
                           ("max_inertial_number", "(dimensionless)")):
            positive(name, unit)
        if not isinstance(self.particle_count, int) or self.particle_count < 10:
            raise SceneError("particle_count", f"{self.particle_count!r} is not an integer >= 10", "give a disk count")
        if self.diameter_min > self.diameter_max:
            raise SceneError("diameter_min", f"{self.diameter_min} m exceeds diameter_max = {self.diameter_max} m",
                             "give diameter_min <= diameter_max")
        # a planar void ratio below that of the densest disk packing (hexagonal, 0.1027) is out of reach
        if self.target_void_ratio < 0.1027 or self.generation_void_ratio < 0.1027:
            raise SceneError("target_void_ratio", f"{self.target_void_ratio} is below 0.1027, the void ratio of a "
                             "hexagonal disk packing", "give a planar void ratio of at least ~0.15")
        if not 0.0 <= self.bonding_saturation < 1.0:
            raise SceneError("bonding_saturation", f"{self.bonding_saturation} is outside [0, 1)",
                             "give S_Hb as a fraction of the void area, e.g. 0.24")
        total = self.bonding_saturation + self.pore_filling_saturation
        if not 0.0 <= self.pore_filling_saturation < 1.0:
            raise SceneError("pore_filling_saturation", f"S_Hp = {self.pore_filling_saturation} is outside [0, 1)",
                             "give S_Hp as a fraction of the void area, e.g. 0.26")
        if total >= 1.0:
            raise SceneError("pore_filling_saturation", f"S_Hp = {self.pore_filling_saturation} with S_Hb = "
                             f"{self.bonding_saturation} gives S_H >= 1", "keep S_Hb + S_Hp < 1")
        if self.precision not in PRECISIONS:
            raise SceneError("precision", f"{self.precision!r} is not one of {PRECISIONS}",
                             "use 'mixed' (default), 'float32' or 'float64'")
        for name in ("generation_dt_fraction", "consolidation_dt_fraction", "shear_dt_fraction"):
            value = getattr(self, name)
            if not isinstance(value, numbers.Real) or isinstance(value, bool) or not 0.0 < value <= 1.0:
                raise SceneError(name, f"{value!r} is outside (0, 1]: above 1 of the critical step (the highest "
                                 "mode of a disk with six neighbours, rotation included) the step is unstable",
                                 "give a fraction of dt_crit in (0, 1], e.g. 0.8")
        ramp = self.shear_ramp_strain
        if not isinstance(ramp, numbers.Real) or isinstance(ramp, bool) or not 0.0 <= ramp < self.final_axial_strain:
            raise SceneError("shear_ramp_strain", f"{self.shear_ramp_strain!r} is outside [0, final_axial_strain)",
                             "give the axial strain over which the walls reach their speed, e.g. 0.002")
        if self.bond_formation not in BOND_FORMATIONS:
            raise SceneError("bond_formation", f"{self.bond_formation!r} is not one of {BOND_FORMATIONS}",
                             "use 'parallel' (stress-free bonds beside their contacts) or 'takeover'")
        for name in ("friction", "generation_friction", "consolidation_friction"):
            if not 0.0 <= getattr(self, name):
                raise SceneError(name, f"{getattr(self, name)} < 0", "give a friction coefficient >= 0")
        if self.generation_local_damping is not None and not 0.0 <= self.generation_local_damping < 1.0:
            raise SceneError("generation_local_damping", f"{self.generation_local_damping} is outside [0, 1)",
                             "give Cundall's alpha, e.g. 0.7")
        if self.consolidation_local_damping is not None and not 0.0 <= self.consolidation_local_damping < 1.0:
            raise SceneError("consolidation_local_damping", f"{self.consolidation_local_damping} is outside [0, 1)",
                             "give Cundall's alpha, e.g. 0.7")
        if self.shear_local_damping is not None and not 0.0 <= self.shear_local_damping < 1.0:
            raise SceneError("shear_local_damping", f"{self.shear_local_damping} is outside [0, 1)",
                             "give Cundall's alpha, e.g. 0.7")
        if not 0.0 <= self.local_damping < 1.0:
            raise SceneError("local_damping", f"{self.local_damping} is outside [0, 1)",
                             "give Cundall's alpha, e.g. 0.7")
        if not abs(self.consolidation_lock_margin) <= 0.05:
            raise SceneError("consolidation_lock_margin", f"{self.consolidation_lock_margin} is outside [-0.05, 0.05]",
                             "give a small void-ratio margin (the densification left after friction is raised)")
        if not isinstance(self.consolidation_attempts, int) or self.consolidation_attempts < 1:
            raise SceneError("consolidation_attempts", f"{self.consolidation_attempts!r} is not an integer >= 1",
                             "give the number of consolidation attempts (4 by default)")
        if self.layers < 1:
            raise SceneError("layers", f"{self.layers} < 1", "give at least one layer")
        self._check_reachable_geometry()
        # the hydrate regressions must give a positive modulus and strengths
        try:
            self.hydrate
        except ValueError as error:
            raise SceneError("bonds.pore_pressure, bonds.temperature, bonds.hydrate_density", str(error),
                             "give a hydrate state where the regressions of the hydrate's E, q_c and q_t are "
                             "positive (e.g. 8 MPa, 5 degC, 900 kg/m^3)") from None

    def _check_reachable_geometry(self):
        """What the stages cannot do, refused before they run."""
        for name, low, high, unit in (("diameter_max", 0.0, 1.0, "m"), ("normal_stiffness", 0.0, 1.0e13, "N/m"),
                                      ("shear_stiffness", 0.0, 1.0e13, "N/m"), ("grain_density", 1.0, 1.0e5, "kg/m^3"),
                                      ("confining_stress", 0.0, 1.0e9, "Pa"), ("final_axial_strain", 0.0, 0.5, ""),
                                      ("temperature", -273.15, 1.0e3, "degC"), ("under_compaction", 0.0, 0.5, ""),
                                      ("bond_gap_tolerance", 0.0, 1.0, "m")):
            value = getattr(self, name)
            if not isinstance(value, numbers.Real) or not low <= value <= high:
                raise SceneError(name, f"{_short(value)} is outside [{low:g}, {high:g}] {unit}".rstrip(),
                                 f"give a value in [{low:g}, {high:g}] {unit}".rstrip())
        for name, low in (("consolidation_max_steps", 1), ("generation_max_steps", 1), ("generation_relax_steps", 0)):
            value = getattr(self, name)
            if not isinstance(value, int) or isinstance(value, bool) or value < low:
                raise SceneError(name, f"{_short(value)} is not an integer >= {low}", f"give a step count >= {low}")
        for name in ("record_every_strain", "frame_every_strain", "checkpoint_every_strain"):
            if getattr(self, name) >= self.final_axial_strain:
                raise SceneError(name, f"{getattr(self, name)} is not below final_axial_strain = "
                                 f"{self.final_axial_strain}", "give an interval smaller than the final strain")
        # a contact must not overlap by more than a few % of a radius at the confining stress
        overlap = self.confining_stress * self.diameter_max / self.normal_stiffness
        if overlap > 0.05 * 0.5 * self.diameter_min:
            raise SceneError("normal_stiffness", f"{self.normal_stiffness:g} N/m lets disks overlap by about "
                             f"{overlap:.3g} m at {self.confining_stress:g} Pa, more than 5 % of the smallest radius",
                             "give a stiffer contact (the paper: 3e8 N/m) or a lower confining stress")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool) or self.seed < 0:
            raise SceneError("seed", f"{self.seed!r} is not an integer >= 0", "give a non-negative integer seed")
        if self.rolling_length not in ROLLING_LENGTHS:
            raise SceneError("rolling_length", f"{_short(self.rolling_length)} is not one of {ROLLING_LENGTHS}",
                             "use 'width' (ell = B) or 'common_radius' (ell = Rbar)")
        if self.gradation is not None:
            gradation_table(self.gradation)
        # disks do not jam looser than random loose packing (planar void ratio ~0.3)
        for name in ("target_void_ratio", "generation_void_ratio"):
            if getattr(self, name) > LOOSEST_VOID_RATIO:
                raise SceneError(name, f"{getattr(self, name)} is looser than any jammed disk packing "
                                 f"(random loose packing: about 0.30)",
                                 f"give a planar void ratio between 0.15 and {LOOSEST_VOID_RATIO}")
        # each generation layer must be a few grains thick, or it cannot be compacted
        area = self.particle_count * math.pi * (0.25 * (self.diameter_min + self.diameter_max)) ** 2 \
            * (1.0 + self.target_void_ratio)
        width = math.sqrt(area / self.aspect_ratio)
        if width / self.diameter_max < 2.0:
            raise SceneError("aspect_ratio", f"{self.aspect_ratio} with {self.particle_count} disks makes a specimen "
                             f"{width / self.diameter_max:.2g} grains wide", "give an aspect ratio (height/width) that "
                             "leaves at least two grains across")
        per_layer = width * self.aspect_ratio / self.diameter_max / self.layers
        if per_layer < MIN_GRAINS_PER_LAYER:
            raise SceneError("layers", f"{self.layers} layers of a specimen {width * self.aspect_ratio:.3g} m tall are "
                             f"{per_layer:.1f} grains thick", f"give fewer layers (at least {MIN_GRAINS_PER_LAYER} "
                             "grains each) or a taller specimen")
        inertial = self.inertial_number(0.5 * (self.diameter_min + self.diameter_max))
        if inertial > self.max_inertial_number:
            raise SceneError("strain_rate", f"{self.strain_rate} 1/s gives an inertial number {inertial:.2e} above "
                             f"max_inertial_number = {self.max_inertial_number}",
                             "lower the strain rate (or raise max_inertial_number knowingly)")

    def inertial_number(self, mean_diameter):
        """I = strain rate x mean diameter [m] x sqrt(grain density / confining stress)."""
        return self.strain_rate * mean_diameter * math.sqrt(self.grain_density / self.confining_stress)

    @property
    def hydrate(self) -> HydrateState:
        return HydrateState(self.pore_pressure, self.temperature, self.hydrate_density)

    @property
    def contact(self) -> LinearContact:
        return LinearContact(self.normal_stiffness, self.shear_stiffness, self.friction)

    def to_dict(self):
        return dataclasses.asdict(self)


def compression_wave_speed(scene):
    """Speed of compression waves through the packing [m/s]: one mean diameter per
    sqrt(m/K_n) of the mean disk, K_n the stiffest pair normal spring (bond and contact
    for parallel bonds): the long-wave speed of a chain of such disks."""
    normal = pair_springs(scene)[0]
    return float(np.mean(2.0 * scene.radius)) * math.sqrt(normal / float(np.mean(scene.mass)))


def box_dimensions(sim):
    w = sim.wall_state().position
    return -(w[LEFT] + w[RIGHT]), -(w[BOTTOM] + w[TOP])  # width, height


def wall_stresses(sim):
    """(sigma_lateral, sigma_axial) [Pa] from the wall forces: mean of each opposite pair."""
    width, height = box_dimensions(sim)
    f = sim.wall_state().force
    return 0.5 * (f[LEFT] + f[RIGHT]) / height, 0.5 * (f[BOTTOM] + f[TOP]) / width


class Stage:
    """A loading stage: ``run(pipeline, sim) -> sim`` with its own damping, dt and stop
    criterion; ``name`` labels its outputs and checkpoint."""

    name = "stage"

    def log(self, pipeline, message):
        if pipeline.log:
            print(f"  [{self.name}] {message}", file=pipeline.log, flush=True)


class Generate(Stage):
    name = "generate"

    def run(self, pipeline, sim):
        started = time.perf_counter()
        sim, report = generate(pipeline.config, device=pipeline.device, log=pipeline.log)
        report["seconds"] = time.perf_counter() - started
        pipeline.summary["generation"] = report
        return sim


class Consolidate(Stage):
    """Isotropic consolidation to ``confining_stress`` with four servo walls, to force
    balance at ``target_void_ratio``.

    The density is controlled in closed loop. The disks first slide with the low
    ``consolidation_friction``; once the void ratio has come down to a lock threshold the
    shearing friction is switched on, which stops the rearrangement, and the walls bring
    the stress to the target (the contacts still compress: 0.0035 in void ratio at 1 MPa,
    0.015 at 2 MPa) and hold it until force balance. The threshold starts at
    ``target_void_ratio + consolidation_lock_margin`` and is corrected by the secant method,
    each attempt restarting from the generated specimen, until the balanced void ratio is
    within a quarter of ``void_ratio_tolerance`` (at most ``consolidation_attempts``). A
    fixed friction would give a void ratio that depends on the specimen size (the shearing
    friction throughout: 0.2274, 0.2196, 0.2137 at 6,000, 24,000, 100,000 disks).
    """

    name = "consolidate"

    def run(self, pipeline, sim):
        c = pipeline.config
        started = time.perf_counter()
        generated = void_ratio(sim.scene.radius, np.prod(box_dimensions(sim)))
        if generated < c.target_void_ratio:
            pipeline.summary["warnings"].append(
                f"the generated specimen (void ratio {generated:.4f}) is already denser than the target "
                f"{c.target_void_ratio}: raise generation_void_ratio")
        lock_at = c.target_void_ratio + c.consolidation_lock_margin
        tried = []  # (lock threshold, balanced void ratio)
        best = None
        # an attempt may use its share of consolidation_max_steps (creeping packings are
        # left for the next threshold)
        share = max(1000, c.consolidation_max_steps // c.consolidation_attempts)
        for attempt in range(c.consolidation_attempts):
            nxt, report = self.consolidate(pipeline, sim, lock_at, share)
            e, locked = report["void_ratio"], report["locked_at_void_ratio"]
            tried.append((lock_at, e))
            self.log(pipeline, f"attempt {attempt + 1}: friction raised at void ratio {lock_at:.4f} -> "
                     f"{'balanced' if report['balanced'] else 'not balanced'} at {e:.4f} (target "
                     f"{c.target_void_ratio}; unbalanced force ratio {report['unbalanced_force_ratio']:.2e})")
            if report["balanced"] and (best is None or abs(e - c.target_void_ratio)
                                       < abs(best[1]["void_ratio"] - c.target_void_ratio)):
                best = (nxt, report)
            if best is not None and (abs(e - c.target_void_ratio) <= 0.25 * c.void_ratio_tolerance
                                     or lock_at >= generated or (locked is not None and locked > lock_at + 0.002)):
                break  # on target, or no threshold can do better (looser than generated; denser than reachable)
            slope = 1.0
            if len(tried) > 1 and tried[-1][0] != tried[-2][0]:
                slope = (tried[-1][1] - tried[-2][1]) / (tried[-1][0] - tried[-2][0])
            if locked is None:
                break  # never got to the threshold: another threshold changes nothing
            lock_at = min(lock_at + (c.target_void_ratio - e) / min(max(slope, 0.2), 2.0), generated)
        if best is None:
            raise RuntimeError(f"consolidation did not reach force balance in {c.consolidation_attempts} attempts of "
                               f"{share} steps (stress error {report['stress_error']:.3%}, unbalanced force ratio "
                               f"{report['unbalanced_force_ratio']:.2e}); raise consolidation_max_steps")
        nxt, report = best
        report["attempts"] = [{"lock_void_ratio": t, "void_ratio": v} for t, v in tried]
        report["seconds"] = time.perf_counter() - started
        pipeline.summary["consolidation"] = report
        e = report["void_ratio"]
        self.log(pipeline, f"{report['steps']} steps: void ratio {e:.4f} (target {c.target_void_ratio}), layers "
                 f"{np.round(report['layer_void_ratios'], 4).tolist()}, unbalanced force ratio "
                 f"{report['unbalanced_force_ratio']:.2e}")
        if abs(e - c.target_void_ratio) > c.void_ratio_tolerance:
            pipeline.summary["warnings"].append(
                f"void ratio after consolidation {e:.4f} is off the target {c.target_void_ratio} by more than "
                f"{c.void_ratio_tolerance}: adjust generation_void_ratio or consolidation_friction")
        return nxt

    def consolidate(self, pipeline, sim, lock_at, max_steps):
        """One consolidation of the generated ``sim`` (left as it is), the friction raised
        at void ratio ``lock_at``, for at most ``max_steps``; returns (Simulation, report)."""
        c = pipeline.config
        scene = sim.scene_now()
        scene.contact = LinearContact(c.normal_stiffness, c.shear_stiffness, c.consolidation_friction)
        # heavy Cundall damping makes tall specimens creep toward balance: 7,200 disks 4 m tall
        # were still short of it after 40,000 steps with alpha 0.7, balanced in 14,700 with 0.3
        alpha = c.consolidation_local_damping
        if alpha is None:
            alpha = c.local_damping if box_dimensions(sim)[1] <= 2.0 else min(c.local_damping, 0.3)
        scene.local_damping = alpha
        nxt = Simulation(scene, device=pipeline.device)
        nxt.carry_contacts_from(sim)
        nxt.set_dt(c.consolidation_dt_fraction * nxt.critical_dt)
        for wall in range(4):
            nxt.set_wall_servo(wall, c.confining_stress)
        radius = nxt.scene.radius
        locked_step, locked_e, friction = None, None, c.consolidation_friction
        e = void_ratio(radius, np.prod(box_dimensions(nxt)))
        steps, ratio, balanced = 0, float("nan"), False
        while True:
            if locked_step is None and e <= lock_at:
                locked_step, locked_e, friction = steps, e, c.friction
                nxt.set_friction(friction)
            check = 100 if locked_step is None else 500  # finely while the density is still falling
            nxt.run(check)
            steps += check
            previous, e = e, void_ratio(radius, np.prod(box_dimensions(nxt)))
            lateral, axial = wall_stresses(nxt)
            error = max(abs(lateral / c.confining_stress - 1), abs(axial / c.confining_stress - 1))
            if error < c.stress_tolerance:
                if locked_step is not None:
                    ratio = nxt.unbalanced_force_ratio()
                    if ratio < c.unbalanced_force_tolerance:
                        balanced = True
                        break
                elif previous - e < 1e-5:
                    # at the stress but no longer densifying, looser than the threshold
                    if friction > 0.0:
                        friction = 0.0  # let the disks slide freely
                        nxt.set_friction(friction)
                    else:
                        lock_at = e  # as dense as this stress makes it: lock here
            if steps % 10000 < check:
                # the ratio is measured once the friction is raised and the stress is reached
                measured = "" if math.isnan(ratio) else f", unbalanced force ratio {ratio:.2e}"
                self.log(pipeline, f"step {steps}: stress error {error:.3%}, void ratio {e:.4f}{measured}")
            if steps >= max_steps:
                ratio = nxt.unbalanced_force_ratio()
                break
        width, height = box_dimensions(nxt)
        w = nxt.wall_state().position
        layers = layer_void_ratios(nxt.state().position, radius, w[LEFT], -w[RIGHT], w[BOTTOM], -w[TOP], c.layers)
        return nxt, {"steps": steps, "stress_error": error, "unbalanced_force_ratio": ratio, "width": width,
                     "height": height, "void_ratio": e, "layer_void_ratios": layers.tolist(),
                     "layer_spread": float(layers.max() - layers.min()), "friction_raised_at_step": locked_step,
                     "locked_at_void_ratio": locked_e, "balanced": balanced,
                     "local_damping": alpha}


class Bond(Stage):
    name = "bond"

    def run(self, pipeline, sim):
        c = pipeline.config
        width, height = box_dimensions(sim)
        area = width * height
        e = void_ratio(sim.scene.radius, area)
        contacts = sim.contact_state()
        if c.bonding_saturation == 0.0 or len(contacts.pairs) == 0:
            pipeline.summary["bonding"] = {"bond_count": 0, "beta": 0.0}
            self.log(pipeline, "S_Hb = 0: no bonds")
            scene = sim.scene_now()
            scene.contact = c.contact  # the shearing friction from here on
            nxt = Simulation(scene, device=pipeline.device)
            nxt.carry_contacts_from(sim)
            nxt.set_dt(c.consolidation_dt_fraction * nxt.critical_dt)
            return nxt
        pairs = contacts.pairs
        r = sim.scene.radius
        rbar = 2 * r[pairs[:, 0]] * r[pairs[:, 1]] / (r[pairs[:, 0]] + r[pairs[:, 1]])
        beta = beta_for_saturation(c.bonding_saturation, rbar, area, e)
        if c.bond_formation == "parallel":
            # stress-free: the contact keeps its force, the bond carries what comes after
            initial = {}
        else:
            # the bond takes the contact over, starting at the contact's forces
            initial = {"initial_normal_force": contacts.normal_force, "initial_shear_force": contacts.shear_force}
        bonds = Bonds(pairs=pairs, beta=beta, hydrate=c.hydrate, rolling_length=c.rolling_length,
                      formation=c.bond_formation, **initial)
        scene = sim.scene_now(bonds=bonds)
        scene.contact = c.contact  # the shearing friction from here on
        nxt = Simulation(scene, device=pipeline.device)
        nxt.carry_contacts_from(sim)
        nxt.set_dt(c.shear_dt_fraction * nxt.critical_dt)
        props = nxt.model.bond_properties
        report = {"bond_count": len(pairs), "beta": beta, "void_ratio": e, "area": area,
                  "saturation_check": bonding_saturation(beta, rbar, area, e),
                  "bond_normal_stiffness_mean": float(props.normal_stiffness.mean()),
                  "tensile_strength_mean": float(props.tensile_strength.mean()),
                  "compressive_strength_mean": float(props.compressive_strength.mean()),
                  "young_modulus": c.hydrate.young_modulus, "dt": nxt.dt, "critical_dt": nxt.critical_dt,
                  "coordination_bonds": 2 * len(pairs) / len(r)}
        pipeline.summary["bonding"] = report
        self.log(pipeline, f"{len(pairs)} bonds, beta = {beta:.4f} for S_Hb = {c.bonding_saturation}, "
                 f"dt = {nxt.dt:.3g} s ({nxt.dt / nxt.critical_dt:.2f} dt_crit)")
        return nxt


class Shear(Stage):
    name = "shear"

    def run(self, pipeline, sim, progress=None):
        c = pipeline.config
        started = time.perf_counter()
        if progress is None:
            width0, height0 = box_dimensions(sim)
            progress = {"width0": width0, "height0": height0, "start_step": sim.step_count}
            sim.set_dt(c.shear_dt_fraction * sim.critical_dt)
            if c.shear_local_damping is not None:
                sim.set_local_damping(c.shear_local_damping)
        pipeline.progress = progress
        width0, height0 = progress["width0"], progress["height0"]
        speed = 0.5 * c.strain_rate * height0
        mean_diameter = float(np.mean(2 * sim.scene.radius))
        # of the specimen's own disks (the config refused a rate above max_inertial_number)
        inertial = c.inertial_number(mean_diameter)
        if "ramp_step" not in progress:
            # the driven walls start from rest and reach their speed over shear_ramp_strain
            # (half that strain is applied meanwhile); a resumed run keeps its walls' state
            ramp_time = c.shear_ramp_strain / c.strain_rate
            sim.set_wall_velocity(BOTTOM, speed, ramp_time=ramp_time)
            sim.set_wall_velocity(TOP, speed, ramp_time=ramp_time)
            sim.set_wall_servo(LEFT, c.confining_stress)
            sim.set_wall_servo(RIGHT, c.confining_stress)
            progress["ramp_step"] = sim.step_count
            pipeline.summary["shear_start_step"] = sim.step_count
        wave_speed = compression_wave_speed(sim.scene)
        record_steps = max(1, round(c.record_every_strain / (c.strain_rate * sim.dt)))
        # the ramp applies half its strain: half a ramp more reaches final_axial_strain
        total_steps = round((c.final_axial_strain + 0.5 * c.shear_ramp_strain) / (c.strain_rate * sim.dt))
        checkpoint_records = max(1, round(c.checkpoint_every_strain / c.record_every_strain))
        done = sim.step_count - progress["start_step"]
        records = pipeline.records
        k = 0
        while done < total_steps:
            sim.run(min(record_steps, total_steps - done))
            done = sim.step_count - progress["start_step"]
            row = self.measure(sim, width0, height0, inertial)
            for name, value in row.items():
                records.setdefault(name, []).append(value)
            pipeline.write_frame(sim)
            k += 1
            if k % 10 == 0 or done >= total_steps:
                self.log(pipeline, f"axial strain {row['axial_strain']:.2%}  q = {row['q'] / 1e6:.3f} MPa  "
                         f"eps_v = {row['volumetric_strain']:.2%}  intact bonds {int(row['intact_bonds'])}")
            if k % checkpoint_records == 0:
                pipeline.checkpoint(sim, self.name, progress)
                pipeline.write_results(status="running")
        rate = (total_steps * len(sim.scene.radius)) / max(time.perf_counter() - started, 1e-9)
        quasi_static = self.quasi_static(records, c, speed, wave_speed)
        pipeline.summary["shear"] = {"steps": total_steps, "dt": sim.dt, "dt_fraction": sim.dt / sim.critical_dt,
                                     "inertial_number": inertial, "seconds": time.perf_counter() - started,
                                     "particle_steps_per_s": rate, "width0": width0, "height0": height0,
                                     "ramp_strain": c.shear_ramp_strain, **quasi_static}
        if quasi_static["unbalanced_force_ratio_mean"] > c.unbalanced_force_tolerance:
            pipeline.summary["warnings"].append(
                f"shear was not quasi-static: the mean unbalanced force ratio after the ramp was "
                f"{quasi_static['unbalanced_force_ratio_mean']:.2e} (> {c.unbalanced_force_tolerance}); lower "
                f"shear.strain_rate")
        return sim

    @staticmethod
    def quasi_static(records, config, speed, wave_speed):
        """What tells a quasi-static shear: the unbalanced force ratio once the walls are at
        speed (mean and largest), and the wall speed against the compression wave speed."""
        strain = np.asarray(records.get("axial_strain", []))
        ratio = np.asarray(records.get("unbalanced_force_ratio", []))
        after = ratio[strain >= 0.5 * config.shear_ramp_strain]  # the walls are at speed
        if len(after) == 0:
            after = ratio
        return {"unbalanced_force_ratio_mean": float(np.mean(after)) if len(after) else float("nan"),
                "unbalanced_force_ratio_max": float(np.max(after)) if len(after) else float("nan"),
                "wall_speed": speed, "wave_speed": wave_speed, "wall_speed_over_wave_speed": speed / wave_speed}

    @staticmethod
    def measure(sim, width0, height0, inertial):
        width, height = box_dimensions(sim)
        lateral, axial = wall_stresses(sim)
        eps_a = (height0 - height) / height0
        eps_l = (width0 - width) / width0
        contacts = sim.contact_state()
        n = len(sim.scene.radius)
        bonds = sim.bond_state() if sim.model.bond_count else None
        row = {"step": sim.step_count, "time": sim.time, "axial_strain": eps_a, "lateral_strain": eps_l,
               "volumetric_strain": eps_a + eps_l, "sigma1": axial, "sigma3": lateral, "q": axial - lateral,
               "p": 0.5 * (axial + lateral), "kinetic_energy": sim.kinetic_energy(),
               "unbalanced_force_ratio": sim.unbalanced_force_ratio(contacts), "inertial_number": inertial,
               "coordination_contacts": 2 * len(contacts.pairs) / n, "width": width, "height": height}
        if bonds is not None:
            b = bonds
            row["intact_bonds"] = float(np.count_nonzero(b.intact))
            for mode, label in ((1, "tension"), (2, "compression"), (3, "shear"), (4, "rolling")):
                row[f"broken_{label}"] = float(np.count_nonzero(b.break_mode == mode))
            row["coordination_bonds"] = 2 * row["intact_bonds"] / n
            row["coordination_contacts"] += row["coordination_bonds"]
        else:
            row["intact_bonds"] = 0.0
            for label in ("tension", "compression", "shear", "rolling"):
                row[f"broken_{label}"] = 0.0
            row["coordination_bonds"] = 0.0
        return row


UNITS = {"step": "1", "time": "s", "axial_strain": "1", "lateral_strain": "1", "volumetric_strain": "1",
         "sigma1": "Pa", "sigma3": "Pa", "q": "Pa", "p": "Pa", "kinetic_energy": "J/m",
         "unbalanced_force_ratio": "1", "inertial_number": "1", "coordination_contacts": "1",
         "coordination_bonds": "1", "width": "m", "height": "m", "intact_bonds": "1",
         "broken_tension": "1", "broken_compression": "1", "broken_shear": "1", "broken_rolling": "1"}

STAGES = [Generate(), Consolidate(), Bond(), Shear()]


# what a run writes into its folder (mhwarp.output, Pipeline.write_results, plot_run)
RUN_OUTPUTS = ("results.h5", "summary.json", "stress_strain.png", "broken_bonds.png", "checkpoints", "vtk")


def claim_output_folder(folder, overwrite=False):
    """Make ``folder`` this run's: refuse one with another run's outputs (they would mix:
    results overwritten, VTK series appended), or with ``overwrite`` remove those outputs."""
    import shutil

    folder = Path(folder)
    if str(folder) in ("", "."):
        raise SceneError("--output", f"{str(folder)!r} is not a folder of its own", "give a new folder name")
    try:  # a place that cannot be written (read-only, name too long) is found now, not after the stages
        if folder.exists() and not folder.is_dir():
            raise SceneError("--output", f"{folder} is a file", "give a folder name")
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".mhwarp-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise SceneError("--output", f"{_short(str(folder))} cannot be written ({error.strerror or error})",
                         "give a folder you can write to") from None
    found = [name for name in RUN_OUTPUTS if (folder / name).exists()]
    if not found:
        return
    if not overwrite:
        raise SceneError("--output", f"{folder} holds the outputs of another run ({', '.join(found)})",
                         "give a new folder, resume that run with `mhwarp resume`, or pass --overwrite to replace it")
    for name in found:
        path = folder / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()


# memory of a run per disk: the peak resident memory of `mhwarp run` grew by 1.25 kB a disk
# from 300 to 6,000 disks on the CPU (247 to 254 MB); device arrays are 300-1,100 B a disk on
# GPUs (benchmarks/results/throughput-*); assumed three times that, for large-N overheads
BYTES_PER_DISK = 4000
# neighbour slots are indexed i * capacity + k in int32: capacity grows to ~16 slots
MAX_DISKS = 120_000_000


# particle-steps per second of the bonded shear, measured (docs/performance.md, numerics.md):
# this project's 2-core CPU in 'mixed' (one Warp CPU thread), an H100 at 6,000 disks
SHEAR_RATE_ESTIMATE = {"cpu": 7.2e6, "cuda": 2.6e8}


def estimate_shear(config, device):
    """(steps, seconds) the shear stage will take, estimated before anything runs: the
    step from dt_crit of the lightest disk with bond springs of beta = 1 (beta comes from
    the specimen), the rate from SHEAR_RATE_ESTIMATE."""
    import warp as wp

    from .bonds import bond_area_factor
    from .timestep import lattice_max_frequency

    radius = 0.5 * config.diameter_min
    mass = config.grain_density * math.pi * radius**2
    bond = config.hydrate.young_modulus / bond_area_factor(1.0) if config.bonding_saturation > 0 else 0.0
    omega = lattice_max_frequency(mass, radius, config.normal_stiffness + bond,
                                  config.shear_stiffness + 2.0 / 3.0 * bond, bond * (radius**2) / 12.0)
    dt = config.shear_dt_fraction * 2.0 / omega
    steps = (config.final_axial_strain + 0.5 * config.shear_ramp_strain) / (config.strain_rate * dt)
    kind = "cuda" if wp.get_device(device).is_cuda else "cpu"
    return steps, steps * config.particle_count / SHEAR_RATE_ESTIMATE[kind]


def check_fits(config, device):
    """Refuse a specimen that cannot fit the machine, before anything is allocated."""
    import os

    import warp as wp

    count = config.particle_count
    if count > MAX_DISKS:
        raise SceneError("specimen.particle_count", f"{count:,} disks exceed the {MAX_DISKS:,} that the int32 "
                         "neighbour indices address", f"give at most {MAX_DISKS:,} disks")
    needed = count * BYTES_PER_DISK
    d = wp.get_device(device)
    if d.is_cuda:
        have, where = d.total_memory, f"the {d.name}"
    else:
        have, where = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"), "this machine"
    if needed > 0.8 * have:
        raise SceneError("specimen.particle_count", f"{count:,} disks need about {needed / 1e9:.1f} GB "
                         f"({BYTES_PER_DISK} B a disk); {where} has {have / 1e9:.1f} GB",
                         f"give at most {int(0.8 * have / BYTES_PER_DISK):,} disks here")


class Pipeline:
    """Runs the stages of a biaxial test into ``output_dir``: results.h5 (records, summary),
    checkpoints/<stage>.h5, plots, and the VTK series of the shear stage."""

    def __init__(self, config: BiaxialConfig, output_dir="mhwarp-out", device="cpu", log="stderr"):
        self.config = config
        self.output_dir = Path(output_dir)
        self.device = device
        self.log = sys.stderr if log == "stderr" else log  # the stream of now, None for silence
        self.summary = {"warnings": []}
        self.records = {}
        self.progress = None

    def checkpoint(self, sim, stage, progress=None):
        path = self.output_dir / "checkpoints" / f"{stage}.h5"
        extra = {"pipeline": "biaxial", "stage": stage, "config": self.config.to_dict(), "summary": self.summary,
                 "records": self.records, "progress": progress, "output_dir": str(self.output_dir)}
        sim.save_checkpoint(path, extra=extra)

    def run(self, start=0, sim=None, progress=None, overwrite=False):
        """Run the stages from ``start``. A new run (start 0) refuses a folder that holds
        another run's outputs unless ``overwrite``, which removes them first."""
        if start == 0:
            check_fits(self.config, self.device)
            claim_output_folder(self.output_dir, overwrite)
        self.output_dir.mkdir(parents=True, exist_ok=True)
        started = time.perf_counter()
        for index in range(start, len(STAGES)):
            stage = STAGES[index]
            if self.log:
                print(f"stage {index + 1}/{len(STAGES)}: {stage.name}", file=self.log, flush=True)
            if stage.name == "shear":
                self.prepare_shear_outputs(sim, progress)
                sim = stage.run(self, sim, progress)
            else:
                sim = stage.run(self, sim)
            self.checkpoint(sim, stage.name, self.progress)
        self.summary["total_seconds"] = time.perf_counter() - started
        self.summary["device"] = str(sim.device)
        from .analysis import summarize_run
        self.summary["results"] = summarize_run(self.records)
        self.write_results()
        return self.summary

    def prepare_shear_outputs(self, sim, progress=None):
        """VTK frames of the shear stage every ``frame_every_strain`` of axial strain: a
        series continued inside the shear (``progress``), a new one for a shear that starts
        (an older series in the folder, from a run resumed before its shear, is replaced)."""
        import shutil

        self.vtk = None
        if not self.config.output_vtk:
            return
        from .output import VTKSeries
        folder = self.output_dir / "vtk"
        if progress is None and folder.exists():
            shutil.rmtree(folder)
        self.vtk = VTKSeries(folder, resume=(folder / "particles.pvd").exists())
        self.last_frame = None

    def write_frame(self, sim):
        if getattr(self, "vtk", None) is None:
            return
        strain = self.records["axial_strain"][-1]
        index = int(strain / self.config.frame_every_strain + 1e-9)
        if index != self.last_frame:
            self.last_frame = index
            self.vtk.write(sim.step_count, sim.time, sim.state(), sim.scene.radius, sim.bond_state())

    def write_results(self, status="complete"):
        """results.h5 (records so far, summary) and, when complete, summary.json and plots.
        Also written at each shear checkpoint with status 'running', so a long run can be
        followed (and a killed one keeps its records)."""
        from .output import Results
        from .analysis import plot_run

        c = self.config
        parameters = dict(c.to_dict(), summary=json.dumps(self.summary, default=str))
        results = Results(self.output_dir / "results.h5", parameters,
                          {"seed": c.seed, "device": self.summary.get("device")})
        steps = self.records.get("step", [])
        for name, values in self.records.items():
            if name in ("step", "time"):
                continue
            for step, t, value in zip(steps, self.records["time"], values):
                results.record(name, step, t, value, UNITS.get(name, "1"))
        results.flush(status=status)
        if status != "complete":
            return
        (self.output_dir / "summary.json").write_text(json.dumps(self.summary, indent=2, default=str))
        plot_run(self.records, self.output_dir, title=f"S_Hb = {c.bonding_saturation:.0%}, "
                 f"sigma3 = {c.confining_stress / 1e6:g} MPa")


def resume(checkpoint_path, device=None, log="stderr"):
    """Continue a pipeline from a stage checkpoint (after that stage, or inside shear)."""
    sim = Simulation.from_checkpoint(checkpoint_path, device=device)
    extra = sim.checkpoint_extra
    if extra.get("pipeline") != "biaxial":
        raise CheckpointError(f"{checkpoint_path} is not a biaxial pipeline checkpoint")
    config = BiaxialConfig(**extra["config"])
    # the run folder is the one holding this checkpoint (<run>/checkpoints/<stage>.h5), not
    # the path the checkpoint remembers: a copied run resumes in the copy
    path = Path(checkpoint_path).resolve()
    folder = path.parent.parent if path.parent.name == "checkpoints" else path.parent
    pipeline = Pipeline(config, folder, device=str(sim.device), log=log)
    pipeline.summary = extra["summary"]
    pipeline.records = extra["records"]
    names = [s.name for s in STAGES]
    index = names.index(extra["stage"])
    if extra["stage"] == "shear" and extra.get("progress"):
        return pipeline.run(start=index, sim=sim, progress=extra["progress"])
    return pipeline.run(start=index + 1, sim=sim)
