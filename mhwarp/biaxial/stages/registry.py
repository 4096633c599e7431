"""What the rest of the code asks of the registered stages (base.STAGE_TYPES) instead of
their names: the order check of a scene's stage list, derived from what each stage needs,
provides and undoes; the stages of a list; the stage a batched campaign runs as a batch."""

from __future__ import annotations

from ...errors import SceneError
from .base import FACTS, STAGE_TYPES


def stages_of(names):
    """The Stages of the checked stage list ``names``, in order."""
    return [STAGE_TYPES[name] for name in names]


def providers(fact):
    """Names of the stages that provide ``fact``."""
    return [name for name, stage in STAGE_TYPES.items() if fact in stage.provides]


def meaning(fact):
    return FACTS.get(fact) or f"what {' or '.join(providers(fact)) or 'no stage'} provides"


def holds_after(names):
    """The facts that hold after the stages ``names`` ran in order."""
    holds = set()
    for name in names:
        stage = STAGE_TYPES[name]
        holds = (holds - set(stage.undoes)) | set(stage.provides)
    return holds


def check_stage_list(names):
    """Refuse a stage list the stages cannot run, in one line naming the fix: an unknown
    name, a repeat, a stage whose ``needs`` no stage before it provides or a stage before it
    undoes, an empty list. Any other position is allowed."""
    seen, holds, undone = [], set(), {}
    for name in names:
        if name not in STAGE_TYPES:
            raise SceneError("run.stages", f"{name!r} is not a stage", f"use names of {list(STAGE_TYPES)}")
        if name in seen:
            raise SceneError("run.stages", f"{name!r} is listed twice", "list each stage once")
        stage = STAGE_TYPES[name]
        for fact in stage.needs:
            if fact in holds:
                continue
            if fact in undone:
                raise SceneError("run.stages", f"{name!r} comes after {undone[fact]!r}, which undoes what {name!r} "
                                 f"needs ({fact}: {meaning(fact)})", f"list {name!r} before {undone[fact]!r}")
            by = providers(fact)
            if not by:
                raise SceneError("run.stages", f"{name!r} needs {fact}, which no stage provides",
                                 f"define a stage that provides {fact!r} and list it before {name!r}")
            raise SceneError("run.stages", f"{name!r} needs {' or '.join(by)} before it ({fact}: {meaning(fact)})",
                             f"list {name!r} after {by[0]!r}")
        holds = (holds - set(stage.undoes)) | set(stage.provides)
        undone = {fact: by for fact, by in undone.items() if fact not in holds}
        undone.update((fact, name) for fact in stage.undoes if fact not in holds)
        seen.append(name)
    if not seen:
        starts = [name for name, stage in STAGE_TYPES.items() if not stage.needs]
        raise SceneError("run.stages", "is empty", f"list at least {' or '.join(repr(s) for s in starts)}")


def batched_stage(names):
    """The stage a batched campaign runs as one batch for runs of the stage list ``names``:
    its last, refused in one line unless it can be batched (``Stage.batch``) and what the
    batch starts from holds after the stages before it (the checkpoint of the stage before
    it is where the batch starts)."""
    stages = stages_of(names)
    last = stages[-1]
    if not last.batchable:
        batchable = [name for name, stage in STAGE_TYPES.items() if stage.batchable]
        raise SceneError("run.stages", f"{list(names)} does not end with a stage that runs as a batch "
                         f"({', '.join(batchable)})", "batch runs that end with one, or run without --batched")
    fact = last.batch.starts_after
    if fact not in holds_after(names[:-1]):
        before = " or ".join(providers(fact)) or fact
        raise SceneError("run.stages", f"{list(names)} does not end with {before}, {last.name}",
                         f"batch runs that {before}, then {last.name} (the batch starts from the checkpoint of "
                         f"{before}, every member's {last.name} together)")
    return last
