"""Consolidate: isotropic consolidation to the confining stress with four servo walls, to
force balance at the target void ratio, by a descent of the friction (descent.py)."""

from __future__ import annotations

import time

import numpy as np

from ...errors import StageError
from ...simulation import Simulation
from ..specimen import void_ratio
from .base import Stage, box_dimensions
from .descent import Descent


class Consolidate(Descent, Stage):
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
    continues the descent (a start again after a resume reads the checkpoint of the stage
    before this one, ``checkpoints/generate.h5`` in the full test).

    Balancing at a friction (force balance, not a void ratio reached in motion) is what
    makes the result reproducible: the void ratio at balance is a property of the packing
    and the friction, while a friction raised at a void-ratio threshold catches a moving
    packing whose further densification depends on its momentum (6,000 disks, the earlier
    scheme: raised at 0.2130, 0.2101 and 0.2117, it balanced at 0.2129, 0.2067 and 0.2080).
    """

    name = "consolidate"
    needs = ("specimen",)
    provides = ("consolidated",)
    report = "consolidation"
    progress_keys = {"attempt": int, "friction": float, "levels": list, "steps": int, "final": bool, "starts": list}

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
        pipeline.summary[self.report] = report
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
        """This run's specimen as the consolidation was handed it, from the checkpoint of the
        stage before it (checkpoints/generate.h5 in the full test; a start again after a
        resume): refused when missing, unfinished, or another run's."""
        stages = list(pipeline.config.stages)
        before = stages[stages.index(Consolidate.name) - 1]
        path = pipeline.output_dir / "checkpoints" / f"{before}.h5"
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
