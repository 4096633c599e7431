"""A stage checkpoint's /extra (the pipeline's part of it: stage, config, summary, records,
resume state), checked before any of it is used, and the configs stored in checkpoints and
results as this version reads them."""

from __future__ import annotations

import math
from pathlib import Path

from ..errors import SceneError
from ..io.checkpoint import CheckpointError, read_extra
from .config import BiaxialConfig, short
from .schema import REMOVED
from .stages import STAGE_TYPES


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
    for key, kind in STAGE_TYPES[stage].progress_keys.items():
        value = progress.get(key)
        ok = isinstance(value, kind) and not (kind is not bool and isinstance(value, bool))
        if kind is float:
            ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        if not ok:
            bad(f"progress.{key} = {short(value, 40)} is not a {kind.__name__}")
    problem = STAGE_TYPES[stage].check_progress(progress, step_count)
    if problem is not None:
        bad(problem)
