"""The consolidation's descent of the friction (Consolidate, whose docstring tells the
scheme): balancing the specimen at a friction, the secant toward the target void ratio, and
the levels of the descent with their checkpoints."""

from __future__ import annotations

import math

import numpy as np

from ..specimen import layer_void_ratios, void_ratio
from .base import BOTTOM, LEFT, RIGHT, TOP, box_dimensions, compression_wave_speed, wall_stresses


class Descent:
    """The descent of Consolidate (a Stage: ``name`` and ``log`` are the stage's)."""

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
