"""Specimen generation by the multi-layer under-compaction method (Jiang, Konrad & Leroueil
2003): the specimen is built layer by layer, each compacted by the top wall to a target
void ratio, the lower layers deliberately looser (under-compacted) because compacting the
upper ones densifies them, so that the final specimen is uniform.

The layers are compacted with a low friction (``generation_friction``, 0.2), not
frictionless: a wall pushing frictionless disks drives a compaction front that leaves the
upper part of each layer near random close packing (void ratio 0.18-0.20), which no later
friction loosens and which grows with the layer, so the consolidated void ratio fell with
the specimen size (shearing friction throughout: 0.216, 0.205 and 0.195 at 6,000, 24,000 and
100,000 disks). With 0.2 the front is looser (0.227, 0.220, 0.214) while every layer still
reaches its target height. Units SI.
"""

from __future__ import annotations

import math
import sys

import numpy as np

from ..errors import SceneError
from ..scene import Scene, Walls
from ..simulation import Simulation


def gradation_table(gradation):
    """The gradation as an (n, 2) array of (diameter [m], cumulative fraction finer), or a
    SceneError that says what is wrong with it."""
    try:
        table = np.asarray(gradation, dtype=np.float64)
    except (TypeError, ValueError):
        raise SceneError("specimen.gradation", "is not a table of numbers (ragged rows or text)",
                         "give rows [diameter_m, cumulative_fraction], two numbers each") from None
    if table.ndim != 2 or table.shape[1] != 2 or len(table) < 2:
        raise SceneError("specimen.gradation", "is not a table of [diameter, fraction finer] rows",
                         "give rows [diameter_m, cumulative_fraction] with at least two rows")
    d, finer = table[:, 0], table[:, 1]
    if not np.all(np.isfinite(table)) or np.any(np.diff(d) <= 0) or np.any(np.diff(finer) < 0) \
            or not math.isclose(finer[-1], 1.0) or d[0] <= 0:
        raise SceneError("specimen.gradation", "diameters must increase, fractions must not decrease and end at 1",
                         "sort the rows by diameter and give cumulative fractions up to 1.0")
    return table


def sample_diameters(count, diameter_min, diameter_max, rng, gradation=None):
    """``count`` diameters [m]: uniform in [min, max], or following ``gradation``, a table of
    (diameter [m], cumulative fraction finer by solid area) rows, increasing, ending at 1."""
    if gradation is None:
        return rng.uniform(diameter_min, diameter_max, size=count)
    table = gradation_table(gradation)
    d, finer = table[:, 0], table[:, 1]
    mass_fraction = np.diff(finer)
    middle = 0.5 * (d[1:] + d[:-1])
    number_weight = mass_fraction / middle**2  # a class's number of disks goes as its area share / d^2
    cls = rng.choice(len(middle), size=count, p=number_weight / number_weight.sum())
    return rng.uniform(d[cls], d[cls + 1])


def loose_layer(radius, width, y0, rng):
    """Disks of ``radius`` on a square lattice of pitch 2.1 r_max in [0, width], from height
    y0, each moved by up to 2 % of the pitch in x and y (less than the smallest gap, so no
    two disks touch)."""
    pitch = 2.1 * radius.max()
    columns = max(1, int(width // pitch))
    k = np.arange(len(radius))
    jitter = rng.uniform(-0.02, 0.02, size=(2, len(k))) * pitch
    x = (k % columns + 0.5) * pitch + jitter[0]
    y = y0 + (k // columns + 0.5) * pitch + jitter[1]
    return np.stack([x, y], axis=1), y0 + (len(k) // columns + 1) * pitch


def void_ratio(radius, area):
    solid = float(np.sum(np.pi * radius**2))
    return (area - solid) / solid


def layer_void_ratios(position, radius, xmin, xmax, ymin, ymax, layers):
    """Void ratio of ``layers`` equal horizontal bands (solid area of the disks by centre)."""
    edges = np.linspace(ymin, ymax, layers + 1)
    band = np.clip(np.searchsorted(edges, position[:, 1], side="right") - 1, 0, layers - 1)
    solid = np.bincount(band, weights=np.pi * radius**2, minlength=layers)
    area = (xmax - xmin) * np.diff(edges)
    return (area - solid) / solid


def generate(config, device="cpu", log="stderr", checkpoint=None, resume=None, threads=None):
    """Build the specimen of ``config`` (mhwarp.biaxial.BiaxialConfig); returns
    (Simulation at the end of generation, report dict). ``checkpoint(sim, progress)``, when
    given, is called after every layer but the last; ``resume=(sim, progress)`` continues
    from such a checkpoint to the same bits as a generation not stopped (the random
    generator's state is part of ``progress``). ``threads``: the CPU threads of its
    Simulations (as for a Simulation)."""
    log = sys.stderr if log == "stderr" else log
    rng = np.random.default_rng(config.seed)
    diameters = sample_diameters(config.particle_count, config.diameter_min, config.diameter_max, rng,
                                 config.gradation)
    radius = 0.5 * diameters
    solid = np.sum(np.pi * radius**2)
    area = solid * (1.0 + config.generation_void_ratio)
    width = math.sqrt(area / config.aspect_ratio)
    layers = config.layers
    share = np.array_split(np.arange(config.particle_count), layers)
    # under-compaction: layer k (0 = bottom) targets e_g (1 + U (L-1-k)/(L-1))
    under = [config.under_compaction * (layers - 1 - k) / max(layers - 1, 1) for k in range(layers)]
    targets = [config.generation_void_ratio * (1.0 + u) for u in under]
    contact = config.contact_with_friction(config.generation_friction)
    position = np.zeros((0, 2))
    top_target = 0.0
    mean_radius = float(np.mean(radius))
    done = []  # per layer: how it was compacted
    sim = None
    first = 0
    if resume is not None:
        sim, progress = resume
        first, top_target, done = progress["layers_done"], progress["top_target"], list(progress["layers"])
        rng.bit_generator.state = progress["rng"]
        position = sim.state().position
    for k, members in enumerate(share):
        if k < first:
            continue
        y0 = 0.0 if k == 0 else float(np.max(position[:, 1] + radius[: len(position)]))
        new, top = loose_layer(radius[members], width, y0, rng)
        position = np.concatenate([position, new])
        count = len(position)
        # Cundall damping resists every moving disk in proportion to the force it carries, so
        # a tall loose column compacts slowly under alpha = 0.7 (a 3.4 m layer took 87,000
        # steps, the next one 136,000); layers over 1 m get 0.3 (38,000 and 39,000 steps)
        alpha = config.generation_local_damping
        if alpha is None:
            alpha = 0.7 if top - y0 <= 1.0 else 0.3
        scene = Scene(position=position, radius=radius[:count], density=config.grain_density,
                      precision=config.precision, local_damping=alpha)
        scene.contact = contact
        scene.walls = Walls.box(0.0, width, 0.0, top + radius.max(), stiffness=contact.wall_stiffness)
        top_target += np.sum(np.pi * radius[members] ** 2) * (1.0 + targets[k]) / width
        # Taller layers resist the wall more at a given speed (the servo then slows down and a
        # layer of 1 m took 180,000 steps at 0.5 MPa), so the pushing stress grows with the
        # loose height above generation_stress_height; and the wall speed limit scales with
        # the layer (2 m/s for the 0.27 m loose layers of the default 6,000-disk specimen),
        # up to the speed whose dynamic stress rho_s v^2 is 5 % of the pushing stress.
        loose_height = top - y0
        stress = config.generation_stress * max(1.0, loose_height / config.generation_stress_height)
        speed = min(config.generation_strain_rate * loose_height, math.sqrt(0.05 * stress / config.grain_density))
        scene.walls.set_servo(3, stress, max_speed=speed)
        sim = Simulation(scene, dt=None, device=device, threads=threads)
        sim.set_dt(config.generation_dt_fraction * sim.critical_dt)
        # the top wall pushes with at most that stress, at most at the speed limit,
        # until the layers below it have the target height (or cannot be compacted further)
        steps = 0
        pushing = 0
        height = -sim.wall_state().position[3]
        while True:
            sim.run(200)
            steps += 200
            walls = sim.wall_state()
            before, height = height, -walls.position[3]
            # the layer is as compact as generation_stress makes it once the wall has pushed
            # with ~that stress while hardly moving (creeping) for a while
            creeping = before - height < 1e-3 * mean_radius
            pushing = pushing + 1 if walls.force[3] / width > 0.9 * stress and creeping else 0
            if height <= top_target or pushing >= 5 or steps > config.generation_max_steps:
                break
        stop = "height" if height <= top_target else "pushed" if pushing >= 5 else "max_steps"
        sim.set_wall_velocity(3, 0.0)
        sim.run(config.generation_relax_steps)
        position = sim.state().position
        e_now = void_ratio(radius[:count], width * (-sim.wall_state().position[3]))
        done.append({"disks": count, "void_ratio": e_now, "target": targets[k], "steps": steps, "stop": stop,
                     "loose_height": loose_height, "stress": stress, "wall_speed_limit": speed,
                     "local_damping": alpha})
        if log:
            print(f"  [generate] layer {k + 1}/{layers}: {count} disks, void ratio {e_now:.4f} "
                  f"(layer target {targets[k]:.4f}), {steps} steps", file=log, flush=True)
        if checkpoint is not None and k + 1 < layers:
            checkpoint(sim, {"layers_done": k + 1, "top_target": float(top_target), "layers": done,
                             "rng": rng.bit_generator.state})
    walls = sim.wall_state()
    height = -walls.position[3]
    report = {"width": width, "height": height, "void_ratio": void_ratio(radius, width * height),
              "layer_targets": targets, "layers": done}
    return sim, report
