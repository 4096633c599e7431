"""The loading stages of the biaxial test, one module each: Generate (multi-layer
under-compaction), Consolidate (isotropic, servo walls; its descent of the friction in
descent.py), Bond (hydrate bonds at the contacts, beta from S_Hb), Shear (top and bottom
walls at a constant strain rate, lateral walls servo-held at the confining stress; its
loop in shear_run.py, several runs as one batch in batched.py). The Stage base, the
registry and the state the stages share are in base.py; the order check in registry.py.

A scene lists the stages it runs (``run.stages``) by name (STAGE_TYPES); every module of
this package is imported here, so a new stage is one module: a Stage subclass with its
``name``, what it ``needs``, ``provides`` and ``undoes``, and its capabilities (base.Stage).
It may then stand at any position its needs allow.
"""

import importlib
import pkgutil

from ..settings import BY_NAME
from .base import BOTTOM, FACTS, LEFT, RIGHT, STAGE_TYPES, TOP, RunState, Stage, box_dimensions, \
    compression_wave_speed, wall_stresses
from .generate import Generate
from .consolidate import Consolidate
from .bond import Bond
from .shear import Shear
from .shear_run import BROKEN_LABELS, DENSE_RECORDS, UNITS, ShearRun, mean_coordination
from .batched import BATCH_SHARED, BatchedShear, check_batchable
from .registry import batched_stage, check_stage_list, stages_of

for _module in pkgutil.iter_modules(__path__):  # the stages of modules not named above
    importlib.import_module(f"{__name__}.{_module.name}")

STAGES = stages_of(BY_NAME["stages"].default)  # the full test, in order

__all__ = ["BATCH_SHARED", "BOTTOM", "BROKEN_LABELS", "DENSE_RECORDS", "FACTS", "LEFT", "RIGHT", "STAGES",
           "STAGE_TYPES", "TOP", "UNITS", "BatchedShear", "Bond", "Consolidate", "Generate", "RunState", "Shear",
           "ShearRun", "Stage", "batched_stage", "box_dimensions", "check_batchable", "check_stage_list",
           "compression_wave_speed", "mean_coordination", "stages_of", "wall_stresses"]
