"""The paper's matrix of biaxial runs (S_Hb x confining pressure) as independent tasks on
dask.distributed: a LocalCluster by default, or an existing scheduler. Results are gathered
into one summary (campaign.h5, campaign.md) with the figures; a failed task is reported by
name and the others go on. ``batched``: the tasks stop before their shear, and the shears
run as one batch of specimens (mhwarp.batch) on the campaign's device, for GPUs, where a
6,000-disk specimen leaves most of the card idle."""

from __future__ import annotations

import json
import sys
import time
import traceback
from pathlib import Path

import numpy as np


def run_name(saturation, pressure):
    return f"S{round(100 * saturation):02d}_p{pressure / 1e6:g}MPa"


def run_one(name, scene, overrides, output_dir, device, overwrite=False, until=None):
    """One biaxial run (a dask task): returns (name, summary) or raises; ``until``: stop
    before that stage (Pipeline.run)."""
    import warp as wp

    from .biaxial import Pipeline, load_scene

    wp.config.log_level = wp.LOG_WARNING
    config = load_scene(scene, **overrides)
    summary = Pipeline(config, Path(output_dir) / name, device=device, log=None).run(overwrite=overwrite, until=until)
    return name, summary


def say(message, log):
    """A line to ``log`` (a stream; None: silence)."""
    if log is not None:
        print(message, file=log, flush=True)


def _failure(error):
    return "".join(traceback.format_exception_only(type(error), error)).strip()


def shear_batch(out, ready, device, log):
    """The shears of the runs of ``ready`` {name: its summary, stopped before the shear at
    its bonding checkpoint in ``out``/<name>} as one batch on ``device``: (summaries,
    failures) by name. A run that fails to load or to write is reported alone; a batch
    that fails fails for all."""
    from .biaxial.pipeline import from_checkpoint
    from .biaxial.stages import BatchedShear

    names, pipelines, sims, failures = [], [], [], {}
    for name in ready:
        try:
            pipeline, sim, _ = from_checkpoint(Path(out) / name / "checkpoints" / "bond.h5", device=device, log=None)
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
                 overrides=None, run_overrides=None, overwrite=False, batched=False):
    """Run every (S_Hb, sigma3) pair; ``overrides`` apply to all runs, ``run_overrides``
    {run name: {field: value}} to single runs; ``batched``: the shears as one batch (module
    docstring). Returns (summaries, failures) by run name."""
    log = sys.stderr if log == "stderr" else log
    try:
        from distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise SystemExit("mhwarp campaign needs dask.distributed: pip install -e '.[campaign]'") from None
    from .biaxial.schema import load_scene

    out = Path(output)
    from .biaxial.pipeline import claim_output_folder
    for name in ("campaign.md", "campaign.h5"):
        if (out / name).exists() and not overwrite:
            from .errors import SceneError
            raise SceneError("--output", f"{out} holds another campaign ({name})",
                             "give a new folder, or pass --overwrite to replace it")
    claim_output_folder(out, overwrite)
    tasks = {}
    named = {}
    pore_filling = {}
    configs = {}
    for saturation in saturations:
        for pressure in pressures:
            name = run_name(saturation, pressure)
            if name in named:
                from .errors import SceneError
                raise SceneError("--saturations/--pressures", f"S_Hb = {named[name][0]:g}, sigma3 = {named[name][1]:g} "
                                 f"Pa and S_Hb = {saturation:g}, sigma3 = {pressure:g} Pa both name run {name}",
                                 "give saturations that differ by 0.005 or more and distinct pressures")
            named[name] = (saturation, pressure)
            fields = dict(overrides or {}, bonding_saturation=saturation, confining_stress=pressure,
                          particle_count=particle_count, final_axial_strain=final_axial_strain)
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
    if batched and configs:
        from .biaxial.stages import check_batchable
        check_batchable(configs)  # before any run starts
        if device == "cpu":
            say("  --batched on a CPU: the batch's shear will be slower than one process per core (one "
                "thread steps every member in turn)", log)
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        import os
        cluster = LocalCluster(n_workers=workers or os.cpu_count(), threads_per_worker=1, processes=True,
                               dashboard_address=":0")
        client = Client(cluster)
    started = time.perf_counter()
    summaries, failures = {}, {}
    try:  # the workers go down with the client, also on Ctrl-C or SIGTERM
        until = "shear" if batched else None
        futures = {client.submit(run_one, name, scene, fields, str(out), device, overwrite, until,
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
        summaries, batch_failures = shear_batch(out, ready, device, log)
        failures.update(batch_failures)
        for name, summary in summaries.items():
            r = summary.get("results", {})
            say(f"  {name}: peak q {r.get('peak_q', float('nan')) / 1e6:.3f} MPa", log)
    seconds = time.perf_counter() - started
    table = write_summary(out, tasks, summaries, failures, seconds, pore_filling)
    say(table, log)
    return summaries, failures


def write_summary(out, tasks, summaries, failures, seconds, pore_filling):
    """campaign.md and campaign.h5; ``pore_filling``: S_Hp of each run (from its scene)."""
    import h5py

    from .biaxial.analysis import mohr_coulomb
    from .io.files import atomic_file

    rows = []
    for name, overrides in tasks.items():
        s = summaries.get(name)
        r = (s or {}).get("results", {})
        rows.append({"name": name, "S_Hb": overrides["bonding_saturation"], "sigma3": overrides["confining_stress"],
                     "status": "ok" if s else "failed", "peak_q": r.get("peak_q", np.nan),
                     "axial_strain_at_peak": r.get("axial_strain_at_peak", np.nan),
                     "residual_q": r.get("residual_q", np.nan), "max_dilatancy": r.get("max_dilatancy", np.nan),
                     "sigma1_at_peak": r.get("sigma1_at_peak", np.nan),
                     "sigma3_at_peak": r.get("sigma3_at_peak", np.nan),
                     "void_ratio": (s or {}).get("consolidation", {}).get("void_ratio", np.nan),
                     "bonds": (s or {}).get("bonding", {}).get("bond_count", 0),
                     "seconds": (s or {}).get("total_seconds", np.nan)})
    strength = []
    for saturation in sorted({row["S_Hb"] for row in rows}):
        ok = [row for row in rows if row["S_Hb"] == saturation and row["status"] == "ok"]
        shp = max(pore_filling[row["name"]] for row in rows if row["S_Hb"] == saturation)
        entry = {"S_Hb": saturation, "S_H": saturation + shp if saturation else 0.0,
                 "cohesion": np.nan, "friction_angle": np.nan}
        if len(ok) >= 2:
            try:
                entry["cohesion"], entry["friction_angle"] = mohr_coulomb(
                    [row["sigma3_at_peak"] for row in ok], [row["sigma1_at_peak"] for row in ok])
            except ValueError:
                pass
        strength.append(entry)
    lines = ["| run | S_Hb | sigma3 [MPa] | status | void ratio | bonds | peak q [MPa] | eps_a at peak | "
             "residual q [MPa] | max dilatancy | seconds |", "|" + "---|" * 11]
    for row in rows:
        lines.append(f"| {row['name']} | {row['S_Hb']:.2f} | {row['sigma3'] / 1e6:g} | {row['status']} | "
                     f"{row['void_ratio']:.4f} | {row['bonds']} | {row['peak_q'] / 1e6:.3f} | "
                     f"{row['axial_strain_at_peak']:.2%} | {row['residual_q'] / 1e6:.3f} | "
                     f"{row['max_dilatancy']:.3f} | {row['seconds']:.0f} |")
    lines += ["", "| S_Hb | S_H | cohesion [MPa] | friction angle [deg] |", "|---|---|---|---|"]
    for e in strength:
        lines.append(f"| {e['S_Hb']:.2f} | {e['S_H']:.2f} | {e['cohesion'] / 1e6:.3f} | {e['friction_angle']:.1f} |")
    if failures:
        lines += ["", "Failed runs:"] + [f"- {name}: {why}" for name, why in failures.items()]
    lines += ["", f"Wall time of the campaign: {seconds:.0f} s."]
    table = "\n".join(lines) + "\n"
    with atomic_file(out / "campaign.md") as tmp:
        tmp.write_text(table)
    with atomic_file(out / "campaign.h5") as tmp:
        with h5py.File(tmp, "w") as f:
            dtype = [("name", "S32"), ("S_Hb", "f8"), ("sigma3", "f8"), ("ok", "i1"), ("peak_q", "f8"),
                     ("axial_strain_at_peak", "f8"), ("residual_q", "f8"), ("max_dilatancy", "f8"),
                     ("void_ratio", "f8"), ("bonds", "i8"), ("seconds", "f8")]
            data = np.array([(r["name"], r["S_Hb"], r["sigma3"], r["status"] == "ok", r["peak_q"],
                              r["axial_strain_at_peak"], r["residual_q"], r["max_dilatancy"], r["void_ratio"],
                              r["bonds"], r["seconds"]) for r in rows], dtype=dtype)
            d = f.create_dataset("runs", data=data)
            d.attrs["units"] = "sigma3, peak_q, residual_q in Pa; seconds s"
            g = f.create_dataset("strength", data=np.array(
                [(e["S_Hb"], e["S_H"], e["cohesion"], e["friction_angle"]) for e in strength],
                dtype=[("S_Hb", "f8"), ("S_H", "f8"), ("cohesion", "f8"), ("friction_angle", "f8")]))
            g.attrs["units"] = "cohesion Pa, friction_angle degrees"
            f.attrs["failures"] = json.dumps(failures)
            f.attrs["seconds"] = seconds
    plot_campaign(out, tasks, summaries, strength)
    return table


def plot_campaign(out, tasks, summaries, strength):
    import h5py

    from .biaxial.analysis import _pyplot, have_matplotlib

    if not have_matplotlib():
        return
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(6, 7), sharex=True)
    pressures = sorted({o["confining_stress"] for o in tasks.values()})
    reference = 1.0e6 if 1.0e6 in pressures else pressures[len(pressures) // 2]
    for name, overrides in tasks.items():
        if name not in summaries or overrides["confining_stress"] != reference:
            continue
        with h5py.File(out / name / "results.h5", "r") as f:
            eps_a = 100 * f["observables/axial_strain/value"][()]
            ax1.plot(eps_a, f["observables/q/value"][()] / 1e6, label=f"S_Hb = {overrides['bonding_saturation']:.0%}")
            ax2.plot(eps_a, 100 * f["observables/volumetric_strain/value"][()])
    ax1.set_ylabel("q [MPa]")
    ax1.set_title(f"sigma3 = {reference / 1e6:g} MPa")
    ax1.legend()
    ax2.set_ylabel("volumetric strain [%] (contraction +)")
    ax2.set_xlabel("axial strain [%]")
    fig.tight_layout()
    fig.savefig(out / "campaign_stress_strain.png", dpi=120)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 4))
    s_h = [100 * e["S_H"] for e in strength]
    ax.plot(s_h, [e["cohesion"] / 1e6 for e in strength], "o-", label="cohesion [MPa]")
    ax.set_xlabel("hydrate saturation S_H [%]")
    ax.set_ylabel("cohesion [MPa]")
    ax2 = ax.twinx()
    ax2.plot(s_h, [e["friction_angle"] for e in strength], "s--", color="C1", label="friction angle")
    ax2.set_ylabel("friction angle [deg]")
    fig.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "campaign_strength.png", dpi=120)
    plt.close(fig)
