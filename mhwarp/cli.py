"""Command line: ``mhwarp run``, ``mhwarp resume``, ``mhwarp campaign``, ``mhwarp check``,
``mhwarp view``."""

from __future__ import annotations

import argparse
import contextlib
import errno
import json
import os
import re
import signal
import sys
import time
import warnings
from pathlib import Path

import warp as wp

from .biaxial import Pipeline
from .biaxial.folder import claim_output_folder
from .biaxial.pipeline import check_fits, check_room, estimate_shear, resume
from .biaxial.schema import DEFAULT_SCENE, load_scene
from .biaxial.stages import stages_of
from .campaign import run_campaign
from .engine.threads import resolve_threads
from .errors import NonFiniteStateError, SceneError, StageError
from .io.checkpoint import CheckpointError, read_extra
from .io.export import export
from .progress import without_cuda_driver_line
from .simulation import Simulation, resolve_device
from .view import view


def _device(value):
    if value != "cpu" and not value.startswith("cuda"):
        raise argparse.ArgumentTypeError(f"--device {value!r}: use cpu or cuda:0")
    return value


def _threads(value):
    """--threads N: a whole number >= 0 (0: the cores this process may use)."""
    try:
        count = int(value)
    except ValueError:
        count = -1
    if count < 0:
        raise argparse.ArgumentTypeError(f"--threads {value!r}: a whole number, 0 for every core this process may use")
    return count


def add_threads_option(p):
    """--threads on a subcommand (mhwarp.engine.threads; the results do not depend on it)."""
    p.add_argument("--threads", type=_threads, default=1, metavar="N",
                   help="CPU threads of one run (default 1; 0: every core this process may use); "
                        "the same results to the bit for any N; ignored on a GPU")


def _quiet_warp(device=None):
    """Warp's log at warnings; on the CPU (``device`` None or 'cpu') without the line Warp
    prints where no CUDA driver is found ("Could not find or load the NVIDIA CUDA driver")."""
    wp.config.log_level = wp.LOG_WARNING
    if device is None or str(device).startswith("cpu"):
        without_cuda_driver_line(wp.init)


def cmd_run(args):
    config = load_scene(args.scene, particle_count=args.particles, final_axial_strain=args.final_strain,
                        precision=args.precision)
    check_fits(config, args.device)  # before anything is computed
    if not args.overwrite:
        claim_output_folder(args.output)
        check_room(config, args.output)
    stages = stages_of(config.stages)
    for stage in stages:
        if stage.loads_specimen:
            steps, seconds = estimate_shear(config, args.device)
            print(f"mhwarp run: the {stage.name} stage will take about {steps:,.0f} steps, {seconds / 60:.0f} min "
                  f"here (estimated)", file=sys.stderr)
    _quiet_warp()
    bonded = any(stage.forms_bonds for stage in stages)
    bonds = f"S_Hb = {config.bonding_saturation:.0%}" if bonded else "no bonds"
    print(f"mhwarp run: {'default scene' if args.scene is None else args.scene}, {config.particle_count} disks, "
          f"{bonds}, sigma3 = {config.confining_stress / 1e6:g} MPa, stages {', '.join(config.stages)}, "
          f"device {args.device}{_thread_note(args)}, output {args.output}/", file=sys.stderr)
    started = time.perf_counter()
    summary = Pipeline(config, args.output, device=args.device, threads=args.threads).run(overwrite=args.overwrite)
    r = summary.get("results", {})
    if not r:
        print(f"done in {time.perf_counter() - started:.1f} s (no shear stage): checkpoints of the stages in "
              f"{args.output}/checkpoints/", file=sys.stderr)
        for warning in summary.get("warnings", []):
            print(f"warning: {warning}", file=sys.stderr)
        return 0
    print(f"done in {time.perf_counter() - started:.1f} s: peak q = {r.get('peak_q', float('nan')) / 1e6:.3f} MPa "
          f"at {r.get('axial_strain_at_peak', float('nan')):.2%} axial strain, residual q = "
          f"{r.get('residual_q', float('nan')) / 1e6:.3f} MPa; results in {args.output}/results.h5", file=sys.stderr)
    if r.get("peak_is_last_record"):
        print("mhwarp run: q was still rising at the final strain: the peak is not reached (peak q and its strain "
              "are a lower bound; shear further with a larger --final-strain)", file=sys.stderr)
    print(f"mhwarp run: one specimen (seed {config.seed}); specimens of one scene scatter by several per cent "
          "(docs/numerics.md): `mhwarp campaign --seeds K` gives the spread", file=sys.stderr)
    for warning in summary.get("warnings", []):
        print(f"warning: {warning}", file=sys.stderr)
    return 0


def _thread_note(args):
    if args.device != "cpu":
        return ""
    count = resolve_threads(args.threads, wp.get_device('cpu'))
    return f" ({count} thread{'s' * (count > 1)})"


def cmd_resume(args):
    _quiet_warp()
    extra = read_extra(args.checkpoint)  # checksums verified first: one line for a missing or broken file
    if extra.get("pipeline") == "biaxial":
        summary = resume(args.checkpoint, device=args.device, threads=args.threads)
        print(json.dumps(summary.get("results", {}), indent=2), file=sys.stderr)
        return 0
    sim = Simulation.from_checkpoint(args.checkpoint, device=args.device, threads=args.threads)
    extra = sim.checkpoint_extra
    target = extra.get("target_step")
    if target is None:
        raise SystemExit(f"{args.checkpoint}: no target step stored; run further from Python with "
                         "Simulation.from_checkpoint(path).run(steps)")
    sim.run(int(target) - sim.step_count, progress=True)
    sim.close()
    return 0


def cmd_check(args):
    config = load_scene(args.scene)
    print(json.dumps(config.to_dict(), indent=2))
    return 0


def cmd_default(args):
    try:
        sys.stdout.write(DEFAULT_SCENE)
        sys.stdout.flush()
    except BrokenPipeError:
        raise
    except OSError as error:  # `mhwarp default > /dev/full`: said in one line, not at exit as a traceback
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # nothing left to flush at exit
        print(f"mhwarp default: the scene could not be written to standard output ({error.strerror or error})",
              file=sys.stderr)
        return 1
    return 0


def cmd_campaign(args):
    _quiet_warp()
    summaries, failures = run_campaign(args.scene, args.output, saturations=args.saturations,
                                       pressures=args.pressures, scheduler=args.scheduler, workers=args.workers,
                                       device=args.device, particle_count=args.particles,
                                       final_axial_strain=args.final_strain, overwrite=args.overwrite,
                                       batched=args.batched, seeds=args.seeds, threads=args.threads,
                                       resume=args.resume)
    if failures:
        print(f"mhwarp campaign: {len(failures)} of {len(failures) + len(summaries)} runs failed "
              f"({', '.join(sorted(failures))}); see {args.output}/campaign.md", file=sys.stderr)
        return 1
    return 0


def cmd_view(args):
    return view(args.output, screenshot=args.screenshot, frame=args.frame, show=args.show)


def cmd_export(args):
    return export(args.output, csv=args.csv, time=args.time)


def _one_line_warning(message, category, filename, lineno, file=None, line=None):
    """Warnings (an extrapolating hydrate state, an ignored setting) as one line, no source."""
    print(f"mhwarp: warning: {message}", file=sys.stderr)


class Terminated(BaseException):
    """SIGTERM, raised where the run is, so that a file being written is removed (and the
    run's checkpoints stay as they were) before the command exits with 143."""


@contextlib.contextmanager
def sigterm_raises():
    """While the block runs, SIGTERM raises Terminated (in the main thread; elsewhere the
    default action is kept)."""
    def handler(signum, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)  # a second one does not cut the clean-up short
        raise Terminated()
    try:
        previous = signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def main(argv=None):
    with warnings.catch_warnings():  # restored on return (tests call main in-process)
        warnings.showwarning = _one_line_warning
        return _main(argv)


def _main(argv=None):
    parser = argparse.ArgumentParser(prog="mhwarp", description="2D DEM of methane-hydrate-cemented sand on Warp")
    # "-1e6" is a value, not an option (argparse knows only -1 and -1.5): a negative pressure
    # then reaches the campaign's check, which names the field
    negative_number = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")
    parser._negative_number_matcher = negative_number
    sub = parser.add_subparsers(dest="command")

    def common(p):
        p.add_argument("--device", type=_device, default="cpu", help="cpu (default) or cuda:0")

    run = sub.add_parser("run", help="run a biaxial test (default: the paper's test at S_Hb = 24 %%, 1 MPa)")
    run.add_argument("scene", nargs="?", help="TOML scene file (default: the embedded scene, see `mhwarp default`)")
    run.add_argument("--output", default="mhwarp-out", help="output folder (default ./mhwarp-out)")
    run.add_argument("--particles", type=int, help="override specimen.particle_count")
    run.add_argument("--final-strain", type=float, help="override shear.final_axial_strain")
    run.add_argument("--precision", choices=["float32", "mixed", "float64"])
    run.add_argument("--overwrite", action="store_true", help="replace the outputs of an earlier run in --output")
    common(run)
    add_threads_option(run)
    run.set_defaults(func=cmd_run)

    res = sub.add_parser("resume", help="continue a run from a checkpoint")
    res.add_argument("checkpoint")
    common(res)
    add_threads_option(res)
    res.set_defaults(func=cmd_resume)

    chk = sub.add_parser("check", help="validate a scene file and print the resolved parameters")
    chk.add_argument("scene")
    chk.set_defaults(func=cmd_check)

    dflt = sub.add_parser("default", help="print the embedded default scene (TOML)")
    dflt.set_defaults(func=cmd_default)

    camp = sub.add_parser("campaign", help="the paper's matrix of runs on dask.distributed")
    camp._negative_number_matcher = negative_number
    camp.add_argument("scene", nargs="?")
    camp.add_argument("--output", default="mhwarp-campaign")
    camp.add_argument("--overwrite", action="store_true", help="replace the outputs of earlier runs")
    camp.add_argument("--resume", action="store_true",
                      help="go on with the campaign in --output: finished runs are kept, stopped ones resume from "
                           "their newest checkpoint, the others run")
    camp.add_argument("--saturations", type=float, nargs="+", default=[0.0, 0.15, 0.24, 0.41])
    camp.add_argument("--pressures", type=float, nargs="+", default=[0.5e6, 1.0e6, 2.0e6], help="Pa")
    camp.add_argument("--scheduler", help="address of an existing dask scheduler (default: a LocalCluster)")
    camp.add_argument("--workers", type=int, default=None,
                      help="LocalCluster workers (default: workers x threads fill the cores)")
    camp.add_argument("--particles", type=int)
    camp.add_argument("--final-strain", type=float)
    camp.add_argument("--threads", type=_threads, default=None, metavar="N",
                      help="CPU threads of each run (default: workers x threads fill the cores; the campaign says "
                           "what it chose); the same results to the bit for any N")
    camp.add_argument("--seeds", type=int, default=None, metavar="K",
                      help="replicate specimens per (S_Hb, sigma3), seeds run.seed ... run.seed + K - 1 (default: "
                           "the scene's run.seeds, 1); every observable is reported with its spread over them")
    camp.add_argument("--batched", action="store_true",
                      help="shear every run as one batch of specimens on --device (for a GPU; docs/performance.md)")
    common(camp)
    camp.set_defaults(func=cmd_campaign)

    view = sub.add_parser("view", help="open a run in ParaView (disks by rotation, intact bonds, breaks by mode)")
    view.add_argument("output", nargs="?", default="mhwarp-out")
    view.add_argument("--screenshot", help="draw a frame to this PNG (pvpython where installed, else matplotlib)")
    view.add_argument("--frame", type=int, default=-1, help="frame of the screenshot (default -1, the last)")
    view.add_argument("--show", default="failure", choices=["failure", "rotation", "force_chains", "displacement"],
                      help="what the screenshot shows (default failure: disks by non-affine displacement, broken "
                           "bonds)")
    view.set_defaults(func=cmd_view)

    export = sub.add_parser("export", help="a run's records as CSV; its VTK series with axial strain as their time")
    export.add_argument("output", nargs="?", default="mhwarp-out", help="a run folder (default mhwarp-out)")
    export.add_argument("--csv", metavar="PATH", help="where the CSV goes (default results.csv beside results.h5)")
    export.add_argument("--time", choices=["time", "strain"], default="time",
                        help="strain: also write vtk/<series>_strain.pvd, the series with the frames' axial strain "
                             "as their time (ParaView's time then reads as strain)")
    export.set_defaults(func=cmd_export)

    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    problem = _environment_problem(args.command)
    if problem:
        print(f"mhwarp: {problem}", file=sys.stderr)
        return 2
    if getattr(args, "device", None):
        _quiet_warp(args.device)
        try:
            resolve_device(args.device)
        except ValueError as error:
            print(f"mhwarp: {error}", file=sys.stderr)
            return 2
    try:
        with sigterm_raises():
            return args.func(args)
    except Terminated:
        print(f"mhwarp: terminated (SIGTERM). {_resume_hint(args)}", file=sys.stderr)
        return 143
    except (SceneError, CheckpointError) as error:
        print(f"mhwarp: {error}", file=sys.stderr)
        return 2
    except (NonFiniteStateError, StageError) as error:
        print(f"mhwarp: {error}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"mhwarp: interrupted. {_resume_hint(args)}", file=sys.stderr)
        return 130
    except BrokenPipeError:
        if getattr(args, "command", None) not in ("default", "check"):
            raise
        # the reader of a printed scene went away (`mhwarp default | head`): nothing lost
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    except (OSError, RuntimeError) as error:
        message = _write_failure(error)
        if message is None:
            raise
        # a write that failed (full disk, quota, read-only): its temporary file is gone, the
        # run's checkpoints are as they were
        print(f"mhwarp: {message}. {_resume_hint(args)}", file=sys.stderr)
        return 1


def _environment_problem(command):
    """What of the environment would fail a run only after its work, found before it: a
    Warp kernel cache that cannot be written (kernels compile into it), an MPLBACKEND that
    matplotlib refuses (the plots at the end). None when there is nothing to say."""
    if command not in ("run", "resume", "campaign"):
        return None
    backend = os.environ.get("MPLBACKEND")
    if backend:
        try:
            import matplotlib  # noqa: F401  (reads MPLBACKEND on import)
            from matplotlib import rcsetup  # lazy: matplotlib is optional and slow to import
            rcsetup.validate_backend(backend)  # where matplotlib was imported before MPLBACKEND was set
        except ValueError:
            return (f"MPLBACKEND={backend[:40]!r} is not a matplotlib backend (the run's plots would fail at its "
                    "end). Fix: unset MPLBACKEND, or set it to Agg")
        except ImportError:
            pass  # no matplotlib: the run writes no plots
    folder = wp.config.kernel_cache_dir
    if folder is None and os.environ.get("WARP_CACHE_PATH"):
        folder = os.path.join(os.path.realpath(os.environ["WARP_CACHE_PATH"]), wp.config.version)
    if folder is None and sys.platform.startswith("linux"):  # Warp's default (appdirs) on Linux
        base = os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache")
        folder = os.path.join(base, "warp", wp.config.version)
    if folder is None:
        return None
    try:
        os.makedirs(folder, exist_ok=True)
        probe = Path(folder) / f".mhwarp-write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as error:
        return (f"Warp's kernel cache {folder[:200]} cannot be written ({error.strerror or error}): the kernels "
                "compile into it. Fix: set WARP_CACHE_PATH to a folder you can write")
    return None


def _write_failure(error):
    """One line for an output that could not be written (OSError, or h5py's RuntimeError
    that carries the errno), None for any other error."""
    full = (errno.ENOSPC, errno.EDQUOT)
    if isinstance(error, OSError) and error.errno is not None:
        where = f" ({error.filename})" if error.filename else ""
        text = error.strerror or str(error)
        if error.errno in full:
            return f"{text}{where}: free space on that disk, then resume"
        if error.errno in (errno.EROFS, errno.EACCES, errno.EPERM, errno.EIO):
            return f"an output could not be written: {text}{where}"
        return None
    if isinstance(error, RuntimeError) and "errno = 28" in str(error):  # h5py, a full disk
        return "No space left on device (writing HDF5): free space on that disk, then resume"
    return None


def _resume_hint(args):
    """How to go on after Ctrl-C: the newest stage checkpoint of the run, if any."""
    command = getattr(args, "command", None)
    folder = Path(getattr(args, "output", None) or "")
    if command == "resume":
        folder = Path(args.checkpoint).resolve().parent
        folder = folder.parent if folder.name == "checkpoints" else folder
    if command == "campaign":
        # each run of the matrix keeps its own stage checkpoints in its folder
        started = sorted(run.parent for run in folder.glob("*/checkpoints"))
        unfinished = [run for run in started if not (run / "summary.json").exists()]
        if not started:
            return "No run had finished a stage: nothing to resume."
        if not unfinished:
            return "Every run that started has finished; the same command with --resume runs the others."
        return ("Runs stopped with checkpoints: " + ", ".join(run.name for run in unfinished)
                + "; the same command with --resume goes on with them and runs the others.")
    checkpoints = sorted((folder / "checkpoints").glob("*.h5"), key=lambda p: p.stat().st_mtime) \
        if command in ("run", "resume") else []
    if not checkpoints:
        return "No stage had finished: nothing to resume."
    return f"Resume with: mhwarp resume {checkpoints[-1]}"


if __name__ == "__main__":
    sys.exit(main())
