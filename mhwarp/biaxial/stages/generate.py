"""Generate: the specimen made layer by layer by multi-layer under-compaction
(mhwarp.biaxial.specimen), in a box of four walls."""

from __future__ import annotations

import time

from ..specimen import generate
from .base import Stage


class Generate(Stage):
    name = "generate"
    provides = ("specimen",)
    report = "generation"
    progress_keys = {"layers_done": int, "top_target": float, "layers": list, "rng": dict}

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
        pipeline.summary[self.report] = report
        return sim
