"""The paper's matrix of biaxial runs (S_Hb x confining pressure) as independent tasks on
dask.distributed: a LocalCluster by default, or an existing scheduler. Results are gathered
into one summary (campaign.h5, campaign.md) with the figures; a failed task is reported by
name and the others go on. ``batched``: the tasks stop before their shear, and the shears
run as one batch of specimens (mhwarp.batch) on the campaign's device, for GPUs, where a
6,000-disk specimen leaves most of the card idle."""

from __future__ import annotations

import json
import math
import sys
import time
import traceback
from pathlib import Path

import numpy as np


def run_name(saturation, pressure, seed=None):
    """S24_p1MPa, or S24_p1MPa_seed20261215 for one of several replicate specimens."""
    name = f"S{round(100 * saturation):02d}_p{pressure / 1e6:g}MPa"
    return name if seed is None else f"{name}_seed{seed}"


# the observables of a campaign's summary, each reported over the seeds (name, unit, scale
# to the unit of the tables, format)
OBSERVABLES = (("peak_q", "MPa", 1e-6, ".3f"), ("axial_strain_at_peak", "%", 100.0, ".2f"),
               ("q_at_10", "MPa", 1e-6, ".3f"), ("q_at_15", "MPa", 1e-6, ".3f"),
               ("q_10_to_15", "MPa", 1e-6, ".3f"), ("residual_q", "MPa", 1e-6, ".3f"),
               ("max_dilatancy", "1", 1.0, ".3f"),
               ("broken_tension_final", "bonds", 1.0, ".0f"), ("broken_compression_final", "bonds", 1.0, ".0f"),
               ("broken_shear_final", "bonds", 1.0, ".0f"), ("broken_rolling_final", "bonds", 1.0, ".0f"))


def run_one(name, scene, overrides, output_dir, device, overwrite=False, until=None, threads=1, resume=False):
    """One biaxial run (a dask task): returns (name, summary) or raises; ``until``: stop
    before that stage (Pipeline.run); ``threads``: the CPU threads of the run; ``resume``:
    a finished run in its folder is kept (its summary returned), a stopped one goes on from
    its newest checkpoint, and a folder with neither starts afresh."""
    import warp as wp

    from .biaxial import Pipeline, load_scene

    wp.config.log_level = wp.LOG_WARNING
    if str(device).startswith("cpu"):  # a worker process's Warp says no CUDA driver was found: noise on the CPU
        from .progress import without_cuda_driver_line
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
    from .biaxial.pipeline import resume

    newest = check_kept(pipeline.output_dir, pipeline.config)
    if pipeline.is_complete():
        return json.loads((pipeline.output_dir / "summary.json").read_text())
    return None if newest is None else resume(newest, device=device, log=None, threads=threads)


NOT_COMPARED = ("seeds", "output_vtk", "frame_every_strain", "checkpoint_every_strain")


def check_kept(folder, config):
    """What a resumed campaign keeps of the run in ``folder``: refused in one line where its
    finished results (results.h5) or its newest stage checkpoint hold other settings than
    ``config``; returns that checkpoint (None if it has none)."""
    import h5py

    from .biaxial.pipeline import normalized
    from .errors import SceneError
    from .io.checkpoint import CheckpointError, read_extra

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
    import os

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


def shear_batch(out, ready, device, log, threads=1):
    """The shears of the runs of ``ready`` {name: its summary, stopped before the shear at
    its bonding checkpoint in ``out``/<name>} as one batch on ``device``: (summaries,
    failures) by name. A run that fails to load or to write is reported alone; a batch
    that fails fails for all."""
    from .biaxial.pipeline import from_checkpoint
    from .biaxial.stages import BatchedShear

    names, pipelines, sims, failures = [], [], [], {}
    for name in ready:
        try:
            pipeline, sim, _ = from_checkpoint(Path(out) / name / "checkpoints" / "bond.h5", device=device, log=None,
                                               threads=threads)
        except Exception as error:
            failures[name] = f"before the batched shear: {_failure(error)}"
            continue
        names.append(name)
        pipelines.append(pipeline)
        sims.append(sim)
    if not names:
        return {}, failures
    say(f"  shear of {len(names)} runs as one batch of {sum(s.model.particle_count for s in sims):,} disks on "
        f"{device} (progress: {names[0]})", log)
    pipelines[0].log = log  # the batch's progress, shown as its first run's
    try:
        batch = BatchedShear().run(pipelines, sims)
    except Exception as error:  # the batch fails as one: every member is reported
        message = _failure(error)
        member = getattr(error, "member", None)
        if member is not None:
            message = f"{message} (member {member} is run {names[member]})"
        failures.update({name: f"batched shear: {message}" for name in names})
        return {}, failures
    summaries = {}
    for name, pipeline, member in zip(names, pipelines, batch.members):
        try:
            pipeline.stage = "shear"
            pipeline.stage_frame(member)
            # the run's own stages before the shear, then the batch's shear
            seconds = ready[name].get("total_seconds", 0.0) + pipeline.summary["shear"]["seconds"]
            summaries[name] = pipeline.finish(member, seconds)
        except Exception as error:
            failures[name] = f"writing the results of the batched shear: {_failure(error)}"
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
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SystemExit("mhwarp campaign needs dask.distributed: pip install -e '.[campaign]'") from None
    from .biaxial.schema import load_scene

    out = Path(output)
    from .biaxial.pipeline import claim_output_folder
    if resume and (overwrite or batched):
        from .errors import SceneError
        raise SceneError("--resume", f"goes with neither {'--overwrite' if overwrite else '--batched'}",
                         "resume a campaign of one process a run, keeping its runs")
    for name in ("campaign.md", "campaign.h5"):
        if (out / name).exists() and not overwrite and not resume:
            from .errors import SceneError
            raise SceneError("--output", f"{out} holds another campaign ({name})",
                             "give a new folder, or pass --overwrite to replace it")
    tasks = {}
    named = {}
    pore_filling = {}
    configs = {}
    base = load_scene(scene, **dict(overrides or {}, particle_count=particle_count,
                                    final_axial_strain=final_axial_strain))
    count = base.seeds if seeds is None else seeds
    if isinstance(count, bool) or not isinstance(count, int) or not 1 <= count <= 1000:
        from .errors import SceneError
        raise SceneError("--seeds", f"{count!r} is not a whole number of specimens from 1 to 1000",
                         "give --seeds K with K >= 1 (run.seeds in a scene)")
    if base.seed + count - 1 > 2**63 - 1:
        from .errors import SceneError
        raise SceneError("run.seed", f"{base.seed} + {count} replicate seeds pass 2**63 - 1", "give a smaller seed")
    replicate_seeds = [base.seed + k for k in range(count)]
    for flag, values in (("--saturations", saturations), ("--pressures", pressures)):
        bad = [v for v in values if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v)]
        if bad or not values:
            from .errors import SceneError
            raise SceneError(flag, f"{bad[0]!r} is not a finite number" if bad else "is empty",
                             "give finite values: saturations as fractions (0.24), pressures in Pa (1e6)")
    for saturation in saturations:
        for pressure in pressures:
            for seed in replicate_seeds:
                name = run_name(saturation, pressure, seed if count > 1 else None)
                if name in named:
                    from .errors import SceneError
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
                if batched and list(config.stages[-2:]) != ["bond", "shear"]:
                    from .errors import SceneError
                    raise SceneError("run.stages", f"{list(config.stages)} does not end with bond, shear",
                                     "batch runs that bond, then shear (the shears start together at the bonding)")
                tasks[name] = fields
                configs[name] = config
    matrix = (f"  campaign: {len(saturations)} saturations x {len(pressures)} pressures x {count} "
              f"{'specimen' if count == 1 else 'specimens (seeds ' + f'{replicate_seeds[0]}-{replicate_seeds[-1]})'}"
              f" = {len(tasks)} runs")
    if batched and configs:
        from .biaxial.stages import check_batchable
        check_batchable(configs)  # before any run starts
        if device == "cpu":
            say("  --batched on a CPU: the batch's shear will be slower than one process per core (one "
                "thread steps every member in turn)", log)
    for name, value in (("--workers", workers), ("--threads", threads)):
        if value is not None and (isinstance(value, bool) or not isinstance(value, int) or value < 0):
            from .errors import SceneError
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
            from .errors import SceneError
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
        until = "shear" if batched else None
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
        summaries, batch_failures = shear_batch(out, ready, device, log, threads=share_cores(1, None, 1, device)[1])
        failures.update(batch_failures)
        for name, summary in summaries.items():
            r = summary.get("results", {})
            say(f"  {name}: peak q {r.get('peak_q', float('nan')) / 1e6:.3f} MPa", log)
    seconds = time.perf_counter() - started
    table = write_summary(out, tasks, summaries, failures, seconds, pore_filling)
    say(table, log)
    return summaries, failures


def run_rows(out, tasks, summaries):
    """One row per run: its settings, status and observables (run_observables of its
    results.h5 records; NaN for a failed run)."""
    import h5py

    from .biaxial.analysis import run_observables

    rows = []
    for name, overrides in tasks.items():
        s = summaries.get(name)
        row = {"name": name, "S_Hb": overrides["bonding_saturation"], "sigma3": overrides["confining_stress"],
               "seed": overrides["seed"], "status": "ok" if s else "failed",
               "void_ratio": (s or {}).get("consolidation", {}).get("void_ratio", np.nan),
               "bonds": (s or {}).get("bonding", {}).get("bond_count", 0),
               "seconds": (s or {}).get("total_seconds", np.nan), "sigma1_at_peak": np.nan,
               "sigma3_at_peak": np.nan, **{key: np.nan for key, *_ in OBSERVABLES}}
        if s:
            with h5py.File(Path(out) / name / "results.h5", "r") as f:
                group = f["observables"]
                records = {key: list(group[key]["value"][()]) for key in group}
            row.update(run_observables(records))
            row["curve"] = {key: np.asarray(records[key]) for key in ("axial_strain", "q", "volumetric_strain")}
        rows.append(row)
    return rows


def group_stats(rows):
    """{(S_Hb, sigma3): {observable: spread over the seeds' runs that finished}}."""
    from .biaxial.ensemble import spread

    groups = {}
    for row in rows:
        groups.setdefault((row["S_Hb"], row["sigma3"]), []).append(row)
    return {key: {"seeds": [r["seed"] for r in runs if r["status"] == "ok"],
                  **{obs: spread([r[obs] for r in runs if r["status"] == "ok"]) for obs, *_ in OBSERVABLES}}
            for key, runs in groups.items()}


def strength_stats(rows, pore_filling):
    """Per S_Hb: the Mohr-Coulomb fit of each seed over the pressures, their spread, the
    pooled fit of every peak state with its standard errors (mhwarp.biaxial.ensemble), and
    the secant angle per pressure."""
    from .biaxial.ensemble import mohr_coulomb_fit, secant_angle, spread

    strength = []
    for saturation in sorted({row["S_Hb"] for row in rows}):
        ok = [row for row in rows if row["S_Hb"] == saturation and row["status"] == "ok"]
        shp = max(pore_filling[row["name"]] for row in rows if row["S_Hb"] == saturation)
        # S_H = S_Hb + S_Hp also without bonds: the paper's unbonded specimens hold S_Hp = 26 %
        entry = {"S_Hb": saturation, "S_H": saturation + shp, "per_seed": {},
                 "pooled": None, "secant": {}}
        for seed in sorted({row["seed"] for row in ok}):
            states = [row for row in ok if row["seed"] == seed]
            if len({row["sigma3"] for row in states}) >= 2:
                try:
                    entry["per_seed"][seed] = mohr_coulomb_fit([r["sigma3_at_peak"] for r in states],
                                                               [r["sigma1_at_peak"] for r in states])
                except ValueError:
                    pass
        entry["cohesion"] = spread([f["cohesion"] for f in entry["per_seed"].values()])
        entry["friction_angle"] = spread([f["friction_angle"] for f in entry["per_seed"].values()])
        if len({row["sigma3"] for row in ok}) >= 2:
            try:
                entry["pooled"] = mohr_coulomb_fit([r["sigma3_at_peak"] for r in ok], [r["sigma1_at_peak"] for r in ok])
            except ValueError:
                pass
        for pressure in sorted({row["sigma3"] for row in ok}):
            entry["secant"][pressure] = spread([secant_angle(r["sigma3_at_peak"], r["sigma1_at_peak"])
                                                for r in ok if r["sigma3"] == pressure])
        strength.append(entry)
    return strength


def spread_text(s, scale=1.0, spec=".3f"):
    """'mean +- std [min, max]', or 'value (one specimen)'."""
    if not s["n"]:
        return "-"
    if s["n"] == 1:
        return f"{s['mean'] * scale:{spec}} (one specimen)"
    return (f"{s['mean'] * scale:{spec}} +- {s['std'] * scale:{spec}} [{s['min'] * scale:{spec}}, "
            f"{s['max'] * scale:{spec}}]")


def write_summary(out, tasks, summaries, failures, seconds, pore_filling):
    """campaign.md and campaign.h5 (every run, every observable over the seeds of each
    (S_Hb, sigma3), the strength fits) and the figures; ``pore_filling``: S_Hp of each run."""
    import h5py

    from .io.files import atomic_file

    rows = run_rows(out, tasks, summaries)
    groups = group_stats(rows)
    strength = strength_stats(rows, pore_filling)
    seeds = sorted({row["seed"] for row in rows})
    lines = [f"Specimens: {len(seeds)} per (S_Hb, sigma3), seeds {', '.join(map(str, seeds))}"
             + (" (one specimen: no spread over seeds; `--seeds K` gives it)" if len(seeds) == 1 else "")
             + ". Spreads are mean +- sample standard deviation [min, max] over the seeds.", "",
             "| run | S_Hb | sigma3 [MPa] | seed | status | void ratio | bonds | peak q [MPa] | eps_a at peak | "
             "q(10%) [MPa] | q(15%) [MPa] | residual q [MPa] | max dilatancy | seconds |", "|" + "---|" * 14]
    for row in rows:
        lines.append(f"| {row['name']} | {row['S_Hb']:.2f} | {row['sigma3'] / 1e6:g} | {row['seed']} | "
                     f"{row['status']} | {row['void_ratio']:.4f} | {row['bonds']} | {row['peak_q'] / 1e6:.3f} | "
                     f"{row['axial_strain_at_peak']:.2%} | {row['q_at_10'] / 1e6:.3f} | {row['q_at_15'] / 1e6:.3f} | "
                     f"{row['residual_q'] / 1e6:.3f} | {row['max_dilatancy']:.3f} | {row['seconds']:.0f} |")
    lines += ["", "Over the seeds, per (S_Hb, sigma3):", "",
              "| S_Hb | sigma3 [MPa] | n | " + " | ".join(f"{key} [{unit}]" for key, unit, *_ in OBSERVABLES) + " |",
              "|" + "---|" * (3 + len(OBSERVABLES))]
    for (saturation, pressure), g in groups.items():
        lines.append(f"| {saturation:.2f} | {pressure / 1e6:g} | {len(g['seeds'])} | " + " | ".join(
            spread_text(g[key], scale, spec) for key, _, scale, spec in OBSERVABLES) + " |")
    lines += ["", "Strength: Mohr-Coulomb over the pressures of each seed (mean +- std over the seeds), the pooled fit "
              "of every peak state (+- its standard error: least squares, delta method), and the secant angle "
              "asin(q / (sigma1 + sigma3)) at each pressure (c = 0):", "",
              "| S_Hb | S_H | c per seed [MPa] | phi per seed [deg] | pooled c [MPa] | pooled phi [deg] | "
              "secant phi [deg] by sigma3 |", "|---|---|---|---|---|---|---|"]
    for e in strength:
        p = e["pooled"]
        pooled = ("- | -" if p is None else f"{p['cohesion'] / 1e6:.3f} +- {p['se_cohesion'] / 1e6:.3f} | "
                  f"{p['friction_angle']:.2f} +- {p['se_friction_angle']:.2f}")
        secant = "; ".join(f"{pressure / 1e6:g} MPa: {spread_text(v, 1.0, '.2f')}"
                           for pressure, v in e["secant"].items())
        lines.append(f"| {e['S_Hb']:.2f} | {e['S_H']:.2f} | {spread_text(e['cohesion'], 1e-6)} | "
                     f"{spread_text(e['friction_angle'], 1.0, '.2f')} | {pooled} | {secant or '-'} |")
    if failures:
        lines += ["", "Failed runs:"] + [f"- {name}: {why}" for name, why in failures.items()]
    lines += ["", f"Wall time of the campaign: {seconds:.0f} s."]
    table = "\n".join(lines) + "\n"
    with atomic_file(out / "campaign.md") as tmp:
        tmp.write_text(table)
    spread_fields = ("n", "mean", "std", "min", "max")
    with atomic_file(out / "campaign.h5") as tmp:
        with h5py.File(tmp, "w") as f:
            dtype = [("name", "S64"), ("S_Hb", "f8"), ("sigma3", "f8"), ("seed", "i8"), ("ok", "i1"),
                     *[(key, "f8") for key, *_ in OBSERVABLES], ("sigma1_at_peak", "f8"), ("sigma3_at_peak", "f8"),
                     ("void_ratio", "f8"), ("bonds", "i8"), ("seconds", "f8")]
            data = np.array([(r["name"], r["S_Hb"], r["sigma3"], r["seed"], r["status"] == "ok",
                              *[r[key] for key, *_ in OBSERVABLES], r["sigma1_at_peak"], r["sigma3_at_peak"],
                              r["void_ratio"], r["bonds"], r["seconds"]) for r in rows], dtype=dtype)
            d = f.create_dataset("runs", data=data)
            d.attrs["units"] = ("sigma3, sigma*_at_peak, q's in Pa; strains and dilatancy 1; broken_* bonds; "
                                "seconds s")
            dtype = [("S_Hb", "f8"), ("sigma3", "f8")] + [(f"{key}_{stat}", "f8") for key, *_ in OBSERVABLES
                                                          for stat in spread_fields]
            d = f.create_dataset("over_seeds", data=np.array(
                [(sat, p, *[g[key][stat] for key, *_ in OBSERVABLES for stat in spread_fields])
                 for (sat, p), g in groups.items()], dtype=dtype))
            d.attrs["meaning"] = ("per (S_Hb, sigma3): n, mean, sample standard deviation (ddof 1; NaN with one "
                                  "specimen), min and max over the seeds of each observable (units as in /runs)")
            nan = float("nan")
            g = f.create_dataset("strength", data=np.array(
                [(e["S_Hb"], e["S_H"], *((nan,) * 4 if e["pooled"] is None else
                  (e["pooled"]["cohesion"], e["pooled"]["se_cohesion"], e["pooled"]["friction_angle"],
                   e["pooled"]["se_friction_angle"])),
                  e["cohesion"]["n"], e["cohesion"]["mean"], e["cohesion"]["std"], e["friction_angle"]["mean"],
                  e["friction_angle"]["std"]) for e in strength],
                dtype=[("S_Hb", "f8"), ("S_H", "f8"), ("cohesion", "f8"), ("se_cohesion", "f8"),
                       ("friction_angle", "f8"), ("se_friction_angle", "f8"), ("seeds_fitted", "i8"),
                       ("cohesion_mean", "f8"), ("cohesion_std", "f8"), ("friction_angle_mean", "f8"),
                       ("friction_angle_std", "f8")]))
            g.attrs["units"] = "cohesion Pa, friction_angle degrees"
            g.attrs["meaning"] = ("cohesion, friction_angle: the pooled Mohr-Coulomb fit of every peak state of the "
                                  "S_Hb, with standard errors (least squares, delta method); *_mean, *_std: over "
                                  "the fits of each seed")
            f.create_dataset("strength_per_seed", data=np.array(
                [(e["S_Hb"], seed, fit["cohesion"], fit["friction_angle"]) for e in strength
                 for seed, fit in e["per_seed"].items()],
                dtype=[("S_Hb", "f8"), ("seed", "i8"), ("cohesion", "f8"), ("friction_angle", "f8")]))
            f.create_dataset("secant_angle", data=np.array(
                [(e["S_Hb"], p, *[v[stat] for stat in spread_fields])
                 for e in strength for p, v in e["secant"].items()],
                dtype=[("S_Hb", "f8"), ("sigma3", "f8")] + [(stat, "f8") for stat in spread_fields])).attrs[
                "units"] = "sigma3 Pa; angles degrees (asin(q / (sigma1 + sigma3)) at the peak)"
            f.attrs["failures"] = json.dumps(failures)
            f.attrs["seconds"] = seconds
            f.attrs["seeds"] = np.array(seeds, dtype=np.int64)
    plot_campaign(out, rows, strength)
    return table


def plot_campaign(out, rows, strength):
    """campaign_stress_strain.png (at 1 MPa, else the middle pressure: each S_Hb's seeds thin,
    their mean thick with +- 1 std shaded) and campaign_strength.png (c and phi against S_H:
    the pooled fit with 2 standard errors, each seed's fit as a dot)."""
    from .plotting import have_matplotlib, pyplot
    from .io.files import atomic_file

    if not have_matplotlib():
        return
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 7), sharex=True)
    pressures = sorted({row["sigma3"] for row in rows})
    reference = 1.0e6 if 1.0e6 in pressures else pressures[len(pressures) // 2]
    for i, saturation in enumerate(sorted({row["S_Hb"] for row in rows})):
        runs = [r for r in rows if r["S_Hb"] == saturation and r["sigma3"] == reference and "curve" in r]
        if not runs:
            continue
        top = min(r["curve"]["axial_strain"][-1] for r in runs)
        grid = np.linspace(0.0, top, 200)
        for ax, key, scale in ((ax1, "q", 1e-6), (ax2, "volumetric_strain", 100.0)):
            curves = np.array([np.interp(grid, r["curve"]["axial_strain"], r["curve"][key]) for r in runs]) * scale
            for r in runs if len(runs) > 1 else []:
                ax.plot(100 * r["curve"]["axial_strain"], r["curve"][key] * scale, color=f"C{i}", lw=0.4, alpha=0.5)
            label = f"S_Hb = {saturation:.0%}" + (f" (mean of {len(runs)})" if len(runs) > 1 else "")
            ax.plot(100 * grid, curves.mean(axis=0), color=f"C{i}", lw=1.4, label=label if ax is ax1 else None)
            if len(runs) > 1:
                std = curves.std(axis=0, ddof=1)
                ax.fill_between(100 * grid, curves.mean(axis=0) - std, curves.mean(axis=0) + std, color=f"C{i}",
                                alpha=0.15, lw=0)
    ax1.set_ylabel("q [MPa]")
    ax1.set_title(f"sigma3 = {reference / 1e6:g} MPa" + (" (band: +- 1 std over seeds)" if
                                                        len({r['seed'] for r in rows}) > 1 else ""))
    ax1.legend(fontsize=8)
    ax2.set_ylabel("volumetric strain [%] (contraction +)")
    ax2.set_xlabel("axial strain [%]")
    fig.tight_layout()
    with atomic_file(out / "campaign_stress_strain.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(10, 4))
    for e in strength:
        x = 100 * e["S_H"]
        for fit in e["per_seed"].values():
            ax.plot(x, fit["cohesion"] / 1e6, ".", color="0.6")
            ax2.plot(x, fit["friction_angle"], ".", color="0.6")
        if e["pooled"] is not None:
            p = e["pooled"]
            ax.errorbar(x, p["cohesion"] / 1e6, yerr=2 * np.nan_to_num(p["se_cohesion"]) / 1e6, fmt="o", color="C0",
                        capsize=4)
            ax2.errorbar(x, p["friction_angle"], yerr=2 * np.nan_to_num(p["se_friction_angle"]), fmt="s",
                         color="C1", capsize=4)
    ax.set_xlabel("hydrate saturation S_H [%]")
    ax.set_ylabel("cohesion c [MPa]")
    ax2.set_xlabel("hydrate saturation S_H [%]")
    ax2.set_ylabel("friction angle phi [deg]")
    ax.set_title("pooled fit +- 2 SE; dots: each seed", fontsize=9)
    for a in (ax, ax2):
        a.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_file(out / "campaign_strength.png") as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)
