"""The biaxial pipeline: runs the stages a scene lists (``run.stages``, mhwarp.biaxial.stages)
into one run folder, with a checkpoint after each stage (and inside the shear) from which
``resume`` continues."""

from __future__ import annotations

import json
import math
import sys
import time
from pathlib import Path

from ..errors import SceneError
from ..io.checkpoint import CheckpointError, read_extra
from ..io.files import atomic_file
from ..io.triggers import OnEvent
from ..io.writers import Writer
from ..simulation import Simulation
from .config import MAX_DISKS, BiaxialConfig, short
from .stages import STAGE_TYPES, UNITS


# what a run writes into its folder (mhwarp.io, Pipeline.write_results, plot_run)
RUN_OUTPUTS = ("results.h5", "results.csv", "summary.json", "stress_strain.png", "broken_bonds.png", "checkpoints",
               "vtk", "vtk-stages")


# the longest path a run writes inside its folder (a stage frame's temporary file)
LONGEST_OUTPUT = "vtk-stages/contacts/.frame_000000000.vtp.partial"


def held_folder(folder, role):
    """hold_run_folder(folder) (mhwarp.io.files: one process per run folder), its refusals
    as one line: ``role`` '--output' for a new run, 'resume' for one resumed there."""
    import contextlib

    from ..io.files import FolderBusy, hold_run_folder

    @contextlib.contextmanager
    def held():
        try:
            lock = hold_run_folder(folder)
            lock.__enter__()
        except FolderBusy as error:
            if role == "--output":
                raise SceneError("--output", str(error), "give another folder, or wait for that run") from None
            raise CheckpointError(f"cannot resume: {error}") from None
        except OSError as error:
            if role == "--output":
                raise SceneError("--output", f"{short(str(folder))} cannot be written ({error.strerror or error})",
                                 "give a folder you can write to") from None
            raise CheckpointError(f"cannot resume into {short(str(folder))}: it cannot be written "
                                  f"({error.strerror or error}); resume writes next to its checkpoint: copy the run "
                                  "folder to a place you can write and resume the copy") from None
        with contextlib.ExitStack() as stack:
            stack.push(lock)
            yield
    return held()


def claim_output_folder(folder, overwrite=False):
    """Make ``folder`` this run's: refuse one with another run's outputs (they would mix:
    results overwritten, VTK series appended), or with ``overwrite`` remove those outputs."""
    import shutil

    folder = check_output_folder(folder)
    found = [name for name in RUN_OUTPUTS if (folder / name).exists()]
    if not found:
        return
    if not overwrite:
        raise SceneError("--output", f"{folder} holds the outputs of another run ({', '.join(found)})",
                         "give a new folder, resume that run with `mhwarp resume`, or pass --overwrite to replace it")
    for name in found:
        path = folder / name
        shutil.rmtree(path) if path.is_dir() else path.unlink()


def check_output_folder(folder):
    """``folder`` (a Path) made and probed as a place the run can write (created if
    missing). The current folder and those above it are refused (removing their outputs
    would reach into what is not the run's), as is a path whose outputs would exceed the
    system's length limit."""
    import os

    folder = Path(folder)
    if str(folder) in ("", "."):
        raise SceneError("--output", f"{str(folder)!r} is not a folder of its own", "give a new folder name")
    try:
        here, there = Path.cwd().resolve(), folder.resolve()
    except OSError as error:
        raise SceneError("--output", f"{short(str(folder))} cannot be resolved ({error.strerror or error})",
                         "give a folder you can write to") from None
    if there == here or there in here.parents:
        raise SceneError("--output", f"{short(str(folder))} is the current folder or one above it, not a folder of "
                         "its own", "give a new folder name")
    try:
        limit = os.pathconf(next(p for p in (there, *there.parents) if p.exists()), "PC_PATH_MAX")
    except (OSError, ValueError, StopIteration):
        limit = 4096
    length = len(os.fsencode(there / LONGEST_OUTPUT))
    if length >= limit:
        raise SceneError("--output", f"a path of {len(os.fsencode(there)):,} bytes makes the run's outputs "
                         f"{length:,} bytes long, beyond the system's {limit:,}", "give a shorter folder path")
    try:  # a place that cannot be written (read-only, name too long) is found now, not after the stages
        if folder.exists() and not folder.is_dir():
            raise SceneError("--output", f"{folder} is a file", "give a folder name")
        folder.mkdir(parents=True, exist_ok=True)
        probe = folder / ".mhwarp-write-test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        raise SceneError("--output", f"{short(str(folder))} cannot be written ({error.strerror or error})",
                         "give a folder you can write to") from None
    return folder


def prune_series(folder, keep):
    """Drop the frames of the .pvd series in ``folder`` whose step (frame_<step>.vtp) fails
    ``keep(step)``: their entries and files (a resumed run writes them again)."""
    import re

    from ..io.vtk import read_pvd, write_pvd

    for pvd in sorted(Path(folder).glob("*.pvd")):
        try:
            entries = read_pvd(pvd)
        except Exception:  # noqa: BLE001 (an unreadable collection is rewritten from what follows)
            entries = []
        kept, seen = [], set()
        for t, name in entries:
            match = re.search(r"frame_(\d+)\.vt", name or "")
            if match and keep(int(match.group(1))) and name not in seen:
                kept.append((t, name))
                seen.add(name)
            elif match and not keep(int(match.group(1))):
                (pvd.parent / name).unlink(missing_ok=True)
        if kept != entries:
            write_pvd(pvd, kept)


def check_room(config, folder):
    """Refuse, before any work, a run whose outputs the disk of ``folder`` cannot hold."""
    from ..io.files import DiskFull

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
    import warp as wp

    steps, _ = config.shear_steps_estimate()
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
    checkpoints/<stage>.h5, plots, and the VTK series of the shear stage. threads: the CPU
    threads of every stage's Simulation (None: one, 0: the cores this process may use; the
    results do not depend on it)."""

    def __init__(self, config: BiaxialConfig, output_dir="mhwarp-out", device="cpu", log="stderr", threads=None):
        self.config = config
        self.output_dir = Path(output_dir)
        self.device = device
        self.threads = threads
        self.log = sys.stderr if log == "stderr" else log  # the stream of now, None for silence
        self.summary = {"warnings": []}
        self.records = {}
        self.progress = None

    @property
    def writers(self):
        """What the pipeline writes on its own events: the checkpoint of each stage at its
        end (the stages add their own writers inside themselves, e.g. the shear's frames)."""
        return [Writer(OnEvent("stage_end"), lambda sim: self.checkpoint(sim, self.stage, finished=True)),
                Writer(OnEvent("stage_end"), self.stage_frame)]

    def stage_frame(self, sim):
        """One VTK frame at the end of each stage, in vtk-stages/ (the series of the specimen
        from generation to the end of the shear: a stage starts where the one before ended;
        displacement and rotation since the start of the stage's own Simulation)."""
        if not self.config.output_vtk:
            return
        from ..io.vtk import VTKSeries

        folder = self.output_dir / "vtk-stages"
        series = VTKSeries(folder, resume=(folder / "particles.pvd").exists(), precision=self.config.precision,
                           every_series=True)  # bonds and breaks at every stage, empty before the bonds
        # each stage runs its own Simulation from step 0: the series is ordered (and its
        # files named) by the stage's index, the stage's own step and time kept as fields
        index = list(self.config.stages).index(self.stage)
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
        from ..io.files import ensure_space

        c = self.config
        checkpoint, results, frame = self.output_sizes()
        if total:
            frames = (c.final_axial_strain / c.frame_every_strain + 2) * ("shear" in c.stages) + len(c.stages)
            needed = len(c.stages) * checkpoint + 2 * results + frames * frame * c.output_vtk
        else:
            frames = c.checkpoint_every_strain / c.frame_every_strain + 2
            needed = 2 * checkpoint + 2 * results + frames * frame * c.output_vtk
        ensure_space(self.output_dir, needed, what)

    def run(self, start=0, sim=None, resume=None, overwrite=False, until=None):
        """Run the scene's stages from index ``start`` (``resume``: the state a checkpoint
        inside that stage saved). A new run (start 0) refuses a folder that holds another
        run's outputs unless ``overwrite``, which removes them first. ``until``: stop before
        the stage of that name (its checkpoint before it written; ``self.sim`` the state
        there) and return the summary so far."""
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
                self.sim = sim
                self.summary["total_seconds"] = time.perf_counter() - started
                return self.summary
            stage = STAGE_TYPES[names[index]]
            if self.log:
                print(f"stage {index + 1}/{len(names)}: {stage.name}", file=self.log, flush=True)
            self.progress = None
            sim = stage.run(self, sim, resume if index == start else None)
            self.stage = stage.name
            with sim.attached(self.writers):  # after the stage's own writers (the shear's final frame)
                sim.emit("stage_end")
        return self.finish(sim, time.perf_counter() - started)

    def is_complete(self):
        """Whether the run folder holds the results of a finished run."""
        import h5py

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
        A shear resumed inside gets its start snapshot back into results.h5 from the stage
        checkpoint before it when results.h5 lost it (killed while writing it)."""
        for name in ("summary.json", "stress_strain.png", "broken_bonds.png"):
            (self.output_dir / name).unlink(missing_ok=True)
        keep_stage = index - 1 if inside else index
        prune_series(self.output_dir / "vtk-stages", lambda step: step <= keep_stage)
        if inside and self.config.stages[index] == "shear":
            prune_series(self.output_dir / "vtk", lambda step: step <= sim.step_count)
            if self.shear_start_frame(from_results=True) is None:
                self.shear_start = self.shear_start_frame()
                if self.shear_start is not None:
                    from ..io.results import snapshot
                    self.shear_end = snapshot(sim)
                    self.write_results(status="running")

    def shear_start_frame(self, from_results=False):
        """The disks at the start of the shear: frame 0 of results.h5 when it is that step,
        else (unless ``from_results``) the end of the stage before the shear, from its
        checkpoint; None when neither holds it."""
        from ..io.results import read_particle_frame, snapshot

        start_step = self.summary.get("shear_start_step")
        frame = read_particle_frame(self.output_dir / "results.h5", 0)
        if frame is not None and frame["step"] == start_step:
            return frame
        stages = list(self.config.stages)
        if from_results or "shear" not in stages or stages.index("shear") == 0:
            return None
        before = self.output_dir / "checkpoints" / f"{stages[stages.index('shear') - 1]}.h5"
        try:
            sim = Simulation.from_checkpoint(before, device=self.device, threads=self.threads)
        except CheckpointError:
            return None
        return snapshot(sim).frame if sim.step_count == start_step else None

    def complete(self, sim):
        """Finish a run whose last stage ended (its checkpoint written) but whose results,
        summary, plots or last stage frame were not: what a stop at the very end left out."""
        from ..io.results import snapshot

        started = time.perf_counter()
        self.stage = self.config.stages[-1]
        self.stage_frame(sim)
        if "shear" in self.config.stages:
            self.shear_start = self.shear_start_frame()
            self.shear_end = snapshot(sim)
        return self.finish(sim, time.perf_counter() - started)

    def finish(self, sim, seconds):
        """The run's results after its last stage (``seconds``: the time it took)."""
        from .analysis import summarize_run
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
        from ..io.results import Results, provenance, strain_at_steps
        from .analysis import plot_run
        from .settings import SETTINGS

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
        now = getattr(self, "shear_end", None)
        if sim is not None:
            from ..io.results import snapshot
            now = snapshot(sim)
        if now is not None:
            start = getattr(self, "shear_start", None)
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


def other_runs_checkpoints(folder, path, config):
    """Names of the checkpoints in ``folder``/checkpoints (``path`` aside) whose run config
    differs from ``config`` (a dict, as stored)."""
    foreign = []
    for other in sorted((Path(folder) / "checkpoints").glob("*.h5")):
        if other.resolve() == Path(path).resolve():
            continue
        try:
            theirs = read_extra(other).get("config", {})
        except CheckpointError:
            continue  # not a readable checkpoint: resume does not use it
        if isinstance(theirs, dict) and theirs and normalized(theirs) != normalized(config):
            foreign.append(other.name)
    return foreign


def without_removed(stored):
    """A stored run config without the keys of earlier versions (schema.REMOVED; no stage
    reads them)."""
    from .schema import REMOVED

    removed = {name.split(".")[-1] for name in REMOVED}
    return {k: v for k, v in stored.items() if k not in removed}


def normalized(stored):
    """A stored run config as this version reads it: removed keys dropped, missing ones at
    their defaults (checkpoints of one run written by different versions compare equal)."""
    known = without_removed(stored)
    try:
        return BiaxialConfig(**known).to_dict()
    except (SceneError, TypeError):
        return known


# what each stage's resume state holds (its checkpoints inside the stage), by key: the type
# of the value; mhwarp.biaxial.stages reads them on resume
PROGRESS_KEYS = {
    "generate": {"layers_done": int, "top_target": float, "layers": list, "rng": dict},
    "consolidate": {"attempt": int, "friction": float, "levels": list, "steps": int, "final": bool,
                    "starts": list},
    "shear": {"width0": float, "height0": float, "start_step": int, "ramp_step": int},
}


def _finite(value):
    """True when every number inside ``value`` (nested lists and dicts) is finite."""
    if isinstance(value, bool) or value is None or isinstance(value, str):
        return True
    if isinstance(value, (int, float)):
        return math.isfinite(value)
    if isinstance(value, list):
        return all(_finite(v) for v in value)
    if isinstance(value, dict):
        return all(_finite(v) for v in value.values())
    return False


def check_extra(extra, path, step_count):
    """Refuse a pipeline checkpoint's /extra that its stages cannot use (a crafted file whose
    checksums were remade): its stage, config, records, summary and resume state, by type and
    finiteness, before anything of it is used."""
    def bad(what):
        raise CheckpointError(f"checkpoint {path} is inconsistent: /extra {what}")

    stage = extra.get("stage")
    if stage not in STAGE_TYPES:
        bad(f"stage = {short(stage)} is not one of {', '.join(STAGE_TYPES)}")
    if not isinstance(extra.get("finished", True), bool):
        bad("finished is not true/false")
    for key in ("config", "summary", "records"):
        if not isinstance(extra.get(key), dict):
            bad(f"{key} is not a JSON object")
    if not isinstance(extra["summary"].get("warnings", []), list):
        bad("summary.warnings is not a list")
    records = extra["records"]
    lengths = set()
    for name, values in records.items():
        if not isinstance(values, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                                   for v in values) or not _finite(values):
            bad(f"records.{str(name)[:40]} is not a list of finite numbers")
        lengths.add(len(values))
    if len(lengths) > 1:
        bad("records are lists of different lengths")
    if any(not isinstance(s, int) or not 0 <= s <= step_count for s in records.get("step", [])):
        bad(f"records.step holds steps outside [0, {step_count}]")
    progress = extra.get("progress")
    if progress is None:
        return
    if not isinstance(progress, dict) or not _finite(progress):
        bad("progress is not a JSON object of finite values")
    for key, kind in PROGRESS_KEYS[stage].items():
        value = progress.get(key)
        ok = isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))
        if kind is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not ok:
            bad(f"progress.{key} = {short(value, 40)} is not a {kind.__name__}")
    if stage == "shear":
        if not (progress["width0"] > 0 and progress["height0"] > 0):
            bad("progress holds a box of no size")
        if not 0 <= progress["start_step"] <= step_count:
            bad(f"progress.start_step outside [0, {step_count}]")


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
    folder = path.parent.parent if path.parent.name == "checkpoints" else path.parent
    foreign = other_runs_checkpoints(folder, path, stored)
    if foreign:
        raise CheckpointError(f"{folder} holds checkpoints of another run ({', '.join(foreign)}): the outputs would "
                              "mix; copy the run's checkpoints (at least generate.h5 and this one) into a new folder "
                              "and resume there")
    pipeline = Pipeline(config, folder, device=str(sim.device), log=log, threads=threads)
    pipeline.summary = extra["summary"]
    pipeline.records = extra["records"]
    return pipeline, sim, extra


def run_folder(checkpoint_path):
    """The run folder of a stage checkpoint: <run>/checkpoints/<stage>.h5 gives <run>."""
    path = Path(checkpoint_path).resolve()
    return path.parent.parent if path.parent.name == "checkpoints" else path.parent


def resume(checkpoint_path, device=None, log="stderr", threads=None):
    """Continue a pipeline from a stage checkpoint (after that stage, or inside it); from
    the last stage's, finish what the run had not written (results, summary, plots). The run
    folder is this process's meanwhile (held_folder)."""
    from ..io.checkpoint import _open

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
