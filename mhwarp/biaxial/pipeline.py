"""The biaxial pipeline: runs the stages a scene lists (``run.stages``, mhwarp.biaxial.stages)
into one run folder (mhwarp.biaxial.folder), with a checkpoint after each stage (and inside
the shear) from which ``resume`` continues (its /extra checked by mhwarp.biaxial.extra)."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import warp as wp

from ..errors import SceneError
from ..io.checkpoint import CheckpointError, _open
from ..io.files import DiskFull, atomic_file, ensure_space
from ..io.results import Results, provenance, read_particle_frame, snapshot, strain_at_steps
from ..io.triggers import OnEvent
from ..io.vtk import VTKSeries
from ..io.writers import Writer
from ..simulation import Simulation
from .analysis import plot_run, summarize_run
from .config import MAX_DISKS, BiaxialConfig
from .extra import check_extra, other_runs_checkpoints, without_removed
from .folder import check_output_folder, claim_output_folder, held_folder, prune_series, run_folder
from .settings import SETTINGS
from .stages import STAGE_TYPES, UNITS, RunState, stages_of


def check_room(config, folder):
    """Refuse, before any work, a run whose outputs the disk of ``folder`` cannot hold."""
    try:
        Pipeline(config, folder, log=None).ensure_space("the run's checkpoints, results and VTK frames", total=True)
    except DiskFull as error:
        raise SceneError("--output", str(error), "free space on that disk or give a folder on another") from None


# memory of a run per disk: the peak resident memory of `mhwarp run` grew by 1.25 kB a disk
# from 300 to 6,000 disks on the CPU (247 to 254 MB); device arrays are 300-1,100 B a disk on
# GPUs (benchmarks/results/throughput-*); assumed three times that, for large-N overheads
BYTES_PER_DISK = 4000


# particle-steps per second of the bonded shear, measured (docs/performance.md, numerics.md):
# this project's 2-core CPU in 'mixed' (one Warp CPU thread), an H100 at 6,000 disks
SHEAR_RATE_ESTIMATE = {"cpu": 7.2e6, "cuda": 2.6e8}


def estimate_shear(config, device):
    """(steps, seconds) the shear stage will take, estimated before anything runs: the
    step from dt_crit of the lightest disk the scene makes (its gradation, when given) with
    bond springs of beta = 1 (beta comes from the specimen), the rate from
    SHEAR_RATE_ESTIMATE. The config has refused a step count that is not finite or too large."""
    steps, _ = config.shear_steps_estimate()
    kind = "cuda" if wp.get_device(device).is_cuda else "cpu"
    return steps, steps * config.particle_count / SHEAR_RATE_ESTIMATE[kind]


def check_fits(config, device):
    """Refuse a specimen that cannot fit the machine, before anything is allocated."""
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
    checkpoints/<stage>.h5, plots, and the VTK series of the shear stage. threads: the CPU
    threads of every stage's Simulation (None: one, 0: the cores this process may use; the
    results do not depend on it). What the stages share is ``state`` (a RunState: the
    summary, the records, the last stage ended, the disks at the loading's start and end)."""

    def __init__(self, config: BiaxialConfig, output_dir="mhwarp-out", device="cpu", log="stderr", threads=None):
        self.config = config
        self.output_dir = Path(output_dir)
        self.device = device
        self.threads = threads
        self.log = sys.stderr if log == "stderr" else log  # the stream of now, None for silence
        self.state = RunState()

    @property
    def summary(self):
        """The stages' reports and warnings (RunState.summary)."""
        return self.state.summary

    @summary.setter
    def summary(self, value):
        self.state.summary = value

    @property
    def records(self):
        """The loading stage's records (RunState.records)."""
        return self.state.records

    @records.setter
    def records(self, value):
        self.state.records = value

    @property
    def stages(self):
        """The Stages of the scene's run.stages, in order."""
        return stages_of(self.config.stages)

    def loading_index(self):
        """The index in run.stages of the stage that loads the specimen (Stage.loads_specimen),
        None where none does."""
        return next((k for k, stage in enumerate(self.stages) if stage.loads_specimen), None)

    @property
    def writers(self):
        """What the pipeline writes on its own events: the checkpoint of each stage at its
        end (the stages add their own writers inside themselves, e.g. the shear's frames)."""
        return [Writer(OnEvent("stage_end"), lambda sim: self.checkpoint(sim, self.state.stage, finished=True)),
                Writer(OnEvent("stage_end"), self.stage_frame)]

    def end_stage(self, name, sim, checkpoint=True):
        """What follows the end of stage ``name`` at ``sim``: the stage's checkpoint (unless
        not ``checkpoint``: a member of a batch has none of its own) and its stage frame."""
        self.state.stage = name
        if checkpoint:
            # the simulation's own writers (a shear's final frame), then the pipeline's
            with sim.attached(self.writers):
                sim.emit("stage_end")
        else:
            self.stage_frame(sim)

    def stage_frame(self, sim):
        """One VTK frame at the end of each stage, in vtk-stages/ (the series of the specimen
        from generation to the end of the shear: a stage starts where the one before ended;
        displacement and rotation since the start of the stage's own Simulation)."""
        if not self.config.output_vtk:
            return
        folder = self.output_dir / "vtk-stages"
        series = VTKSeries(folder, resume=(folder / "particles.pvd").exists(), precision=self.config.precision,
                           every_series=True)  # bonds and breaks at every stage, empty before the bonds
        # each stage runs its own Simulation from step 0: the series is ordered (and its
        # files named) by the stage's index, the stage's own step and time kept as fields
        index = list(self.config.stages).index(self.state.stage)
        series.write_sim(sim, fields={"stage_index": float(index), "stage_step": float(sim.step_count),
                                      "stage_time": sim.time},
                         units={"stage_index": "1", "stage_step": "1", "stage_time": "s"}, step=index,
                         time=float(index))

    def checkpoint(self, sim, stage, progress=None, finished=False):
        """checkpoints/<stage>.h5: the simulation, the pipeline's records and summary, and
        the stage's resume state (``finished``: the stage is done, the next one starts)."""
        path = self.output_dir / "checkpoints" / f"{stage}.h5"
        extra = {"pipeline": "biaxial", "stage": stage, "finished": finished, "config": self.config.to_dict(),
                 "summary": self.summary, "records": self.records, "progress": None if finished else progress,
                 "output_dir": str(self.output_dir)}
        self.ensure_space(f"checkpoints/{stage}.h5 and the outputs until the next one")
        sim.save_checkpoint(path, extra=extra)

    def output_sizes(self):
        """Bytes (checkpoint, results.h5, one VTK frame of every series) this run's outputs
        take: the largest written so far, else per disk as a 200-disk run writes them
        (checkpoints 0.9 kB a disk, frames 0.2 kB a disk), with room to spare."""
        def largest(paths):
            sizes = [p.stat().st_size for p in paths if p.is_file()]
            return max(sizes) if sizes else 0

        n, folder = self.config.particle_count, self.output_dir
        checkpoint = max(largest((folder / "checkpoints").glob("*.h5")), 1000 * n + 65536)
        results = max(largest([folder / "results.h5"]), 300 * n + 65536)
        frame = max(largest((folder / "vtk" / "particles").glob("*.vtp")) * 5, 250 * n + 16384)
        return checkpoint, results, frame

    def ensure_space(self, what, total=False):
        """Refuse to write on a disk too full for it (DiskFull, one line), before h5py meets
        the full disk mid-write. ``total``: room for the whole run (checked before a new run
        starts), else for a checkpoint, results.h5 and the frames until the next checkpoint."""
        c = self.config
        checkpoint, results, frame = self.output_sizes()
        if total:
            loads = self.loading_index() is not None
            frames = (c.final_axial_strain / c.frame_every_strain + 2) * loads + len(c.stages)
            needed = len(c.stages) * checkpoint + 2 * results + frames * frame * c.output_vtk
        else:
            frames = c.checkpoint_every_strain / c.frame_every_strain + 2
            needed = 2 * checkpoint + 2 * results + frames * frame * c.output_vtk
        ensure_space(self.output_dir, needed, what)

    def run(self, start=0, sim=None, resume=None, overwrite=False, until=None):
        """Run the scene's stages from index ``start`` (``resume``: the state a checkpoint
        inside that stage saved). A new run (start 0) refuses a folder that holds another
        run's outputs unless ``overwrite``, which removes them first. ``until``: stop before
        the stage of that name (its checkpoint before it written; ``state.sim`` the
        Simulation there) and return the summary so far."""
        new = start == 0 and resume is None
        if new:
            check_fits(self.config, self.device)
            check_output_folder(self.output_dir)  # writable, of its own
        with held_folder(self.output_dir, "--output" if new else "resume"):
            if new:
                claim_output_folder(self.output_dir, overwrite)  # now that no other process writes here
                check_room(self.config, self.output_dir)
            return self._run(start, sim, resume, until)

    def _run(self, start, sim, resume, until):
        started = time.perf_counter()
        names = self.config.stages
        for index in range(start, len(names)):
            if names[index] == until:
                self.state.sim = sim
                self.summary["total_seconds"] = time.perf_counter() - started
                return self.summary
            stage = STAGE_TYPES[names[index]]
            if self.log:
                print(f"stage {index + 1}/{len(names)}: {stage.name}", file=self.log, flush=True)
            before = list(sim.writers) if sim is not None else []
            sim = stage.run(self, sim, resume if index == start else None)
            self.end_stage(stage.name, sim)
            if index + 1 < len(names):  # a stage's own writers (the shear's frames) end with it
                for writer in [w for w in sim.writers if w not in before]:
                    sim.remove_writer(writer)
                    writer.close(sim, "complete")
        return self.finish(sim, time.perf_counter() - started)

    def is_complete(self):
        """Whether the run folder holds the results of a finished run."""
        import h5py  # lazy: h5py takes 0.2 s to import

        if not (self.output_dir / "summary.json").exists():
            return False
        try:
            with h5py.File(self.output_dir / "results.h5", "r") as f:
                return f.attrs.get("status") == "complete"
        except OSError:
            return False

    def forget_after(self, index, sim, inside):
        """Before a resume after stage ``index`` (``inside``: within it, at ``sim``): what
        the run wrote later than the checkpoint goes, so that nothing is written twice or
        stands beside results it does not describe: summary.json and the plots, VTK frames
        (files and .pvd entries) after the checkpoint's step, stage frames of later stages.
        A loading stage (the shear) resumed inside gets its start snapshot back into results.h5 from the stage
        checkpoint before it when results.h5 lost it (killed while writing it)."""
        for name in ("summary.json", "stress_strain.png", "broken_bonds.png"):
            (self.output_dir / name).unlink(missing_ok=True)
        keep_stage = index - 1 if inside else index
        prune_series(self.output_dir / "vtk-stages", lambda step: step <= keep_stage)
        if inside and self.stages[index].loads_specimen:
            prune_series(self.output_dir / "vtk", lambda step: step <= sim.step_count)
            if self.shear_start_frame(from_results=True) is None:
                self.state.shear_start = self.shear_start_frame()
                if self.state.shear_start is not None:
                    self.state.shear_end = snapshot(sim)
                    self.write_results(status="running")

    def shear_start_frame(self, from_results=False):
        """The disks at the start of the shear (the stage that loads the specimen): frame 0
        of results.h5 when it is that step, else (unless ``from_results``) the end of the
        stage before the shear, from its checkpoint; None when neither holds it."""
        start_step = self.summary.get("shear_start_step")
        frame = read_particle_frame(self.output_dir / "results.h5", 0)
        if frame is not None and frame["step"] == start_step:
            return frame
        loading = self.loading_index()
        if from_results or not loading:  # none, or the first stage
            return None
        before = self.output_dir / "checkpoints" / f"{self.config.stages[loading - 1]}.h5"
        try:
            sim = Simulation.from_checkpoint(before, device=self.device, threads=self.threads)
        except CheckpointError:
            return None
        return snapshot(sim).frame if sim.step_count == start_step else None

    def complete(self, sim):
        """Finish a run whose last stage ended (its checkpoint written) but whose results,
        summary, plots or last stage frame were not: what a stop at the very end left out."""
        started = time.perf_counter()
        self.state.stage = self.config.stages[-1]
        self.stage_frame(sim)
        if self.loading_index() is not None:
            self.state.shear_start = self.shear_start_frame()
            self.state.shear_end = snapshot(sim)
        return self.finish(sim, time.perf_counter() - started)

    def finish(self, sim, seconds):
        """The run's results after its last stage (``seconds``: the time it took)."""
        self.summary["total_seconds"] = seconds
        self.summary["device"] = str(sim.device)
        self.summary["results"] = summarize_run(self.records)
        self.summary["specimens"] = {"count": 1, "seed": self.config.seed, "note": (
            "one specimen: the scatter between specimens of this scene (seeds) is not in these numbers; "
            "`mhwarp campaign --seeds K` reports each observable over K specimens")}
        self.write_results()
        return self.summary

    def write_results(self, status="complete", sim=None):
        """results.h5 (records so far, summary; an H5MD file, mhwarp.io.results) and, when
        complete, summary.json and plots. Also written at each shear checkpoint with status
        'running', so a long run can be followed (and a killed one keeps its records). The
        disks (particles/all) at the start of the shear and now (``sim``, else the end of
        the shear), and the breaks table with each break's axial strain."""
        c = self.config
        self.ensure_space("results.h5" + (", summary.json and the plots" if status == "complete" else ""))
        parameters = dict(c.to_dict(), summary=json.dumps(self.summary, default=str))
        device = self.summary.get("device") or (None if sim is None else str(sim.device))
        results = Results(self.output_dir / "results.h5", parameters, provenance(device, c.seed),
                          units={s.name: s.unit for s in SETTINGS})
        steps = self.records.get("step", [])
        for name, values in self.records.items():
            if name in ("step", "time"):
                continue
            for step, t, value in zip(steps, self.records["time"], values):
                results.record(name, step, t, value, UNITS.get(name, "1"))
        now = self.state.shear_end
        if sim is not None:
            now = snapshot(sim)
        if now is not None:
            start = self.state.shear_start
            frames = [start] if start is not None and start["step"] < now.frame["step"] else []
            results.set_particles(frames + [now.frame], now.radius, now.mass)
            if now.bonds is not None:
                start_step = self.summary.get("shear_start_step", now.frame["step"])
                results.set_breaks(now.bonds, strain_at_steps(now.bonds.break_step, self.records, start_step))
        results.flush(status=status)
        if status != "complete":
            return
        with atomic_file(self.output_dir / "summary.json") as tmp:
            tmp.write_text(json.dumps(self.summary, indent=2, default=str))
        plot_run(self.records, self.output_dir, title=f"S_Hb = {c.bonding_saturation:.0%}, "
                 f"sigma3 = {c.confining_stress / 1e6:g} MPa")


def from_checkpoint(checkpoint_path, device=None, log="stderr", threads=None):
    """(pipeline, sim, extra): the run a stage checkpoint holds, in the run folder that holds
    the checkpoint, with its records and summary (``threads``: as for a Pipeline)."""
    sim = Simulation.from_checkpoint(checkpoint_path, device=device, threads=threads)
    extra = sim.checkpoint_extra
    if extra.get("pipeline") != "biaxial":
        raise CheckpointError(f"{checkpoint_path} is not a biaxial pipeline checkpoint")
    check_extra(extra, checkpoint_path, sim.step_count)
    stored = without_removed(extra["config"])
    try:
        config = BiaxialConfig(**stored)
    except (SceneError, TypeError) as error:
        raise CheckpointError(f"{checkpoint_path} holds a config this mhwarp refuses: {error}") from None
    # the run folder is the one holding this checkpoint (<run>/checkpoints/<stage>.h5), not
    # the path the checkpoint remembers: a copied run resumes in the copy
    path = Path(checkpoint_path).resolve()
    folder = run_folder(path)
    foreign = other_runs_checkpoints(folder, path, stored)
    if foreign:
        raise CheckpointError(f"{folder} holds checkpoints of another run ({', '.join(foreign)}): the outputs would "
                              "mix; copy the run's checkpoints (at least generate.h5 and this one) into a new folder "
                              "and resume there")
    pipeline = Pipeline(config, folder, device=str(sim.device), log=log, threads=threads)
    pipeline.state = RunState(summary=extra["summary"], records=extra["records"])
    return pipeline, sim, extra


def resume(checkpoint_path, device=None, log="stderr", threads=None):
    """Continue a pipeline from a stage checkpoint (after that stage, or inside it); from
    the last stage's, finish what the run had not written (results, summary, plots). The run
    folder is this process's meanwhile (held_folder)."""
    _open(checkpoint_path).close()  # a missing or broken file is named before the folder is locked
    with held_folder(run_folder(checkpoint_path), "resume"):
        pipeline, sim, extra = from_checkpoint(checkpoint_path, device, log, threads=threads)
        config = pipeline.config
        if extra["stage"] not in config.stages:
            raise CheckpointError(f"{checkpoint_path}: stage {extra['stage']!r} is not one of the run's stages")
        index = config.stages.index(extra["stage"])
        inside = not extra.get("finished", True) and bool(extra.get("progress"))
        last = index + 1 == len(config.stages) and not inside
        if last and pipeline.is_complete():
            raise CheckpointError(f"{checkpoint_path}: the run is complete (results.h5 and summary.json written): "
                                  "nothing to resume; `mhwarp run ... --overwrite` runs it again")
        pipeline.forget_after(index, sim, inside)
        if inside:
            return pipeline.run(start=index, sim=sim, resume=extra["progress"])
        if last:
            return pipeline.complete(sim)
        return pipeline.run(start=index + 1, sim=sim)
