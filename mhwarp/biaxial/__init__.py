"""The paper's biaxial test as an application of the engine: the scene schema and its
config (schema.py, config.py), the loading stages (stages/, one module a stage), the
pipeline that runs the stages a scene lists (pipeline.py; its run folder: folder.py; its
checkpoints' /extra: extra.py), the specimen generator (specimen.py) and the analysis of
the results (analysis.py)."""

from .config import BiaxialConfig  # noqa: E402
from .pipeline import Pipeline, resume  # noqa: E402
from .schema import DEFAULT_SCENE, load_scene  # noqa: E402
from .stages import STAGE_TYPES, STAGES, Bond, Consolidate, Generate, Shear, Stage  # noqa: E402

__all__ = ["BiaxialConfig", "Pipeline", "resume", "load_scene", "DEFAULT_SCENE", "STAGE_TYPES", "STAGES", "Stage",
           "Generate", "Consolidate", "Bond", "Shear"]
