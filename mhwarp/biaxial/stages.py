"""The loading stages of the biaxial test, each a Stage with its own damping, time step,
stop criterion and resume state: Generate (multi-layer under-compaction), Consolidate
(isotropic, servo walls), Bond (hydrate bonds at the contacts, beta from S_Hb), Shear (top
and bottom walls at a constant strain rate, lateral walls servo-held at the confining
stress). A scene lists the stages it runs (``run.stages``); STAGE_TYPES names them.

Sign conventions: stresses and strains compression positive; volumetric strain
eps_v = eps_a + eps_l > 0 is contraction, dilation is negative. SI units.
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..engine.geometry import pairs_within
from ..engine.timestep import pair_springs
from ..errors import SceneError, StageError
from ..io.triggers import Increment
from ..io.writers import Writer
from ..physics.bonds import BREAK_MODE_NAMES, Bonds, beta_for_saturation, bonding_saturation
from ..progress import Progress
from ..simulation import Simulation
from .specimen import generate, layer_void_ratios, void_ratio

LEFT, RIGHT, BOTTOM, TOP = 0, 1, 2, 3
BROKEN_LABELS = [BREAK_MODE_NAMES[k] for k in (1, 2, 3, 4)]  # tension, compression, shear, rolling
DENSE_RECORDS = 10  # record intervals at the start of the shear recorded ten times as often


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
    """A loading stage: ``run(pipeline, sim, resume=None) -> sim`` with its own damping, dt
    and stop criterion; ``name`` labels its outputs and checkpoint. ``resume``: the state
    this stage saved in a checkpoint taken inside it (None: the stage starts). A stage
    that checkpoints inside itself calls ``pipeline.checkpoint(sim, self.name, state)``."""

    name = "stage"
    needs = ()  # stages that must have run before this one

    def log(self, pipeline, message):
        if pipeline.log:
            print(f"  [{self.name}] {message}", file=pipeline.log, flush=True)


class Generate(Stage):
    name = "generate"

    def run(self, pipeline, sim, resume=None):
        """Layer by layer; a checkpoint after each layer but the last, from which ``mhwarp
        resume`` generates the rest (a million disks take minutes a layer on a GPU)."""
        started = time.perf_counter() - (resume or {}).get("seconds", 0.0)

        def checkpoint(layer_sim, progress):
            progress["seconds"] = time.perf_counter() - started
            pipeline.checkpoint(layer_sim, self.name, progress=progress)

        if resume:
            self.log(pipeline, f"resuming after layer {resume['layers_done']}")
        sim, report = generate(pipeline.config, device=pipeline.device, log=pipeline.log, checkpoint=checkpoint,
                               resume=(sim, resume) if resume else None, threads=pipeline.threads)
        report["seconds"] = time.perf_counter() - started
        short = [k + 1 for k, layer in enumerate(report.get("layers", [])) if layer.get("stop") == "max_steps"]
        if short:
            pipeline.summary["warnings"].append(
                f"generation layer(s) {short} stopped at generation_max_steps before their target height: "
                "raise specimen.generation_max_steps (or check a very stiff contact law, which shrinks dt)")
        pipeline.summary["generation"] = report
        return sim


class Consolidate(Stage):
    """Isotropic consolidation to ``confining_stress`` with four servo walls, to force
    balance at ``target_void_ratio``, by a descent of the friction.

    The disks are brought to force balance at the stress with the friction
    ``consolidation_friction`` (unset: the shearing friction); while the balanced void
    ratio is looser than the target by more than a quarter of ``void_ratio_tolerance``
    (the band), the friction is lowered (the first time by a third, then along the secant
    of balanced void ratio against friction, aimed in the upper half of the band, 10-40 %
    a level, never past halfway to a friction known to end too dense) and the specimen,
    carried on from where it is, is balanced again. In the band the shearing friction is
    switched on and the specimen balanced once more (raising the friction at balance
    moves the void ratio by 1e-4 or less). A level that ends denser than the band starts
    again from the generated specimen at the secant between the last two levels (a first
    level too dense: twice the friction), within the frictions known to end too loose and
    too dense, if the generated specimen is looser than the band, fewer than
    ``consolidation_attempts`` starts were made and the steps left cover another start as
    long as this one; otherwise, or once the frictions known too loose and too dense are
    within 2 %, the level is kept and ``stop`` in the report says why. Each balance takes a
    few wave transits of the specimen's height. A checkpoint is written at every balanced
    level that goes on (not at one that starts again), from which ``mhwarp resume``
    continues the descent (a start again after a resume reads ``checkpoints/generate.h5``).

    Balancing at a friction (force balance, not a void ratio reached in motion) is what
    makes the result reproducible: the void ratio at balance is a property of the packing
    and the friction, while a friction raised at a void-ratio threshold catches a moving
    packing whose further densification depends on its momentum (6,000 disks, the earlier
    scheme: raised at 0.2130, 0.2101 and 0.2117, it balanced at 0.2129, 0.2067 and 0.2080).
    """

    name = "consolidate"
    needs = ("generate",)

    def run(self, pipeline, sim, resume=None):
        c = pipeline.config
        resume = resume or {}
        started = time.perf_counter() - resume.get("seconds", 0.0)  # seconds of the stage before a resume
        if resume:
            self.log(pipeline, f"resuming the descent at friction {resume['friction']:.4g} after "
                     f"{resume['steps']} steps")
        else:
            generated = void_ratio(sim.scene.radius, np.prod(box_dimensions(sim)))
            if generated < c.target_void_ratio:
                pipeline.summary["warnings"].append(
                    f"the generated specimen (void ratio {generated:.4f}) is already denser than the target "
                    f"{c.target_void_ratio}: raise generation_void_ratio")
        first = c.friction if c.consolidation_friction is None else c.consolidation_friction
        state = dict(resume) if resume else {
            "attempt": 1, "friction": first, "levels": [], "steps": 0, "final": False,
            "generated_void_ratio": generated, "starts": [first]}
        # keys a checkpoint of the first form of the descent lacks
        state.setdefault("start_steps", 0)
        state.setdefault("too_dense", None)
        state.setdefault("too_loose", None)
        nxt = sim if resume else self.start(pipeline, sim, state["friction"])
        while True:
            report = self.descend(pipeline, nxt, state, lambda: time.perf_counter() - started)
            if state.get("restart") is None:
                break
            # denser than the band: start again from the generated specimen
            friction = state.pop("restart")
            if resume:
                sim = self.generated_specimen(pipeline)
                resume = None
            state.update(attempt=state["attempt"] + 1, friction=friction, final=False,
                         starts=state["starts"] + [friction], start_steps=state["steps"])
            self.log(pipeline, f"void ratio {report['void_ratio']:.4f} is denser than the target "
                     f"{c.target_void_ratio}: starting again from the generated specimen at friction {friction:.4g}")
            nxt = self.start(pipeline, sim, friction)
        if not report["balanced"]:
            raise StageError(
                f"consolidation did not reach force balance at friction {state['friction']:.4g} within "
                f"consolidation_max_steps = {c.consolidation_max_steps} (stress error {report['stress_error']:.3g} "
                f"against stress_tolerance {c.stress_tolerance:g}, unbalanced force ratio "
                f"{report['unbalanced_force_ratio']:.3g} against unbalanced_force_tolerance "
                f"{c.unbalanced_force_tolerance:g}, last change of void ratio {report['void_ratio_change']:.2g} "
                f"against {max(0.02 * 0.25 * c.void_ratio_tolerance, 1e-5):.2g}); run again with a larger "
                "consolidation_max_steps or looser tolerances (mhwarp run ... --overwrite)")
        report["seconds"] = time.perf_counter() - started
        pipeline.summary["consolidation"] = report
        e = report["void_ratio"]
        self.log(pipeline, f"{report['steps']} steps: void ratio {e:.4f} (target {c.target_void_ratio}), layers "
                 f"{np.round(report['layer_void_ratios'], 4).tolist()}, unbalanced force ratio "
                 f"{report['unbalanced_force_ratio']:.2e}")
        last = report["levels"][-1] if report["levels"] else None
        if abs(e - c.target_void_ratio) > c.void_ratio_tolerance:
            if last is not None and c.friction < last["friction"] and e < last["void_ratio"]:
                why = (f"the shearing friction {c.friction:g} let the specimen densify from {last['void_ratio']:.4f} "
                       f"(at friction {last['friction']:.4g}): the target cannot be held at that friction; raise "
                       "contact.friction or lower target_void_ratio")
            else:
                why = f"{report['stop'] or 'the descent ended'}; adjust generation_void_ratio or target_void_ratio"
            pipeline.summary["warnings"].append(
                f"void ratio after consolidation {e:.4f} is off the target {c.target_void_ratio} by more than "
                f"{c.void_ratio_tolerance}: {why}")
        return nxt

    @staticmethod
    def generated_specimen(pipeline):
        """This run's generated specimen, from checkpoints/generate.h5 (a start again after a
        resume): refused when missing, unfinished, or another run's."""
        path = pipeline.output_dir / "checkpoints" / "generate.h5"
        if not path.exists():
            raise StageError(f"the consolidation must start again from the generated specimen, and {path} is "
                             "missing: resume in the run's own folder")
        sim = Simulation.from_checkpoint(path, device=pipeline.device, threads=pipeline.threads)
        extra, c = sim.checkpoint_extra, pipeline.config
        stored = extra.get("config", {})
        unfinished = not extra.get("finished", True) and extra.get("progress")
        if unfinished or sim.scene.radius.size != c.particle_count or stored.get("seed") != c.seed:
            why = "unfinished" if unfinished else "another seed or size"
            raise StageError(f"{path} is not this run's generated specimen ({why}): resume in the run's own folder")
        return sim

    def start(self, pipeline, sim, friction):
        """A Simulation of the generated ``sim`` (left as it is) at ``friction``, the
        consolidation's damping and dt, the four walls servo-held at the confining stress."""
        c = pipeline.config
        scene = sim.scene_now()
        scene.contact = c.contact_with_friction(friction)
        scene.local_damping = self.damping(c, sim)
        nxt = Simulation(scene, device=pipeline.device, threads=pipeline.threads)
        nxt.carry_contacts_from(sim)
        nxt.set_dt(c.consolidation_dt_fraction * nxt.critical_dt)
        for wall in range(4):
            nxt.set_wall_servo(wall, c.confining_stress)
        return nxt

    @staticmethod
    def damping(c, sim):
        # heavy Cundall damping slows the long waves of tall specimens: a column 0.2 m wide
        # and 6.6 m tall (24,000 disks) balanced in 12,000 steps with alpha 0.7 and 9,000
        # with 0.3 (benchmarks/results/consolidation-damping-cpu.md, -precision-cpu.md)
        if c.consolidation_local_damping is not None:
            return c.consolidation_local_damping
        return c.local_damping if box_dimensions(sim)[1] <= 2.0 else min(c.local_damping, 0.3)

    def balance(self, pipeline, sim, state):
        """Run ``sim`` to force balance at the stress within what is left of
        consolidation_max_steps: the wall stresses within stress_tolerance, the unbalanced
        force ratio below its tolerance, and the void ratio settled (changed by less than a
        fiftieth of the band, at least 1e-5, over the last check). Checked once a wave transit of the
        specimen's height (every 500 steps where a transit is shorter) and not before two
        transits: a lowered friction sets the disks sliding only gradually, and checked at
        once a packing still at rest would pass. The last check may end up to one check
        past the budget. Returns (balanced, stress error, unbalanced force ratio, steps)."""
        c = pipeline.config
        transit = box_dimensions(sim)[1] / compression_wave_speed(sim.scene) / sim.dt
        check = int(max(500, 500 * round(transit / 500)))
        settled = max(0.02 * 0.25 * c.void_ratio_tolerance, 1e-5)
        radius = sim.scene.radius
        steps, ratio = 0, float("nan")
        e = void_ratio(radius, np.prod(box_dimensions(sim)))
        while state["steps"] < c.consolidation_max_steps:
            sim.run(check)
            steps += check
            state["steps"] += check
            previous, e = e, void_ratio(radius, np.prod(box_dimensions(sim)))
            error = self.stress_error(c, sim)
            state["void_ratio_change"] = abs(previous - e)
            if error < c.stress_tolerance and steps >= 2 * transit and abs(previous - e) < settled:
                ratio = sim.unbalanced_force_ratio()
                if ratio < c.unbalanced_force_tolerance:
                    return True, error, ratio, steps
            if steps % 10000 < check:
                measured = "" if math.isnan(ratio) else f", unbalanced force ratio {ratio:.2e}"
                self.log(pipeline, f"step {state['steps']}: stress error {error:.3%}, void ratio {e:.4f}{measured}")
        return False, self.stress_error(c, sim), sim.unbalanced_force_ratio(), steps

    @staticmethod
    def secant(a, b, aim):
        """The friction at which the line through levels ``a`` and ``b`` (friction, balanced
        void ratio) reaches void ratio ``aim``."""
        slope = (a["friction"] - b["friction"]) / max(a["void_ratio"] - b["void_ratio"], 1e-6)
        return b["friction"] + (aim - b["void_ratio"]) * slope

    @staticmethod
    def stress_error(c, sim):
        lateral, axial = wall_stresses(sim)
        return max(abs(lateral / c.confining_stress - 1), abs(axial / c.confining_stress - 1))

    def descend(self, pipeline, sim, state, elapsed):
        """Balance ``sim`` at ``state['friction']``, lower the friction toward the target and
        balance again until in the band, then balance with the shearing friction; ``state``
        (levels, steps, friction, the frictions known too dense and too loose) is updated
        and checkpointed at each level (``elapsed()``: the stage's seconds so far). Sets
        ``state['restart']`` to the friction of a new start when one is due."""
        c = pipeline.config
        target, band = c.target_void_ratio, 0.25 * c.void_ratio_tolerance
        aim = target + 0.5 * band  # the void ratio falls ever faster as the friction goes to 0
        radius = sim.scene.radius
        while True:
            balanced, error, ratio, steps = self.balance(pipeline, sim, state)
            e = void_ratio(radius, np.prod(box_dimensions(sim)))
            if not balanced:
                break
            friction = state["friction"]
            if state["final"]:
                state["final_balance"] = {"friction": friction, "void_ratio": e, "steps": steps}
                self.log(pipeline, f"shearing friction {friction:.4g}: balanced at void ratio {e:.4f} in {steps} "
                         "steps")
                break
            state["levels"].append({"attempt": state["attempt"], "friction": friction, "void_ratio": e,
                                    "steps": steps})
            self.log(pipeline, f"friction {friction:.4g}: balanced at void ratio {e:.4f} in {steps} steps "
                     f"(target {target})")
            levels = [lv for lv in state["levels"] if lv["attempt"] == state["attempt"]]
            low, high = state["too_dense"], state["too_loose"]  # None: none known yet
            if e > target + band:
                state["too_loose"] = high = friction if high is None else min(high, friction)
            elif e < target - band:
                state["too_dense"] = low = friction if low is None else max(low, friction)
            closed = low is not None and high is not None and high - low <= 0.02 * high
            stop = None
            if abs(e - target) <= band:
                stop = "in the band"
            elif e < target - band:
                used = state["steps"] - state["start_steps"]
                why = ("the frictions known too loose and too dense are within 2 %" if closed
                       else "the generated specimen is not looser than the band"
                       if state["generated_void_ratio"] <= target - band
                       else "consolidation_attempts starts made" if state["attempt"] >= c.consolidation_attempts
                       else "the steps left do not cover another start"
                       if c.consolidation_max_steps - state["steps"] < used else None)
                if why is None:
                    # denser than the band: a new start, at the secant between this level and
                    # the one before (a first level too dense: more friction), inside the bracket
                    restart = max(2.0 * friction, friction + 0.05)
                    if len(levels) > 1:
                        restart = self.secant(levels[-2], levels[-1], aim)
                    if high is not None and not low < restart < high:
                        restart = 0.5 * (low + high)
                    state["restart"] = float(restart)
                    balanced = False
                    break
                stop = f"denser than the band, kept: {why}"
            elif friction == 0.0:
                stop = "looser than the band at friction 0"
            elif closed:
                stop = "looser than the band, kept: the frictions known too loose and too dense are within 2 %"
            if stop is not None:
                state["final"], state["stop"] = True, stop
                self.log(pipeline, f"void ratio {e:.4f}: {stop}")
                if friction == c.friction:
                    break  # balanced with the shearing friction already
                state["friction"] = c.friction
            else:
                lower = friction * 2.0 / 3.0
                if len(levels) > 1 and levels[-2]["void_ratio"] > e:
                    lower = self.secant(levels[-2], levels[-1], aim)
                # 10-40 % off in one level: a flat secant would jump far, and the void ratio
                # falls ever faster toward 0; halfway to a friction known too dense, not past it
                lower = min(max(lower, 0.6 * friction), 0.9 * friction)
                if low is not None and lower <= low:
                    lower = 0.5 * (low + friction)
                state["friction"] = float(lower if lower >= 0.01 or low is not None else 0.0)
            sim.set_friction(state["friction"])
            state["seconds"] = elapsed()
            pipeline.checkpoint(sim, self.name, progress=dict(state))
        width, height = box_dimensions(sim)
        w = sim.wall_state().position
        layers = layer_void_ratios(sim.state().position, radius, w[LEFT], -w[RIGHT], w[BOTTOM], -w[TOP], c.layers)
        return {"steps": state["steps"], "stress_error": error, "unbalanced_force_ratio": ratio, "width": width,
                "height": height, "void_ratio": e, "layer_void_ratios": layers.tolist(),
                "layer_spread": float(layers.max() - layers.min()), "balanced": balanced and state["final"],
                "levels": list(state["levels"]), "starts": list(state["starts"]),
                "final_balance": state.get("final_balance"), "stop": state.get("stop"),
                "too_loose": state.get("too_loose"), "too_dense": state.get("too_dense"),
                "void_ratio_change": state.get("void_ratio_change", float("nan")),
                "local_damping": sim.control.local_damping}


class Bond(Stage):
    """Hydrate bonds at the contacts (and at the gaps up to ``bond_gap_tolerance``), one
    beta for the specimen from S_Hb; the shearing contact law from here on."""

    name = "bond"
    needs = ("generate", "consolidate")

    def run(self, pipeline, sim, resume=None):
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
            nxt = Simulation(scene, device=pipeline.device, threads=pipeline.threads)
            nxt.carry_contacts_from(sim)
            nxt.set_dt(c.consolidation_dt_fraction * nxt.critical_dt)
            return nxt
        pairs = contacts.pairs
        r = sim.scene.radius
        gap_pairs = 0
        if c.bond_gap_tolerance > 0.0:
            near = pairs_within(sim.state().position, r, c.bond_gap_tolerance)
            gap_pairs = len(near) - len(pairs)
            pairs = near
        rbar = 2 * r[pairs[:, 0]] * r[pairs[:, 1]] / (r[pairs[:, 0]] + r[pairs[:, 1]])
        beta = beta_for_saturation(c.bonding_saturation, rbar, area, e)
        if c.bond_formation == "parallel":
            # stress-free: the contact keeps its force, the bond carries what comes after
            initial = {}
        else:
            # the bond takes the contact over, starting at the contact's forces
            initial = {"initial_normal_force": contacts.normal_force, "initial_shear_force": contacts.shear_force}
        if initial and gap_pairs:
            # pairs across a gap start at zero force: the contacts' forces, aligned on the pairs
            key = contacts.pairs[:, 0] * len(r) + contacts.pairs[:, 1]
            where = np.searchsorted(key, pairs[:, 0] * len(r) + pairs[:, 1])
            where = np.minimum(where, len(key) - 1)
            found = key[where] == pairs[:, 0] * len(r) + pairs[:, 1]
            initial = {name: np.where(found, values[where], 0.0) for name, values in initial.items()}
        bonds = Bonds(pairs=pairs, beta=beta, hydrate=c.hydrate, rolling_length=c.rolling_length,
                      formation=c.bond_formation, **initial)
        scene = sim.scene_now(bonds=bonds)
        scene.contact = c.contact  # the shearing friction from here on
        nxt = Simulation(scene, device=pipeline.device, threads=pipeline.threads)
        nxt.carry_contacts_from(sim)
        nxt.set_dt(c.shear_dt_fraction * nxt.critical_dt)
        props = nxt.model.bond_properties
        report = {"bond_count": len(pairs), "bonds_across_gaps": gap_pairs, "beta": beta, "void_ratio": e, "area": area,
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


def mean_coordination(count, contacts, bonds=None):
    """Mean coordination numbers of ``count`` disks (docs/outputs.md): ``coordination_contacts``
    = 2 C / N over the C touching disk-disk contacts (wall contacts not counted),
    ``coordination_bonds`` = 2 B / N over the B intact bonds, ``coordination`` = 2 P / N over
    the P pairs that touch or are bonded, each pair once (a bonded pair that also touches
    counts once: the mean degree of a planar graph, below 6 by Euler's formula)."""
    from ..io.vtk import neighbour_pairs

    touching = len(contacts.pairs) if contacts is not None else 0
    intact = int(np.count_nonzero(bonds.intact)) if bonds is not None and len(bonds.pairs) else 0
    pairs = len(neighbour_pairs(count, contacts, bonds))
    return {"coordination_contacts": 2 * touching / count, "coordination_bonds": 2 * intact / count,
            "coordination": 2 * pairs / count}


class Shear(Stage):
    """Top and bottom walls driven at ``strain_rate`` (ramped over ``shear_ramp_strain``),
    lateral walls servo-held at ``confining_stress``, to ``final_axial_strain``. Records
    every ``record_every_strain``; VTK frames and checkpoints are writers on axial-strain
    triggers. Its resume state: the initial box and step, the ramp's start, the frames
    and checkpoints written."""

    name = "shear"
    needs = ("generate", "consolidate")

    def run(self, pipeline, sim, resume=None):
        shear = ShearRun(pipeline, sim, resume)
        while not shear.done:
            sim.run(shear.next_chunk())
            shear.record()
        shear.finish()
        return sim

    @staticmethod
    def writers(pipeline, progress, checkpoints=True):
        """VTK frames every ``frame_every_strain`` of axial strain and at the start and the
        end of the shear ('stage_start', 'stage_end'), checkpoints (with the results file)
        every ``checkpoint_every_strain`` (``checkpoints=False``: the results file alone, for
        a member of a batch): writers on strain triggers and events. A resumed
        shear continues its series; a shear that starts replaces an older one. The disks at
        the start of the shear (the reference of the frames' displacement and rotation) are
        kept in results.h5 and read back on resume."""
        import shutil

        from ..io.results import read_particle_frame, snapshot, strain_at_steps
        from ..io.triggers import AnyOf, OnEvent
        from ..io.vtk import VTKSeries

        c = pipeline.config
        fresh = "last_checkpoint" not in progress and "last_frame" not in progress
        if fresh:
            pipeline.shear_start = None
        else:  # the start of this shear, as results.h5 keeps it
            start = read_particle_frame(pipeline.output_dir / "results.h5", 0)
            ok = start is not None and start["step"] == pipeline.summary.get("shear_start_step", progress["start_step"])
            pipeline.shear_start = start if ok else None
        pipeline.shear_end = None

        def strain(sim):
            return pipeline.records["axial_strain"][-1]

        def start_snapshot(sim):
            pipeline.shear_start = snapshot(sim).frame

        def end_snapshot(sim):
            pipeline.shear_end = snapshot(sim)

        def fields(sim):
            width, height = box_dimensions(sim)
            lateral, axial = wall_stresses(sim)
            eps_a = (progress["height0"] - height) / progress["height0"]
            eps_l = (progress["width0"] - width) / progress["width0"]
            return {"axial_strain": eps_a, "lateral_strain": eps_l, "volumetric_strain": eps_a + eps_l,
                    "sigma1": axial, "sigma3": lateral, "q": axial - lateral, "p": 0.5 * (axial + lateral),
                    "width": width, "height": height}

        def frame(sim):
            progress["last_frame"] = frames.trigger.triggers[0].last
            if progress.get("last_frame_step") == sim.step_count:
                return  # the end of the shear fell on a frame already written
            progress["last_frame_step"] = sim.step_count
            start = pipeline.shear_start
            reference = None if start is None else (start["position"], start["angle"])
            break_strain = None
            if sim.model.bond_count:
                break_strain = strain_at_steps(sim.bond_state().break_step, pipeline.records,
                                               pipeline.summary.get("shear_start_step", progress["start_step"]))
            series.write_sim(sim, reference=reference, fields=fields(sim), units=UNITS, break_strain=break_strain)

        def checkpoint(sim):
            progress["last_checkpoint"] = every.trigger.last
            progress["last_frame"] = frames.trigger.triggers[0].last
            if checkpoints:
                pipeline.checkpoint(sim, "shear", progress)
            pipeline.shear_end = snapshot(sim)  # the disks of results.h5: at the start and now
            pipeline.write_results(status="running")

        every = Writer(Increment(strain, c.checkpoint_every_strain, progress.get("last_checkpoint", 0)), checkpoint)
        frames = Writer(AnyOf(Increment(strain, c.frame_every_strain, progress.get("last_frame", 0 if fresh else None)),
                              OnEvent("stage_start", "stage_end")), frame)
        snapshots = [Writer(OnEvent("stage_start"), start_snapshot), Writer(OnEvent("stage_end"), end_snapshot)]
        if not c.output_vtk:
            return [*snapshots, every]
        folder = pipeline.output_dir / "vtk"
        if fresh and folder.exists():
            shutil.rmtree(folder)
        series = VTKSeries(folder, resume=(folder / "particles.pvd").exists(), precision=c.precision)
        return [snapshots[0], frames, every, snapshots[1]]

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
               "width": width, "height": height, **mean_coordination(n, contacts, bonds)}
        if bonds is not None:
            b = bonds
            row["intact_bonds"] = float(np.count_nonzero(b.intact))
            for mode, label in enumerate(BROKEN_LABELS, start=1):
                row[f"broken_{label}"] = float(np.count_nonzero(b.break_mode == mode))
        else:
            row["intact_bonds"] = 0.0
            for label in BROKEN_LABELS:
                row[f"broken_{label}"] = 0.0
        return row


class ShearRun:
    """One specimen's shear (Shear's loop, in parts a batch can drive): started from
    ``sim`` (a Simulation, or a member of a mhwarp.batch.Batch) or from its ``resume``
    state; ``next_chunk()`` steps to the next record, ``record()`` after them, ``finish()``
    at the final strain. ``batched``: the batch has set dt and damping for all members, and
    a member has no checkpoint of its own."""

    def __init__(self, pipeline, sim, resume=None, batched=False):
        c = pipeline.config
        self.pipeline, self.sim, self.config = pipeline, sim, c
        self.started = time.perf_counter()
        progress = resume
        if resume is not None and pipeline.records.get("axial_strain") and "coordination" not in pipeline.records:
            # records of a shear checkpointed before the coordination fix (coordination_contacts
            # counted bonded contacts twice): a resumed series would mix the two meanings
            raise StageError("this shear was checkpointed by an older mhwarp, whose records mean other things "
                             "(coordination_contacts counted bonded contacts twice): rerun the shear from the "
                             "stage checkpoint before it (mhwarp resume <run>/checkpoints/bond.h5, or "
                             "consolidate.h5 without bonds)")
        if progress is None:
            width0, height0 = box_dimensions(sim)
            progress = {"width0": width0, "height0": height0, "start_step": sim.step_count}
            if not batched:
                sim.set_dt(c.shear_dt_fraction * sim.critical_dt)
                if c.shear_local_damping is not None:
                    sim.set_local_damping(c.shear_local_damping)
        pipeline.progress = self.progress = progress
        self.speed = 0.5 * c.strain_rate * progress["height0"]
        mean_diameter = float(np.mean(2 * sim.scene.radius))
        # of the specimen's own disks (the config refused a rate above max_inertial_number)
        self.inertial = c.inertial_number(mean_diameter)
        if "ramp_step" not in progress:
            # the driven walls start from rest and reach their speed over shear_ramp_strain
            # (half that strain is applied meanwhile); a resumed run keeps its walls' state
            ramp_time = c.shear_ramp_strain / c.strain_rate
            sim.set_wall_velocity(BOTTOM, self.speed, ramp_time=ramp_time)
            sim.set_wall_velocity(TOP, self.speed, ramp_time=ramp_time)
            sim.set_wall_servo(LEFT, c.confining_stress)
            sim.set_wall_servo(RIGHT, c.confining_stress)
            progress["ramp_step"] = sim.step_count
            pipeline.summary["shear_start_step"] = sim.step_count
        self.wave_speed = compression_wave_speed(sim.scene)
        self.record_steps = max(1, round(c.record_every_strain / (c.strain_rate * sim.dt)))
        # the first DENSE_RECORDS intervals are recorded ten times as often: the initial
        # modulus and the ramp rest on more than two points
        self.dense_steps = DENSE_RECORDS * self.record_steps
        self.dense_record_steps = max(1, self.record_steps // 10)
        # the ramp applies half its strain: half a ramp more reaches final_axial_strain
        self.total_steps = round((c.final_axial_strain + 0.5 * c.shear_ramp_strain) / (c.strain_rate * sim.dt))
        self.writers = [sim.add_writer(w) for w in Shear.writers(pipeline, progress, checkpoints=not batched)]
        self.records = 0
        self.timer = Progress(self.total_steps, self.steps_done)
        self.logged_percent = math.floor(100 * pipeline.records["axial_strain"][-1]) \
            if pipeline.records.get("axial_strain") else -1
        if resume is None:
            sim.emit("stage_start")  # the frame at 0 % axial strain of a shear that starts

    @property
    def steps_done(self):
        return self.sim.step_count - self.progress["start_step"]

    @property
    def done(self):
        return self.steps_done >= self.total_steps

    def next_chunk(self):
        done = self.steps_done
        if done < self.dense_steps:
            return min(self.dense_record_steps, self.dense_steps - done, self.total_steps - done)
        return min(self.record_steps, self.total_steps - done)

    def record(self):
        sim, records = self.sim, self.pipeline.records
        row = Shear.measure(sim, self.progress["width0"], self.progress["height0"], self.inertial)
        for name, value in row.items():
            records.setdefault(name, []).append(value)
        sim.emit("record")
        self.records += 1
        percent = math.floor(100 * row["axial_strain"])
        if percent > self.logged_percent or self.done:  # a line per 1 % of axial strain
            self.logged_percent = percent
            Shear().log(self.pipeline, f"axial strain {row['axial_strain']:.2%}  q = {row['q'] / 1e6:.3f} MPa  "
                        f"eps_v = {row['volumetric_strain']:.2%}  intact bonds {int(row['intact_bonds'])}  "
                        f"{self.timer.line(self.steps_done)}")

    def finish(self, seconds=None):
        """The final frame and the shear's summary; ``seconds``: the time the shear took
        (default since this run started)."""
        sim, c, pipeline = self.sim, self.config, self.pipeline
        seconds = time.perf_counter() - self.started if seconds is None else seconds
        quasi_static = Shear.quasi_static(pipeline.records, c, self.speed, self.wave_speed)
        pipeline.summary["shear"] = {
            "steps": self.total_steps, "dt": sim.dt, "dt_fraction": sim.dt / sim.critical_dt,
            "inertial_number": self.inertial, "seconds": seconds,
            "particle_steps_per_s": self.total_steps * len(sim.scene.radius) / max(seconds, 1e-9),
            "width0": self.progress["width0"], "height0": self.progress["height0"], "ramp_strain": c.shear_ramp_strain,
            **quasi_static}
        if quasi_static["unbalanced_force_ratio_mean"] > c.unbalanced_force_tolerance:
            pipeline.summary["warnings"].append(
                f"shear was not quasi-static: the mean unbalanced force ratio after the ramp was "
                f"{quasi_static['unbalanced_force_ratio_mean']:.2e} (> {c.unbalanced_force_tolerance}); lower "
                f"shear.strain_rate")


# the settings every member of a batched shear shares (the rest may differ: sigma3, S_Hb,
# seed, size, hydrate, ...): the shear's strain path, outputs and damping, the contact law,
# the bond formation; without shear_local_damping the damping the consolidation leaves
BATCH_SHARED = ("precision", "strain_rate", "final_axial_strain", "shear_ramp_strain", "record_every_strain",
                "shear_dt_fraction", "shear_local_damping", "frame_every_strain", "checkpoint_every_strain",
                "bond_formation", "normal_stiffness", "shear_stiffness", "friction", "rolling_coefficient",
                "rolling_stiffness", "rolling_damping_ratio")


def check_batchable(configs):
    """Refuse runs ({name: BiaxialConfig}) whose shears cannot be one batch, naming the
    first run and setting (as the scene file names it) that differs from the first run's."""
    from .settings import SETTINGS
    section = {s.name: s.section for s in SETTINGS}

    def shared(c):
        names = list(BATCH_SHARED)
        if c.shear_local_damping is None:
            names.append("consolidation_local_damping" if c.consolidation_local_damping is not None
                         else "local_damping")
        return {f"{section.get(name, 'run')}.{name}": getattr(c, name) for name in names}

    names = list(configs)
    first = shared(configs[names[0]])
    for name in names[1:]:
        values = shared(configs[name])
        for key in sorted(set(values) | set(first)):
            if values.get(key) != first.get(key):
                raise SceneError(key, f"run {name} has {values.get(key)!r} where run {names[0]} has "
                                 f"{first.get(key)!r}", "batch runs whose shear settings and contact law agree "
                                 "(or run without --batched)")


class BatchedShear:
    """The shear of several runs as one batch (mhwarp.batch): each pipeline's ``sim`` at the
    end of its bonding, stepped side by side at one dt (shear_dt_fraction of the batch's
    critical step, the smallest member's: the stiffest member shears at its own dt, the
    others at a smaller one) with one local damping; each run keeps its own
    walls, records, frames and results. The members' shear settings (BATCH_SHARED) must
    agree. A batch writes no checkpoint of its own: after a stop each run can be resumed
    alone from its bonding checkpoint (``mhwarp resume``, at its own dt)."""

    name = "shear"

    def run(self, pipelines, sims):
        from ..batch import Batch

        first = pipelines[0].config
        check_batchable({p.output_dir.name: p.config for p in pipelines})
        started = time.perf_counter()
        if first.shear_local_damping is not None:  # as a shear alone sets it at its start
            for sim in sims:
                sim.set_local_damping(first.shear_local_damping)
        batch = Batch(sims, threads=pipelines[0].threads)
        batch.sim.set_dt(first.shear_dt_fraction * batch.sim.critical_dt)
        if first.shear_local_damping is not None:
            batch.sim.set_local_damping(first.shear_local_damping)
        runs = [ShearRun(p, member, batched=True) for p, member in zip(pipelines, batch.members)]
        if len({(r.total_steps, r.record_steps, r.progress["start_step"]) for r in runs}) != 1:
            raise StageError("the members of a batched shear would record at different steps (one dt, one "
                             "strain path, one start): batch runs that start their shear together")
        lead = runs[0]
        while not lead.done:
            batch.run(lead.next_chunk())
            with batch.caching():  # the batch observed once for all members' records
                for r in runs:
                    r.record()
        seconds = time.perf_counter() - started
        for p, r in zip(pipelines, runs):
            r.sim.emit("stage_end")  # the frame at the final strain (a run alone: its Pipeline emits it)
            r.finish(seconds)
            p.summary["shear"]["batch"] = {"members": len(runs), "particles": batch.sim.model.particle_count,
                                           "particle_steps_per_s": r.total_steps * batch.sim.model.particle_count
                                           / max(seconds, 1e-9)}
        return batch


UNITS = {"step": "1", "time": "s", "axial_strain": "1", "lateral_strain": "1", "volumetric_strain": "1",
         "sigma1": "Pa", "sigma3": "Pa", "q": "Pa", "p": "Pa", "kinetic_energy": "J/m",
         "unbalanced_force_ratio": "1", "inertial_number": "1", "coordination_contacts": "1",
         "coordination_bonds": "1", "coordination": "1", "width": "m", "height": "m", "intact_bonds": "1",
         **{f"broken_{label}": "1" for label in BROKEN_LABELS}}

STAGE_TYPES = {stage.name: stage for stage in (Generate(), Consolidate(), Bond(), Shear())}
STAGES = list(STAGE_TYPES.values())  # the full test, in order


def check_stage_list(names):
    """Refuse a stage list the stages cannot run: unknown names, repeats, a stage before
    one it needs."""
    seen = []
    for name in names:
        if name not in STAGE_TYPES:
            raise SceneError("run.stages", f"{name!r} is not a stage", f"use names of {list(STAGE_TYPES)}")
        if name in seen:
            raise SceneError("run.stages", f"{name!r} is listed twice", "list each stage once")
        missing = [need for need in STAGE_TYPES[name].needs if need not in seen]
        if missing:
            raise SceneError("run.stages", f"{name!r} needs {', '.join(missing)} before it",
                             "list the stages in the order generate, consolidate, bond, shear")
        order = list(STAGE_TYPES)
        if seen and order.index(name) < order.index(seen[-1]):
            raise SceneError("run.stages", f"{name!r} comes after {seen[-1]!r}",
                             "list the stages in the order generate, consolidate, bond, shear")
        seen.append(name)
    if not seen:
        raise SceneError("run.stages", "is empty", 'list at least "generate"')


