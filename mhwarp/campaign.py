"""The paper's matrix of biaxial runs (S_Hb x confining pressure) as independent tasks on
dask.distributed: a LocalCluster by default, or an existing scheduler. Results are gathered
into one summary (campaign.h5, campaign.md) with the figures (mhwarp.campaign_summary); a
failed task is reported by name and the others go on. ``batched``: the tasks stop before their shear, and the shears
run as one batch of specimens (mhwarp.batch) on the campaign's device, for GPUs, where a
6,000-disk specimen leaves most of the card idle."""

from __future__ import annotations

import json
import math
import os
import sys
import time
import traceback
from pathlib import Path

import warp as wp

from .biaxial import Pipeline
from .biaxial.extra import normalized
from .biaxial.folder import claim_output_folder
from .biaxial.pipeline import from_checkpoint, resume
from .biaxial.schema import load_scene
from .biaxial.stages import batched_stage, check_batchable
from .campaign_summary import write_summary
from .errors import SceneError
from .io.checkpoint import CheckpointError, read_extra
from .progress import without_cuda_driver_line


def run_name(saturation, pressure, seed=None):
    """S24_p1MPa, or S24_p1MPa_seed20261215 for one of several replicate specimens."""
    name = f"S{round(100 * saturation):02d}_p{pressure / 1e6:g}MPa"
    return name if seed is None else f"{name}_seed{seed}"


def run_one(name, scene, overrides, output_dir, device, overwrite=False, until=None, threads=1, resume=False):
    """One biaxial run (a dask task): returns (name, summary) or raises; ``until``: stop
    before that stage (Pipeline.run); ``threads``: the CPU threads of the run; ``resume``:
    a finished run in its folder is kept (its summary returned), a stopped one goes on from
    its newest checkpoint, and a folder with neither starts afresh."""
    wp.config.log_level = wp.LOG_WARNING
    if str(device).startswith("cpu"):  # a worker process's Warp says no CUDA driver was found: noise on the CPU
        without_cuda_driver_line(wp.init)
    config = load_scene(scene, **overrides)
    pipeline = Pipeline(config, Path(output_dir) / name, device=device, log=None, threads=threads)
    if resume:
        kept = resumed(pipeline, device, threads)
        if kept is not None:
            return name, kept
        overwrite = True  # (a start that wrote no checkpoint: begun again)
    return name, pipeline.run(overwrite=overwrite, until=until)


def resumed(pipeline, device, threads):
    """The summary of the run in ``pipeline``'s folder: a finished run's (kept, even with its
    checkpoints removed), else that of the run resumed from its newest checkpoint; None where
    it has neither. A run of other settings is refused (check_kept)."""
    newest = check_kept(pipeline.output_dir, pipeline.config)
    if pipeline.is_complete():
        return json.loads((pipeline.output_dir / "summary.json").read_text())
    return None if newest is None else resume(newest, device=device, log=None, threads=threads)


NOT_COMPARED = ("seeds", "output_vtk", "frame_every_strain", "checkpoint_every_strain")


def check_kept(folder, config):
    """What a resumed campaign keeps of the run in ``folder``: refused in one line where its
    finished results (results.h5) or its newest stage checkpoint hold other settings than
    ``config``; returns that checkpoint (None if it has none)."""
    import h5py  # lazy: h5py takes 0.2 s to import

    folder = Path(folder)
    checkpoints = sorted((folder / "checkpoints").glob("*.h5"), key=lambda p: p.stat().st_mtime)
    stored = []
    results = folder / "results.h5"
    complete = False
    try:
        with h5py.File(results, "r") as f:
            complete = f.attrs.get("status") == "complete"
            if complete:
                stored.append((results, json.loads(f["parameters"].attrs["json"])))
    except FileNotFoundError:
        pass  # not finished: the checkpoints say what the run is
    except (OSError, KeyError, ValueError) as error:
        if complete or not checkpoints:
            raise SceneError("--resume", f"{results} cannot be read as a finished run's results ({error})",
                             "remove that run's folder to run it again") from None
    if complete and not (folder / "summary.json").exists():
        raise SceneError("--resume", f"{folder} holds finished results without summary.json",
                         "put its summary.json back, or remove that run's folder to run it again")
    if checkpoints:
        try:
            stored.append((checkpoints[-1], read_extra(checkpoints[-1]).get("config", {})))
        except CheckpointError as error:
            raise SceneError("--resume", f"{checkpoints[-1]} cannot be read ({error})",
                             "remove that run's folder to run it again") from None
    # the campaign's seed count and what only writes outputs do not make another run
    wanted = {k: v for k, v in config.to_dict().items() if k not in NOT_COMPARED}
    for path, settings in stored:
        # (results.h5 keeps the summary beside the settings; keys of earlier versions dropped)
        settings = normalized({k: v for k, v in settings.items() if k in wanted})
        changed = sorted(k for k, v in wanted.items() if settings.get(k) != v)
        if changed:
            raise SceneError("--resume", f"{path} holds a run of other settings ({', '.join(changed[:4])})",
                             "resume with the campaign's own options, or give a new --output")
    return checkpoints[-1] if checkpoints else None


def say(message, log):
    """A line to ``log`` (a stream; None: silence)."""
    if log is not None:
        print(message, file=log, flush=True)


def _failure(error):
    return "".join(traceback.format_exception_only(type(error), error)).strip()


def share_cores(workers, threads, runs, device, scheduler=None, cores=None):
    """(workers, threads per run, what was chosen, in words): by default workers x threads
    fill the cores this process may use and no more; runs on a GPU use one CPU thread each.
    ``workers`` or ``threads`` given (>= 1) are kept and the other fills the cores; both
    given, a product above the cores is kept and said."""
    cores = cores or len(os.sched_getaffinity(0))
    if device != "cpu":
        workers = min(workers or cores, max(runs, 1))
        return workers, 1, f"{workers} workers on {device} (CPU threads do not apply)"
    if scheduler:
        threads = threads or 1
        return None, threads, f"the scheduler's workers, {threads} CPU thread{'s' * (threads > 1)} a run"
    if workers:
        workers = min(workers, max(runs, 1))  # a worker with no run to take only costs a process
    if workers and threads:
        pass
    elif workers:
        threads = max(1, cores // workers)
    elif threads:
        workers = max(1, cores // threads)
    else:
        workers = max(1, min(cores, runs))
        threads = max(1, cores // workers)
    note = f"{workers} workers x {threads} thread{'s' * (threads > 1)} a run on {cores} cores"
    if workers * threads > cores:
        note += f" (oversubscribed: {workers * threads} threads for {cores} cores)"
    return workers, threads, note


def run_batch(out, ready, stage, starts, device, log, threads=1):
    """The last stage ``stage`` (a batchable Stage, mhwarp.biaxial.stages.batched_stage) of
    the runs of ``ready`` {name: its summary, stopped before that stage} as one batch on
    ``device``, each run from its checkpoint ``starts[name]`` in ``out``/<name>: (summaries,
    failures) by name. A run that fails to load or to write is reported alone; a batch that
    fails fails for all."""
    names, pipelines, sims, failures = [], [], [], {}
    for name in ready:
        try:  # the batch's progress is shown as its first run's
            pipeline, sim, _ = from_checkpoint(Path(out) / name / "checkpoints" / f"{starts[name]}.h5", device=device,
                                               log=None if pipelines else log, threads=threads)
        except Exception as error:
            failures[name] = f"before the batched {stage.name}: {_failure(error)}"
            continue
        names.append(name)
        pipelines.append(pipeline)
        sims.append(sim)
    if not names:
        return {}, failures
    say(f"  {stage.name} of {len(names)} runs as one batch of {sum(s.model.particle_count for s in sims):,} disks "
        f"on {device} (progress: {names[0]})", log)
    try:
        batch = stage.batch(stage).run(pipelines, sims)
    except Exception as error:  # the batch fails as one: every member is reported
        message = _failure(error)
        member = getattr(error, "member", None)
        if member is not None:
            message = f"{message} (member {member} is run {names[member]})"
        failures.update({name: f"batched {stage.name}: {message}" for name in names})
        return {}, failures
    summaries = {}
    for name, pipeline, member in zip(names, pipelines, batch.members):
        try:
            pipeline.end_stage(stage.name, member, checkpoint=False)  # a member has no checkpoint of its own
            # the run's own stages before the batched one, then the batch's
            seconds = ready[name].get("total_seconds", 0.0) + pipeline.summary[stage.report]["seconds"]
            summaries[name] = pipeline.finish(member, seconds)
        except Exception as error:
            failures[name] = f"writing the results of the batched {stage.name}: {_failure(error)}"
    return summaries, failures


def run_campaign(scene, output, saturations, pressures, scheduler=None, workers=None, device="cpu",
                 particle_count=None, final_axial_strain=None, log="stderr",
                 overrides=None, run_overrides=None, overwrite=False, batched=False, seeds=None, threads=None,
                 resume=False):
    """Run every (S_Hb, sigma3) pair on ``seeds`` replicate specimens (default: the scene's
    run.seeds; seeds run.seed, run.seed + 1, ...); ``overrides`` apply to all runs,
    ``run_overrides`` {run name: {field: value}} to single runs; ``batched``: the shears as
    one batch (module docstring); ``workers`` x ``threads`` (CPU threads a run) share the
    cores (share_cores); ``resume``: go on with the campaign in ``output`` (finished runs kept,
    stopped ones resumed from their newest checkpoint, the others run). Returns (summaries,
    failures) by run name."""
    log = sys.stderr if log == "stderr" else log
    try:
        from distributed import Client, LocalCluster, as_completed  # lazy: dask.distributed takes 1 s to import
    except ImportError:
        raise SystemExit("mhwarp campaign needs dask.distributed: pip install -e '.[campaign]'") from None
    out = Path(output)
    if resume and (overwrite or batched):
        raise SceneError("--resume", f"goes with neither {'--overwrite' if overwrite else '--batched'}",
                         "resume a campaign of one process a run, keeping its runs")
    for name in ("campaign.md", "campaign.h5"):
        if (out / name).exists() and not overwrite and not resume:
            raise SceneError("--output", f"{out} holds another campaign ({name})",
                             "give a new folder, or pass --overwrite to replace it")
    tasks = {}
    batch_stage, starts = None, {}  # batched: the stage run as one batch; by run, the stage it starts after
    named = {}
    pore_filling = {}
    configs = {}
    base = load_scene(scene, **dict(overrides or {}, particle_count=particle_count,
                                    final_axial_strain=final_axial_strain))
    count = base.seeds if seeds is None else seeds
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 1000:
        raise SceneError("--seeds", f"{count!r} is not a whole number of specimens from 1 to 1000",
                         "give --seeds K with K >= 1 (run.seeds in a scene)")
    if base.seed + count - 1 > 2**63 - 1:
        raise SceneError("run.seed", f"{base.seed} + {count} replicate seeds pass 2**63 - 1", "give a smaller seed")
    replicate_seeds = [base.seed + k for k in range(count)]
    for flag, values in (("--saturations", saturations), ("--pressures", pressures)):
        bad = [v for v in values if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)]
        if bad or not values:
            raise SceneError(flag, f"{bad[0]!r} is not a finite number" if bad else "is empty",
                             "give finite values: saturations as fractions (0.24), pressures in Pa (1e6)")
    for saturation in saturations:
        for pressure in pressures:
            for seed in replicate_seeds:
                name = run_name(saturation, pressure, seed if count > 1 else None)
                if name in named:
                    raise SceneError("--saturations/--pressures", f"S_Hb = {named[name][0]:g}, sigma3 = "
                                     f"{named[name][1]:g} Pa and S_Hb = {saturation:g}, sigma3 = {pressure:g} Pa "
                                     f"both name run {name}",
                                     "give saturations that differ by 0.005 or more and distinct pressures")
                named[name] = (saturation, pressure)
                fields = dict(overrides or {}, bonding_saturation=saturation, confining_stress=pressure,
                              particle_count=particle_count, final_axial_strain=final_axial_strain, seed=seed,
                              seeds=count)
                fields.update((run_overrides or {}).get(name, {}))
                # refuse a bad matrix before anything starts; S_Hp is the scene's
                config = load_scene(scene, **fields)
                pore_filling[name] = config.pore_filling_saturation
                if batched:  # the last stage as one batch, from the checkpoint of the stage before it
                    stage = batched_stage(config.stages)
                    if batch_stage not in (None, stage):
                        raise SceneError("run.stages", f"run {name} ends with {stage.name} where run "
                                         f"{next(iter(tasks))} ends with {batch_stage.name}",
                                         "batch runs that end with one stage")
                    batch_stage, starts[name] = stage, config.stages[-2]
                tasks[name] = fields
                configs[name] = config
    matrix = (f"  campaign: {len(saturations)} saturations x {len(pressures)} pressures x {count} "
              f"{'specimen' if count == 1 else 'specimens (seeds ' + f'{replicate_seeds[0]}-{replicate_seeds[-1]})'}"
              f" = {len(tasks)} runs")
    if batched and configs:
        check_batchable(configs)  # before any run starts
        if device == "cpu":
            say("  --batched on a CPU: the batch's shear will be slower than one process per core (one "
                "thread steps every member in turn)", log)
    for name, value in (("--workers", workers), ("--threads", threads)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            raise SceneError(name, f"{value!r} is not a whole number >= 0",
                             f"give {name} N with N >= 1 (or 0 to fill the cores)")
    if resume:  # every kept run is of these settings, before any run starts
        for name, config in configs.items():
            check_kept(out / name, config)
    workers, threads, chosen = share_cores(workers or None, threads or None, len(tasks), device, scheduler)
    claim_output_folder(out, overwrite)
    cluster = None
    if scheduler:
        try:  # a wrong address is one line, in seconds
            client = Client(scheduler, timeout="10s")
        except (OSError, ValueError, TypeError, TimeoutError) as error:
            raise SceneError("--scheduler", f"{scheduler!r} could not be reached ({_failure(error).splitlines()[-1]})",
                             "give the address of a running dask scheduler (tcp://host:8786), or leave --scheduler "
                             "out for a local cluster") from None
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=":0")
        client = Client(cluster)
    say(f"{matrix}; {chosen}", log)
    started = time.perf_counter()
    summaries, failures = {}, {}
    try:  # the workers go down with the client, also on Ctrl-C or SIGTERM
        until = batch_stage.name if batched else None
        futures = {client.submit(run_one, name, scene, fields, str(out), device, overwrite, until, threads, resume,
                                 key=f"mhwarp-{name}", pure=False): name
                   for name, fields in tasks.items()}
        for future in as_completed(futures):
            name = futures[future]
            try:
                _, summary = future.result()
                summaries[name] = summary
                if batched:
                    say(f"  {name}: ready to shear", log)
                    continue
                r = summary.get("results", {})
                say(f"  {name}: peak q {r.get('peak_q', float('nan')) / 1e6:.3f} MPa", log)
            except Exception as error:  # a failed task is reported and does not stop the others
                failures[name] = _failure(error)
                say(f"  {name}: FAILED: {failures[name]}", log)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    if batched and summaries:  # the workers are gone: the device is the batch's alone
        ready = {name: summaries[name] for name in tasks if name in summaries}
        summaries, batch_failures = run_batch(out, ready, batch_stage, starts, device, log,
                                              threads=share_cores(1, None, 1, device)[1])
        failures.update(batch_failures)
        for name, summary in summaries.items():
            r = summary.get("results", {})
            say(f"  {name}: peak q {r.get('peak_q', float('nan')) / 1e6:.3f} MPa", log)
    seconds = time.perf_counter() - started
    table = write_summary(out, tasks, summaries, failures, seconds, pore_filling)
    say(table, log)
    return summaries, failures

